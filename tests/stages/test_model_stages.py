"""The GANHead stages (sample, fit, extract, lod, unwrap, bake, rig) on a tiny untrained checkpoint.

Plumbing, not looks: the stages must chain, store plain arrays, equal `build_avatar` bit for bit,
list and hash scans, and fit a scan without parameters end to end.
"""

from __future__ import annotations

import json
import shutil
from pathlib import Path

import jsonschema
import numpy as np
import pytest
import torch

from pipeline.config import Config
from pipeline.errors import UserError
from pipeline.runner import MODE_STAGES, StageRegistry, plan, run_batch
from pipeline.runner.asset_io import load_arrays, load_asset
from pipeline.runner.avatar import AvatarJob, run_avatar
from pipeline.runner.batch import avatar_specs, model_files
from pipeline.runner.manifest import manifest_schema
from pipeline.runner.stage import Artifact, StageContext
from pipeline.stages.fit import find_scans
from pipeline.stages.sample import SampleSettings, SampleStage
from pipeline.validation import validate_paths

REGISTRY = StageRegistry(entry_points=False)


@pytest.fixture(autouse=True)
def one_thread():
    """Small tensors on shared cores: one torch thread is faster."""
    before = torch.get_num_threads()
    torch.set_num_threads(1)
    yield
    torch.set_num_threads(before)


def _sample(config: Config, tmp_path: Path, settings: SampleSettings, index: int = 0) -> dict[str, np.ndarray]:
    model = model_files(config)
    spec = avatar_specs(config)[0]
    work = tmp_path / f"sample_{settings.batch_seed}_{index}_{settings.truncation}_{settings.sampler}"
    ctx = StageContext(type(spec)(spec.id, index, spec.seed, spec.source), work, model.hash, model.resources())
    SampleStage().run({}, settings, ctx)
    arrays, facts = load_arrays(work / "codes", "codes")
    assert facts["batch_seed"] == settings.batch_seed and facts["index"] == index and facts["source"] == "sample"
    return arrays


def test_sampled_codes_depend_on_seed_and_index_and_shrink_with_truncation(tiny_sample: Config, tmp_path: Path):
    a = _sample(tiny_sample, tmp_path, SampleSettings(truncation=0.7, batch_seed=11))
    again = _sample(tiny_sample, tmp_path / "again", SampleSettings(truncation=0.7, batch_seed=11))
    other = _sample(tiny_sample, tmp_path, SampleSettings(truncation=0.7, batch_seed=12))
    next_one = _sample(tiny_sample, tmp_path, SampleSettings(truncation=0.7, batch_seed=11), index=1)
    assert all(np.array_equal(a[k], again[k]) for k in a)
    for b in (other, next_one):
        assert not np.array_equal(a["z_shape"], b["z_shape"]) and not np.array_equal(a["betas"], b["betas"])
    assert a["betas"].shape == (100,) and 0 < np.abs(a["betas"]).max() <= 0.7 * 2.5 + 1e-9
    trained = model_files(tiny_sample).resources()["ganhead"]()
    # t = 0: a trained code (the mixture's anchor), or the mean codes (gaussian), in FLAME's mean shape
    anchor = _sample(tiny_sample, tmp_path, SampleSettings(truncation=0.0, batch_seed=11))
    assert not anchor["betas"].any()
    assert (trained.code_stats.rows["z_shape"].numpy() == anchor["z_shape"]).all(axis=1).any()
    mean = _sample(tiny_sample, tmp_path, SampleSettings(truncation=0.0, batch_seed=11, sampler="gaussian"))
    np.testing.assert_array_equal(mean["z_shape"], trained.code_stats.mean["z_shape"].numpy())


def _run_upto_rig(config: Config, out: Path) -> dict:
    graph, settings = plan(config, REGISTRY, "tiny")
    upto = tuple(s for s in graph.stages if s.name not in ("export", "validate", "preview"))
    result = run_avatar(AvatarJob(avatar_specs(config, registry=REGISTRY)[0], upto, settings, out, model_files(config)))
    assert result["status"] == "ok", result["error"]
    return result


def test_codes_mode_builds_the_avatar_that_sample_mode_builds(tiny_sample: Config, stage_out: Path, tmp_path: Path):
    """`ganhead build` on `ganhead sample`'s codes file runs the same stages and makes the same avatar."""
    from pipeline.build.codes import write_codes
    from pipeline.stages._artifacts import load_codes

    sampled = _run_upto_rig(tiny_sample, stage_out)
    asset = load_asset(stage_out / sampled["artifacts"]["asset"]["path"])
    codes, _ = load_codes(Artifact("codes", "", stage_out / sampled["artifacts"]["codes"]["path"]), asset.asset_id)
    file = write_codes(tmp_path / "a1" / "a1_codes.safetensors", codes, {"seed": 3}, {"betas": codes.betas})
    config = tiny_sample.model_copy(
        update={"source": tiny_sample.source.model_copy(update={"mode": "codes", "codes": [tmp_path]})}
    )
    spec = avatar_specs(config, registry=REGISTRY)[0]
    assert spec.id == "a1" and spec.scan == str(file)
    built = _run_upto_rig(config, tmp_path / "out")
    other = load_asset(tmp_path / "out" / built["artifacts"]["asset"]["path"])
    assert other.metadata["source"] == "codes" and other.metadata["latent_hash"] == asset.metadata["latent_hash"]
    for mine, theirs in zip(asset.lods, other.lods, strict=True):
        for name in ("points", "faces", "uvs", "normals", "joint_indices", "joint_weights"):
            np.testing.assert_array_equal(getattr(mine, name), getattr(theirs, name))
        assert [s.name for s in mine.blendshapes] == [s.name for s in theirs.blendshapes]
        for role in ("albedo", "normal"):
            assert Path(mine.textures[role]).read_bytes() == Path(theirs.textures[role]).read_bytes()
    assert asset.metadata["build"] == other.metadata["build"]
    for name in ("surface", "lods", "uvs"):  # artifacts between stages are plain arrays + JSON, no pickle
        folder = stage_out / sampled["artifacts"][name]["path"]
        assert sorted(p.suffix for p in folder.iterdir()) == [".bin", ".json"]


def test_blendshape_offsets_equal_the_learned_bases_in_metres(tiny_sample: Config, stage_out: Path):
    from pipeline.build.fields import ganhead_fields
    from pipeline.geometry.rig import canonical_pose
    from pipeline.geometry.skinning import skin_lod
    from pipeline.stages._artifacts import load_codes

    sampled = _run_upto_rig(tiny_sample, stage_out)
    asset = load_asset(stage_out / sampled["artifacts"]["asset"]["path"])
    codes, _ = load_codes(Artifact("codes", "", stage_out / sampled["artifacts"]["codes"]["path"]), asset.asset_id)
    model = model_files(tiny_sample).resources()["ganhead"]().model
    fields = ganhead_fields(model, codes.z_shape, codes.z_detail, codes.z_color, codes.betas)
    lod = asset.lods[1]
    skin = np.unique(lod.faces[lod.face_parts["skin"]]) if lod.face_parts else np.arange(lod.n_points)
    canonical = skin_lod(lod, asset.skeleton, canonical_pose())  # the LOD's canonical vertices, metres
    _, e, p = fields.bases(np.asarray(fields.frame.to_model(canonical), np.float32))
    scale = fields.frame.scale
    assert np.abs(e[skin]).max() > 1e-3  # the test is not trivial
    for k in (0, 7, 49):
        dense = lod.blendshape(f"exp_{k:02d}").dense(lod.n_points)
        np.testing.assert_allclose(dense[skin], e[skin, :, k] / scale, atol=2e-6)
    for i in (0, 9, 35):
        dense = lod.blendshape(f"pose_{i:02d}").dense(lod.n_points)
        np.testing.assert_allclose(dense[skin], p[skin, i, :] / scale, atol=2e-6)


def test_find_scans_lists_mesh_files_scan_folders_and_datasets(tiny_scans: Path, tmp_path: Path):
    data = tmp_path / "data"
    shutil.copytree(tiny_scans, data)
    (data / "index.csv").unlink()
    (data / "nomesh").mkdir()
    scan = data / "001_01"
    by_file, by_folder = find_scans([scan / "001_01.ply", scan])
    assert by_file.id == by_folder.id == "001_01" and by_file.params == str(scan / "001_01_flame.npz")
    assert by_file.sha256 == by_folder.sha256 and by_file.error is None
    listed = find_scans([data])
    assert [r.id for r in listed] == ["001_01", "nomesh"]
    assert listed[0].sha256 == by_file.sha256 and "no mesh file" in listed[1].error
    np.savez(scan / "001_01_flame.npz", **{**np.load(scan / "001_01_flame.npz"), "scale": np.float32(1.01)})
    assert find_scans([scan])[0].sha256 != by_file.sha256  # edited parameters: fitted again
    with pytest.raises(UserError, match=r"tiny: source.scans\[1\]: .*nothing: no such file"):
        find_scans([scan, tmp_path / "nothing"], "tiny")
    (tmp_path / "notes.txt").write_text("x")
    with pytest.raises(UserError, match=r"source.scans\[0\]: .*expected a mesh"):
        find_scans([tmp_path / "notes.txt"])


def test_fit_mode_fits_a_scan_without_parameters_and_reports_a_bad_one(
    tiny_fit: Config, tiny_scans: Path, tmp_path: Path
):
    data = tmp_path / "data"
    shutil.copytree(tiny_scans, data)
    (data / "index.csv").write_text("id,identity,expression,hair_family\n001_01,1,1,\nbroken,2,1,\n")
    (data / "001_01" / "001_01_flame.npz").unlink()  # the stage fits FLAME first
    (data / "broken").mkdir()
    config = tiny_fit.model_copy(update={"source": tiny_fit.source.model_copy(update={"scans": [data]})})
    result = run_batch(config, tmp_path / "out", source="tiny_fit")
    m = result.manifest
    jsonschema.Draft202012Validator(manifest_schema()).validate(m)
    assert m["stages"] == list(MODE_STAGES["fit"]) and m["batch"]["count"] == 2
    good, bad = m["avatars"]
    assert good["status"] == "ok", good["error"]
    assert good["status"] == "ok" and good["source"] == "fit" and good["scan"].endswith("001_01.ply")
    assert bad["status"] == "failed" and bad["failed_stage"] == "fit" and "no mesh file" in bad["error"]
    assert result.failed == [bad["id"]]
    codes = json.loads((tmp_path / "out" / good["artifacts"]["codes"]["path"] / "codes.json").read_text())
    assert codes["facts"]["flame"]["from"] == "fit" and codes["facts"]["scan"] == "001_01"
    fitted = {"z_shape", "z_detail", "z_color", "betas", "expression", "pose"}
    assert set(codes["arrays"]) == fitted | {"scan_points", "scan_colors", "scan_normals"}  # fit.albedo: scan
    asset = load_asset(tmp_path / "out" / good["artifacts"]["asset"]["path"])
    assert asset.metadata["source"] == "fit" and asset.metadata["scan"] == "001_01"
    assert asset.metadata["albedo"] == "scan" and asset.metadata["surface"] == "scan"
    surface = json.loads((tmp_path / "out" / good["artifacts"]["surface"]["path"] / "surface.json").read_text())
    assert 0.0 <= surface["facts"]["scan_albedo_fraction"] <= 1.0  # (an untrained model's blob barely meets the scan)
    wrap = surface["facts"]["wrap"]  # fit.surface: scan laid the surface onto the scan where it was near
    assert surface["facts"]["surface"] == "scan" and 0.0 <= wrap["moved_fraction"] <= 1.0 and wrap["max_mm"] >= 0.0
    assert "seed" not in asset.metadata
    assert validate_paths([tmp_path / "out" / good["id"]]).passed
