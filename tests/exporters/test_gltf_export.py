"""glTF 2.0 binary export: what an engine or the Khronos validator sees in the .glb.

The GLB is read back three ways: trimesh (a real static loader), a small independent reader in
this file (accessors incl. sparse, skin, animation, evaluated like an engine would), and the
Khronos glTF validator (node, `.ci/node/validate_gltf.mjs`). The validator test fails under
``CI=true`` when node or the npm module is missing (run ``bash .ci/setup_node.sh``).
"""

from __future__ import annotations

import json
import shutil
import struct
import subprocess
from pathlib import Path
from types import SimpleNamespace

import numpy as np
import pytest
import trimesh
import xatlas

from exporters.gltf import export_glb
from exporters.usd.blendshape_split import export_shapes, split_scales
from pipeline.asset import JOINT_NAMES, JOINT_PARENTS, AvatarAsset, Skeleton
from pipeline.errors import UserError
from pipeline.geometry.skinning import rodrigues, skin_lod
from pipeline.testing.tools import missing_tool
from pipeline.testing.toy_asset import toy_asset

REPO = Path(__file__).resolve().parents[2]
VALIDATOR_SCRIPT = REPO / ".ci" / "node" / "validate_gltf.mjs"
VALIDATOR_MODULE = REPO / ".ci" / "node" / "node_modules" / "gltf-validator" / "package.json"


def build_asset(folder: Path) -> AvatarAsset:
    """The asset under test: the toy head with a real xatlas atlas on lod0, so it has UV seams."""
    asset = toy_asset(folder / "textures")
    lod = asset.lods[0]
    _vmap, uv_faces, uvs = xatlas.parametrize(lod.points, lod.faces)
    lod.uvs = uvs.astype(np.float32)
    lod.uv_faces = uv_faces.astype(np.int32)
    return asset


def demo_sequence(n_frames: int = 12) -> SimpleNamespace:
    """Head turn, jaw opening, eyes looking sideways, and signed expressions beyond ±3."""
    s = np.linspace(0.0, 1.0, n_frames)
    pose = np.zeros((n_frames, 15))
    pose[:, 3:6] = np.stack([0.1 * s, 0.4 * np.sin(np.pi * s), 0.05 * s], axis=1)  # neck
    pose[:, 6] = 0.35 * np.sin(np.pi * s)  # jaw opens about x
    pose[:, 9:12] = pose[:, 12:15] = np.stack([0.0 * s, 0.3 * s, 0.0 * s], axis=1)  # eyes
    expression = np.zeros((n_frames, 50))
    expression[:, 0] = np.linspace(-4.5, 2.0, n_frames)
    expression[:, 1] = 1.5 * np.sin(2 * np.pi * s)
    return SimpleNamespace(pose=pose, expression=expression, fps=24.0)


# --- an independent GLB reader ----------------------------------------------------------------

_DTYPES = {5120: np.int8, 5121: np.uint8, 5122: np.int16, 5123: np.uint16, 5125: np.uint32, 5126: np.float32}
_WIDTH = {"SCALAR": 1, "VEC2": 2, "VEC3": 3, "VEC4": 4, "MAT4": 16}


class Glb:
    """Parsed GLB: ``doc`` is the JSON, ``bin`` the binary chunk."""

    def __init__(self, path: Path) -> None:
        data = path.read_bytes()
        magic, version, length = struct.unpack_from("<III", data, 0)
        assert (magic, version, length) == (0x46546C67, 2, len(data))
        json_len, json_type = struct.unpack_from("<II", data, 12)
        assert json_type == 0x4E4F534A
        self.doc = json.loads(data[20 : 20 + json_len])
        bin_len, bin_type = struct.unpack_from("<II", data, 20 + json_len)
        assert bin_type == 0x004E4942
        self.bin = data[28 + json_len : 28 + json_len + bin_len]

    def view(self, index: int) -> bytes:
        v = self.doc["bufferViews"][index]
        start = v.get("byteOffset", 0)
        return self.bin[start : start + v["byteLength"]]

    def accessor(self, index: int) -> np.ndarray:
        a = self.doc["accessors"][index]
        dtype, width, count = np.dtype(_DTYPES[a["componentType"]]), _WIDTH[a["type"]], a["count"]
        if "bufferView" in a:
            raw = self.view(a["bufferView"])
            stride = self.doc["bufferViews"][a["bufferView"]].get("byteStride", dtype.itemsize * width)
            start = a.get("byteOffset", 0)
            rows = [
                np.frombuffer(raw, dtype, count=width, offset=start + i * stride) for i in range(count)
            ]  # strided read, element by element
            out = np.array(rows, dtype=dtype).reshape(count, width)
        else:
            out = np.zeros((count, width), dtype=dtype)
        if "sparse" in a:
            sp = a["sparse"]
            idx = np.frombuffer(self.view(sp["indices"]["bufferView"]), _DTYPES[sp["indices"]["componentType"]])
            vals = np.frombuffer(self.view(sp["values"]["bufferView"]), dtype).reshape(-1, width)
            assert len(idx) == len(vals) == sp["count"]
            out = out.copy()
            out[idx[: sp["count"]]] = vals
        if a["type"] == "MAT4":
            return out.reshape(count, 4, 4).transpose(0, 2, 1)  # column-major storage
        return out[:, 0] if width == 1 else out

    @property
    def primitive(self) -> dict:
        (prim,) = self.doc["meshes"][0]["primitives"]
        return prim

    def attribute(self, name: str) -> np.ndarray:
        return self.accessor(self.primitive["attributes"][name])


def _trs(node: dict, rotation: np.ndarray | None = None) -> np.ndarray:
    x, y, z, w = rotation if rotation is not None else node.get("rotation", [0, 0, 0, 1])
    r = np.array(
        [
            [1 - 2 * (y * y + z * z), 2 * (x * y - z * w), 2 * (x * z + y * w)],
            [2 * (x * y + z * w), 1 - 2 * (x * x + z * z), 2 * (y * z - x * w)],
            [2 * (x * z - y * w), 2 * (y * z + x * w), 1 - 2 * (x * x + y * y)],
        ]
    )
    m = np.eye(4)
    m[:3, :3] = r * np.asarray(node.get("scale", [1, 1, 1]))
    m[:3, 3] = node.get("translation", [0, 0, 0])
    return m


def evaluate(glb: Glb, frame: int | None) -> np.ndarray:
    """Skinned, morphed vertex positions at animation key ``frame`` (None: rest pose, weight 0)."""
    doc = glb.doc
    nodes = doc["nodes"]
    rotations: dict[int, np.ndarray] = {}
    weights = np.asarray(doc["meshes"][0].get("weights", []), dtype=np.float64)
    if frame is not None:
        anim = doc["animations"][0]
        for channel in anim["channels"]:
            sampler = anim["samplers"][channel["sampler"]]
            out = glb.accessor(sampler["output"])
            node, prop = channel["target"]["node"], channel["target"]["path"]
            if prop == "rotation":
                rotations[node] = out[frame].astype(np.float64)
            elif prop == "weights":
                weights = out.reshape(-1, len(weights))[frame].astype(np.float64)
    parent = {c: i for i, n in enumerate(nodes) for c in n.get("children", [])}

    def world(i: int) -> np.ndarray:
        local = _trs(nodes[i], rotations.get(i))
        return local if i not in parent else world(parent[i]) @ local

    skin = doc["skins"][0]
    ibm = glb.accessor(skin["inverseBindMatrices"]).astype(np.float64)
    mats = np.stack([world(j) @ ibm[k] for k, j in enumerate(skin["joints"])])
    points = glb.attribute("POSITION").astype(np.float64)
    for w, target in zip(weights, glb.primitive.get("targets", []), strict=True):
        points = points + w * glb.accessor(target["POSITION"])
    ji = glb.attribute("JOINTS_0").astype(np.int64)
    jw = glb.attribute("WEIGHTS_0").astype(np.float64)
    blended = np.einsum("vk,vkij->vij", jw, mats[ji])
    return np.einsum("vij,vj->vi", blended[:, :3, :3], points) + blended[:, :3, 3]


def source_points(glb: Glb, points: np.ndarray) -> np.ndarray:
    """For every glTF vertex, the index of the asset point at the same position."""
    pos = glb.attribute("POSITION")
    d = np.linalg.norm(pos[:, None, :] - np.asarray(points)[None], axis=2)
    idx = np.argmin(d, axis=1)
    assert np.all(d[np.arange(len(pos)), idx] < 1e-7)
    return idx


# --- fixtures ---------------------------------------------------------------------------------


@pytest.fixture(scope="module")
def exported(tmp_path_factory) -> SimpleNamespace:
    folder = tmp_path_factory.mktemp("gltf")
    asset = build_asset(folder)
    sequence = demo_sequence()
    files = SimpleNamespace(
        asset=asset,
        sequence=sequence,
        static=export_glb(asset, folder / "out" / "toy.glb", embed_textures=True, min_offset=0.0),
        animated=export_glb(asset, folder / "out" / "toy_anim.glb", animation=sequence, min_offset=0.0),
        signed=export_glb(
            asset, folder / "out" / "toy_signed.glb", blendshape_weights="signed", animation=sequence, min_offset=0.0
        ),
        lod1=export_glb(asset, folder / "out" / "toy_lod1.glb", lod="lod1"),
        default=export_glb(asset, folder / "delivered" / "toy.glb"),
        quantized=export_glb(asset, folder / "quantized" / "toy.glb", quantize=True),
    )
    return files


# --- what a static loader sees ----------------------------------------------------------------


def test_trimesh_loads_the_static_mesh_with_both_textures(exported):
    scene = trimesh.load(exported.static, process=False)
    (mesh,) = scene.geometry.values()
    lod = exported.asset.lods[0]
    assert len(mesh.faces) == lod.n_faces
    # split at UV seams: more vertices than points, every point still present
    assert len(mesh.vertices) > lod.n_points
    np.testing.assert_allclose(mesh.bounds, [lod.points.min(0), lod.points.max(0)], atol=1e-7)
    material = mesh.visual.material
    assert material.baseColorTexture is not None and material.baseColorTexture.size == (16, 16)
    assert material.normalTexture is not None
    assert np.asarray(material.baseColorTexture.convert("RGB"))[0, 0].tolist() == [200, 150, 130]
    assert np.asarray(material.normalTexture.convert("RGB"))[0, 0].tolist() == [128, 128, 255]
    assert mesh.metadata["targetNames"][:2] == ["exp_00_pos", "exp_00_neg"]


def test_uv_seams_are_split_and_uvs_flipped_for_gltf(exported):
    glb = Glb(exported.static)
    lod = exported.asset.lods[0]
    pos, uv = glb.attribute("POSITION"), glb.attribute("TEXCOORD_0")
    corners = np.stack([lod.faces.reshape(-1), lod.uv_faces.reshape(-1)], axis=1)
    assert len(pos) == len(np.unique(corners, axis=0))
    faces = glb.accessor(glb.primitive["indices"]).reshape(-1, 3)
    # same triangles, same winding, and each corner carries its own UV (V flipped: top-left origin)
    np.testing.assert_array_equal(pos[faces], lod.points[lod.faces])
    expected_uv = lod.uvs[lod.uv_faces].copy()
    expected_uv[..., 1] = 1.0 - expected_uv[..., 1]
    np.testing.assert_allclose(uv[faces], expected_uv, atol=1e-7)


def test_accessors_are_consistent(exported):
    glb = Glb(exported.animated)
    attrs = glb.primitive["attributes"]
    assert set(attrs) == {"POSITION", "NORMAL", "TANGENT", "TEXCOORD_0", "JOINTS_0", "WEIGHTS_0"}
    counts = {name: glb.doc["accessors"][i]["count"] for name, i in attrs.items()}
    assert len(set(counts.values())) == 1, counts
    n = counts["POSITION"]
    pos_acc = glb.doc["accessors"][attrs["POSITION"]]
    pos = glb.attribute("POSITION")
    assert pos_acc["min"] == pos.min(0).tolist() and pos_acc["max"] == pos.max(0).tolist()
    faces = glb.accessor(glb.primitive["indices"])
    assert faces.max() < n and len(faces) == 3 * exported.asset.lods[0].n_faces
    jw, ji = glb.attribute("WEIGHTS_0"), glb.attribute("JOINTS_0")
    assert glb.doc["accessors"][attrs["JOINTS_0"]]["componentType"] == 5123  # unsigned short
    np.testing.assert_allclose(jw.sum(axis=1), 1.0, atol=1e-6)
    assert jw.min() >= 0 and ji.max() < 5
    normals, tangents = glb.attribute("NORMAL"), glb.attribute("TANGENT")
    np.testing.assert_allclose(np.linalg.norm(normals, axis=1), 1.0, atol=1e-5)
    np.testing.assert_allclose(np.linalg.norm(tangents[:, :3], axis=1), 1.0, atol=1e-5)
    assert set(np.unique(tangents[:, 3]).tolist()) <= {-1.0, 1.0}
    assert np.abs(np.sum(normals * tangents[:, :3], axis=1)).max() < 1e-4
    for target in glb.primitive["targets"]:
        acc = glb.doc["accessors"][target["POSITION"]]
        assert acc["count"] == n and "min" in acc and "max" in acc


def test_tangents_follow_the_uv_u_direction(exported):
    """TANGENT.xyz is dP/du; cross(N, T) * w is dP/dv with V up (an OpenGL, +Y-up normal map)."""
    glb = Glb(exported.static)
    pos, uv = glb.attribute("POSITION").astype(np.float64), glb.attribute("TEXCOORD_0").astype(np.float64)
    uv[:, 1] = 1.0 - uv[:, 1]  # back to V up
    n, t = glb.attribute("NORMAL"), glb.attribute("TANGENT")
    faces = glb.accessor(glb.primitive["indices"]).reshape(-1, 3).astype(np.int64)
    e1, e2 = pos[faces[:, 1]] - pos[faces[:, 0]], pos[faces[:, 2]] - pos[faces[:, 0]]
    d1, d2 = uv[faces[:, 1]] - uv[faces[:, 0]], uv[faces[:, 2]] - uv[faces[:, 0]]
    det = d1[:, 0] * d2[:, 1] - d2[:, 0] * d1[:, 1]
    good = np.abs(det) > 1e-12
    dpdu = (e1 * d2[:, 1:] - e2 * d1[:, 1:])[good] / det[good, None]
    dpdv = (e2 * d1[:, :1] - e1 * d2[:, :1])[good] / det[good, None]
    corner = faces[good, 0]
    tan_dot = np.sum(t[corner, :3] * dpdu, axis=1) / np.linalg.norm(dpdu, axis=1)
    bit = np.cross(n[corner], t[corner, :3]) * t[corner, 3:4]
    bit_dot = np.sum(bit * dpdv, axis=1) / np.linalg.norm(dpdv, axis=1)
    assert np.median(tan_dot) > 0.95 and np.median(bit_dot) > 0.95
    assert np.mean(tan_dot > 0.5) > 0.98 and np.mean(bit_dot > 0.5) > 0.98


# --- rig: skin, morph targets, material, animation ---------------------------------------------


def test_skin_has_the_five_joints_as_a_node_hierarchy(exported):
    glb = Glb(exported.static)
    nodes = glb.doc["nodes"]
    (skin,) = glb.doc["skins"]
    assert [nodes[j]["name"] for j in skin["joints"]] == list(JOINT_NAMES)
    parent = {c: i for i, n in enumerate(nodes) for c in n.get("children", [])}
    for k, j in enumerate(skin["joints"]):
        expected = JOINT_PARENTS[k]
        assert parent.get(j) == (skin["joints"][expected] if expected >= 0 else None)
    ibm = glb.accessor(skin["inverseBindMatrices"])
    bind = exported.asset.skeleton.bind_transforms
    np.testing.assert_allclose(ibm @ bind, np.tile(np.eye(4), (5, 1, 1)), atol=1e-6)
    # the skinned mesh node sits at the scene root, with the skeleton root beside it
    mesh_node = next(i for i, n in enumerate(nodes) if "mesh" in n)
    assert nodes[mesh_node]["skin"] == 0 and mesh_node not in parent
    assert set(glb.doc["scenes"][0]["nodes"]) == {mesh_node, skin["joints"][0]}
    # at rest (weights 0) the skinned mesh is the bind-pose mesh
    np.testing.assert_allclose(evaluate(glb, None), glb.attribute("POSITION"), atol=1e-6)


def test_morph_targets_are_named_after_the_asset_shapes(exported):
    shapes = exported.asset.lods[0].blendshapes
    split = Glb(exported.static).doc["meshes"][0]
    expected = []
    for s in shapes:
        expected += [n.name for n in export_shapes([s], "split", split_scales([s]))]
    assert expected[6:8] == ["pose_00_neg", "jawOpen"]  # a diagonal pose entry (R_xx - 1 <= 0) has no _pos half
    assert split["extras"]["targetNames"] == expected
    assert len(split["primitives"][0]["targets"]) == len(expected) == len(split["weights"])
    signed = Glb(exported.signed).doc["meshes"][0]
    assert signed["extras"]["targetNames"] == [s.name for s in shapes]
    assert signed["extras"]["targetScales"] == [1.0] * len(shapes)
    scales = dict(zip(split["extras"]["targetNames"], split["extras"]["targetScales"], strict=True))
    assert scales["jawOpen"] == 1.0
    assert scales["exp_00_pos"] > 0 and scales["exp_00_neg"] < 0


def test_morph_displacement_equals_the_blendshape_offsets(exported):
    lod = exported.asset.lods[0]
    for path in (exported.static, exported.signed):
        glb = Glb(path)
        src = source_points(glb, lod.points)
        extras = glb.doc["meshes"][0]["extras"]
        for name, scale, target in zip(
            extras["targetNames"], extras["targetScales"], glb.primitive["targets"], strict=True
        ):
            source = name[:-4] if name.endswith(("_pos", "_neg")) else name
            expected = lod.blendshape(source).dense(lod.n_points)[src] * scale
            got = glb.accessor(target["POSITION"])
            np.testing.assert_allclose(got, expected, atol=1e-7, err_msg=name)
            assert np.abs(got).max() > 1e-4, name  # the target really moves something
        sparse = [glb.doc["accessors"][t["POSITION"]].get("sparse") for t in glb.primitive["targets"]]
        assert all(sparse), "localised targets are stored as glTF sparse accessors"


def test_material_embeds_albedo_and_normal_textures(exported):
    glb = Glb(exported.static)
    (material,) = glb.doc["materials"]
    textures, images = glb.doc["textures"], glb.doc["images"]
    albedo = images[textures[material["pbrMetallicRoughness"]["baseColorTexture"]["index"]]["source"]]
    normal = images[textures[material["normalTexture"]["index"]]["source"]]
    lod = exported.asset.lods[0]
    assert albedo["mimeType"] == normal["mimeType"] == "image/png"
    assert glb.view(albedo["bufferView"]) == lod.textures["albedo"].read_bytes()
    assert glb.view(normal["bufferView"]) == lod.textures["normal"].read_bytes()
    assert glb.primitive["material"] == 0


@pytest.mark.parametrize("which", ["animated", "signed"])
def test_animation_reproduces_the_reference_deformation(exported, which):
    """An engine's evaluation of the clip equals the pipeline's own FLAME-style LBS (< 1e-5 m)."""
    glb = Glb(getattr(exported, which))
    seq, lod = exported.sequence, exported.asset.lods[0]
    (anim,) = glb.doc["animations"]
    times = glb.accessor(anim["samplers"][0]["input"])
    np.testing.assert_allclose(times, np.arange(len(seq.pose)) / seq.fps, atol=1e-6)
    src = source_points(glb, lod.points)
    moved = 0.0
    for frame in (0, 3, 6, 11):
        expected = skin_lod(lod, exported.asset.skeleton, seq.pose[frame], seq.expression[frame])[src]
        got = evaluate(glb, frame)
        assert np.abs(got - expected).max() < 1e-5, frame
        moved = max(moved, np.abs(got - glb.attribute("POSITION")).max())
    assert moved > 0.005  # the clip visibly moves the head (metres)


def test_animation_with_rotated_rest_frames(tmp_path):
    """Joints whose rest frames are rotated (a jaw bound open, a tilted neck) still match the reference."""
    asset = build_asset(tmp_path)
    skel = asset.skeleton
    rest = skel.rest_transforms.copy()
    rest[1, :3, :3] = rodrigues(np.array([0.0, 0.0, 0.15]))
    rest[2, :3, :3] = rodrigues(np.array([0.2, 0.0, 0.0]))
    world = rest.copy()
    for j, parent in enumerate(skel.parents):
        if parent >= 0:
            world[j] = world[parent] @ rest[j]
    asset.skeleton = Skeleton(skel.joint_names, skel.parents, world, rest)
    seq = demo_sequence(6)
    glb = Glb(export_glb(asset, tmp_path / "rotated.glb", animation=seq, min_offset=0.0))
    lod = asset.lods[0]
    src = source_points(glb, lod.points)
    for frame in range(6):
        expected = skin_lod(lod, asset.skeleton, seq.pose[frame], seq.expression[frame])[src]
        assert np.abs(evaluate(glb, frame) - expected).max() < 1e-5, frame


def test_split_animation_weights_stay_in_unit_range(exported):
    glb = Glb(exported.animated)
    (anim,) = glb.doc["animations"]
    weights_channel = next(c for c in anim["channels"] if c["target"]["path"] == "weights")
    w = glb.accessor(anim["samplers"][weights_channel["sampler"]]["output"])
    assert w.min() >= 0.0 and w.max() <= 1.0
    assert w.max() == pytest.approx(1.0)  # ψ_0 = -4.5 is the largest reach: its _neg target hits 1
    signed = Glb(exported.signed)
    (anim,) = signed.doc["animations"]
    weights_channel = next(c for c in anim["channels"] if c["target"]["path"] == "weights")
    assert signed.accessor(anim["samplers"][weights_channel["sampler"]]["output"]).min() < -4.0


def test_asset_metadata_travels_in_extras(exported):
    extras = Glb(exported.static).doc["asset"]["extras"]["ganhead"]
    assert extras["assetId"] == "toy" and extras["lod"] == "lod0"
    assert extras["contentHash"] == exported.asset.content_hash()
    assert extras["metadata"]["model_hash"] == "toy"


# --- the Khronos validator ---------------------------------------------------------------------


def _validator() -> list[str]:
    node = shutil.which("node")
    missing = None
    if node is None:
        missing = "node is not on PATH"
    elif not VALIDATOR_MODULE.exists():
        missing = f"the npm module gltf-validator is not installed in {VALIDATOR_MODULE.parents[1]}"
    if missing:
        missing_tool(f"{missing}: run `bash .ci/setup_node.sh`")
    return [node, str(VALIDATOR_SCRIPT)]


def validate(path: Path) -> dict:
    cmd = _validator()
    run = subprocess.run([*cmd, str(path)], capture_output=True, text=True, timeout=120)
    assert run.returncode == 0, run.stderr
    return json.loads(run.stdout)


@pytest.mark.parametrize("which", ["static", "animated", "signed", "lod1", "default", "quantized"])
def test_khronos_validator_reports_no_errors(exported, which):
    report = validate(getattr(exported, which))
    issues = report["issues"]
    errors = [m for m in issues["messages"] if m["severity"] == 0]
    assert issues["numErrors"] == 0, errors
    assert issues["numWarnings"] == 0, issues["messages"]
    info = report["info"]
    assert info["hasSkins"] and info["hasMorphTargets"] and info["hasTextures"]
    assert info["animationCount"] == (1 if which in ("animated", "signed") else 0)
    assert info["maxInfluences"] == 4


def test_khronos_validator_catches_a_broken_file(exported, tmp_path):
    """The validator hook really reads our files: a wrong POSITION max is reported as an error."""
    glb = Glb(exported.static)
    doc = glb.doc
    doc["accessors"][glb.primitive["attributes"]["POSITION"]]["max"][1] += 0.01
    text = json.dumps(doc).encode()
    text += b" " * (-len(text) % 4)
    body = struct.pack("<II", len(text), 0x4E4F534A) + text + struct.pack("<II", len(glb.bin), 0x004E4942) + glb.bin
    bad = tmp_path / "bad.glb"
    bad.write_bytes(struct.pack("<III", 0x46546C67, 2, 12 + len(body)) + body)
    report = validate(bad)
    assert report["issues"]["numErrors"] >= 1
    assert any(m["code"] == "ACCESSOR_MAX_MISMATCH" for m in report["issues"]["messages"])


# --- bad input and file handling ---------------------------------------------------------------


def test_bad_input_is_one_clear_user_error(exported, tmp_path):
    asset = exported.asset
    with pytest.raises(UserError, match=r"lod: no LOD named 'lod7' \(has lod0, lod1\)"):
        export_glb(asset, tmp_path / "a.glb", lod="lod7")
    with pytest.raises(UserError, match=r"expected a file name ending in \.glb"):
        export_glb(asset, tmp_path / "a.gltf")
    with pytest.raises(UserError, match="blendshape_weights: expected one of split, signed"):
        export_glb(asset, tmp_path / "a.glb", blendshape_weights="clamped")
    bad_seq = SimpleNamespace(pose=np.zeros((4, 12)), expression=np.zeros((4, 50)), fps=24)
    with pytest.raises(UserError, match=r"animation.pose: expected shape \(T, 15\)"):
        export_glb(asset, tmp_path / "a.glb", animation=bad_seq)
    with pytest.raises(UserError, match="animation: expected an object with pose"):
        export_glb(asset, tmp_path / "a.glb", animation=object())
    broken = build_asset(tmp_path / "broken")
    broken.lods[0].textures["normal"] = tmp_path / "nowhere.png"
    with pytest.raises(UserError, match=r"textures.normal: cannot read .*nowhere.png"):
        export_glb(broken, tmp_path / "a.glb")
    broken.lods[0].textures["normal"] = tmp_path / "normal.exr"
    broken.lods[0].textures["normal"].write_bytes(b"v/1\x01not a png")
    with pytest.raises(UserError, match="is not a PNG or JPEG image"):
        export_glb(broken, tmp_path / "a.glb")
    broken.lods[0].textures["normal"] = asset.lods[0].textures["normal"]
    broken.lods[0].joint_indices[3, 0] = 9
    with pytest.raises(UserError, match=r"lod0: joint_indices: expected indices in \[0, 5\)"):
        export_glb(broken, tmp_path / "a.glb")
    assert not list(tmp_path.glob("*.glb")), "nothing is written on bad input"


def test_write_is_atomic_and_replaces_an_old_file(exported, tmp_path):
    target = tmp_path / "head.glb"
    target.write_bytes(b"old")
    out = export_glb(exported.asset, target, lod="lod1")
    assert out == target and target.read_bytes()[:4] == b"glTF"
    assert sorted(p.name for p in tmp_path.iterdir()) == ["head.glb", "textures"]  # no temporary left behind
    again = tmp_path / "again.glb"
    export_glb(exported.asset, again, lod="lod1")
    assert again.read_bytes() == target.read_bytes()  # deterministic


def test_quantized_morph_targets_are_int16_within_half_a_step(exported):
    """KHR_mesh_quantization: declared and required, int16 normalised sparse values, 1/32767 m steps."""
    plain, packed = Glb(exported.default), Glb(exported.quantized)
    assert packed.doc["extensionsUsed"] == packed.doc["extensionsRequired"] == ["KHR_mesh_quantization"]
    assert "extensionsUsed" not in plain.doc
    for a, b in zip(plain.primitive["targets"], packed.primitive["targets"], strict=True):
        acc = packed.doc["accessors"][b["POSITION"]]
        assert acc["componentType"] == 5122 and acc["normalized"] and "sparse" in acc
        got = packed.accessor(b["POSITION"]).astype(np.float64) / 32767.0
        np.testing.assert_allclose(got, plain.accessor(a["POSITION"]), atol=0.5 / 32767 + 1e-9)

    def value_bytes(glb):
        views = glb.doc["bufferViews"]
        return sum(
            views[acc["sparse"]["values"]["bufferView"]]["byteLength"] if "sparse" in acc else acc["count"] * 12
            for acc in (glb.doc["accessors"][t["POSITION"]] for t in glb.primitive["targets"])
        )

    assert 2 * value_bytes(packed) <= value_bytes(plain)  # int16 instead of float32
    assert exported.quantized.stat().st_size < exported.default.stat().st_size


def test_quantized_vertex_attributes_decode_to_the_float_ones(exported):
    """KHR_mesh_quantization on the vertices: int8 normals and tangents, uint16 UVs and weights, uint8 joints."""
    plain, packed = Glb(exported.default), Glb(exported.quantized)
    np.testing.assert_array_equal(packed.attribute("POSITION"), plain.attribute("POSITION"))
    types = {k: packed.doc["accessors"][i]["componentType"] for k, i in packed.primitive["attributes"].items()}
    assert types == {"POSITION": 5126, "NORMAL": 5120, "TANGENT": 5120, "TEXCOORD_0": 5123,
                     "JOINTS_0": 5121, "WEIGHTS_0": 5123}  # fmt: skip
    normal = packed.attribute("NORMAL").astype(np.float64) / 127.0
    unit = normal / np.linalg.norm(normal, axis=1, keepdims=True)
    cos = np.sum(unit * plain.attribute("NORMAL"), axis=1)
    assert np.degrees(np.arccos(np.clip(cos, -1, 1))).max() < 1.0
    tangent = packed.attribute("TANGENT").astype(np.float64) / 127.0
    np.testing.assert_array_equal(np.sign(tangent[:, 3]), plain.attribute("TANGENT")[:, 3])
    np.testing.assert_allclose(
        packed.attribute("TEXCOORD_0") / 65535.0, plain.attribute("TEXCOORD_0"), atol=0.6 / 65535
    )
    weights = packed.attribute("WEIGHTS_0").astype(np.int64)
    assert np.all(weights.sum(axis=1) == 65535)  # rows sum to exactly 1
    np.testing.assert_allclose(
        weights / 65535.0, plain.attribute("WEIGHTS_0"), atol=2.0 / 65535
    )  # the largest takes the rounding
    joints, plain_joints = packed.attribute("JOINTS_0"), plain.attribute("JOINTS_0")
    np.testing.assert_array_equal(joints[weights > 0], plain_joints[weights > 0])
    assert np.all(joints[weights == 0] == 0)
    sizes = {
        k: packed.view(packed.doc["accessors"][i]["bufferView"]).__len__()
        for k, i in packed.primitive["attributes"].items()
    }
    n = len(packed.attribute("POSITION"))
    assert sum(sizes.values()) == 36 * n  # 12 position + 4 normal + 4 tangent + 4 uv + 4 joints + 8 weights, not 72
