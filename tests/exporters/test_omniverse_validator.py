"""NVIDIA's Omniverse Asset Validator (a tool nobody here wrote) reports nothing on delivered assets.

``omni_asset_validate`` runs in its own venv (``.ci/setup_omni.sh`` makes ``.venv-omni``: its numpy
extra pins numpy<2). The test runs ``ganhead run`` on the embedded checkpoint (sample mode: skin,
eyeballs, hair and clothing parts, small settings) and in head mode with ``export.usd.up_axis: Z``,
then the validator's default rules (every LOD variant) on each delivered ``.usdc``, and fails on
any issue of any severity; the Z-up file must also pass the ``units`` capability (upAxis Z,
metres), which Omniverse and Isaac Sim expect.
"""

from __future__ import annotations

import json
import os
import subprocess
import sys
from pathlib import Path

import pytest
import yaml

from pipeline.testing.tools import REPO, missing_tool

SMALL_SAMPLE = {
    "batch": {"count": 1, "seed": 3},
    "source": {"mode": "sample"},
    "extract": {"resolution": 96, "mise_start": 24},
    "lod": {"faces": [4000, 1500, 400]},
    "bake": {"texture_sizes": [128, 64, 32]},
    "preview": {"enabled": False},
    "executor": {"workers": 1},
}
HEAD_Z = {
    "batch": {"count": 1, "seed": 5},
    "source": {"mode": "head"},
    "lod": {"faces": [2000, 500]},
    "bake": {"texture_sizes": [128, 64]},
    "export": {"usd": {"up_axis": "Z"}},
    "preview": {"enabled": False},
    "executor": {"workers": 1},
}


def _validator() -> Path:
    configured = os.environ.get("GANHEAD_OMNI_VALIDATE")
    cli = Path(configured) if configured else REPO / ".venv-omni" / "bin" / "omni_asset_validate"
    if not cli.exists():
        missing_tool(f"no omni_asset_validate at {cli}: run `bash .ci/setup_omni.sh`")
    return cli


def _run(config: dict, folder: Path) -> Path:
    path = folder / "job.yaml"
    path.write_text(yaml.safe_dump(config), encoding="utf-8")
    out = folder / "out"
    env = {**os.environ, "PYTHONPATH": os.pathsep.join([str(REPO), os.environ.get("PYTHONPATH", "")])}
    done = subprocess.run(
        [sys.executable, "-m", "pipeline", "run", str(path), "--out", str(out)],
        capture_output=True,
        text=True,
        timeout=900,
        env=env,
        cwd=REPO,
    )
    assert done.returncode == 0, done.stdout[-3000:] + done.stderr[-3000:]
    (entry,) = json.loads((out / "manifest.json").read_text())["avatars"]
    return out / entry["files"]["usd"]  # the interface layer; its payload holds the geometry


def _omni_issues(cli: Path, usd: Path, tmp_path: Path, *extra: str) -> tuple[dict, list[str]]:
    report = tmp_path / f"{usd.stem}{'_'.join(extra)}.json"
    done = subprocess.run(
        [str(cli), *extra, "--json-output", str(report), str(usd)],
        capture_output=True,
        text=True,
        timeout=600,
        cwd=usd.parent,
    )
    assert report.is_file(), done.stdout[-3000:] + done.stderr[-3000:]
    data = json.loads(report.read_text())
    issues = [
        f"[{r['rule']['name']}] {i.get('message')} at {i.get('at', i.get('location', ''))}"
        for r in data.get("rules", [])
        for i in r.get("issues", [])
    ]
    logged = [line for line in (done.stdout + done.stderr).splitlines() if line.startswith(("WARNING:omni", "ERROR:"))]
    return data, issues + logged


@pytest.fixture(scope="module")
def validator() -> Path:
    return _validator()


def test_a_sampled_delivery_passes_the_default_rules(validator, tmp_path):
    usd = _run(SMALL_SAMPLE, tmp_path)
    data, issues = _omni_issues(validator, usd, tmp_path)
    assert issues == [] and data.get("status", "PASS") != "FAIL", "\n".join(issues)


def test_a_z_up_delivery_passes_the_default_rules_and_the_units_capability(validator, tmp_path):
    usd = _run(HEAD_Z, tmp_path)
    data, issues = _omni_issues(validator, usd, tmp_path)
    assert issues == [], "\n".join(issues)
    data, issues = _omni_issues(validator, usd, tmp_path, "--capability", "units")
    assert issues == [] and data["status"] == "PASS", "\n".join(issues)
