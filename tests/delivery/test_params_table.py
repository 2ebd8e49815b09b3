"""Per-avatar parameters in ``manifest.json`` and ``OUT/manifest.csv`` beside it.

The parameters are read back from each delivered USD; they must agree with what made the avatar
(the head stage's skin tone and β, kept in the stage's cached asset) and with the files on disk.
"""

from __future__ import annotations

import csv
import io
import json
from pathlib import Path

import jsonschema
import numpy as np

from pipeline.delivery.table import COLUMNS, manifest_csv
from pipeline.runner.asset_io import load_asset
from pipeline.runner.manifest import manifest_schema

from .conftest import manifest


def rows(out: Path) -> list[dict[str, str]]:
    return list(csv.DictReader(io.StringIO((out / "manifest.csv").read_text(encoding="utf-8"))))


def test_params_agree_with_what_made_each_avatar(delivered_run: Path):
    m = manifest(delivered_run)
    jsonschema.validate(m, manifest_schema())
    tones = []
    for a in m["avatars"]:
        p = a["params"]
        stage_entry = delivered_run / ".cache" / "head" / a["stages"]["head"]["key"] / "entry.json"
        made_tone = json.loads(stage_entry.read_text())["outputs"]["asset"]["meta"]["skin_tone"]
        assert np.allclose(p["skin_tone"]["rgb"], np.round(np.array(made_tone) * 255), atol=2)  # the albedo's skin
        asset = load_asset(delivered_run / a["artifacts"]["asset"]["path"])
        betas = np.asarray(asset.metadata["betas"], dtype=np.float32)
        assert p["betas"]["count"] == betas.size
        assert abs(p["betas"]["norm"] - float(np.linalg.norm(betas))) < 1e-3
        assert np.allclose(p["betas"]["head"], betas[:4], atol=1e-4)
        assert p["parts"] == ["skin", "left_eye", "right_eye"] and p["hair"] is False  # head mode: no hair
        assert p["lods"] == [lod["name"] for lod in a["lods"]]
        for role, value in a["files"].items():
            files = value if isinstance(value, list) else [value]
            assert p["sizes"][role] == sum((delivered_run / f).stat().st_size for f in files)
        assert p["sizes"]["total"] == sum(v for k, v in p["sizes"].items() if k != "total")
        tones.append(p["skin_tone"]["hex"])
    assert len(set(tones)) == len(tones)  # the seeds drew different skin tones


def test_csv_has_one_row_per_avatar_matching_the_manifest(delivered_run: Path):
    m = manifest(delivered_run)
    table = rows(delivered_run)
    assert [r["id"] for r in table] == [a["id"] for a in m["avatars"]]
    header = list(table[0])
    assert header[: len(COLUMNS)] == COLUMNS and header[-1] == "size_total"
    for r, a in zip(table, m["avatars"], strict=True):
        assert r["status"] == "ok" and r["validation_passed"] == "true" and r["issues"] == ""
        assert int(r["seed"]) == a["seed"]
        assert r["skin_tone"] == a["params"]["skin_tone"]["hex"]
        assert float(r["beta_norm"]) == a["params"]["betas"]["norm"]
        assert r["lod_faces"] == ";".join(str(lod["faces"]) for lod in a["lods"])
        assert int(r["size_glb"]) == (delivered_run / a["files"]["glb"]).stat().st_size
        assert int(r["size_total"]) == a["params"]["sizes"]["total"]
        assert r["usd"] == a["files"]["usd"]


def test_a_failed_avatar_row_says_why_and_has_no_parameters():
    failed = {
        "id": "avatar_00004",
        "index": 4,
        "status": "failed",
        "source": "sample",
        "seed": 11,
        "scan": None,
        "files": {},
        "lods": [],
        "error": "validate: 2 error issues",
        "validation": {"passed": False, "issues": ["ganhead:A.B", "ganhead:C.D"], "warnings": []},
    }
    (r,) = csv.DictReader(io.StringIO(manifest_csv([failed])))
    assert r["status"] == "failed" and r["validation_passed"] == "false"
    assert r["issues"] == "ganhead:A.B;ganhead:C.D" and r["error"] == "validate: 2 error issues"
    assert r["skin_tone"] == "" and r["beta_norm"] == "" and r["size_total"] == ""


def test_a_rerun_reuses_the_parameters_and_rewrites_no_delivery_file(delivered_run: Path, tmp_path: Path):
    import shutil

    from pipeline.config import config_from_dict
    from pipeline.runner.batch import run_batch

    from .conftest import TINY

    out = tmp_path / "out"
    shutil.copytree(delivered_run, out)
    files = ["crowd.usda", "manifest.csv", "index.html", "review/review.js", "review/viewer.bundle.js"]
    before = {f: (out / f).stat().st_mtime_ns for f in files}
    run_batch(config_from_dict(TINY, "tiny"), out)
    assert {f: (out / f).stat().st_mtime_ns for f in files} == before
    assert manifest(out)["avatars"][0]["params"] == manifest(delivered_run)["avatars"][0]["params"]


def test_an_unreadable_usd_is_one_line_and_the_others_keep_their_parameters(delivered_run: Path, tmp_path: Path):
    import shutil

    from pipeline.delivery import add_params

    out = tmp_path / "out"
    shutil.copytree(delivered_run, out, ignore=shutil.ignore_patterns(".cache"))
    entries = manifest(out)["avatars"]
    usd = out / entries[1]["files"]["usd"]
    usd.write_bytes(b"not a usd file")
    problems = add_params(out, entries, previous=None)
    assert len(problems) == 1 and problems[0].startswith(f"{entries[1]['id']}: {entries[1]['files']['usd']}: ")
    assert "\n" not in problems[0]
    assert "params" not in entries[1] and entries[0]["params"]["skin_tone"] and entries[2]["params"]["betas"]
