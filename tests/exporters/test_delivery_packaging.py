"""Delivery packaging: clean topology, Z up, sparse blendshapes, texture files, flat maps and extents."""

from __future__ import annotations

import dataclasses
import json
import struct

import numpy as np
import pytest
from pxr import Usd, UsdGeom, UsdShade, UsdSkel

from exporters.gltf import export_glb
from exporters.mesh_clean import clean_lod, export_parts
from exporters.sparse_shapes import DEFAULT_MIN_OFFSET_M
from exporters.textures import write_image
from exporters.usd import export_usd
from exporters.usd.skel_eval import usdskel_points
from exporters.usd.up_axis import Y_TO_Z
from pipeline.animation.sequence import FlameSequence
from pipeline.asset import BlendShape
from pipeline.geometry import mesh_check
from pipeline.geometry.skinning import skin_lod
from pipeline.testing.toy_asset import toy_asset
from pipeline.validation import validate_paths


@pytest.fixture(scope="module")
def asset(tmp_path_factory):
    return toy_asset(tmp_path_factory.mktemp("tex"), lod_subdivisions=(3, 2))


def _chunks(path) -> list[str]:
    data = path.read_bytes()
    out, i = [], 8
    while i < len(data):
        n, kind = struct.unpack(">I4s", data[i : i + 8])
        out.append(kind.decode())
        i += 12 + n
    return out


class Glb:
    """The JSON document of a .glb (what these tests read)."""

    def __init__(self, path) -> None:
        data = path.read_bytes()
        (length,) = struct.unpack("<I", data[12:16])
        self.doc = json.loads(data[20 : 20 + length])


def _broken_lod(lod):
    """The toy lod0 with a welded-apart point (a zero-area face), a fin on one edge, a bowtie and repeated UVs."""
    points = np.asarray(lod.points, np.float32)
    faces = np.asarray(lod.faces, np.int64)
    n = len(points)
    a, b, c = (int(x) for x in faces[0])
    # a duplicate of point a at the same position, used by a sliver face (a, b, dup): zero area once welded
    points = np.concatenate([points, points[a : a + 1]])
    sliver = [a, n, b]
    # a third face on edge (a, b): a non-manifold edge
    points = np.concatenate([points, points[a : a + 1] + np.float32([0.0, 0.0, 0.01])])
    fin = [b, a, n + 1]
    new_faces = np.concatenate([faces, [sliver, fin]]).astype(np.int32)
    uvs = np.concatenate([lod.uvs, lod.uvs[:4]])  # repeated values
    uv_faces = np.concatenate([lod.uv_faces, [[0, 1, 2], [0, 1, 2]]]).astype(np.int32)
    ji = np.concatenate([lod.joint_indices, lod.joint_indices[[a, a]]])
    jw = np.concatenate([lod.joint_weights, lod.joint_weights[[a, a]]])
    shapes = [BlendShape(s.name, s.offsets, s.point_indices, s.group) for s in lod.blendshapes]
    return dataclasses.replace(
        lod,
        points=points,
        faces=new_faces,
        uvs=uvs,
        uv_faces=uv_faces,
        joint_indices=ji,
        joint_weights=jw,
        normals=None,
        blendshapes=shapes,
        face_parts={},
    )


def test_clean_lod_removes_what_validators_flag_and_keeps_the_rig(asset):
    broken = _broken_lod(asset.lods[0])
    assert len(mesh_check.nonmanifold_edges(broken.faces)) == 1
    clean = clean_lod(broken)
    assert len(mesh_check.nonmanifold_edges(clean.faces)) == 0
    assert len(mesh_check.nonmanifold_vertices(clean.faces)) == 0
    assert not mesh_check.degenerate_faces(clean.points, clean.faces).any()
    assert len(np.unique(clean.uvs, axis=0)) == len(clean.uvs)  # each UV value once
    assert np.unique(clean.faces).size == clean.n_points  # no unused points
    # the original surface survives: every original point is still there with its weights
    original = asset.lods[0]
    assert clean.n_points == original.n_points
    np.testing.assert_array_equal(clean.points, original.points)
    np.testing.assert_array_equal(clean.joint_weights, original.joint_weights)
    for before, after in zip(original.blendshapes, clean.blendshapes, strict=True):
        np.testing.assert_array_equal(before.dense(original.n_points), after.dense(clean.n_points))


def test_a_lod_is_cleaned_once_for_both_formats_and_a_copy_on_its_own(asset):
    broken = _broken_lod(asset.lods[0])
    first = clean_lod(broken)
    assert clean_lod(broken) is first  # the USD and the glTF exporter share one cleaning
    copy = dataclasses.replace(broken)  # another LOD object (e.g. a changed copy) is cleaned on its own
    again = clean_lod(copy)
    assert again is not first
    np.testing.assert_array_equal(again.faces, first.faces)


def test_a_bowtie_point_is_split_into_one_point_per_fan():
    # two triangles touching at point 0 only
    points = np.array([[0, 0, 0], [1, 0, 0], [0, 1, 0], [-1, 0, 0], [0, -1, 0]], np.float32)
    faces = np.array([[0, 1, 2], [0, 3, 4]], np.int32)
    assert mesh_check.nonmanifold_vertices(faces).tolist() == [0]
    lod = dataclasses.replace(
        toy_asset_lod_stub(),
        points=points,
        faces=faces,
        uvs=np.zeros((3, 2), np.float32) + np.arange(3)[:, None],
        uv_faces=np.array([[0, 1, 2], [0, 1, 2]], np.int32),
        joint_indices=np.zeros((5, 4), np.int32),
        joint_weights=np.tile(np.float32([1, 0, 0, 0]), (5, 1)),
        normals=None,
        blendshapes=[BlendShape("s", np.float32([[0, 0, 1]]), np.int32([0]))],
        face_parts={},
    )
    clean = clean_lod(lod)
    assert clean.n_points == 6 and len(mesh_check.nonmanifold_vertices(clean.faces)) == 0
    np.testing.assert_array_equal(clean.points[5], points[0])
    assert sorted(clean.blendshapes[0].point_indices.tolist()) == [0, 5]  # the copy moves with the shape


def toy_asset_lod_stub():
    import tempfile
    from pathlib import Path

    return toy_asset(Path(tempfile.mkdtemp()), lod_subdivisions=(1,)).lods[0]


def test_part_normals_are_those_of_the_part_faces(asset):
    lod = asset.lods[0]
    bad_normals = dataclasses.replace(lod, normals=np.tile(np.float32([1, 0, 0]), (lod.n_points, 1)))
    for piece in export_parts(clean_lod(bad_normals)):
        m = piece.mesh
        assert mesh_check.normal_deviation_deg(m.points, m.faces, m.normals).max() < 1e-3


def test_z_up_rotates_everything_and_skins_the_same(asset, tmp_path):
    pose = np.zeros((2, 15))
    pose[1, 6] = 0.3  # jaw
    pose[1, 3:6] = [0.1, 0.2, 0.0]  # neck
    expr = np.zeros((2, 50))
    expr[1, 0] = 1.5
    seq = FlameSequence(pose, expr, 24.0)
    path = export_usd(asset, tmp_path / "z.usdc", up_axis="Z", min_offset=0.0, animation=seq)
    stage = Usd.Stage.Open(str(path))
    assert UsdGeom.GetStageUpAxis(stage) == UsdGeom.Tokens.z
    lod = asset.lods[0]
    head = UsdGeom.Mesh(stage.GetPrimAtPath("/toy/Geom/Head"))
    rest = np.asarray(head.GetPointsAttr().Get())
    np.testing.assert_allclose(rest, lod.points @ Y_TO_Z.T, atol=1e-7)
    assert np.argmax(np.ptp(rest, axis=0)) == 2  # the head's long axis (+Y in the asset frame) is now Z
    for frame in (0, 1):
        got = usdskel_points(stage, 1 + frame)["/toy/Geom/Head"]
        expected = skin_lod(lod, asset.skeleton, pose[frame], expr[frame]) @ Y_TO_Z.T
        assert np.abs(got - expected).max() < 1e-5, frame
    report = validate_paths([path])
    assert [i.identifier for a in report.assets for r in a.results for i in r.issues] == []


def test_sparse_blendshapes_state_and_hold_their_bound(asset, tmp_path):
    lossless = Usd.Stage.Open(str(export_usd(asset, tmp_path / "a" / "toy.usdc", min_offset=0.0)))
    sparse_path = export_usd(asset, tmp_path / "b" / "toy.usdc")
    sparse = Usd.Stage.Open(str(sparse_path))
    root = sparse.GetDefaultPrim()
    bound = root.GetAttribute("ganhead:blendshapeMinOffset").Get()
    assert bound == pytest.approx(DEFAULT_MIN_OFFSET_M)
    kept = dropped = 0
    for prim in sparse.Traverse():
        if prim.IsA(UsdSkel.BlendShape):
            offsets = np.asarray(UsdSkel.BlendShape(prim).GetOffsetsAttr().Get())
            full = np.asarray(UsdSkel.BlendShape(lossless.GetPrimAtPath(prim.GetPath())).GetOffsetsAttr().Get())
            assert np.linalg.norm(offsets, axis=1).min() >= bound * (1 - 1e-6)
            kept += len(offsets)
            dropped += len(full) - len(offsets)
    assert kept > 0 and dropped > 0  # the toy's bump shapes fade out: their tails are left out
    # at any weights in [0, 1], a point is off by at most the sum of the bound over the shapes
    head = "/toy/Geom/Head"
    n_points = len(UsdGeom.Mesh(sparse.GetPrimAtPath(head)).GetPointsAttr().Get())

    def all_weights_one(stage):
        total = np.zeros((n_points, 3))
        for child in stage.GetPrimAtPath(head).GetChildren():
            shape = UsdSkel.BlendShape(child)
            total[np.asarray(shape.GetPointIndicesAttr().Get())] += np.asarray(shape.GetOffsetsAttr().Get())
        return total, len(child.GetParent().GetChildren())

    (a, n_shapes), (b, _) = all_weights_one(lossless), all_weights_one(sparse)
    assert 0 < np.linalg.norm(a - b, axis=1).max() <= n_shapes * bound
    glb = Glb(export_glb(asset, tmp_path / "b" / "toy.glb"))
    assert glb.doc["asset"]["extras"]["ganhead"]["blendshapeMinOffset"] == pytest.approx(DEFAULT_MIN_OFFSET_M)


def test_textures_are_named_after_the_avatar_stored_once_and_clamped_in_both_files(asset, tmp_path):
    usd = export_usd(asset, tmp_path / "toy.usdc")
    glb_path = export_glb(asset, tmp_path / "toy.glb")
    names = sorted(p.name for p in (tmp_path / "textures").iterdir())
    assert names == [f"toy_lod{i}_{r}.png" for i in range(2) for r in ("albedo", "normal")]
    assert "sRGB" in _chunks(tmp_path / "textures" / "toy_lod0_albedo.png")
    normal_chunks = _chunks(tmp_path / "textures" / "toy_lod0_normal.png")
    assert not {"sRGB", "gAMA", "cHRM", "iCCP"} & set(normal_chunks)
    glb = Glb(glb_path)
    uris = sorted(image["uri"] for image in glb.doc["images"])
    assert uris == ["textures/toy_lod0_albedo.png", "textures/toy_lod0_normal.png"]
    assert not any("bufferView" in image for image in glb.doc["images"])  # not stored a second time
    assert {(s["wrapS"], s["wrapT"]) for s in glb.doc["samplers"]} == {(33071, 33071)}
    stage = Usd.Stage.Open(str(usd))
    for prim in stage.Traverse():
        shader = UsdShade.Shader(prim)
        if shader and shader.GetIdAttr().Get() == "UsdUVTexture":
            assert shader.GetInput("wrapS").Get() == shader.GetInput("wrapT").Get() == "clamp"
    embedded = Glb(export_glb(asset, tmp_path / "self" / "toy.glb", embed_textures=True))
    assert all("bufferView" in image for image in embedded.doc["images"])
    assert not (tmp_path / "self" / "textures").exists()


def test_a_flat_normal_map_is_left_out_and_the_material_says_so(asset, tmp_path):
    flat = write_image(np.tile(np.float32([0.5, 0.5, 1.0]), (8, 8, 1)), tmp_path / "flat.png", color_space="raw")
    lods = [dataclasses.replace(lod, textures={**lod.textures, "normal": flat}) for lod in asset.lods]
    flat_asset = dataclasses.replace(asset, lods=lods)
    stage = Usd.Stage.Open(str(export_usd(flat_asset, tmp_path / "out" / "toy.usdc")))
    material = stage.GetPrimAtPath("/toy/Looks/Skin")
    assert material.GetAttribute("ganhead:normalMap").Get() == "flat"
    assert not stage.GetPrimAtPath("/toy/Looks/Skin/normalTex")
    assert sorted(p.name for p in (tmp_path / "out" / "textures").iterdir()) == [
        "toy_lod0_albedo.png",
        "toy_lod1_albedo.png",
    ]
    glb = Glb(export_glb(flat_asset, tmp_path / "out" / "toy.glb"))
    (mat,) = glb.doc["materials"]
    assert "normalTexture" not in mat and mat["extras"]["normalMap"] == "flat"


def test_the_root_carries_an_extents_hint_covering_lod0(asset, tmp_path):
    stage = Usd.Stage.Open(str(export_usd(asset, tmp_path / "toy.usdc")))
    root = stage.GetDefaultPrim()
    hint = np.asarray(UsdGeom.ModelAPI(root).GetExtentsHint())
    pts = asset.lods[0].points
    np.testing.assert_allclose(hint[:2], [pts.min(axis=0), pts.max(axis=0)], atol=1e-7)
    assert json.dumps(sorted(root.GetAppliedSchemas())) == json.dumps(["GeomModelAPI"])
