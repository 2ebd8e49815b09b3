"""Hostile assets: each crafted in the test as the smallest file that shows the problem.

A hostile file must fail with a named issue, never pass, hang or take the run down, and the other
assets of the same call must still be reported (``--json`` and ``--junit`` included).
"""

from __future__ import annotations

import json
import os
import signal
import struct
import time
import xml.etree.ElementTree as ET
import zlib
from pathlib import Path

import pytest

from pipeline.validation import validate_paths
from pipeline.validation.isolation import ValidationLimits
from pipeline.validation.registry import RuleRegistry
from pipeline.validation.rule_spec import AppliesTo, rule

from ._glb import glb_bytes


def _ids(report, path: Path | str) -> set[str]:
    (asset,) = [a for a in report.assets if a.path == str(path)]
    return {i.identifier for i in asset.issues if i.severity.value == "error"}


def _glb_with(doc: dict, binary: bytes = b"") -> bytes:
    text = json.dumps(doc).encode()
    text += b" " * (-len(text) % 4)
    binary += b"\0" * (-len(binary) % 4)
    chunks = struct.pack("<II", len(text), 0x4E4F534A) + text
    if binary:
        chunks += struct.pack("<II", len(binary), 0x004E4942) + binary
    return struct.pack("<III", 0x46546C67, 2, 12 + len(chunks)) + chunks


def _glb_raw_json(text: bytes) -> bytes:
    text += b" " * (-len(text) % 4)
    chunk = struct.pack("<II", len(text), 0x4E4F534A) + text
    return struct.pack("<III", 0x46546C67, 2, 12 + len(chunk)) + chunk


def _png_header_only(width: int, height: int) -> bytes:
    """A valid 1-bit PNG of ``width`` x ``height`` zeros (a few dozen KB for 20000²)."""

    def chunk(kind: bytes, data: bytes) -> bytes:
        return struct.pack(">I", len(data)) + kind + data + struct.pack(">I", zlib.crc32(kind + data) & 0xFFFFFFFF)

    row = b"\0" * (1 + (width + 7) // 8)
    comp = zlib.compressobj(9)
    data = b"".join(comp.compress(row) for _ in range(height)) + comp.flush()
    ihdr = struct.pack(">IIBBBBB", width, height, 1, 0, 0, 0, 0)
    return b"\x89PNG\r\n\x1a\n" + chunk(b"IHDR", ihdr) + chunk(b"IDAT", data) + chunk(b"IEND", b"")


def _retexture(usda: Path, new: str) -> None:
    text = usda.read_text()
    assert "@./textures/toy_lod0_albedo.png@" in text
    usda.write_text(text.replace("@./textures/toy_lod0_albedo.png@", f"@{new}@"))


# --- USD -----------------------------------------------------------------------------------


def test_a_skelroot_whose_only_lod_is_empty_fails(tmp_path):
    path = tmp_path / "empty.usda"
    path.write_text(
        '#usda 1.0\n(\n    defaultPrim = "toy"\n    metersPerUnit = 1\n    upAxis = "Y"\n)\n'
        'def SkelRoot "toy" (\n    kind = "component"\n    variants = {\n        string LOD = "lod0"\n    }\n'
        '    prepend variantSets = "LOD"\n)\n{\n    variantSet "LOD" = {\n        "lod0" {\n        }\n    }\n}\n'
    )
    ids = _ids(validate_paths([path], pxr_checks=False), path)
    assert {"ganhead:AvatarComplete.NoSkeleton", "ganhead:AvatarComplete.NoSkinnedMesh"} <= ids


def test_a_mesh_without_material_fails_avatar_complete(copy_export):
    usda = copy_export("usda")
    text = usda.read_text()
    usda.write_text(text.replace("rel material:binding", "rel unused:binding"))
    assert "ganhead:AvatarComplete.NoMaterial" in _ids(validate_paths([usda], pxr_checks=False), usda)


@pytest.mark.parametrize("where", ["absolute", "dotdot", "symlink_out", "fifo"])
def test_textures_outside_the_asset_or_not_regular_files_are_refused_unopened(copy_export, tmp_path, where):
    usda = copy_export("usda")
    outside = tmp_path / "outside.png"
    outside.write_bytes((usda.parent / "textures" / "toy_lod0_albedo.png").read_bytes())
    authored = {
        "absolute": str(outside),
        "dotdot": "../outside.png",
        "symlink_out": "./textures/link.png",
        "fifo": "./textures/pipe.png",
    }[where]
    if where == "symlink_out":
        (usda.parent / "textures" / "link.png").symlink_to(outside)
    if where == "fifo":
        os.mkfifo(usda.parent / "textures" / "pipe.png")
    _retexture(usda, authored)
    start = time.monotonic()
    report = validate_paths([usda], pxr_checks=False, limits=ValidationLimits(seconds=60))
    ids = _ids(report, usda)
    assert "ganhead:TexturesResolve.RefusedTexture" in ids
    expected = "NotRegularFile" if where == "fifo" else "OutsideAssetFolder"
    assert f"ganhead:ReferencedFiles.{expected}" in ids
    assert "ganhead:Validator.ValidatorTimeout" not in ids and time.monotonic() - start < 60


def test_an_absolute_texture_gets_the_same_answer_whether_or_not_it_exists(copy_export, tmp_path):
    secret = tmp_path / "secret"
    secret.mkdir()
    (secret / "exists.png").write_bytes(b"x")
    messages = []
    for name in ("exists.png", "missing.png"):
        usda = copy_export("usda")
        _retexture(usda, str(secret / name))
        report = validate_paths([usda], pxr_checks=False)
        messages.append(sorted(i.message.replace(name, "X") for i in report.issues if "Texture" in i.identifier))
        usda.parent.rename(tmp_path / f"done_{name}")
    assert messages[0] == messages[1] and messages[0]


def test_a_search_path_allows_textures_there(copy_export, tmp_path):
    usda = copy_export("usda")
    library = tmp_path / "library"
    library.mkdir()
    (library / "shared.png").write_bytes((usda.parent / "textures" / "toy_lod0_albedo.png").read_bytes())
    _retexture(usda, str(library / "shared.png"))
    report = validate_paths([usda], pxr_checks=False, search_paths=[library])
    assert not any("Refused" in i or "ReferencedFiles" in i for i in _ids(report, usda))


def test_a_sublayer_outside_the_folder_is_never_opened(tmp_path):
    secret = tmp_path / "secret.usda"
    secret.write_text('#usda 1.0\ndef "Leak" {}\n')
    asset = tmp_path / "asset" / "a.usda"
    asset.parent.mkdir()
    asset.write_text(
        '#usda 1.0\n(\n    defaultPrim = "toy"\n    subLayers = [\n        @../secret.usda@\n    ]\n)\n'
        'def SkelRoot "toy"\n{\n}\n'
    )
    ids = _ids(validate_paths([asset], pxr_checks=False), asset)
    assert "ganhead:ReferencedFiles.OutsideAssetFolder" in ids and "ganhead:StageOpens.CannotOpen" in ids


def test_nan_in_an_unselected_non_lod_variant_fails(copy_export):
    from pxr import Sdf, Usd, Vt

    usda = copy_export("usda")
    stage = Usd.Stage.Open(str(usda))
    look = stage.GetDefaultPrim().GetVariantSets().AddVariantSet("look")
    for name in ("clean", "broken"):
        look.AddVariant(name)
    look.SetVariantSelection("broken")
    with look.GetVariantEditContext():
        extra = stage.DefinePrim(stage.GetDefaultPrim().GetPath().AppendChild("Extra"), "Xform")
        extra.CreateAttribute("ganhead:junk", Sdf.ValueTypeNames.FloatArray).Set(Vt.FloatArray([float("nan")]))
    look.SetVariantSelection("clean")
    stage.GetRootLayer().Save()
    ids = _ids(validate_paths([usda], pxr_checks=False), usda)
    assert "ganhead:FiniteInAllVariants.NonFiniteValue" in ids


def test_a_20000_squared_texture_is_refused_from_its_header(copy_export):
    usda = copy_export("usda")
    (usda.parent / "textures" / "toy_lod0_albedo.png").write_bytes(_png_header_only(20000, 20000))
    report = validate_paths([usda], pxr_checks=False, limits=ValidationLimits(memory_mb=1024))
    assert "ganhead:TexturesResolve.TextureTooLarge" in _ids(report, usda)


def test_a_100k_deep_dictionary_fails_one_asset_and_the_next_is_still_checked(tmp_path, clean_exports):
    deep = tmp_path / "deep.usda"
    depth = 100_000
    deep.write_text("#usda 1.0\n(\ncustomLayerData = {\n" + "dictionary a = {\n" * depth + "}\n" * depth + "}\n)\n")
    report = validate_paths([deep, clean_exports["glb"]], pxr_checks=False)
    assert not report.assets[0].passed and report.assets[1].passed
    assert _ids(report, deep) & {"ganhead:Validator.ValidatorCrashed", "ganhead:StageOpens.CannotOpen"}


# --- the child process: time, memory, crashes ---------------------------------------------


def _registry_with(fn) -> RuleRegistry:
    spec = rule(name="test:Hostile", doc="Test only.", keywords={"gltf"}, applies_to=AppliesTo.GLB_FILE)(fn)
    return RuleRegistry(builtins=False, entry_points=False, rules=[spec])


def _sleeps(glb):
    if glb.path.stem == "slow":
        time.sleep(60)
    return []


def _allocates(glb):
    if glb.path.stem == "greedy":
        return [bytearray(8 << 30)]
    return []


def _segfaults(glb):
    if glb.path.stem == "crash":
        os.kill(os.getpid(), signal.SIGSEGV)
    return []


@pytest.mark.parametrize(
    ("name", "fn", "limits", "issue"),
    [
        ("slow", _sleeps, ValidationLimits(seconds=2), "ganhead:Validator.ValidatorTimeout"),
        ("greedy", _allocates, ValidationLimits(memory_mb=256), "ganhead:Validator.ResourceLimit"),
        ("crash", _segfaults, ValidationLimits(), "ganhead:Validator.ValidatorCrashed"),
    ],
)
def test_a_hung_greedy_or_crashing_check_fails_only_its_asset(tmp_path, name, fn, limits, issue):
    bad = tmp_path / f"{name}.glb"
    good = tmp_path / "good.glb"
    bad.write_bytes(glb_bytes())
    good.write_bytes(glb_bytes())
    report = validate_paths([bad, good], registry=_registry_with(fn), limits=limits)
    assert _ids(report, bad) == {issue}
    assert report.assets[1].passed and [r.rule for r in report.assets[1].results] == ["test:Hostile"]


# --- GLB -----------------------------------------------------------------------------------

_ASSET = {"version": "2.0"}


@pytest.mark.parametrize(
    ("name", "data", "issue"),
    [
        ("buffers_of_strings", _glb_with({"asset": _ASSET, "buffers": ["x"]}), "ganhead:GlbStructure.BadJson"),
        ("huge_length", _glb_with({"asset": _ASSET, "buffers": [{"byteLength": "huge"}]}),
         "ganhead:GlbStructure.BadJson"),
        ("1e400", _glb_raw_json(b'{"asset": {"version": "2.0"}, "scene": 1e400}'), "ganhead:GlbStructure.BadJson"),
        ("deep", _glb_raw_json(b'{"asset": {"version": "2.0"}, "extras": ' + b"[" * 100000 + b"]" * 100000 + b"}"),
         "ganhead:GlbStructure.BadJson"),
        ("skin_without_mesh", _glb_with({"asset": _ASSET, "nodes": [{}], "skins": [{"joints": [0]}]}),
         "ganhead:GlbSkinnedMesh.NoMesh"),
        ("claimed_count", _glb_with({"asset": _ASSET, "accessors": [{"componentType": 5126, "type": "VEC3",
                                     "count": 30_000_000}]}), "ganhead:GlbAccessors.OutOfBounds"),
    ],
)  # fmt: skip
def test_malformed_glb_json_is_an_issue_not_a_traceback(tmp_path, name, data, issue):
    path = tmp_path / f"{name}.glb"
    path.write_bytes(data)
    report = validate_paths([path], limits=ValidationLimits(memory_mb=512))
    assert issue in _ids(report, path)
    assert not any("Crashed" in i for i in _ids(report, path))


def test_the_cli_reports_every_asset_of_a_hostile_batch_in_json_and_junit(tmp_path, clean_exports, cli_main):
    deep = tmp_path / "deep.usda"
    deep.write_text("#usda 1.0\n(\ncustomLayerData = {\n" + "dictionary a = {\n" * 100_000 + "}\n" * 100_000 + "}\n)\n")
    broken = tmp_path / "broken.glb"
    broken.write_bytes(_glb_with({"asset": _ASSET, "buffers": ["x"]}))
    good = clean_exports["glb"]
    out_json, out_xml = tmp_path / "v.json", tmp_path / "v.xml"
    args = ["validate", str(deep), str(broken), str(good), "--json", str(out_json), "--junit", str(out_xml)]
    assert cli_main(args) == 1
    doc = json.loads(out_json.read_text())
    assert [a["path"] for a in doc["assets"]] == [str(deep), str(broken), str(good)]
    assert [a["passed"] for a in doc["assets"]] == [False, False, True]
    suites = ET.parse(out_xml).getroot()
    names = {s.get("name") for s in suites.iter("testsuite")}
    assert {str(deep), str(broken), str(good)} <= names


def test_a_usdz_whose_layer_points_outside_the_package_is_not_composed(tmp_path):
    from pxr import Sdf

    secret = tmp_path / "secret.usda"
    secret.write_text('#usda 1.0\ndef "Leak" {}\n')
    inner = tmp_path / "a.usda"
    inner.write_text(f'#usda 1.0\n(\n    defaultPrim = "toy"\n    subLayers = [\n        @{secret}@\n    ]\n)\n')
    package = tmp_path / "pkg" / "a.usdz"
    package.parent.mkdir()
    writer = Sdf.ZipFileWriter.CreateNew(str(package))
    writer.AddFile(str(inner), "a.usda")
    writer.Save()
    ids = _ids(validate_paths([package], pxr_checks=False), package)
    assert "ganhead:ReferencedFiles.OutsideAssetFolder" in ids and "ganhead:StageOpens.CannotOpen" in ids


def test_a_fifo_named_as_an_asset_is_one_line_and_exit_2(tmp_path, cli_main, capsys):
    fifo = tmp_path / "pipe.usda"
    os.mkfifo(fifo)
    assert cli_main(["validate", str(fifo)]) == 2
    err = capsys.readouterr().err
    assert "not a regular file" in err and "Traceback" not in err


def test_a_few_kilobytes_of_nested_references_are_refused_without_composing(tmp_path, clean_exports):
    levels = 22  # each level references the next twice: 2**22 prims once composed
    text = '#usda 1.0\n(\n    defaultPrim = "L0"\n)\n'
    for i in range(levels):
        body = "".join(
            f'    def Xform "{c}" (\n        prepend references = </L{i + 1}>\n    )\n    {{\n    }}\n' for c in "ab"
        )
        text += f'def Xform "L{i}"\n{{\n{body if i + 1 < levels else ""}}}\n'
    path = tmp_path / "nest.usda"
    path.write_text(text)
    assert path.stat().st_size < 5000
    report = validate_paths([path, clean_exports["glb"]], pxr_checks=False, limits=ValidationLimits(seconds=60))
    ids = _ids(report, path)
    assert "ganhead:ReferencedFiles.ReferenceExplosion" in ids and "ganhead:Validator.ValidatorTimeout" not in ids
    assert report.assets[1].passed
