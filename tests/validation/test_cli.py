"""``ganhead validate``: exit codes 0/1/2, JUnit XML that parses with one testcase per asset x rule,
JSON that carries the issues, and one clear line for bad usage."""

from __future__ import annotations

import json
import shutil
import xml.etree.ElementTree as ET
from pathlib import Path

import pytest
from pxr import Usd, UsdGeom

from pipeline.validation import RuleRegistry


@pytest.fixture
def assets(clean_exports: dict[str, Path], tmp_path: Path) -> Path:
    """A folder with a clean USD crate and a clean GLB (plus their textures)."""
    folder = tmp_path / "assets"
    shutil.copytree(clean_exports["usdc"].parent, folder / "usdc")
    shutil.copytree(clean_exports["glb"].parent, folder / "glb")
    return folder


def _break_subdivision(path: Path) -> None:
    stage = Usd.Stage.Open(str(path))
    vset = stage.GetDefaultPrim().GetVariantSets().GetVariantSet("LOD")
    vset.SetVariantSelection("lod1")
    with vset.GetVariantEditContext():
        UsdGeom.Mesh(stage.GetPrimAtPath("/toy/Geom/Head")).GetSubdivisionSchemeAttr().Set("catmullClark")
    vset.SetVariantSelection("lod0")
    stage.Save()


def _rule_count(fmt: str) -> int:
    from pipeline.validation.registry import AppliesTo
    from pipeline.validation.usd_validators import pxr_validators

    rules = RuleRegistry(entry_points=False).rules()
    if fmt == "glb":
        return sum(r.applies_to is AppliesTo.GLB_FILE for r in rules)
    return sum(r.applies_to is not AppliesTo.GLB_FILE for r in rules) + len(pxr_validators(False))


def test_clean_assets_exit_0_and_junit_has_one_testcase_per_asset_and_rule(cli_main, assets: Path, tmp_path: Path):
    junit, report = tmp_path / "junit.xml", tmp_path / "report.json"
    assert cli_main(["validate", str(assets), "--junit", str(junit), "--json", str(report)]) == 0
    root = ET.parse(junit).getroot()
    assert root.tag == "testsuites"
    suites = root.findall("testsuite")
    assert sorted(Path(s.get("name")).suffix for s in suites) == [".glb", ".usdc"]
    for suite in suites:
        cases = suite.findall("testcase")
        fmt = "glb" if suite.get("name").endswith(".glb") else "usd"
        assert len(cases) == _rule_count(fmt) == int(suite.get("tests"))
        assert len({c.get("name") for c in cases}) == len(cases)  # one per rule
        assert {c.get("classname") for c in cases} == {cases[0].get("classname")}  # one per asset
        assert "." not in cases[0].get("classname").removeprefix("ganhead.validate.")
        assert all(c.find("failure") is None and c.find("skipped") is None for c in cases)
    assert int(root.get("tests")) == sum(int(s.get("tests")) for s in suites)
    assert root.get("failures") == "0"
    data = json.loads(report.read_text())
    assert data["passed"] is True and data["issues"] == [] and data["summary"]["assets"] == 2


def test_a_broken_asset_exits_1_and_both_reports_name_the_issue(cli_main, assets: Path, tmp_path: Path, capsys):
    broken = assets / "usdc" / "toy.usdc"
    _break_subdivision(broken)
    junit, report = tmp_path / "junit.xml", tmp_path / "report.json"
    assert cli_main(["validate", str(assets), "--junit", str(junit), "--json", str(report)]) == 1
    err = capsys.readouterr().err
    assert "ganhead:SubdivisionNone.NotNone" in err and "validation failed: 1 of 2" in err

    suites = {s.get("name"): s for s in ET.parse(junit).getroot().findall("testsuite")}
    usd_suite = suites[str(broken)]
    assert usd_suite.get("failures") == "1"
    failed = [c for c in usd_suite.findall("testcase") if c.find("failure") is not None]
    assert [c.get("name") for c in failed] == ["ganhead:SubdivisionNone"]
    failure = failed[0].find("failure")
    assert failure.get("type") == "ganhead:SubdivisionNone.NotNone"
    assert "catmullClark" in failure.get("message") and "/toy{LOD=lod1}Geom/Head" in failure.text
    assert suites[str(assets / "glb" / "toy.glb")].get("failures") == "0"

    data = json.loads(report.read_text())
    assert data["passed"] is False
    assert data["issues"] == [
        {
            "identifier": "ganhead:SubdivisionNone.NotNone",
            "severity": "error",
            "file": str(broken),
            "prim_path": "/toy{LOD=lod1}Geom/Head",
            "message": "subdivisionScheme is catmullClark, expected none",
        }
    ]
    (usd,) = [a for a in data["assets"] if a["format"] == "usd"]
    statuses = {r["name"]: r["status"] for r in usd["rules"]}
    assert statuses["ganhead:SubdivisionNone"] == "failed"
    assert sum(s == "failed" for s in statuses.values()) == 1


@pytest.mark.parametrize(
    ("args", "expected"),
    [
        (["does/not/exist.usdc"], "does/not/exist.usdc: no such file or directory"),
        (["{assets}", "--suite", "nonsense"], "--suite: unknown keyword(s) nonsense"),
        (["{assets}", "--budget", "lod0=lots"], "--budget: 'lod0=lots': expected LOD=N"),
        (["{assets}", "--budget", "high=300"], "--budget: 'high=300': expected LOD=N"),
        (["{assets}", "--junit", "no/such/folder/j.xml"], "--junit no/such/folder/j.xml: folder no/such/folder"),
        (["{readme}"], "not an asset file; expected one of .usd, .usda, .usdc, .usdz, .glb"),
        (["{empty}"], "no .usd/.usda/.usdc/.usdz/.glb files in this directory"),
    ],
)
def test_bad_usage_exits_2_with_one_line(cli_main, assets: Path, tmp_path: Path, capsys, args, expected):
    (tmp_path / "empty").mkdir()
    (tmp_path / "README.md").write_text("not an asset")
    fill = {"assets": str(assets), "readme": str(tmp_path / "README.md"), "empty": str(tmp_path / "empty")}
    assert cli_main(["validate", *(a.format(**fill) for a in args)]) == 2
    err = capsys.readouterr().err.strip().splitlines()
    assert len(err) == 1 and err[0].startswith("error: ") and expected in err[0]


def test_missing_path_argument_is_a_usage_error(cli_main) -> None:
    assert cli_main(["validate"]) == 2


def test_budget_option_overrides_and_fails(cli_main, assets: Path, tmp_path: Path) -> None:
    report = tmp_path / "r.json"
    assert cli_main(["validate", str(assets / "usdc"), "--budget", "lod0=10,lod1=1000", "--json", str(report)]) == 1
    issues = json.loads(report.read_text())["issues"]
    assert [(i["identifier"], i["prim_path"]) for i in issues] == [
        ("ganhead:TriangleBudget.OverBudget", "/toy{LOD=lod0}")
    ]
    assert cli_main(["validate", str(assets / "usdc"), "--budget", "lod0=100000"]) == 0


def test_suite_selects_rules_by_keyword(cli_main, assets: Path, tmp_path: Path) -> None:
    report = tmp_path / "r.json"
    assert cli_main(["validate", str(assets), "--suite", "gltf", "--json", str(report)]) == 0
    data = json.loads(report.read_text())
    assert data["suite"] == ["gltf"]
    registry = RuleRegistry(entry_points=False)
    for asset in data["assets"]:
        names = [r["name"] for r in asset["rules"]]
        assert names and all("gltf" in registry.get(n).keywords for n in names)


def test_hidden_folders_are_not_searched(cli_main, assets: Path, tmp_path: Path) -> None:
    hidden = assets / ".cache" / "x.usda"
    hidden.parent.mkdir()
    hidden.write_text("#usda 1.0\n(\n")  # would not even open
    report = tmp_path / "r.json"
    assert cli_main(["validate", str(assets), "--json", str(report)]) == 0
    assert len(json.loads(report.read_text())["assets"]) == 2
