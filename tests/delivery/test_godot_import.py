"""A real engine in CI: a delivered glb imported by Godot 3 (Debian's ``godot3``) in its editor.

The editor runs under ``xvfb-run`` (Godot 3 has no headless editor) and imports the project's
glb, as a game team's first open of the project would; `godot_check.gd` then loads the imported
scene and reports what Godot made of it. Godot must see the 5-joint FLAME skeleton with its
hierarchy, every morph target of every mesh as a blend shape, and both textures (albedo and
normal map) on every material. When ``godot3`` or ``xvfb-run`` is missing the test fails under
``CI=true`` and skips elsewhere (``bash .ci/setup_apt.sh`` installs them).
"""

from __future__ import annotations

import json
import os
import shutil
import subprocess
from pathlib import Path

import numpy as np
import pytest

from pipeline.asset import JOINT_NAMES, JOINT_PARENTS
from pipeline.testing.tools import missing_tool
from pipeline.validation.glb import read_glb

CHECK_SCRIPT = Path(__file__).with_name("godot_check.gd")
MARKER = "GODOT_IMPORT_REPORT "
PROJECT = 'config_version=4\n\n[application]\n\nconfig/name="ganhead_import_check"\n'


def tool(name: str) -> str:
    found = shutil.which(name)
    if not found:
        missing_tool(f"no {name} on PATH: run `bash .ci/setup_apt.sh` (Debian's godot3 and xvfb packages)")
    return str(found)


def godot_import(glb: Path, project: Path, morph: tuple[str, int] | None = None) -> dict:
    """Import ``glb`` into a fresh Godot project in the editor, then report the imported scene
    (and, with ``morph`` = (mesh name, target index), that blend shape's decoded vertices)."""
    godot, xvfb = tool("godot3"), tool("xvfb-run")
    project.mkdir(parents=True)
    (project / "project.godot").write_text(PROJECT)
    shutil.copyfile(glb, project / "avatar.glb")
    if (glb.parent / "textures").is_dir():  # the glb references the maps beside it (textures/<id>_<lod>_<role>.png)
        shutil.copytree(glb.parent / "textures", project / "textures")
    shutil.copyfile(CHECK_SCRIPT, project / "godot_check.gd")
    if morph is not None:
        (project / "morph_check.txt").write_text(f"{morph[0]} {morph[1]}\n")
    env = {**os.environ, "LANG": "C.UTF-8", "LC_ALL": "C.UTF-8"}
    # --quit: scan and import the project's files, then leave (Godot 3.2 may abort while exiting
    # the editor; what counts is the imported scene it leaves in .import/)
    editor = subprocess.run(
        [xvfb, "-a", godot, "--path", str(project), "--editor", "--quit", "--audio-driver", "Dummy"],
        capture_output=True,
        text=True,
        timeout=300,
        env=env,
    )
    imported = list((project / ".import").glob("avatar.glb-*.scn"))
    assert imported, f"Godot did not import the glb (editor exit {editor.returncode}):\n{editor.stdout[-3000:]}"
    check = subprocess.run(
        [xvfb, "-a", godot, "--path", str(project), "-s", "godot_check.gd", "--audio-driver", "Dummy"],
        capture_output=True,
        text=True,
        timeout=120,
        env=env,
    )
    lines = [ln for ln in check.stdout.splitlines() if ln.startswith(MARKER)]
    assert check.returncode == 0 and lines, f"godot_check.gd failed ({check.returncode}):\n{check.stdout[-3000:]}"
    return json.loads(lines[-1][len(MARKER) :])


def _largest_target(glb) -> tuple[str, int, np.ndarray, np.ndarray]:
    """The skin mesh's morph target that moves most: (mesh name, target index, base (N, 3), displacement (N, 3)),
    decoded from the glb itself (normalised int16 values read as n / 32767, KHR_mesh_quantization)."""
    doc = glb.json
    node = next(n for n in doc["nodes"] if n.get("name") == "Head" and "mesh" in n)
    prim = doc["meshes"][node["mesh"]]["primitives"][0]
    base = glb.read_accessor(prim["attributes"]["POSITION"]).astype(np.float64)
    best = (-1.0, -1, None)
    for k, target in enumerate(prim.get("targets", [])):
        acc = doc["accessors"][target["POSITION"]]
        values = glb.read_accessor(target["POSITION"]).astype(np.float64)
        if acc.get("normalized") and acc["componentType"] == 5122:
            values = values / 32767.0
        peak = float(np.abs(values).max())
        if peak > best[0]:
            best = (peak, k, values)
    assert best[1] >= 0, "the skin has no morph target"
    return "Head", best[1], base, best[2]


@pytest.fixture(scope="module")
def godot_report(delivered_run: Path, tmp_path_factory: pytest.TempPathFactory) -> tuple[dict, dict, dict]:
    entry = json.loads((delivered_run / "manifest.json").read_text())["avatars"][0]
    glb = delivered_run / entry["files"]["glb"]  # the manifest names the file: no name pattern here
    parsed = read_glb(glb)
    mesh, index, base, displacement = _largest_target(parsed)
    report = godot_import(glb, tmp_path_factory.mktemp("godot") / "project", (mesh, index))
    report["expected_morph"] = {"index": index, "base": base, "displacement": displacement}
    return report, parsed.json, entry


@pytest.fixture(scope="module")
def godot_dense_report(tmp_path_factory: pytest.TempPathFactory) -> dict:
    """Godot's view of a glb written for Godot 3 (export.gltf_quantize and gltf_sparse_morphs off)."""
    from exporters.gltf import export_glb
    from exporters.shape_sets import ShapeSets
    from pipeline.head_asset import head_asset
    from pipeline.model.head_model import load_head_model

    folder = tmp_path_factory.mktemp("godot_dense")
    asset = head_asset(load_head_model(), folder / "textures", betas_seed=2, lod_face_budgets=[2000], texture_size=64)
    arkit = ShapeSets({"expression": 0, "pose": 0, "arkit": 1})
    glb = export_glb(asset, folder / "out" / "head.glb", quantize=False, sparse_morphs=False, shape_sets=arkit)
    mesh, index, base, displacement = _largest_target(read_glb(glb))
    report = godot_import(glb, folder / "project", (mesh, index))
    report["expected_morph"] = {"index": index, "base": base, "displacement": displacement}
    return report


def _godot_displacement(report: dict) -> tuple[np.ndarray, np.ndarray]:
    """(Godot's displacement of the checked blend shape per Godot vertex, the glb's at the same vertices)."""
    from scipy.spatial import cKDTree

    morph, expected = report["morph"], report["expected_morph"]
    assert "error" not in morph, morph
    base = np.asarray(morph["base"], np.float64).reshape(-1, 3)
    shaped = np.asarray(morph["shape"], np.float64).reshape(-1, 3)
    # Godot may reorder or duplicate vertices (tangent generation): match each to the glb vertex at its place
    distance, nearest = cKDTree(expected["base"]).query(base)
    assert distance.max() < 1e-6
    # Mesh.BLEND_SHAPE_MODE_NORMALIZED (0, what Godot 3's glTF importer sets) stores positions; RELATIVE deltas
    got = shaped - base if morph["mode"] == 0 else shaped
    return got, expected["displacement"][nearest]


def test_godot_sees_the_flame_skeleton(godot_report):
    report, _gltf, _entry = godot_report
    assert report["loaded"]
    (skeleton,) = report["skeletons"]
    bones = [b["name"] for b in skeleton["bones"]]
    assert sorted(bones) == sorted(JOINT_NAMES)
    parents = {b["name"]: (bones[b["parent"]] if b["parent"] >= 0 else None) for b in skeleton["bones"]}
    assert parents == {n: (JOINT_NAMES[p] if p >= 0 else None) for n, p in zip(JOINT_NAMES, JOINT_PARENTS, strict=True)}


def test_godot_has_every_morph_target_as_a_blend_shape(godot_report):
    report, gltf, _entry = godot_report
    expected = {
        node["name"]: len(gltf["meshes"][node["mesh"]]["primitives"][0].get("targets", []))
        for node in gltf["nodes"]
        if "mesh" in node
    }
    got = {m["name"]: m["blend_shapes"] for m in report["meshes"]}
    assert got == expected and max(got.values()) >= 52  # the skin: the ARKit-52 set (export.gltf_blendshapes)
    assert all(m["skinned"] for m in report["meshes"])


def test_godot3_decodes_a_dense_morph_target_to_the_glb_offsets(godot_dense_report):
    """A glb written for Godot 3 (dense float morph targets): the skin's largest target, as Godot's importer
    decoded it, moves every vertex by the displacement stored in the glb, to within float32 round-off."""
    got, want = _godot_displacement(godot_dense_report)
    assert np.abs(want).max() > 1e-3  # the target moves the skin by more than a millimetre
    np.testing.assert_allclose(got, want, atol=1e-5)


def test_godot3_reads_the_default_sparse_quantised_morphs_as_zero(godot_report):
    """Known limitation, measured: Godot 3.2.3 reads the default glb's morph targets (glTF sparse accessors,
    KHR_mesh_quantization int16) as zero displacement, though the names and counts import. The README says so
    and names the settings for Godot 3; this test fails, on purpose, the day Godot reads them."""
    report, gltf, _entry = godot_report
    node = next(n for n in gltf["nodes"] if n.get("name") == "Head" and "mesh" in n)
    target = gltf["meshes"][node["mesh"]]["primitives"][0]["targets"][report["expected_morph"]["index"]]
    accessor = gltf["accessors"][target["POSITION"]]
    assert "sparse" in accessor and accessor["componentType"] == 5122 and accessor["normalized"]
    got, want = _godot_displacement(report)
    assert np.abs(want).max() > 1e-3 and np.abs(got).max() == 0.0


def test_godot_binds_both_textures_on_every_material(godot_report):
    """The albedo on every material, and the normal map wherever the glb has one (a flat map is left out)."""
    report, gltf, entry = godot_report
    size = entry["lods"][0]["texture_size"]
    materials = gltf["materials"]
    has_normal = {m["name"]: "normalTexture" in materials[m["primitives"][0]["material"]] for m in gltf["meshes"]}
    assert all(("normalTexture" in m) == (m.get("extras", {}).get("normalMap") == "texture") for m in gltf["materials"])
    for mesh in report["meshes"]:
        for mat in mesh["materials"]:
            assert mat["albedo_texture"] and mat["albedo_size"] == [size, size], mesh["name"]
            if has_normal.get(mesh["name"], True):
                assert mat["normal_texture"] and mat["normal_size"] == [size, size], mesh["name"]
