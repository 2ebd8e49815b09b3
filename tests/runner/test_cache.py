"""Cache keys are explicit sha256 over canonical JSON; entries appear atomically; the AvatarAsset store round-trips."""

from __future__ import annotations

import hashlib
import json
from pathlib import Path

import numpy as np
import pytest

from pipeline.runner.asset_io import load_asset, save_asset
from pipeline.runner.batch import avatar_seed
from pipeline.runner.cache import ArtifactCache, canonical_json, stage_key
from pipeline.stages.preview import PreviewSettings, PreviewStage


def test_stage_key_is_sha256_of_the_canonical_facts():
    settings = PreviewSettings(size=64)
    key, facts = stage_key(PreviewStage, settings, {"report": "r" * 64, "files": "f" * 64}, "m" * 64)
    text = json.dumps(
        {
            "inputs": {"files": "f" * 64, "report": "r" * 64},
            "model": "m" * 64,
            "settings": {"enabled": True, "size": 64, "yaw_deg": 25.0},
            "stage": "preview",
            "version": PreviewStage.version,
        },
        sort_keys=True,
        separators=(",", ":"),
    )
    assert key == hashlib.sha256(text.encode()).hexdigest() and canonical_json(facts) == text.encode()


def test_every_part_of_the_key_matters():
    base = stage_key(PreviewStage, PreviewSettings(), {"files": "a"}, "m")[0]
    assert stage_key(PreviewStage, PreviewSettings(size=128), {"files": "a"}, "m")[0] != base
    assert stage_key(PreviewStage, PreviewSettings(), {"files": "b"}, "m")[0] != base
    assert stage_key(PreviewStage, PreviewSettings(), {"files": "a"}, "n")[0] != base

    class Bumped(PreviewStage):
        """Same stage, new version."""

        version = PreviewStage.version + 1

    assert stage_key(Bumped, PreviewSettings(), {"files": "a"}, "m")[0] != base


def test_avatar_seeds_are_fixed_and_distinct():
    seeds = [avatar_seed(0, i) for i in range(100)]
    assert len(set(seeds)) == 100 and all(0 <= s < 2**31 for s in seeds)
    digest = hashlib.sha256(b"ganhead-avatar:0:0").digest()
    assert seeds[0] == int.from_bytes(digest[:4], "big") & 0x7FFFFFFF
    assert avatar_seed(1, 0) != seeds[0]


def test_commit_is_atomic_and_lookup_rejects_damaged_entries(tmp_path: Path):
    cache = ArtifactCache(tmp_path / ".cache")
    key = "k" * 64
    assert cache.lookup("preview", key) is None
    work = cache.workspace("preview", key)
    (work / "thumbnail").mkdir()
    (work / "thumbnail" / "t.png").write_bytes(b"png bytes")
    (work / "scratch.txt").write_text("left behind")
    assert cache.lookup("preview", key) is None  # a workspace is not an entry
    entry = cache.commit(PreviewStage, key, {"f": 1}, work, {"thumbnail": {"file": "t.png"}}, 0.5)
    art = entry.outputs["thumbnail"]
    assert art.files == {"t.png": hashlib.sha256(b"png bytes").hexdigest()} and art.meta == {"file": "t.png"}
    assert not work.exists() and not (art.path.parent / "scratch.txt").exists()
    assert cache.lookup("preview", key).outputs["thumbnail"].hash == art.hash
    (art.path / "t.png").write_bytes(b"trunc")  # a damaged file turns the entry into a miss
    assert cache.lookup("preview", key) is None
    with pytest.raises(ValueError, match="declares"):
        cache.commit(PreviewStage, key, {}, cache.workspace("preview", key), {"other": {}}, 0.1)


def test_a_second_run_in_the_same_folder_is_refused(tmp_path: Path):
    from pipeline.errors import UserError

    cache = ArtifactCache(tmp_path / ".cache")
    with cache.lock():
        with pytest.raises(UserError, match="another ganhead run"):
            with ArtifactCache(tmp_path / ".cache").lock():
                pass


def test_asset_store_round_trips_byte_stably(tmp_path: Path):
    from pipeline.testing.toy_asset import toy_asset

    asset = toy_asset(tmp_path / "src")
    save_asset(asset, tmp_path / "a")
    save_asset(asset, tmp_path / "b")
    for name in ("asset.json", "arrays.bin"):
        assert (tmp_path / "a" / name).read_bytes() == (tmp_path / "b" / name).read_bytes()
    back = load_asset(tmp_path / "a")
    assert back.content_hash() == asset.content_hash()
    assert back.metadata == json.loads(json.dumps(asset.metadata))
    for lod, lod2 in zip(asset.lods, back.lods, strict=True):
        assert lod2.points.dtype == lod.points.dtype and np.array_equal(lod2.points, lod.points)
        assert set(lod2.textures) == set(lod.textures)
        for role, path in lod2.textures.items():
            assert path.is_relative_to(tmp_path / "a") and path.read_bytes() == Path(lod.textures[role]).read_bytes()
        assert lod2.face_parts.keys() == lod.face_parts.keys()


def test_asset_store_refuses_foreign_dtypes(tmp_path: Path):
    from pipeline.testing.toy_asset import toy_asset

    save_asset(toy_asset(tmp_path / "src"), tmp_path / "a")
    doc = json.loads((tmp_path / "a" / "asset.json").read_text())
    doc["lods"][0]["points"]["dtype"] = "|O"
    (tmp_path / "a" / "asset.json").write_text(json.dumps(doc))
    with pytest.raises(ValueError, match="not allowed"):
        load_asset(tmp_path / "a")
