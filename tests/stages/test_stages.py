"""The built-in stages' own behaviour: identities and skin tones, byte-stable outputs, export options, preview input."""

from __future__ import annotations

import hashlib
from pathlib import Path

import numpy as np
import pytest
from PIL import Image

from pipeline.config import Config
from pipeline.model.skin_tones import SKIN_TONES, skin_tone
from pipeline.runner.avatar import ModelFiles, avatar_artifact
from pipeline.runner.batch import avatar_specs, model_files
from pipeline.runner.cache import hash_folder
from pipeline.runner.stage import Artifact, AvatarSpec, StageContext, StageFailed
from pipeline.stages.export import ExportSettings, ExportStage
from pipeline.stages.preview import read_lod0
from pipeline.stages.source import HeadStage
from pipeline.stages.validate import ValidateSettings, ValidateStage


def _artifact(name: str, folder: Path, meta: dict) -> Artifact:
    files = {rel: d for rel, (d, _) in hash_folder(folder).items()}
    return Artifact(name, hashlib.sha256(repr(sorted(files.items())).encode()).hexdigest(), folder, meta, files)


def _ctx(spec: AvatarSpec, work: Path, model: ModelFiles) -> StageContext:
    work.mkdir(parents=True)
    return StageContext(spec, work, model.hash, model.resources())


@pytest.fixture(scope="module")
def built(tiny: Config, tmp_path_factory: pytest.TempPathFactory) -> dict:
    """One avatar through head and export (usdc + glb), run directly."""
    root = tmp_path_factory.mktemp("built")
    model, spec = model_files(tiny), avatar_specs(tiny)[0]
    head_meta = HeadStage().run(
        {"avatar": avatar_artifact(spec)}, HeadStage.settings_from_config(tiny), _ctx(spec, root / "h", model)
    )
    asset = _artifact("asset", root / "h" / "asset", head_meta["asset"])
    files_meta = ExportStage().run(
        {"asset": asset}, ExportStage.settings_from_config(tiny), _ctx(spec, root / "e", model)
    )
    return {
        "spec": spec,
        "model": model,
        "asset": asset,
        "files": _artifact("files", root / "e" / "files", files_meta["files"]),
    }


def test_skin_tones_are_deterministic_and_varied():
    tones = np.array([skin_tone(s) for s in range(200)])
    assert skin_tone(7) == skin_tone(7)
    assert tones.min() >= 0 and tones.max() <= 1
    brightness = tones.mean(axis=1)
    assert brightness.max() - brightness.min() > 0.4  # from light to deep skin
    assert brightness.min() < SKIN_TONES[-2].mean() and brightness.max() > SKIN_TONES[1].mean()


def test_head_stage_is_byte_stable(built: dict, tiny: Config, tmp_path: Path):
    spec, model = built["spec"], built["model"]
    meta = HeadStage().run(
        {"avatar": avatar_artifact(spec)}, HeadStage.settings_from_config(tiny), _ctx(spec, tmp_path / "h", model)
    )
    assert meta["asset"] == built["asset"].meta
    assert hash_folder(tmp_path / "h" / "asset") == hash_folder(built["asset"].path)


def test_head_stage_gives_other_seeds_other_people(built: dict, tiny: Config, tmp_path: Path):
    spec = AvatarSpec("avatar_00001", 1, built["spec"].seed + 1, "head")
    meta = HeadStage().run(
        {"avatar": avatar_artifact(spec)},
        HeadStage.settings_from_config(tiny),
        _ctx(spec, tmp_path / "h", built["model"]),
    )
    assert meta["asset"]["content_hash"] != built["asset"].meta["content_hash"]
    assert meta["asset"]["skin_tone"] != built["asset"].meta["skin_tone"]


def test_export_writes_what_the_settings_ask(built: dict, tmp_path: Path):
    spec = built["spec"]
    settings = ExportSettings(usd={"format": "usda"}, gltf=False)
    meta = ExportStage().run({"asset": built["asset"]}, settings, _ctx(spec, tmp_path / "e", built["model"]))["files"]
    assert meta["usd"] == f"{spec.id}.usda" and meta["usd_payload"] == f"{spec.id}_payload.usda" and meta["glb"] is None
    files = sorted(p.name for p in (tmp_path / "e" / "files").iterdir())
    assert files == [f"{spec.id}.usda", f"{spec.id}_payload.usda", "textures"]
    one = ExportSettings(usd={"format": "usda", "payload": False}, gltf=False)
    meta = ExportStage().run({"asset": built["asset"]}, one, _ctx(spec, tmp_path / "one", built["model"]))["files"]
    assert meta["usd_payload"] is None
    assert sorted(p.name for p in (tmp_path / "one" / "files").iterdir()) == [f"{spec.id}.usda", "textures"]


def test_preview_reads_lod0_and_its_albedo_from_the_exported_file(built: dict):
    from pipeline.runner.asset_io import load_asset

    files = built["files"]
    from pipeline.asset import split_parts

    lod0 = read_lod0(files.path / files.meta["usd"])
    asset = load_asset(built["asset"].path).lods[0]
    parts = split_parts(asset)  # every part mesh is read, in prim order
    points = np.concatenate([p.mesh.points for p in parts])
    assert np.array_equal(lod0["points"], points) and len(lod0["faces"]) == asset.n_faces
    np.testing.assert_array_equal(
        points[lod0["faces"]],
        asset.points[asset.faces[np.concatenate([asset.face_parts[p.part] for p in parts])]]
        if len(parts) > 1
        else asset.points[asset.faces],
    )
    assert len(lod0["uv_faces"]) == asset.n_faces
    delivered = next((files.path / "textures").glob(f"{built['spec'].id}_lod0_albedo.*"))
    assert np.array_equal(lod0["texture"], np.asarray(Image.open(delivered).convert("RGB")))  # the file it is bound to
    baked = np.asarray(Image.open(asset.textures["albedo"]).convert("RGB")).astype(np.int16)
    assert np.abs(lod0["texture"].astype(np.int16) - baked).mean() < 3.0  # a JPEG of the baked map (quality 85)


def test_validate_passes_clean_files_and_refuses_broken_ones(built: dict, tmp_path: Path):
    import shutil

    spec, files = built["spec"], built["files"]
    meta = ValidateStage().run({"files": files}, ValidateSettings(), _ctx(spec, tmp_path / "ok", built["model"]))
    glbs = [f"{spec.id}.glb"] + [f"{spec.id}_lod{i}.glb" for i in range(1, len(files.meta["lods"]))]
    assert meta["report"]["passed"] and meta["report"]["files"] == [f"{spec.id}.usdc", *glbs]
    broken = tmp_path / "broken"
    shutil.copytree(files.path, broken)
    (broken / "textures" / f"{spec.id}_lod1_albedo.jpg").unlink()
    with pytest.raises(StageFailed) as err:
        ValidateStage().run(
            {"files": _artifact("files", broken, files.meta)},
            ValidateSettings(),
            _ctx(spec, tmp_path / "v", built["model"]),
        )
    assert "ganhead:TexturesResolve.MissingTexture" in err.value.issues
    assert str(broken) not in (tmp_path / "v" / "report" / "validation.json").read_text()  # no machine paths
