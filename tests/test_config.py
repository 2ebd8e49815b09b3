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


def test_each_stage_section_is_that_stages_settings():
    """A built-in stage's section of config.yaml is its Settings model; the runner hands it over as is."""
    from pipeline.runner import StageRegistry, plan
    from pipeline.stages import BUILTIN_STAGES

    owners = {stage.section: stage for stage in BUILTIN_STAGES.values() if stage.section}
    assert sorted(owners) == ["bake", "export", "extract", "fit", "lod", "preview", "rig", "validate"]
    config = Config()
    for section, stage in owners.items():
        assert type(config.section(section)) is stage.Settings, section
    _, settings = plan(config, StageRegistry(entry_points=False), "defaults")
    for name in ("extract", "lod", "bake", "rig", "export", "validate", "preview"):
        assert settings[name] == config.section(BUILTIN_STAGES[name].section)


def test_every_stage_field_is_a_key_of_its_section(tmp_path, capsys):
    """Fields that once had no config key (extract.margin, lod.min_part_faces, bake.sample_at) are plain keys."""
    from pipeline.runner import StageRegistry, plan

    path = tmp_path / "job.yaml"
    path.write_text("extract:\n  margin: 1.3\nlod:\n  min_part_faces: 8\nbake:\n  sample_at: texels\n")
    _, settings = plan(load_config(path), StageRegistry(entry_points=False), str(path))
    assert (settings["extract"].margin, settings["lod"].min_part_faces, settings["bake"].sample_at) == (
        1.3,
        8,
        "texels",
    )
    assert main(["config", "check", str(path)]) == 0
    assert yaml.safe_load(capsys.readouterr().out)["extract"]["margin"] == 1.3
    path.write_text("extract:\n  margin: 5\n")
    assert main(["config", "check", str(path)]) == 2
    err = capsys.readouterr().err.strip()
    assert f"{path}: extract.margin: Input should be less than or equal to 2" in err and "\n" not in err


def test_config_check_rejects_what_a_run_would(tmp_path, capsys):
    """`config check` plans the stage graph too: a bad stages.settings value is one line, exit 2."""
    path = tmp_path / "job.yaml"
    path.write_text("stages:\n  settings:\n    extract:\n      margin: 0.5\n")
    assert main(["config", "check", str(path)]) == 2
    err = capsys.readouterr().err.strip()
    assert f"{path}: stages.settings.extract.margin:" in err and "\n" not in err


def test_every_setting_is_defined_once():
    """tools/setting_definitions.py: one declaration writes each key's default, type and description."""
    import importlib.util

    spec = importlib.util.spec_from_file_location("setting_definitions", ROOT / "tools" / "setting_definitions.py")
    tool = importlib.util.module_from_spec(spec)
    spec.loader.exec_module(tool)
    rows = tool.definition_counts()
    assert len(rows) >= 40 and {r[0] for r in rows} >= {"lod.faces", "bake.texture_sizes", "export.usd.format"}
    assert [r[0] for r in rows if r[1] != 1] == [], "a setting is declared with its own Field in two models"


def test_cli_options_take_their_default_and_help_from_the_config():
    import typer

    from pipeline.cli import app
    from pipeline.stages.fit import FitSettings

    commands = typer.main.get_command(app).commands
    options = {p.name: p for p in commands["fit"].params}
    assert options["steps"].default == FitSettings().steps and options["points"].default == FitSettings().points
    assert FitSettings.model_fields["steps"].description.rstrip(".") in options["steps"].help
    run = {p.name: p for p in commands["run"].params}
    assert Config.model_fields["batch"].annotation.model_fields["count"].description.rstrip(".") in run["count"].help
    from pipeline.cli.run import ExecutorKind

    assert [kind.value for kind in ExecutorKind] == ["local", "ray"]  # executor.kind's choices


def test_config_reference_is_in_sync_and_lists_every_key(tmp_path):
    from pipeline.config import config_reference

    on_disk = (ROOT / "docs" / "config.md").read_text()
    assert on_disk == config_reference(), "docs/config.md is stale: run `ganhead config docs`"
    assert "| `extract.margin` | number (> 1.0, ≤ 2.0) | `1.1` |" in on_disk
    assert "| `lod.faces` | list of integer (items ≥ 1, items ≤ 8) | `[30000, 10000, 3000, 800]` |" in on_disk
    out = tmp_path / "config.md"
    assert main(["config", "docs", "--out", str(out)]) == 0 and out.read_text() == on_disk


def test_a_shared_field_keeps_its_owners_default_and_checks():
    """unwrap and head read bake.texture_sizes / lod.faces through shared_field: same default, same refusals."""
    from pydantic import ValidationError

    from pipeline.stages.bake import BakeSettings
    from pipeline.stages.lod import LodSettings
    from pipeline.stages.source import HeadSettings
    from pipeline.stages.unwrap import UnwrapSettings

    assert UnwrapSettings().texture_sizes == BakeSettings().texture_sizes and UnwrapSettings().padding == 4
    assert HeadSettings().lod_faces == LodSettings().faces
    with pytest.raises(ValidationError, match="must be a power of two"):
        UnwrapSettings(texture_sizes=[100])
    with pytest.raises(ValidationError, match="must be smaller than"):
        HeadSettings(lod_faces=[800, 900])


def test_the_schema_checks_stages_settings_of_every_stage():
    schema = json.loads((ROOT / "schemas" / "config.schema.json").read_text())
    overrides = {"stages": {"settings": {"sample": {"n_betas": 50}, "extract": {"margin": 1.3}}}}
    jsonschema.validate(overrides, schema)  # partial overrides of built-ins: no field is required
    with pytest.raises(jsonschema.ValidationError, match="is not of type 'number'"):
        jsonschema.validate({"stages": {"settings": {"extract": {"margin": "wide"}}}}, schema)
