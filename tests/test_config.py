"""config.yaml and its pydantic models: errors name the key path; the schema file is in sync."""

from __future__ import annotations

import json
from pathlib import Path

import jsonschema
import pytest
import yaml

from pipeline.cli import main
from pipeline.config import Config, load_config, schema_text

ROOT = Path(__file__).resolve().parent.parent


def test_repo_config_is_valid_and_matches_its_schema():
    config = load_config(ROOT / "config.yaml")
    assert config.lod.faces == sorted(config.lod.faces, reverse=True)
    schema = json.loads((ROOT / "schemas" / "config.schema.json").read_text())
    jsonschema.validate(yaml.safe_load((ROOT / "config.yaml").read_text()), schema)


def test_schema_file_is_in_sync_with_the_models():
    on_disk = (ROOT / "schemas" / "config.schema.json").read_text()
    assert on_disk == schema_text(), "schemas/config.schema.json is stale: run `ganhead config schema`"


def test_every_field_has_a_description():
    def walk(model):
        for name, field in model.model_fields.items():
            assert field.description, f"{model.__name__}.{name} has no description"
            sub = field.annotation
            if isinstance(sub, type) and hasattr(sub, "model_fields"):
                walk(sub)

    walk(Config)


@pytest.mark.parametrize(
    ("text", "expected"),
    [
        (
            "lod:\n  faces: [10000, 20000]\n",
            "lod.faces[1]: must be smaller than lod.faces[0] (got 20000 >= 10000)",
        ),
        ("lod:\n  facez: [1]\n", "lod.facez: unknown key"),
        ("batch:\n  count: many\n", "batch.count: Input should be a valid integer"),
        ("bake:\n  texture_sizes: [2048, 1000, 512, 256]\n", "bake.texture_sizes[1]: must be a power of two"),
        ("source:\n  mode: fit\n", "source.scans: mode 'fit' needs at least one scan"),
        ("batch:\n  id_prefix: ../../etc\n", "batch.id_prefix: String should match pattern"),
        ("lod: [\n", "line 2: not valid YAML"),
        ("- 1\n- 2\n", "<root>: expected a mapping of sections"),
    ],
)
def test_bad_config_exits_2_with_one_line_naming_the_key(tmp_path, capsys, text, expected):
    path = tmp_path / "config.yaml"
    path.write_text(text)
    assert main(["config", "check", str(path)]) == 2
    err = capsys.readouterr().err.strip()
    assert len(err.splitlines()) == 1, err
    assert f"{path}: {expected}" in err
    assert "Traceback" not in err


def test_config_check_prints_effective_settings(tmp_path, capsys):
    path = tmp_path / "c.yaml"
    path.write_text("batch:\n  count: 3\n")
    assert main(["config", "check", str(path)]) == 0
    effective = yaml.safe_load(capsys.readouterr().out)
    assert effective["batch"]["count"] == 3 and effective["lod"]["faces"] == [30000, 10000, 3000, 800]


def test_config_schema_command_writes_the_schema(tmp_path):
    out = tmp_path / "s.json"
    assert main(["config", "schema", "--out", str(out)]) == 0
    assert out.read_text() == schema_text()
