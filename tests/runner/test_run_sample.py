"""``ganhead run`` with ``source.mode: sample`` end to end on a tiny untrained checkpoint.

Plumbing, not looks: an untrained occupancy is a blob (here it fills the grid), but the stage
graph, the cache, the manifest and the delivered files must be exactly as for a trained model.
"""

from __future__ import annotations

import json
import shutil
from pathlib import Path

import jsonschema
import pytest
import torch
import yaml

from pipeline.runner import MODE_STAGES
from pipeline.runner.asset_io import load_asset
from pipeline.runner.batch import avatar_seed
from pipeline.runner.cache import file_sha256
from pipeline.runner.manifest import manifest_schema
from pipeline.validation import validate_paths

from .conftest import tiny_dict

IDS = ["avatar_00000", "avatar_00001"]
STAGES = list(MODE_STAGES["sample"])
AFTER_UNWRAP = ["unwrap", "bake", "rig", "export", "validate", "preview"]
TINY_SAMPLE = {
    "source": {"mode": "sample"},
    "extract": {"resolution": 32, "mise_start": 16},
    "lod": {"faces": [800, 200]},
    "bake": {"texture_sizes": [64, 32]},
}


@pytest.fixture(autouse=True)
def one_thread():
    """Small tensors on shared cores: one torch thread is faster."""
    before = torch.get_num_threads()
    torch.set_num_threads(1)
    yield
    torch.set_num_threads(before)


@pytest.fixture(scope="module")
def checkpoint(tmp_path_factory: pytest.TempPathFactory) -> Path:
    from pipeline.testing.tiny_ganhead import write_tiny_checkpoint

    return write_tiny_checkpoint(tmp_path_factory.mktemp("ckpt") / "tiny.safetensors")


def sample_config(path: Path, checkpoint: Path, **sections: dict) -> Path:
    """The tiny sample job as YAML (``sections`` override keys of `TINY_SAMPLE`)."""
    merged = {name: {**TINY_SAMPLE.get(name, {}), **sections.get(name, {})} for name in {*TINY_SAMPLE, *sections}}
    data = tiny_dict(model={"checkpoint": str(checkpoint)}, **merged)
    path.write_text(yaml.safe_dump(data), encoding="utf-8")
    return path


@pytest.fixture(scope="module")
def sample_run(tmp_path_factory: pytest.TempPathFactory, checkpoint: Path, cli_main) -> Path:
    """A 2-avatar sample run made through the CLI (read-only: copy it to change it)."""
    root = tmp_path_factory.mktemp("sample_run")
    config = sample_config(root / "sample.yaml", checkpoint)
    torch.set_num_threads(1)
    assert cli_main(["run", str(config), "--out", str(root / "out")]) == 0
    return root / "out"


def manifest(out: Path) -> dict:
    return json.loads((out / "manifest.json").read_text())


def ran(out: Path) -> dict[str, list[str]]:
    """avatar id → the stages that did work in the last run."""
    return {a["id"]: [n for n, s in a["stages"].items() if s["ran"]] for a in manifest(out)["avatars"]}


def copy(run: Path, tmp_path: Path) -> Path:
    out = tmp_path / "out"
    shutil.copytree(run, out)
    return out


def test_sample_run_delivers_valid_assets(sample_run: Path):
    m = manifest(sample_run)
    jsonschema.Draft202012Validator(manifest_schema()).validate(m)
    assert m["complete"] and m["stages"] == STAGES
    assert m["summary"] == {"ok": 2, "failed": 0, "pending": 0, "stage_runs": 18, "stage_cached": 0}
    assert [a["id"] for a in m["avatars"]] == IDS
    for a in m["avatars"]:
        aid = a["id"]
        assert a["status"] == "ok" and a["source"] == "sample" and a["validation"]["passed"] is True
        assert a["files"]["usd"] == f"{aid}/{aid}.usdc" and a["files"]["glb"] == f"{aid}/{aid}.glb"
        assert (sample_run / a["files"]["thumbnail"]).is_file()
        assert [lod["texture_size"] for lod in a["lods"]] == [64, 32]
        for lod, budget in zip(a["lods"], [800, 200], strict=True):
            assert abs(lod["faces"] - budget) <= 0.05 * budget
        for rel, digest in a["hashes"].items():
            assert file_sha256(sample_run / rel) == digest
        asset = load_asset(sample_run / a["artifacts"]["asset"]["path"])
        meta = asset.metadata
        assert meta["source"] == "sample" and meta["seed"] == a["seed"] == avatar_seed(0, a["index"])
        assert meta["model_hash"] == m["model_hash"] and len(meta["betas"]) == 100
        assert {s.group for s in asset.lods[0].blendshapes} == {"expression", "pose", "arkit"}
    first, second = m["avatars"]
    assert first["content_hash"] != second["content_hash"]  # other seeds: other codes and β
    report = validate_paths([sample_run])
    assert report.passed and len(report.assets) == 2 * 2 + 2 * 2 + 1  # .usdc + payload, a glb per LOD each; crowd
    assert (sample_run / "contact_sheet.png").is_file()


def test_rerun_is_a_cache_hit(sample_run: Path, checkpoint: Path, cli_main, tmp_path: Path, capsys):
    out = copy(sample_run, tmp_path)
    assert cli_main(["run", str(sample_config(tmp_path / "sample.yaml", checkpoint)), "--out", str(out)]) == 0
    assert "nothing to do" in capsys.readouterr().err
    m = manifest(out)
    assert m["summary"]["stage_runs"] == 0 and m["summary"]["stage_cached"] == 18
    assert [a["hashes"] for a in m["avatars"]] == [a["hashes"] for a in manifest(sample_run)["avatars"]]


def test_texture_sizes_rerun_from_unwrap_and_lod_faces_from_lod(
    sample_run: Path, checkpoint: Path, cli_main, tmp_path: Path
):
    out = copy(sample_run, tmp_path)
    before = manifest(out)
    smaller = sample_config(tmp_path / "tex.yaml", checkpoint, bake={"texture_sizes": [32, 16]})
    assert cli_main(["run", str(smaller), "--out", str(out)]) == 0
    assert ran(out) == {i: AFTER_UNWRAP for i in IDS}  # the atlas is packed for the texture size
    after = manifest(out)
    for a, b in zip(before["avatars"], after["avatars"], strict=True):
        for name in ("sample", "extract", "lod"):
            assert a["stages"][name]["key"] == b["stages"][name]["key"]
        assert [lod["texture_size"] for lod in b["lods"]] == [32, 16]
        assert a["content_hash"] != b["content_hash"]  # new UVs

    fewer = sample_config(
        tmp_path / "lod.yaml", checkpoint, lod={"faces": [600, 200]}, bake={"texture_sizes": [32, 16]}
    )
    assert cli_main(["run", str(fewer), "--out", str(out)]) == 0
    assert ran(out) == {i: ["lod", *AFTER_UNWRAP] for i in IDS}
    assert abs(manifest(out)["avatars"][0]["lods"][0]["faces"] - 600) <= 30


def test_forced_rebuild_is_byte_identical_whatever_the_thread_count(
    sample_run: Path, checkpoint: Path, cli_main, tmp_path: Path
):
    out = copy(sample_run, tmp_path)
    config = sample_config(tmp_path / "sample.yaml", checkpoint)
    torch.set_num_threads(2)  # the first run had one: the stages' bits must not depend on it
    assert cli_main(["run", str(config), "--out", str(out), "--force"]) == 0
    assert ran(out) == {i: STAGES for i in IDS}
    for a, b in zip(manifest(sample_run)["avatars"], manifest(out)["avatars"], strict=True):
        assert a["hashes"] == b["hashes"] and a["content_hash"] == b["content_hash"]
        assert {n: s["key"] for n, s in a["stages"].items()} == {n: s["key"] for n, s in b["stages"].items()}


def test_a_missing_checkpoint_is_one_line_naming_it(cli_main, tmp_path: Path, capsys, monkeypatch):
    absent = tmp_path / "nowhere" / "model.safetensors"
    config = sample_config(tmp_path / "sample.yaml", absent)
    assert cli_main(["run", str(config), "--out", str(tmp_path / "out")]) == 2
    err = capsys.readouterr().err.strip()
    assert err.count("\n") == 0 and "model.checkpoint" in err and str(absent) in err and "ganhead train" in err

    from pipeline.model import checkpoint as ckpt_module

    monkeypatch.setattr(ckpt_module, "EMBEDDED_CHECKPOINT", absent)
    data = yaml.safe_load(config.read_text())
    data["model"]["checkpoint"] = None
    config.write_text(yaml.safe_dump(data))
    assert cli_main(["run", str(config), "--out", str(tmp_path / "out")]) == 2
    err = capsys.readouterr().err.strip()
    assert err.count("\n") == 0 and "source.mode: sample" in err and str(absent) in err and "model.checkpoint" in err
    assert not (tmp_path / "out").exists()


def test_ganhead_sample_draws_the_avatars_of_ganhead_run(sample_run: Path, checkpoint: Path, cli_main, tmp_path):
    """Same seed and source settings → the same codes and β, whichever command drew them."""
    from safetensors.numpy import load_file

    from pipeline.runner.asset_io import load_arrays

    out = tmp_path / "samples"
    assert (
        cli_main(
            [
                "sample",
                "--count",
                "2",
                "--seed",
                "0",
                "--checkpoint",
                str(checkpoint),
                "--out",
                str(out),
                "--resolution",
                "16",
            ]
        )
        == 0
    )
    for a in manifest(sample_run)["avatars"]:
        run_codes, facts = load_arrays(sample_run / a["artifacts"]["codes"]["path"], "codes")
        assert facts["sampler"] == "mixture" and facts["truncation"] == 0.7
        drawn = load_file(str(out / f"sample_s0_{a['index']:03d}" / f"sample_s0_{a['index']:03d}_codes.safetensors"))
        for key in ("z_shape", "z_detail", "z_color", "betas"):
            assert (drawn[key] == run_codes[key].astype("float32")).all(), key
