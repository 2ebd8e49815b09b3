"""Write a validation `Report` as JSON or as JUnit XML (one testcase per asset x rule).

The JUnit flavour is the common Jenkins/Ant one that GitLab, GitHub test-report actions and
Jenkins read: ``<testsuites>`` → one ``<testsuite>`` per asset → one ``<testcase>`` per rule,
with ``<failure>`` carrying every error of that rule, ``<skipped>`` when the rule could not
run, and warnings in ``<system-out>``. Both writers are atomic (temporary file + ``os.replace``).
"""

from __future__ import annotations

import json
import re
import xml.etree.ElementTree as ET
from pathlib import Path
from typing import Any

from pipeline.atomic import atomic_write_text
from pipeline.errors import UserError
from pipeline.validation.issue import Severity
from pipeline.validation.runner import AssetReport, Report, RuleResult

JSON_FORMAT_VERSION = 1
_XML_INVALID = re.compile("[\x00-\x08\x0b\x0c\x0e-\x1f\ufffe\uffff]")


def _write_atomic(path: Path, text: str, what: str) -> Path:
    path = Path(path)
    folder = path.parent if str(path.parent) else Path(".")
    if not folder.is_dir():
        raise UserError(f"{what} {path}: folder {folder} does not exist")
    return atomic_write_text(path, text)


def _rule_dict(result: RuleResult) -> dict[str, Any]:
    return {
        "name": result.rule,
        "status": result.status,
        "seconds": round(result.seconds, 6),
        "skipped": result.skipped,
        "issues": [i.to_dict() for i in result.issues],
    }


def report_dict(report: Report) -> dict[str, Any]:
    """The JSON document: summary, every asset with its rule results, and a flat issue list."""
    issues = report.issues
    return {
        "tool": "ganhead validate",
        "format_version": JSON_FORMAT_VERSION,
        "passed": report.passed,
        "suite": sorted(report.suite) if report.suite is not None else None,
        "summary": {
            "assets": len(report.assets),
            "failed_assets": sum(not a.passed for a in report.assets),
            "errors": sum(i.severity is Severity.ERROR for i in issues),
            "warnings": sum(i.severity is Severity.WARNING for i in issues),
        },
        "assets": [
            {
                "path": a.path,
                "format": a.format,
                "passed": a.passed,
                "seconds": round(a.seconds, 6),
                "rules": [_rule_dict(r) for r in a.results],
            }
            for a in report.assets
        ],
        "issues": [i.to_dict() for i in issues],
    }


def write_json(report: Report, path: Path) -> Path:
    """Write `report_dict` to ``path`` as indented UTF-8 JSON."""
    return _write_atomic(path, json.dumps(report_dict(report), indent=2) + "\n", "--json")


def _clean(text: str) -> str:
    return _XML_INVALID.sub("?", text)


def _classname(asset: AssetReport) -> str:
    # CI tools split classnames at dots into package and class; keep the file in one piece.
    return "ganhead.validate." + asset.path.replace("\\", "/").replace(".", "_")


def _testcase(suite: ET.Element, asset: AssetReport, result: RuleResult) -> None:
    case = ET.SubElement(
        suite,
        "testcase",
        classname=_clean(_classname(asset)),
        name=_clean(result.rule),
        file=_clean(asset.path),
        time=f"{result.seconds:.6f}",
    )
    errors = [i for i in result.issues if i.severity is Severity.ERROR]
    others = [i for i in result.issues if i.severity is not Severity.ERROR]
    if errors:
        first = errors[0]
        more = f" (+{len(errors) - 1} more)" if len(errors) > 1 else ""
        failure = ET.SubElement(
            case, "failure", message=_clean(f"{first.identifier}: {first.message}{more}"), type=_clean(first.identifier)
        )
        failure.text = _clean("\n".join(i.one_line() for i in errors))
    elif result.skipped:
        ET.SubElement(case, "skipped", message=_clean(result.skipped))
    if others:
        out = ET.SubElement(case, "system-out")
        out.text = _clean("\n".join(i.one_line() for i in others))


def junit_tree(report: Report) -> ET.ElementTree:
    """The JUnit XML tree of ``report``."""
    tests = sum(len(a.results) for a in report.assets)
    failures = sum(r.failed for a in report.assets for r in a.results)
    skipped = sum(r.status == "skipped" for a in report.assets for r in a.results)
    root = ET.Element(
        "testsuites",
        name="ganhead validate",
        tests=str(tests),
        failures=str(failures),
        errors="0",
        skipped=str(skipped),
        time=f"{sum(a.seconds for a in report.assets):.6f}",
    )
    for asset in report.assets:
        suite = ET.SubElement(
            root,
            "testsuite",
            name=_clean(asset.path),
            tests=str(len(asset.results)),
            failures=str(sum(r.failed for r in asset.results)),
            errors="0",
            skipped=str(sum(r.status == "skipped" for r in asset.results)),
            time=f"{asset.seconds:.6f}",
        )
        props = ET.SubElement(suite, "properties")
        ET.SubElement(props, "property", name="format", value=asset.format)
        for result in asset.results:
            _testcase(suite, asset, result)
    tree = ET.ElementTree(root)
    ET.indent(tree)
    return tree


def write_junit(report: Report, path: Path) -> Path:
    """Write `junit_tree` to ``path`` (UTF-8, with an XML declaration)."""
    text = ET.tostring(junit_tree(report).getroot(), encoding="unicode", xml_declaration=False)
    return _write_atomic(path, '<?xml version="1.0" encoding="UTF-8"?>\n' + text + "\n", "--junit")
