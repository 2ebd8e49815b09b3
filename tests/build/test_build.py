"""End to end: an untrained small GANHead → AvatarAsset → USD + GLB that the validator passes."""

from __future__ import annotations

import numpy as np
import pytest
import torch

import exporters.usd  # noqa: F401  (registers the schema before any stage exists)
from exporters.gltf import export_glb
from exporters.usd import export_usd
from pipeline.build import AvatarCodes, build_avatar, build_settings, ganhead_fields, read_codes
from pipeline.build.avatar import bench_build, load_model
from pipeline.cli import build as build_cli
from pipeline.errors import UserError
from pipeline.geometry.rig import canonical_pose
from pipeline.geometry.skinning import skin_lod
from pipeline.model.head_model import load_head_model
from pipeline.validation import validate_paths

TINY = {"lod_faces": [800, 200], "texture_sizes": [64, 32]}


@pytest.fixture(scope="module")
def head():
    return load_head_model()


@pytest.fixture(scope="module")
def model(head):
    """The small preset, untrained, with a random bases head so that E and P are not zero."""
    net = load_model(None, "small", head)
    with torch.random.fork_rng(devices=[]):
        torch.manual_seed(1)
        torch.nn.init.normal_(net.bases_net.head.weight, std=0.05)
    return net


def _codes(model, name: str = "tiny", seed: int = 0) -> AvatarCodes:
    p = model.preset
    rng = np.random.default_rng(seed)
    return AvatarCodes(
        name,
        rng.normal(size=p.dim_shape).astype(np.float32),
        rng.normal(size=p.dim_detail).astype(np.float32),
        rng.normal(size=p.dim_color).astype(np.float32),
        rng.normal(size=100) * 0.5,
        path=None,  # type: ignore[arg-type]
        info={"seed": seed},
    )


@pytest.fixture(scope="module")
def built(model, head, tmp_path_factory):
    out = tmp_path_factory.mktemp("tiny")
    codes = _codes(model)
    asset = build_avatar(model, codes, build_settings(48, mise_start=16, **TINY), out, head_model=head)
    return asset, codes, out


def test_tiny_build_exports_and_validates(built):
    asset, _, out = built
    assert [lod.name for lod in asset.lods] == ["lod0", "lod1"]
    for lod, budget in zip(asset.lods, TINY["lod_faces"], strict=True):
        assert abs(lod.n_faces - budget) <= 0.05 * budget
        assert lod.uvs.min() >= 0.0 and lod.uvs.max() <= 1.0
        np.testing.assert_allclose(lod.joint_weights.sum(axis=1), 1.0, atol=1e-5)
        assert {s.group for s in lod.blendshapes} == {"expression", "pose", "arkit"}
        assert len(lod.blendshapes) == 50 + 36 + 52
        assert set(lod.textures) == {"albedo", "normal"}
    meta = asset.metadata
    assert meta["source"] == "sample" and meta["seed"] == 0 and len(meta["betas"]) == 100
    assert meta["build"]["evaluations"] < meta["build"]["dense_evaluations"]
    usd = export_usd(asset, out / "tiny.usdc")
    glb = export_glb(asset, out / "tiny.glb")
    report = validate_paths([usd, glb])
    errors = [i.one_line() for i in report.issues if i.severity.name == "ERROR"]
    assert errors == []


def test_blendshape_offsets_equal_the_learned_bases_in_metres(built, model):
    asset, codes, _ = built
    lod = asset.lods[1]
    fields = ganhead_fields(model, codes.z_shape, codes.z_detail, codes.z_color, codes.betas)
    canonical = skin_lod(lod, asset.skeleton, canonical_pose())  # the LOD's canonical vertices, metres
    _, e, p = fields.bases(np.asarray(fields.frame.to_model(canonical), np.float32))
    scale = fields.frame.scale
    assert np.abs(e).max() > 1e-3  # the test is not trivial
    for k in (0, 7, 49):
        np.testing.assert_allclose(lod.blendshape(f"exp_{k:02d}").dense(lod.n_points), e[:, :, k] / scale, atol=2e-6)
    for i in (0, 9, 35):
        np.testing.assert_allclose(lod.blendshape(f"pose_{i:02d}").dense(lod.n_points), p[:, i, :] / scale, atol=2e-6)


def test_cli_builds_from_a_codes_folder(model, tmp_path):
    codes = _codes(model, "avatar_a", seed=4)
    folder = tmp_path / "codes" / "avatar_a"
    folder.mkdir(parents=True)
    np.savez(
        folder / "avatar_a_codes.npz",
        z_shape=codes.z_shape, z_detail=codes.z_detail, z_color=codes.z_color, betas=codes.betas,
    )  # fmt: skip
    out = tmp_path / "out"
    args = ["--from", str(tmp_path / "codes"), "--out", str(out), "--untrained-preset", "small", "--resolution", "32"]
    args += ["--lod-faces", "800,200", "--texture-sizes", "64,32"]
    build_cli.app(args=args, standalone_mode=False)
    usd, glb = out / "avatar_a" / "avatar_a.usdc", out / "avatar_a" / "avatar_a.glb"
    assert usd.is_file() and glb.is_file()
    assert (out / "avatar_a" / "textures" / "avatar_a_lod1_normal.png").is_file()
    report = validate_paths([usd, glb])
    errors = [i.one_line() for i in report.issues if i.severity.name == "ERROR"]
    # the npz carries no seed: provenance is the one thing the validator may miss
    assert all("MissingMetadata" in e for e in errors)


def test_cli_without_a_checkpoint_fails_with_one_line_naming_it(tmp_path):
    missing = tmp_path / "nope.safetensors"
    with pytest.raises(UserError) as err:
        build_cli.app(args=["--from", str(tmp_path), "--out", str(tmp_path / "o"), "--checkpoint", str(missing)],
                      standalone_mode=False)  # fmt: skip
    assert str(missing) in err.value.message and "\n" not in err.value.message


def test_codes_files_are_read_and_checked(tmp_path):
    from safetensors.numpy import save_file

    path = tmp_path / "s1_codes.safetensors"
    arrays = {"z_shape": np.ones(4, np.float32), "z_detail": np.ones(2, np.float32), "z_color": np.ones(3, np.float32)}
    save_file(arrays, str(path), metadata={"ganhead": '{"seed": 7, "index": 1}'})
    codes = read_codes(path)
    assert codes.avatar_id == "s1" and codes.info["seed"] == 7 and codes.betas.shape == (100,)
    bad = tmp_path / "b_codes.npz"
    np.savez(bad, z_shape=np.ones(4), z_detail=np.ones(2))
    with pytest.raises(UserError, match="z_color: missing"):
        read_codes(bad)


def test_bench_runs_at_a_small_resolution():
    result = bench_build(resolution=48, dense=True, build=False, start=16, samples=20_000, lattice=49)
    assert 0 < result["mise_ratio"] < 1 and result["chamfer_fraction_of_head"] < 0.01
