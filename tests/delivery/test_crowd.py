"""``OUT/crowd.usda``: every delivered avatar as an instanceable payload on a grid, a LOD per row.

It composes (usd-core), passes OpenUSD's validators and ganhead's scene rules, fails them when a
payload is missing, and opens in Blender 5.0.1 with each avatar at its place and at its LOD.
"""

from __future__ import annotations

import json
import os
import shutil
import subprocess
from pathlib import Path

import numpy as np
import pytest
from pxr import Sdf, Usd, UsdGeom

from pipeline.delivery.crowd import MARGIN, crowd_placements, crowd_usda
from pipeline.testing.tools import blender_python
from pipeline.validation import validate_paths

from .conftest import manifest

BLENDER_SCRIPT = Path(__file__).with_name("blender_crowd.py")
BLENDER_MARKER = "BLENDER_CROWD_REPORT "


def entry(i: int, up: str = "Y", status: str = "ok", width: float = 0.3) -> dict:
    """A manifest entry as `crowd_placements` reads it (lod0 box ``width`` wide and deep)."""
    return {
        "id": f"avatar_{i:05d}",
        "index": i,
        "status": status,
        "files": {"usd": f"avatar_{i:05d}/avatar_{i:05d}.usdc"},
        "params": {
            "extent": {"min": [-width / 2] * 3, "max": [width / 2] * 3},
            "up_axis": up,
            "meters_per_unit": 1.0,
            "lods": ["lod0", "lod1", "lod2"],
        },
    }


def test_grid_rows_recede_and_coarsen_in_index_order():
    entries = [entry(i, width=0.3 if i else 0.5) for i in range(7)]  # 3 columns; the widest sets the cell
    placements, up, mpu = crowd_placements(entries)
    assert (up, mpu) == ("Y", 1.0)
    assert [p.name for p in placements] == [e["id"] for e in entries]
    assert [p.lod for p in placements] == ["lod0"] * 3 + ["lod1"] * 3 + ["lod2"]
    pos = np.array([p.position for p in placements])
    cell = 0.5 + MARGIN
    assert np.allclose(pos[:3, 0], [-cell, 0, cell]) and np.allclose(pos[6], [0, 0, -2 * cell])  # last row centred
    assert np.allclose(pos[:, 1], 0) and np.allclose(pos[3:6, 2], -cell)  # on the ground, row 1 behind row 0
    assert placements[0].asset == "./avatar_00000/avatar_00000.usdc"
    # Z up: the same grid on the XY ground plane, rows receding towards +Y
    z_up, up, _ = crowd_placements([entry(i, up="Z") for i in range(4)])
    assert up == "Z" and np.allclose([p.position for p in z_up][2], [-(0.3 + MARGIN) / 2, 0.3 + MARGIN, 0])


def test_failed_avatars_are_left_out_and_an_empty_crowd_is_none():
    placements, _, _ = crowd_placements([entry(0), entry(1, status="failed"), entry(2)])
    assert [p.name for p in placements] == ["avatar_00000", "avatar_00002"]
    assert crowd_usda([entry(0, status="failed")], "t") is None


def test_run_writes_a_crowd_of_payloads_that_composes_at_the_chosen_lods(delivered_run: Path):
    m = manifest(delivered_run)
    assert m["delivery"]["crowd"] == "crowd.usda"
    layer = Sdf.Layer.FindOrOpen(str(delivered_run / "crowd.usda"))
    assert layer.defaultPrim == "Crowd"
    stage = Usd.Stage.Open(str(delivered_run / "crowd.usda"), Usd.Stage.LoadNone)
    assert not stage.GetPrimAtPath("/Crowd/avatar_00000/Geom")  # payloads: nothing loaded until asked
    stage.Load()
    assert UsdGeom.GetStageUpAxis(stage) == "Y" and UsdGeom.GetStageMetersPerUnit(stage) == 1.0
    expected_lods = ["lod0", "lod0", "lod1"]  # 2 columns: the third avatar stands behind, at lod1
    for a, lod in zip(m["avatars"], expected_lods, strict=True):
        prim = stage.GetPrimAtPath(f"/Crowd/{a['id']}")
        assert prim.IsInstance() and prim.HasPayload() and prim.GetTypeName() == "SkelRoot"
        spec = layer.GetPrimAtPath(f"/Crowd/{a['id']}")
        assert [p.assetPath for p in spec.payloadList.prependedItems] == [f"./{a['files']['usd']}"]
        assert prim.GetVariantSets().GetVariantSelection("LOD") == lod
        faces = sum(
            len(UsdGeom.Mesh(p).GetFaceVertexCountsAttr().Get())
            for p in Usd.PrimRange(prim, Usd.TraverseInstanceProxies())
            if p.IsA(UsdGeom.Mesh)
        )
        assert faces == next(x["faces"] for x in a["lods"] if x["name"] == lod)
    translations = [
        UsdGeom.Xformable(stage.GetPrimAtPath(f"/Crowd/{a['id']}")).ComputeLocalToWorldTransform(0).ExtractTranslation()
        for a in m["avatars"]
    ]
    assert translations[0][0] < 0 < translations[1][0] and translations[2][2] < 0  # two in front, one behind
    # neighbours do not overlap: cells are at least the widest lod0 box apart
    widths = [a["params"]["extent"]["max"][0] - a["params"]["extent"]["min"][0] for a in m["avatars"]]
    assert translations[1][0] - translations[0][0] >= max(widths)


def test_an_unloaded_crowd_opens_no_avatar_file_and_still_has_every_box(delivered_run: Path, tmp_path: Path):
    """Opened with payloads unloaded, the crowd reads its own layer only (no avatar's interface, no geometry),
    and every placement still has the avatar's lod0 box as extentsHint; an avatar's own file opened unloaded
    reads its small interface layer, not the payload that holds the geometry."""
    out = tmp_path / "out"  # a fresh copy: no layer of it is open in this process yet
    shutil.copytree(delivered_run, out, ignore=shutil.ignore_patterns(".cache"))
    m = manifest(out)
    stage = Usd.Stage.Open(str(out / "crowd.usda"), Usd.Stage.LoadNone)
    assert {Path(layer.realPath).name for layer in stage.GetUsedLayers() if not layer.anonymous} == {"crowd.usda"}
    for a in m["avatars"]:
        assert Sdf.Layer.Find(str(out / a["files"]["usd"])) is None
        assert Sdf.Layer.Find(str(out / a["files"]["usd_payload"])) is None
        prim = stage.GetPrimAtPath(f"/Crowd/{a['id']}")
        assert not any(p.IsA(UsdGeom.Mesh) for p in Usd.PrimRange(prim, Usd.TraverseInstanceProxies()))
        hint = np.asarray(UsdGeom.ModelAPI(prim).GetExtentsHintAttr().Get(), np.float64)
        np.testing.assert_allclose(hint, [a["params"]["extent"]["min"], a["params"]["extent"]["max"]], atol=1e-6)

    first = m["avatars"][0]
    interface, payload = out / first["files"]["usd"], out / first["files"]["usd_payload"]
    assert interface.stat().st_size < 2048 < 100 * interface.stat().st_size < payload.stat().st_size
    avatar = Usd.Stage.Open(str(interface), Usd.Stage.LoadNone)
    assert {Path(layer.realPath).name for layer in avatar.GetUsedLayers() if not layer.anonymous} == {interface.name}
    root = avatar.GetDefaultPrim()
    assert root.HasPayload() and Usd.ModelAPI(root).GetKind() == "component" and not root.GetChildren()
    hint = np.asarray(UsdGeom.ModelAPI(root).GetExtentsHintAttr().Get(), np.float64)
    full = Usd.Stage.Open(str(payload), Usd.Stage.LoadNone)  # the asset itself: its own lod0 box
    own = full.GetDefaultPrim().GetAttribute("extentsHint").Get()
    np.testing.assert_array_equal(hint, np.asarray(own, np.float64))
    assert hint.shape == (2, 3) and np.all(hint[1] > hint[0])
    avatar.Load()
    assert payload.name in {Path(layer.realPath).name for layer in avatar.GetUsedLayers()}
    faces = sum(len(UsdGeom.Mesh(p).GetFaceVertexCountsAttr().Get()) for p in avatar.Traverse() if p.IsA(UsdGeom.Mesh))
    assert faces == first["lods"][0]["faces"]


def test_crowd_passes_openusd_validators_and_fails_on_a_missing_payload(delivered_run: Path, tmp_path: Path):
    report = validate_paths([delivered_run / "crowd.usda"])
    assert report.passed, [i.identifier for i in report.issues]
    assert report.issues == []
    ran = {r.rule for a in report.assets for r in a.results if r.skipped is None}
    assert {"usdValidation:CompositionErrorTest", "usdUtilsValidators:MissingReferenceValidator"} <= ran
    assert "ganhead:NoTfDiagnostics" in ran and "ganhead:SkelRootPresent" not in ran  # avatar rules: on avatars

    out = tmp_path / "out"
    shutil.copytree(delivered_run, out, ignore=shutil.ignore_patterns(".cache"))
    (out / "avatar_00001" / "avatar_00001.usdc").unlink()
    bad = validate_paths([out / "crowd.usda"])
    assert not bad.passed
    found = {i.identifier for i in bad.issues}
    assert "usdValidation:CompositionErrorTest.CompositionError" in found
    assert all("avatar_00001" in i.message for i in bad.issues)


def test_validating_a_run_folder_checks_the_crowd_too(delivered_run: Path):
    report = validate_paths([delivered_run])
    checked = {Path(a.path).relative_to(delivered_run).as_posix() for a in report.assets}
    delivered = {
        f
        for a in manifest(delivered_run)["avatars"]
        for v in a["files"].values()
        for f in (v if isinstance(v, list) else [v])
        if f.endswith((".usd", ".usda", ".usdc", ".usdz", ".glb"))
    }
    assert checked == delivered | {"crowd.usda"}
    assert report.passed


def test_crowd_opens_in_blender_with_every_avatar_in_place(delivered_run: Path):
    python = blender_python()
    run = subprocess.run(
        [str(python), str(BLENDER_SCRIPT), str(delivered_run / "crowd.usda")],
        capture_output=True,
        text=True,
        timeout=300,
        env={k: v for k, v in os.environ.items() if k != "PYTHONPATH"},
    )
    lines = [ln for ln in run.stdout.splitlines() if ln.startswith(BLENDER_MARKER)]
    assert run.returncode == 0 and lines, f"blender_crowd failed ({run.returncode}):\n{run.stderr[-3000:]}"
    report = json.loads(lines[-1][len(BLENDER_MARKER) :])
    m = manifest(delivered_run)
    stage = Usd.Stage.Open(str(delivered_run / "crowd.usda"))
    assert sorted(report["placements"]) == [a["id"] for a in m["avatars"]]
    for a in m["avatars"]:
        got = report["placements"][a["id"]]
        t = UsdGeom.Xformable(stage.GetPrimAtPath(f"/Crowd/{a['id']}")).ComputeLocalToWorldTransform(0)
        x, y, z = t.ExtractTranslation()
        assert np.allclose(got["translation"], [x, -z, y], atol=1e-5)  # Blender converts Y up to Z up
        lod = stage.GetPrimAtPath(f"/Crowd/{a['id']}").GetVariantSets().GetVariantSelection("LOD")
        assert sum(mesh["faces"] for mesh in got["meshes"]) == next(x["faces"] for x in a["lods"] if x["name"] == lod)
        assert all(mesh["armature"] for mesh in got["meshes"])  # skinned, not frozen
        keys = max(mesh["shape_keys"] for mesh in got["meshes"])
        if lod == "lod0":
            assert keys > 100  # the skin's blendshapes came along (the FLAME rig: export.usd_blendshapes)
        else:
            assert keys == 0  # coarser LODs skin without shapes by default


@pytest.mark.parametrize("bad_name", ["1abc", "a b", "avatar_00000"])
def test_crowd_text_refuses_bad_or_duplicate_names(bad_name: str):
    from exporters.usd.crowd import Placement, crowd_text
    from pipeline.errors import UserError

    first = Placement("avatar_00000", "./a.usdc", "lod0", (0, 0, 0))
    places = [first, Placement(bad_name, "./b.usdc", "lod0", (1, 0, 0))]
    with pytest.raises(UserError, match="expected a unique USD identifier"):
        crowd_text("crowd.usda", places)
