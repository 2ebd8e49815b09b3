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


def godot_import(glb: Path, project: Path) -> dict:
    """Import ``glb`` into a fresh Godot project in the editor, then report the imported scene."""
    godot, xvfb = tool("godot3"), tool("xvfb-run")
    project.mkdir(parents=True)
    (project / "project.godot").write_text(PROJECT)
    shutil.copyfile(glb, project / "avatar.glb")
    if (glb.parent / "textures").is_dir():  # the glb references the maps beside it (textures/<id>_<lod>_<role>.png)
        shutil.copytree(glb.parent / "textures", project / "textures")
    shutil.copyfile(CHECK_SCRIPT, project / "godot_check.gd")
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


@pytest.fixture(scope="module")
def godot_report(delivered_run: Path, tmp_path_factory: pytest.TempPathFactory) -> tuple[dict, dict, dict]:
    entry = json.loads((delivered_run / "manifest.json").read_text())["avatars"][0]
    glb = delivered_run / entry["files"]["glb"]  # the manifest names the file: no name pattern here
    report = godot_import(glb, tmp_path_factory.mktemp("godot") / "project")
    return report, read_glb(glb).json, entry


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
    assert got == expected and max(got.values()) > 200  # the skin: expressions, pose correctives, ARKit
    assert all(m["skinned"] for m in report["meshes"])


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
