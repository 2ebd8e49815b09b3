"""The FLAME-layout head model as an AvatarAsset: rig, LODs, ARKit shapes, textures, export."""

from __future__ import annotations

import numpy as np
import pytest
import trimesh
from pxr import Usd

import exporters.usd  # noqa: F401  (registers the schema before any stage exists)
from exporters.textures import read_image
from exporters.usd import export_usd
from exporters.usd.skel_eval import usdskel_points
from pipeline.animation.demo import demo_sequence
from pipeline.asset_names import ARKIT_NAMES, EXPRESSION_NAMES, POSE_NAMES
from pipeline.errors import UserError
from pipeline.geometry.skinning import skin_lod
from pipeline.head_asset import head_asset
from pipeline.model.head_model import EMBEDDED_MODEL, HeadModel, load_head_model

JAW = np.array([0.0, 0.09, 0.03])


def small_flame_model() -> HeadModel:
    """A small FLAME-layout model (icosphere 'head', 642 vertices) with every field filled."""
    sphere = trimesh.creation.icosphere(subdivisions=3)
    unit = np.asarray(sphere.vertices)
    v = (unit * [0.075, 0.1, 0.09] + [0.0, 0.1, 0.02]).astype(np.float32)
    n = len(v)
    rng = np.random.default_rng(0)
    shapedirs = np.zeros((n, 3, 400), np.float32)
    for k in range(400):
        bump = np.exp(-np.sum((v - v[rng.integers(n)]) ** 2, axis=1) / 0.03**2)
        shapedirs[:, :, k] = bump[:, None] * rng.normal(0.0, 0.002, 3)
    posedirs = np.zeros((n, 3, 36), np.float32)
    posedirs[:, 1, 9] = np.where(v[:, 1] < 0.08, 0.003, 0.0)  # a jaw corrective
    joints = np.array([[0, 0, 0], [0, 0.06, 0], JAW, [0.032, 0.13, 0.07], [-0.032, 0.13, 0.07]])
    j_reg = np.zeros((5, n), np.float32)
    for j in range(5):
        j_reg[j, np.argsort(np.linalg.norm(v - joints[j], axis=1))[:4]] = 0.25
    w = np.exp(-((np.linalg.norm(v[:, None] - joints[None], axis=2) / 0.05) ** 2))
    w[:, 2] *= v[:, 1] < 0.1
    w += 1e-4
    w /= w.sum(axis=1, keepdims=True)
    to_expr = np.zeros((52, 50), np.float32)
    to_pose = np.zeros((52, 15), np.float32)
    to_pose[ARKIT_NAMES.index("jawOpen"), 6] = 0.3
    to_expr[ARKIT_NAMES.index("mouthSmileLeft"), 0] = 1.5
    u = 0.5 + np.arctan2(unit[:, 0], unit[:, 2]) / (2 * np.pi)
    t = 0.5 + np.arcsin(np.clip(unit[:, 1], -1, 1)) / np.pi
    front = v[:, 2] - 5 * np.abs(v[:, 0])
    return HeadModel(
        v_template=v,
        faces=np.asarray(sphere.faces, np.int32),
        shapedirs=shapedirs,
        posedirs=posedirs,
        j_regressor=j_reg,
        weights=w.astype(np.float32),
        parents=np.array([-1, 0, 1, 1, 1]),
        uvs=np.stack([u, t], axis=1).astype(np.float32),
        uv_faces=np.asarray(sphere.faces, np.int32),
        part_ids=np.zeros(n, np.int8),
        part_names=("skin",),
        landmarks={
            "upper_lip": int(np.argmax(front - 5 * np.abs(v[:, 1] - 0.06))),
            "lower_lip": int(np.argmax(front - 5 * np.abs(v[:, 1] - 0.045))),
        },
        arkit_names=ARKIT_NAMES,
        arkit_to_expression=to_expr,
        arkit_to_pose=to_pose,
        sha256="ab" * 32,
        source="test",
    )


@pytest.fixture(scope="module")
def model() -> HeadModel:
    return small_flame_model()


@pytest.fixture(scope="module")
def asset(model, tmp_path_factory):
    return head_asset(model, tmp_path_factory.mktemp("tex"), betas_seed=4, n_betas=20, texture_size=64)


def test_rig_and_bases_come_from_the_model(model, asset):
    lod0 = asset.lods[0]
    beta = np.asarray(asset.metadata["betas"], dtype=np.float64)
    shaped = model.v_template + model.shapedirs[:, :, :20] @ beta
    np.testing.assert_allclose(lod0.points, shaped, atol=1e-6)
    np.testing.assert_allclose(asset.skeleton.bind_transforms[:, :3, 3], model.j_regressor @ shaped, atol=1e-6)
    names = [s.name for s in lod0.blendshapes]
    assert names == list(EXPRESSION_NAMES) + list(POSE_NAMES) + list(ARKIT_NAMES)
    np.testing.assert_allclose(lod0.blendshape("exp_07").dense(lod0.n_points), model.shapedirs[:, :, 307], atol=1e-6)
    assert lod0.joint_indices.shape == (lod0.n_points, 4)
    np.testing.assert_allclose(lod0.joint_weights.sum(axis=1), 1.0, atol=1e-6)
    assert np.all(np.diff(lod0.joint_weights, axis=1) <= 0)
    assert asset.metadata["source"] == "head" and asset.metadata["seed"] == 4
    assert asset.metadata["model_hash"] == model.sha256


def test_arkit_shapes_bake_the_joint_rotation(model, asset):
    lod0 = asset.lods[0]
    jaw_open = lod0.blendshape("jawOpen").dense(lod0.n_points)
    theta = np.zeros(15)
    theta[6] = 0.3
    np.testing.assert_allclose(lod0.points + jaw_open, skin_lod(lod0, asset.skeleton, theta), atol=1e-6)
    jaw_weight = np.where(lod0.joint_indices == 2, lod0.joint_weights, 0.0).sum(axis=1)
    chin = (jaw_weight > 0.5) & (lod0.points[:, 2] > JAW[2])
    assert chin.sum() >= 3
    assert np.all(jaw_open[chin, 1] < -0.001)  # the mouth opens for an ARKit-only consumer
    smile = lod0.blendshape("mouthSmileLeft").dense(lod0.n_points)
    np.testing.assert_allclose(smile, 1.5 * model.shapedirs[:, :, 300], atol=1e-6)  # ψ_0 = 1.5 in the maps


def test_lods_get_coarser_and_carry_the_rig(asset):
    counts = [lod.n_faces for lod in asset.lods]
    assert [lod.name for lod in asset.lods] == ["lod0", "lod1", "lod2", "lod3"]
    assert counts == asset.metadata["lod_face_budgets"] and counts == sorted(counts, reverse=True)
    for lod in asset.lods[1:]:
        assert len(lod.blendshapes) == len(asset.lods[0].blendshapes)
        np.testing.assert_allclose(lod.joint_weights.sum(axis=1), 1.0, atol=1e-6)
        assert lod.uv_faces.shape == lod.faces.shape and 0.0 <= lod.uvs.min() and lod.uvs.max() <= 1.0
        theta = np.zeros(15)
        theta[6] = 0.3
        posed = skin_lod(lod, asset.skeleton, theta)
        baked = lod.points + lod.blendshape("jawOpen").dense(lod.n_points)
        assert np.abs(posed - baked).max() < 0.004  # carried bases stay close to the rig


def test_textures_are_albedo_with_lips_and_a_flat_normal_map(asset):
    lod0 = asset.lods[0]
    albedo = read_image(lod0.textures["albedo"])
    normal = read_image(lod0.textures["normal"])
    assert albedo.shape == (64, 64, 3) and normal.shape == (64, 64, 3)
    np.testing.assert_allclose(normal, np.broadcast_to([128 / 255, 128 / 255, 1.0], normal.shape), atol=1e-6)
    red_over_green = albedo[..., 0] / np.maximum(albedo[..., 1], 1e-3)
    assert red_over_green.max() > 1.4 > np.median(red_over_green)  # lip tint on a skin-tone texture


def test_exported_head_skins_like_numpy(asset, tmp_path):
    seq = demo_sequence(asset.rig_maps, fps=10.0, seconds=1.0)
    path = export_usd(asset, tmp_path / "head.usdc", animation=seq)
    stage = Usd.Stage.Open(str(path))
    for f in (0, 4, 9):
        got = usdskel_points(stage, 1 + f)["/head/Geom/Head"]
        ours = skin_lod(asset.lods[0], asset.skeleton, seq.pose[f], seq.expression[f])
        # blendshape offsets under export.blendshape_min_offset_mm (0.05 mm) are not written
        assert np.abs(got - ours).max() < 5e-5


def test_bad_arguments_are_user_errors(model, tmp_path):
    with pytest.raises(UserError, match="asset_id"):
        head_asset(model, tmp_path, asset_id="9 bad")
    with pytest.raises(UserError, match="betas"):
        head_asset(model, tmp_path, betas=np.full(301, 0.1))


def test_embedded_head_model_becomes_an_asset(tmp_path):
    assert EMBEDDED_MODEL.is_file(), f"{EMBEDDED_MODEL} is missing (tools/build_embedded.py builds it)"
    model = load_head_model()
    asset = head_asset(model, tmp_path / "tex", betas_seed=0, lod_face_budgets=(2000,), texture_size=64)
    lod0 = asset.lods[0]
    assert lod0.n_points == model.n_vertices and len(asset.lods) == 2 and asset.lods[1].n_faces <= 2000
    assert len(lod0.blendshapes) == 50 + 36 + (52 if model.arkit_names else 0)
    if model.arkit_names:
        jaw = lod0.blendshape("jawOpen").dense(lod0.n_points)
        assert jaw[:, 1].min() < -0.003  # opening the jaw moves the chin down by millimetres
    path = export_usd(asset, tmp_path / "head.usdc")
    assert Usd.Stage.Open(str(path)).GetDefaultPrim().GetName() == "head"


def test_embedded_head_exports_each_part_as_its_own_mesh_and_material(tmp_path):
    """Skin, left and right eyeball are separate Mesh prims; the eyes bind the Eyes material and
    follow only their eye joints, so turning an eye joint turns that eyeball and nothing else."""
    from pxr import UsdGeom, UsdShade, UsdSkel

    model = load_head_model()
    asset = head_asset(model, tmp_path / "tex", betas_seed=1, lod_face_budgets=[2000], texture_size=64)
    path = export_usd(asset, tmp_path / "head.usda")
    stage = Usd.Stage.Open(str(path))
    meshes = {p.GetName(): p for p in stage.Traverse() if p.IsA(UsdGeom.Mesh)}
    assert set(meshes) == {"Head", "LeftEye", "RightEye"}
    parts = {name: prim.GetAttribute("ganhead:part").Get() for name, prim in meshes.items()}
    assert parts == {"Head": "skin", "LeftEye": "left_eye", "RightEye": "right_eye"}
    looks = {n: UsdShade.MaterialBindingAPI(p).ComputeBoundMaterial()[0].GetPath().name for n, p in meshes.items()}
    assert looks == {"Head": "Skin", "LeftEye": "Eyes", "RightEye": "Eyes"}
    total = sum(len(UsdGeom.Mesh(p).GetFaceVertexCountsAttr().Get()) for p in meshes.values())
    assert total == asset.lods[0].n_faces
    for name, joint in (("LeftEye", 3), ("RightEye", 4)):
        binding = UsdSkel.BindingAPI(meshes[name])
        indices = np.asarray(binding.GetJointIndicesPrimvar().Get()).reshape(-1, 4)
        weights = np.asarray(binding.GetJointWeightsPrimvar().Get()).reshape(-1, 4)
        assert np.all(weights[:, 0] > 0.999) and np.all(indices[:, 0] == joint)
    eye = len(UsdGeom.Mesh(meshes["LeftEye"]).GetPointsAttr().Get())
    theta = np.zeros(15)
    theta[9:12] = [0.0, 0.4, 0.0]  # left eye turns 0.4 rad about Y
    rest = usdskel_points(stage)
    assert rest["/head/Geom/LeftEye"].shape == (eye, 3)
    posed = skin_lod(asset.lods[0], asset.skeleton, theta)
    moved = np.linalg.norm(posed - asset.lods[0].points, axis=1)
    left = asset.lods[0].face_parts["left_eye"]
    left_points = np.unique(asset.lods[0].faces[left])
    others = np.setdiff1d(np.arange(asset.lods[0].n_points), left_points)
    assert moved[left_points].max() > 0.002 and moved[others].max() < 1e-6


def test_embedded_head_glb_has_one_mesh_per_part_sharing_the_textures(tmp_path):
    from exporters.gltf import export_glb
    from pipeline.validation.glb import read_glb

    model = load_head_model()
    asset = head_asset(model, tmp_path / "tex", betas_seed=1, lod_face_budgets=[2000], texture_size=64)
    seq = demo_sequence(asset.rig_maps, fps=10.0, seconds=0.5)
    gltf = read_glb(export_glb(asset, tmp_path / "head.glb", animation=seq)).json
    meshes = {m["name"]: m for m in gltf["meshes"]}
    assert set(meshes) == {"Head", "LeftEye", "RightEye"}
    assert {m["extras"]["part"] for m in meshes.values()} == {"skin", "left_eye", "right_eye"}
    names = {gltf["materials"][m["primitives"][0]["material"]]["name"] for m in meshes.values()}
    assert names == {"Skin", "Eyes"}
    # the albedo, shared by all parts; head mode's normal map is flat, so it is left out (#15)
    assert [image["name"] for image in gltf["images"]] == ["lod0_albedo"]
    skinned = [n for n in gltf["nodes"] if "mesh" in n]
    assert len(skinned) == 3 and all(n["skin"] == 0 for n in skinned)
    weights_channels = [c for c in gltf["animations"][0]["channels"] if c["target"]["path"] == "weights"]
    with_targets = [i for i, n in enumerate(gltf["nodes"]) if "mesh" in n and gltf["meshes"][n["mesh"]].get("weights")]
    assert sorted(c["target"]["node"] for c in weights_channels) == sorted(with_targets)
    assert len(meshes["Head"]["extras"]["targetNames"]) > 100
