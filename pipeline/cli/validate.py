"""``ganhead validate PATH... [--junit FILE] [--json FILE] [--suite KEYWORDS] [--budget lod0=N,...]``.

Register with ``app.add_typer(validate.app)`` (no name: the command itself is ``validate``).
Exit 0 when every asset passes, 1 when any rule finds an error, 2 on bad usage.
"""

from __future__ import annotations

from pathlib import Path
from typing import TYPE_CHECKING

import typer

from pipeline.cli._common import console
from pipeline.errors import UserError, WorkFailed
from pipeline.validation.isolation import DEFAULT_MEMORY_MB, DEFAULT_SECONDS

if TYPE_CHECKING:
    from pipeline.validation.runner import Report

app = typer.Typer(add_completion=False)

_HELP = """Check exported assets (.usd/.usda/.usdc/.usdz and .glb; a directory is searched) with
ganhead's rules (skeleton, skin weights, blendshapes, NaN/Inf, textures, UVs, triangle budgets,
probe-pose skinning, split-mode weights, Tf diagnostics) plus OpenUSD's own validators, the
usdchecker equivalent (with the usdz set for .usdz). Every LOD variant is checked. Each asset is
checked in its own process under --timeout and --memory-limit: a file that hangs, crashes or
exhausts the validator fails as ganhead:Validator and the others are still reported. Exit 0 when
all pass, 1 when any error is found, 2 on bad usage. A summary table goes to stderr."""


def parse_budgets(text: str | None) -> dict[str, int]:
    """``"lod0=30000,lod1=10000"`` → ``{"lod0": 30000, "lod1": 10000}``.

    Raises:
        UserError: an entry that is not ``lodN=<positive integer>``.
    """
    if text is None:
        return {}
    budgets: dict[str, int] = {}
    for entry in text.split(","):
        entry = entry.strip()
        name, sep, value = entry.partition("=")
        name = name.strip()
        ok = sep and name.startswith("lod") and name[3:].isdigit() and value.strip().isdigit()
        if not ok or int(value) <= 0:
            raise UserError(
                f"--budget: {entry!r}: expected LOD=N with N a positive integer, e.g. --budget lod0=30000,lod1=10000"
            )
        budgets[name] = int(value)
    return budgets


def _summary(report: Report) -> None:
    from rich.table import Table

    from pipeline.validation.issue import Severity

    table = Table(title="ganhead validate", show_lines=False)
    numeric = ("rules", "failed", "skipped", "errors", "warnings")
    for col in ("asset", "format", *numeric, "status"):
        table.add_column(col, justify="right" if col in numeric else "left", overflow="fold")
    for asset in report.assets:
        issues = asset.issues
        table.add_row(
            asset.path,
            asset.format,
            str(len(asset.results)),
            str(sum(r.failed for r in asset.results)),
            str(sum(r.status == "skipped" for r in asset.results)),
            str(sum(i.severity is Severity.ERROR for i in issues)),
            str(sum(i.severity is Severity.WARNING for i in issues)),
            "[green]PASS[/green]" if asset.passed else "[red]FAIL[/red]",
        )
    console.print(table)
    errors = [i for i in report.issues if i.severity is Severity.ERROR]
    for issue in errors[:50]:
        console.print(issue.one_line(), markup=False, highlight=False, soft_wrap=True)
    if len(errors) > 50:
        console.print(f"... and {len(errors) - 50} more errors (see --json/--junit)", markup=False)


@app.command("validate", help=_HELP, short_help="Check exported USD/glTF assets (the CI gate); JUnit and JSON reports.")
def validate(
    paths: list[Path] = typer.Argument(
        ..., help="Asset files or directories to search.", show_default=False, metavar="PATH"
    ),
    junit: Path | None = typer.Option(None, "--junit", help="Write JUnit XML here: one testcase per asset x rule."),
    json_out: Path | None = typer.Option(None, "--json", help="Write the full report as JSON here."),
    suite: str | None = typer.Option(
        None,
        "--suite",
        help="Comma-separated keywords (e.g. usd,skel or gltf or blender or usdchecker); run only rules "
        "carrying one of them. Default: every rule.",
    ),
    budget: str | None = typer.Option(
        None,
        "--budget",
        help="Triangle budgets per LOD, e.g. lod0=30000,lod1=10000; override the assets' ganhead:lodFaceBudgets.",
    ),
    timeout: float = typer.Option(
        DEFAULT_SECONDS, "--timeout", help="Seconds one asset may take (it is checked in its own process).", min=0.1
    ),
    memory_limit: int = typer.Option(
        DEFAULT_MEMORY_MB, "--memory-limit", help="MiB of memory one asset's check may use.", min=64
    ),
    search_path: list[Path] = typer.Option(
        [],
        "--search-path",
        help="A folder besides each asset's own that its textures and layers may come from (repeatable).",
    ),
) -> None:
    from pipeline.validation.isolation import ValidationLimits
    from pipeline.validation.report import write_json, write_junit
    from pipeline.validation.runner import validate_paths

    budgets = parse_budgets(budget)
    for out, flag in ((junit, "--junit"), (json_out, "--json")):
        if out is not None and not out.parent.is_dir():
            raise UserError(f"{flag} {out}: folder {out.parent} does not exist")
    limits = ValidationLimits(seconds=timeout, memory_mb=memory_limit)
    for folder in search_path:
        if not folder.is_dir():
            raise UserError(f"--search-path {folder}: not a folder")
    report = validate_paths(paths, suite=suite, budgets=budgets, limits=limits, search_paths=search_path)
    if junit is not None:
        write_junit(report, junit)
    if json_out is not None:
        write_json(report, json_out)
    _summary(report)
    if not report.passed:
        failed = sum(not a.passed for a in report.assets)
        raise WorkFailed(f"validation failed: {failed} of {len(report.assets)} asset(s) have errors")
