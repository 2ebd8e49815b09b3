"""``ganhead run`` end to end on a tiny 2-avatar job: layout, validity, cache hits, partial reruns."""

from __future__ import annotations

import json
from pathlib import Path

import numpy as np
import pytest
from PIL import Image

from pipeline.runner.cache import file_sha256
from pipeline.validation import validate_paths

from .conftest import write_config

IDS = ["avatar_00000", "avatar_00001"]
STAGES = ["head", "export", "validate", "preview"]


def manifest(out: Path) -> dict:
    return json.loads((out / "manifest.json").read_text())


def ran(out: Path) -> dict[str, list[str]]:
    """avatar id → the stages that did work in the last run."""
    return {a["id"]: [n for n, s in a["stages"].items() if s["ran"]] for a in manifest(out)["avatars"]}


def test_tiny_run_delivers_valid_varied_avatars(finished_run: Path):
    m = manifest(finished_run)
    assert m["complete"] and m["summary"] == {"ok": 2, "failed": 0, "pending": 0, "stage_runs": 8, "stage_cached": 0}
    assert m["stages"] == STAGES
    assert [a["id"] for a in m["avatars"]] == IDS
    for a in m["avatars"]:
        aid = a["id"]
        assert a["status"] == "ok" and a["error"] is None and a["validation"]["passed"] is True
        assert a["files"]["usd"] == f"{aid}/{aid}.usdc" and a["files"]["glb"] == f"{aid}/{aid}.glb"
        assert a["files"]["glb_lods"] == [f"{aid}/{aid}.glb", f"{aid}/{aid}_lod1.glb", f"{aid}/{aid}_lod2.glb"]
        assert a["files"]["thumbnail"] == f"{aid}/{aid}_thumb.png"
        # head mode's normal maps are flat (one colour): left out, the materials say so
        assert {f"{aid}/textures/{aid}_lod{i}_albedo.jpg" for i in range(3)} == set(a["files"]["textures"])
        assert a["bytes"]["total"] == sum(a["bytes"][k] for k in ("usd", "glb", "textures")) > 0
        assert all(lod["bytes"]["glb"] > 0 and lod["bytes"]["usd"] > 0 for lod in a["lods"])
        # head mode: lod0 is the model's own mesh, then one LOD per smaller lod.faces budget
        faces = [lod["faces"] for lod in a["lods"]]
        assert len(faces) == 3 and faces[0] > 2000 and abs(faces[1] - 2000) <= 20 and abs(faces[2] - 500) <= 20
        assert [lod["texture_size"] for lod in a["lods"]] == [128, 128, 64]
        for rel, digest in a["hashes"].items():  # every delivered file is as recorded
            assert file_sha256(finished_run / rel) == digest
        assert set(a["hashes"]) == {str(p.relative_to(finished_run)) for p in (finished_run / aid).rglob("*.*")}
    assert m["avatars"][0]["seed"] != m["avatars"][1]["seed"]
    assert m["avatars"][0]["content_hash"] != m["avatars"][1]["content_hash"]
    report = validate_paths([finished_run])  # the delivered files pass `ganhead validate`
    assert report.passed and len(report.assets) == 11  # per avatar the .usdc, its payload and a glb per LOD (3); crowd


def test_thumbnails_and_contact_sheet_show_different_heads(finished_run: Path):
    thumbs = [np.asarray(Image.open(finished_run / i / f"{i}_thumb.png").convert("RGB"), dtype=float) for i in IDS]
    for t in thumbs:
        assert t.shape == (64, 64, 3)
        centre = t[16:48, 16:48]
        assert centre.std() > 5  # shaded, textured head, not a flat fill
    assert np.abs(thumbs[0] - thumbs[1]).mean() > 3  # different identity or skin tone
    sheet = Image.open(finished_run / "contact_sheet.png")
    m = manifest(finished_run)
    assert m["contact_sheet"]["sha256"] == file_sha256(finished_run / "contact_sheet.png")
    assert sheet.size[0] >= 2 * 64 and sheet.size[1] > 64


def test_second_run_does_no_work_and_says_so(copy_run, cli_main, capsys):
    out, config = copy_run()
    mtimes = {p: p.stat().st_mtime_ns for p in out.rglob("*") if p.is_file() and ".cache" not in p.parts}
    mtimes.pop(out / "manifest.json")
    assert cli_main(["run", str(config), "--out", str(out)]) == 0
    err = capsys.readouterr().err
    assert "nothing to do" in err
    m = manifest(out)
    assert m["summary"]["stage_runs"] == 0 and m["summary"]["stage_cached"] == 8
    assert all(s["cached"] and not s["ran"] for a in m["avatars"] for s in a["stages"].values())
    assert {p: p.stat().st_mtime_ns for p in mtimes} == mtimes  # nothing delivered was rewritten


def test_settings_change_reruns_only_downstream_stages(copy_run, cli_main, tmp_path: Path):
    out, _ = copy_run()
    before = manifest(out)
    preview = write_config(tmp_path / "preview.yaml", preview={"size": 96})
    assert cli_main(["run", str(preview), "--out", str(out)]) == 0
    assert ran(out) == {i: ["preview"] for i in IDS}
    thumb = Image.open(out / IDS[0] / f"{IDS[0]}_thumb.png")
    assert thumb.size == (96, 96)

    signed = write_config(
        tmp_path / "signed.yaml", preview={"size": 96}, export={"usd": {"blendshape_weights": "signed"}}
    )
    assert cli_main(["run", str(signed), "--out", str(out)]) == 0
    assert ran(out) == {i: ["export", "validate", "preview"] for i in IDS}
    after = manifest(out)
    for a, b in zip(before["avatars"], after["avatars"], strict=True):
        assert a["stages"]["head"]["key"] == b["stages"]["head"]["key"]
        assert a["content_hash"] == b["content_hash"]
        # the blendshapes live in the payload; the interface layer (name, kind, box) stays byte for byte
        assert a["hashes"][a["files"]["usd_payload"]] != b["hashes"][b["files"]["usd_payload"]]
        assert a["hashes"][a["files"]["usd"]] == b["hashes"][b["files"]["usd"]]

    texture = write_config(tmp_path / "texture.yaml", preview={"size": 96}, bake={"texture_sizes": [64, 32]})
    assert cli_main(["run", str(texture), "--out", str(out)]) == 0
    assert ran(out) == {i: STAGES for i in IDS}  # head mode bakes in the source stage: all is downstream
    assert manifest(out)["avatars"][0]["lods"][0]["texture_size"] == 64


def test_only_rebuilds_the_named_avatar(copy_run, cli_main):
    out, config = copy_run()
    before = manifest(out)
    assert cli_main(["run", str(config), "--out", str(out), "--only", IDS[1], "--force"]) == 0
    m = manifest(out)
    assert m["batch"]["only"] == [IDS[1]]
    assert ran(out) == {IDS[0]: [], IDS[1]: STAGES}
    assert [a["status"] for a in m["avatars"]] == ["ok", "ok"]  # the other one keeps its finished result
    for a, b in zip(before["avatars"], m["avatars"], strict=True):
        assert a["hashes"] == b["hashes"]  # deterministic: the rebuilt avatar is byte-identical


def test_only_naming_an_unknown_avatar_is_one_line(cli_main, tmp_path: Path, capsys):
    config = write_config(tmp_path / "tiny.yaml")
    assert cli_main(["run", str(config), "--out", str(tmp_path / "out"), "--only", "avatar_00009"]) == 2
    err = capsys.readouterr().err.strip()
    assert err.count("\n") == 0 and err.startswith("error: --only:") and "avatar_00009" in err


def test_sample_mode_names_what_is_missing(cli_main, tmp_path: Path, capsys, monkeypatch):
    from pipeline.model import checkpoint as ckpt_module

    absent = tmp_path / "ganhead_small.safetensors"
    monkeypatch.setattr(ckpt_module, "EMBEDDED_CHECKPOINT", absent)  # whether or not one has landed
    config = write_config(tmp_path / "sample.yaml", source={"mode": "sample"})
    assert cli_main(["run", str(config), "--out", str(tmp_path / "out")]) == 2
    err = capsys.readouterr().err.strip()
    assert err.count("\n") == 0
    assert "source.mode" in err and "sample" in err and str(absent) in err and "ganhead train" in err
    assert not (tmp_path / "out").exists()


@pytest.mark.parametrize(
    ("args", "needle"),
    [(["--count", "0"], "--count"), (["--workers", "0"], "--workers"), (["--executor", "spark"], "--executor")],
)
def test_bad_options_are_usage_errors(cli_main, tmp_path: Path, capsys, args: list[str], needle: str):
    config = write_config(tmp_path / "tiny.yaml")
    assert cli_main(["run", str(config), "--out", str(tmp_path / "out"), *args]) == 2
    assert needle in capsys.readouterr().err


def test_bad_config_key_is_one_line(cli_main, tmp_path: Path, capsys):
    config = tmp_path / "bad.yaml"
    config.write_text("preview:\n  size: 32\n", encoding="utf-8")
    assert cli_main(["run", str(config), "--out", str(tmp_path / "out")]) == 2
    err = capsys.readouterr().err.strip()
    assert err.count("\n") == 0 and "bad.yaml" in err and "preview.size" in err


def test_stages_list_prints_each_stage_with_its_docstring(cli_main, capsys):
    assert cli_main(["stages", "list"]) == 0
    lines = capsys.readouterr().out.strip().splitlines()
    names = [line.split()[0] for line in lines]
    assert names == sorted(names) and set(STAGES) <= set(names)
    head = next(line for line in lines if line.startswith("head "))
    assert "avatar -> asset" in head and "builtin" in head and "head model" in head
