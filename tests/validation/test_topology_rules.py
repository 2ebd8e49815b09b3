"""The rules third-party validators share: an exported asset passes; each defect gives one issue; fixed, none."""

from __future__ import annotations

import json
import struct

import numpy as np
import pytest
from pxr import Sdf, Usd, UsdGeom, UsdSkel, Vt

import exporters.usd  # noqa: F401  (registers the schema before any stage exists)
from exporters.gltf import export_glb
from exporters.usd import export_usd
from pipeline.testing.toy_asset import toy_asset
from pipeline.validation import validate_paths

HEAD = "/toy/Geom/Head"


@pytest.fixture(scope="module")
def exported(tmp_path_factory):
    folder = tmp_path_factory.mktemp("topology")
    asset = toy_asset(folder / "tex", lod_subdivisions=(2, 1))
    return export_usd(asset, folder / "toy.usda"), export_glb(asset, folder / "toy.glb"), asset


def _issues(path, prefix: str) -> list[str]:
    report = validate_paths([path], suite=("geometry", "size", "shading"))
    return sorted(
        i.identifier for a in report.assets for r in a.results for i in r.issues if i.identifier.startswith(prefix)
    )


def _edited(exported, tmp_path, edit):
    """A copy of the exported USD with ``edit(stage)`` applied inside every LOD variant."""
    usd = exported[0]
    stage = Usd.Stage.Open(str(usd))
    vset = stage.GetDefaultPrim().GetVariantSets().GetVariantSet("LOD")
    for name in vset.GetVariantNames():
        vset.SetVariantSelection(name)
        with vset.GetVariantEditContext():
            edit(stage)
    vset.SetVariantSelection("lod0")
    out = tmp_path / "edited" / usd.name
    out.parent.mkdir(exist_ok=True)
    if not (out.parent / "textures").exists():
        (out.parent / "textures").symlink_to(usd.parent / "textures")
    stage.GetRootLayer().Export(str(out))
    return out


def test_the_exported_asset_passes_every_topology_rule(exported):
    usd, glb, _ = exported
    assert _issues(usd, "ganhead:") == []
    assert _issues(glb, "ganhead:") == []


def test_repeated_and_unused_st_values(exported, tmp_path):
    def repeat(stage):
        st = UsdGeom.PrimvarsAPI(stage.GetPrimAtPath(HEAD)).GetPrimvar("st")
        values = list(st.Get())
        st.Set(Vt.Vec2fArray(values + [values[0]]))  # a repeated value, used by no index

    found = _issues(_edited(exported, tmp_path, repeat), "ganhead:IndexedPrimvars")
    assert found == sorted(["ganhead:IndexedPrimvars.RepeatedValues", "ganhead:IndexedPrimvars.UnusedValues"] * 2)

    def flat(stage):  # the same values written out per corner, unindexed: every shared corner repeats
        st = UsdGeom.PrimvarsAPI(stage.GetPrimAtPath(HEAD)).GetPrimvar("st")
        st.Set(st.ComputeFlattened())
        st.BlockIndices()

    found = _issues(_edited(exported, tmp_path, flat), "ganhead:IndexedPrimvars")
    assert found == ["ganhead:IndexedPrimvars.RepeatedValues"] * 2


def _set_faces(stage, change):
    mesh = UsdGeom.Mesh(stage.GetPrimAtPath(HEAD))
    faces = np.asarray(mesh.GetFaceVertexIndicesAttr().Get(), np.int32).reshape(-1, 3)
    faces = change(faces)
    mesh.GetFaceVertexIndicesAttr().Set(Vt.IntArray.FromNumpy(np.ascontiguousarray(faces.reshape(-1))))
    mesh.GetFaceVertexCountsAttr().Set(Vt.IntArray.FromNumpy(np.full(len(faces), 3, np.int32)))
    st = UsdGeom.PrimvarsAPI(mesh).GetPrimvar("st")
    idx = np.asarray(st.GetIndices(), np.int32)
    st.SetIndices(Vt.IntArray.FromNumpy(np.resize(idx, faces.size).astype(np.int32)))


def test_a_zero_area_face_is_reported(exported, tmp_path):
    def collapse(faces):
        faces = faces.copy()
        faces[0, 2] = faces[0, 0]
        return faces

    found = _issues(_edited(exported, tmp_path, lambda s: _set_faces(s, collapse)), "ganhead:ZeroAreaFaces")
    assert found == ["ganhead:ZeroAreaFaces.ZeroAreaFaces"] * 2


def test_non_manifold_edges_and_open_parts(exported, tmp_path):
    def fin(faces):  # a third face on the first face's first edge
        a, b, _ = faces[0]
        other = next(int(v) for v in faces.reshape(-1) if v not in faces[0])
        return np.concatenate([faces, [[b, a, other]]])

    found = _issues(_edited(exported, tmp_path, lambda s: _set_faces(s, fin)), "ganhead:ManifoldParts")
    assert "ganhead:ManifoldParts.NonManifoldEdges" in found
    assert found.count("ganhead:ManifoldParts.NonManifoldEdges") == 2

    hole = _edited(exported, tmp_path, lambda s: _set_faces(s, lambda f: f[1:]))  # the closed toy opened
    assert _issues(hole, "ganhead:ManifoldParts") == ["ganhead:ManifoldParts.OpenWithoutReason"] * 2

    def hole_with_reason(stage):
        _set_faces(stage, lambda f: f[1:])
        prim = stage.GetPrimAtPath(HEAD)
        prim.CreateAttribute("ganhead:openReason", Sdf.ValueTypeNames.String, custom=True).Set("a test opening")

    assert _issues(_edited(exported, tmp_path, hole_with_reason), "ganhead:ManifoldParts") == []


def test_normals_that_disagree_with_the_geometry(exported, tmp_path):
    def tilt(stage):
        mesh = UsdGeom.Mesh(stage.GetPrimAtPath(HEAD))
        normals = np.array(mesh.GetNormalsAttr().Get())
        normals[:5] = [1.0, 0.0, 0.0]
        mesh.GetNormalsAttr().Set(Vt.Vec3fArray.FromNumpy(normals.astype(np.float32)))

    found = _issues(_edited(exported, tmp_path, tilt), "ganhead:Normals")
    assert found == ["ganhead:NormalsMatchGeometry.NormalsDisagree"] * 2

    def hard_edges(stage):  # faceVarying face normals: every edge hard, which is intended and allowed
        mesh = UsdGeom.Mesh(stage.GetPrimAtPath(HEAD))
        points = np.asarray(mesh.GetPointsAttr().Get(), np.float64)
        faces = np.asarray(mesh.GetFaceVertexIndicesAttr().Get()).reshape(-1, 3)
        tri = points[faces]
        fn = np.cross(tri[:, 1] - tri[:, 0], tri[:, 2] - tri[:, 0])
        fn /= np.linalg.norm(fn, axis=1, keepdims=True)
        mesh.GetNormalsAttr().Set(Vt.Vec3fArray.FromNumpy(np.repeat(fn, 3, axis=0).astype(np.float32)))
        mesh.SetNormalsInterpolation(UsdGeom.Tokens.faceVarying)

    assert _issues(_edited(exported, tmp_path, hard_edges), "ganhead:Normals") == []


def test_sparse_blendshapes_must_state_and_hold_their_bound(exported, tmp_path):
    stage = Usd.Stage.Open(str(exported[0]))
    stage.GetDefaultPrim().RemoveProperty("ganhead:blendshapeMinOffset")
    out = tmp_path / "nobound" / "toy.usda"
    out.parent.mkdir()
    (out.parent / "textures").symlink_to(exported[0].parent / "textures")
    stage.GetRootLayer().Export(str(out))
    del stage  # release the edited layer: the next open reads the file again
    assert _issues(out, "ganhead:SparseBlendshapes") == ["ganhead:SparseBlendshapes.MissingBound"]  # on the root

    def tiny_offset(stage):
        shape = UsdSkel.BlendShape(stage.GetPrimAtPath(HEAD + "/exp_00_pos"))
        offsets = np.array(shape.GetOffsetsAttr().Get())
        offsets[0] = [1e-6, 0.0, 0.0]  # 0.001 mm: below the stated 0.05 mm
        shape.GetOffsetsAttr().Set(Vt.Vec3fArray.FromNumpy(offsets.astype(np.float32)))

    found = _issues(_edited(exported, tmp_path, tiny_offset), "ganhead:SparseBlendshapes")
    assert found == ["ganhead:SparseBlendshapes.BoundNotHeld"] * 2


def _patched_glb(src, dst, change) -> object:
    data = src.read_bytes()
    (length,) = struct.unpack("<I", data[12:16])
    doc = json.loads(data[20 : 20 + length])
    change(doc)
    text = json.dumps(doc).encode()
    text += b" " * ((4 - len(text) % 4) % 4)
    rest = data[20 + length :]
    out = struct.pack("<III", 0x46546C67, 2, 12 + 8 + len(text) + len(rest)) + struct.pack("<II", len(text), 0x4E4F534A)
    dst.write_bytes(out + text + rest)
    return dst


def test_glb_morph_targets_hold_the_stated_bound(exported, tmp_path):
    glb = exported[1]

    def drop(doc):
        del doc["asset"]["extras"]["ganhead"]["blendshapeMinOffset"]

    def raise_bound(doc):  # claim 5 mm: the stored displacements are far smaller in places
        doc["asset"]["extras"]["ganhead"]["blendshapeMinOffset"] = 0.005

    assert _issues(_patched_glb(glb, tmp_path / "a.glb", drop), "ganhead:GlbSparse") == [
        "ganhead:GlbSparseMorphTargets.MissingBound"
    ]
    found = _issues(_patched_glb(glb, tmp_path / "b.glb", raise_bound), "ganhead:GlbSparse")
    assert found and set(found) == {"ganhead:GlbSparseMorphTargets.BoundNotHeld"}
