"""Cache correctness by construction: a stage whose output changes must bump its ``version``.

Tiny head-mode and sample-mode jobs run every built-in stage; each stage's outputs are reduced to
noise-free fingerprints (`pipeline.testing.fingerprint`) and compared with
``tests/golden/stage_fingerprints.json``. For a stage whose *inputs* fingerprint as recorded and
whose settings are as recorded (both are part of its cache key already), a different output with
the same ``version`` fails with "bump <Stage>.version"; a stage whose inputs changed is left to
the stage upstream that changed them. After an intended change (version bumped), rewrite the
golden file:

    GANHEAD_UPDATE_GOLDEN=1 python -m pytest tests/test_stage_versions.py
"""

from __future__ import annotations

import json
import os
from pathlib import Path

import pytest
import torch

from pipeline.config import config_from_dict
from pipeline.runner import StageRegistry, plan, run_batch
from pipeline.testing.fingerprint import artifact_fingerprint

GOLDEN = Path(__file__).parent / "golden" / "stage_fingerprints.json"
REGISTRY = StageRegistry(entry_points=False)
TINY = {
    "batch": {"count": 1, "seed": 3},
    "lod": {"faces": [800, 200]},
    "bake": {"texture_sizes": [64, 32]},
    "extract": {"resolution": 32, "mise_start": 16},
    "preview": {"size": 64},
    "executor": {"workers": 1},
}


@pytest.fixture(scope="module")
def fingerprints(tmp_path_factory: pytest.TempPathFactory) -> dict[str, dict]:
    """stage → {version, inputs, outputs} over a tiny head job and a tiny sample job."""
    from pipeline.testing.tiny_ganhead import write_tiny_checkpoint

    root = tmp_path_factory.mktemp("versions")
    checkpoint = write_tiny_checkpoint(root / "tiny.safetensors")
    before = torch.get_num_threads()
    torch.set_num_threads(1)
    found: dict[str, dict] = {}
    try:
        for mode in ("head", "sample"):
            data = {**TINY, "source": {"mode": mode}, "model": {"checkpoint": str(checkpoint)}}
            out = root / mode
            config = config_from_dict(data, mode)
            _, settings = plan(config, REGISTRY, mode)
            result = run_batch(config, out, registry=REGISTRY, source=mode)
            (avatar,) = result.manifest["avatars"]
            assert avatar["status"] == "ok", avatar["error"]
            prints = {
                name: artifact_fingerprint(out / art["path"], art.get("meta"))
                for name, art in avatar["artifacts"].items()
            }
            for stage in result.graph.stages:
                found[stage.name] = {
                    "version": stage.version,
                    "settings": settings[stage.name].model_dump(mode="json"),
                    "inputs": {name: prints.get(name, "avatar") for name in stage.inputs},
                    "outputs": {name: prints[name] for name in stage.outputs},
                }
    finally:
        torch.set_num_threads(before)
    return found


def test_a_stage_with_new_outputs_has_a_new_version(fingerprints: dict[str, dict]):
    if os.environ.get("GANHEAD_UPDATE_GOLDEN") == "1":
        GOLDEN.parent.mkdir(exist_ok=True)
        GOLDEN.write_text(json.dumps(fingerprints, indent=1, sort_keys=True) + "\n", encoding="utf-8")
    golden = json.loads(GOLDEN.read_text(encoding="utf-8"))
    assert set(golden) == set(fingerprints), "a stage was added or removed: rerun with GANHEAD_UPDATE_GOLDEN=1"
    problems = []
    for name, now in sorted(fingerprints.items()):
        then = golden[name]
        stage = REGISTRY.get(name)
        label = stage.__name__ if isinstance(stage, type) else type(stage).__name__
        if now["inputs"] != then["inputs"] or now["settings"] != then["settings"]:
            continue  # an upstream stage or a setting changed (both are in the cache key); the stage is not at fault
        if now["outputs"] != then["outputs"] and now["version"] == then["version"]:
            problems.append(f"{name}: its outputs changed: bump {label}.version (now {now['version']})")
        elif now["version"] != then["version"]:
            problems.append(f"{name}: version {then['version']} → {now['version']}: rerun with GANHEAD_UPDATE_GOLDEN=1")
    assert not problems, "; ".join(problems)


def test_the_fingerprint_ignores_float_noise_and_sees_a_real_change(tmp_path: Path):
    import numpy as np

    from pipeline.runner.asset_io import save_arrays

    rng = np.random.default_rng(0)
    points = rng.normal(size=(500, 3)).astype(np.float32)
    prints = []
    for k, change in enumerate((0.0, 1e-7, 1e-2)):
        folder = tmp_path / str(k)
        save_arrays(folder, {"points": points + np.float32(change) * rng.normal(size=points.shape)}, {"n": 500})
        prints.append(artifact_fingerprint(folder))
    assert prints[0] == prints[1] and prints[0] != prints[2]
