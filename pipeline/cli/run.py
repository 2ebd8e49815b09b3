"""``ganhead run [CONFIG] [--out DIR] [--count N] [--seed S] [--workers K] [--executor local|ray] [--only IDS]
[--force]``: the batch job.

Register with ``app.add_typer(run.app)`` (no name: the command itself is ``run``).
Exit 0 when every avatar is built and valid, 1 when any avatar failed (the batch goes on past
it; the manifest records why), 2 on a bad config or bad usage.
"""

from __future__ import annotations

import re
from collections.abc import Mapping
from enum import StrEnum
from pathlib import Path
from typing import TYPE_CHECKING, Any, get_args

import typer

from pipeline.cli._common import console
from pipeline.config import ExecutorSettings, config_help
from pipeline.errors import UserError, WorkFailed

if TYPE_CHECKING:
    from pipeline.config import Config
    from pipeline.runner.batch import BatchResult
    from pipeline.runner.registry import StageRegistry

app = typer.Typer(add_completion=False)

DEFAULT_CONFIG = Path("config.yaml")
DEFAULT_OUT = Path("out/run")
_OPTION_OF_KEY = {
    "batch.count": "--count",
    "batch.seed": "--seed",
    "batch.only": "--only",
    "executor.workers": "--workers",
    "executor.kind": "--executor",
}

_HELP = """Build the batch job of CONFIG (default: ./config.yaml): for every avatar run the stage
graph (source -> export -> validate -> preview; see `ganhead stages list`), deliver
OUT/<id>/<id>.usdc, .glb, textures and a thumbnail, OUT/contact_sheet.png and OUT/manifest.json.
Stage results are cached in OUT/.cache by content: a rerun with nothing changed does no work, a
changed setting reruns only the stages after it, and a killed run resumes where it stopped.
Exit 0 when every avatar passed, 1 when any failed (the others are still built), 2 on bad usage."""


# the choices of --executor are those of executor.kind
ExecutorKind = StrEnum(
    "ExecutorKind", {kind: kind for kind in get_args(ExecutorSettings.model_fields["kind"].annotation)}
)


def make_registry() -> StageRegistry:
    """The stages ``ganhead run`` uses: built-ins plus the ``ganhead.stages`` entry points."""
    from pipeline.runner.registry import StageRegistry

    return StageRegistry()


def parse_ids(values: list[str]) -> list[str]:
    """``--only a,b --only c`` → ``["a", "b", "c"]`` (order kept, duplicates dropped)."""
    ids: list[str] = []
    for value in values:
        for part in value.split(","):
            part = part.strip()
            if part and part not in ids:
                ids.append(part)
    return ids


def apply_options(config: Config, options: Mapping[str, Any]) -> Config:
    """``config`` with command-line values (``section.key`` → value; None: not given) applied.

    Raises:
        UserError: a value the config rejects; the message names the option.
    """
    from pipeline.config import config_from_dict

    given = {k: v for k, v in options.items() if v is not None}
    if not given:
        return config
    data = config.model_dump(mode="json", by_alias=True)
    for dotted, value in given.items():
        section, key = dotted.split(".")
        data[section][key] = value
    try:
        return config_from_dict(data, "command line")
    except UserError as err:
        match = re.match(r"command line: ([a-z_]+\.[a-z_]+)(\S*): (.*)$", err.message)
        if match and match.group(1) in _OPTION_OF_KEY:
            raise UserError(f"{_OPTION_OF_KEY[match.group(1)]}: {match.group(3)}") from err
        raise


class _Bars:
    """Rich progress bars: all avatars (with ETA) and one bar per stage."""

    def __init__(self) -> None:
        from rich.progress import (
            BarColumn,
            MofNCompleteColumn,
            Progress,
            TextColumn,
            TimeElapsedColumn,
            TimeRemainingColumn,
        )

        self.progress = Progress(
            TextColumn("{task.description:<28}"),
            BarColumn(),
            MofNCompleteColumn(),
            TextColumn("elapsed"),
            TimeElapsedColumn(),
            TextColumn("eta"),
            TimeRemainingColumn(),
            console=console,
            transient=False,
        )
        self.tasks: dict[str, Any] = {}
        self.cached: dict[str, int] = {}
        self.failed = 0

    def start(self, total: int, stages: list[str]) -> None:
        self.progress.start()
        self.tasks["*"] = self.progress.add_task("avatars", total=total)
        for name in stages:
            self.tasks[name] = self.progress.add_task(f"  {name}", total=total)
            self.cached[name] = 0

    def avatar_done(self, entry: Mapping[str, Any]) -> None:
        if entry["status"] == "failed":
            self.failed += 1
        label = "avatars" + (f" ({self.failed} failed)" if self.failed else "")
        self.progress.update(self.tasks["*"], advance=1, description=label)
        for name, info in entry["stages"].items():
            if name not in self.tasks:
                continue
            self.cached[name] += bool(info["cached"])
            suffix = f" ({self.cached[name]} cached)" if self.cached[name] else ""
            self.progress.update(self.tasks[name], advance=1, description=f"  {name}{suffix}")

    def stop(self) -> None:
        self.progress.stop()


def run_with_progress(config: Config, out: Path, *, force: bool, source: str) -> None:
    """Run a batch job with progress bars and the summary table (`ganhead run`, `ganhead build`).

    Raises:
        WorkFailed: an avatar failed (exit 1; the others are built and the manifest says why).
    """
    from pipeline.runner.batch import run_batch

    bars = _Bars()
    try:
        result = run_batch(config, out, registry=make_registry(), force=force, progress=bars, source=source)
    finally:
        bars.stop()
    _summary(result)
    if result.failed:
        raise WorkFailed(f"{len(result.failed)} of {len(result.avatars)} avatars failed (see {out / 'manifest.json'})")


def _summary(result: BatchResult) -> None:
    from rich.table import Table

    table = Table(title=f"ganhead run: {result.out}")
    for col in ("stage", "ran", "cached", "failed", "mean s"):
        table.add_column(col, justify="left" if col == "stage" else "right")
    for name in result.graph.names:
        infos = [(a, a["stages"][name]) for a in result.avatars if name in a["stages"]]
        ran = [i for _, i in infos if i["ran"]]
        failed = sum(a["failed_stage"] == name for a, _ in infos)
        mean = sum(i["seconds"] for i in ran) / len(ran) if ran else 0.0
        table.add_row(name, str(len(ran)), str(sum(i["cached"] for _, i in infos)), str(failed), f"{mean:.2f}")
    console.print(table)
    for entry in [a for a in result.avatars if a["status"] == "failed"][:20]:
        console.print(f"failed {entry['id']}: {entry['error']}", markup=False, highlight=False, soft_wrap=True)
    for entry in result.avatars:  # cache entries whose bytes changed on disk, workers or nodes lost
        for line in [*entry.get("cache_repairs", []), *entry.get("attempts", [])][:5]:
            console.print(f"warning: {entry['id']}: {line}", markup=False, highlight=False, soft_wrap=True)
    summary = result.manifest["summary"]
    if summary["stage_runs"] == 0 and all(a["stages"] for a in result.avatars):
        total = summary["ok"] + summary["failed"] + summary["pending"]
        console.print(
            f"nothing to do: all {summary['stage_cached']} stage results of the {total} avatars came from the cache"
        )
    console.print(
        f"{summary['ok']} ok, {summary['failed']} failed, {summary['pending']} not built; "
        f"{summary['stage_runs']} stage runs, {summary['stage_cached']} from cache, {result.seconds:.1f} s; "
        f"wrote {result.out / 'manifest.json'}",
        markup=False,
        highlight=False,
    )
    delivery = result.manifest.get("delivery") or {}
    shown = [delivery.get(k) for k in ("csv", "crowd", "review") if delivery.get(k)]
    if shown:
        console.print(f"crowd files: {', '.join(str(result.out / f) for f in shown)}", markup=False, highlight=False)
    for line in delivery.get("problems", []):
        console.print(f"warning: {line}", markup=False, highlight=False, soft_wrap=True)


@app.command("run", help=_HELP, short_help="Run the batch job of a config: a crowd of validated avatar assets.")
def run(
    config_path: Path | None = typer.Argument(
        None, help="Batch job (YAML); default: ./config.yaml if present, else the built-in defaults.", metavar="CONFIG"
    ),
    out: Path = typer.Option(DEFAULT_OUT, "--out", help="Output folder (manifest, one folder per avatar, cache)."),
    count: int | None = typer.Option(None, "--count", min=1, help=config_help("batch.count")),
    seed: int | None = typer.Option(None, "--seed", min=0, help=config_help("batch.seed")),
    workers: int | None = typer.Option(None, "--workers", min=1, help=config_help("executor.workers")),
    executor: ExecutorKind | None = typer.Option(None, "--executor", help=config_help("executor.kind")),
    only: list[str] = typer.Option(
        [], "--only", help="Build only these avatar ids (comma-separated or repeated); the others keep their results."
    ),
    force: bool = typer.Option(
        False, "--force", help="Rebuild every stage of the selected avatars, ignoring the cache."
    ),
) -> None:
    from pipeline.config import Config, load_config

    if config_path is None and DEFAULT_CONFIG.is_file():
        config_path = DEFAULT_CONFIG
    config = load_config(config_path) if config_path is not None else Config()
    config = apply_options(
        config,
        {
            "batch.count": count,
            "batch.seed": seed,
            "batch.only": parse_ids(only) or None,
            "executor.workers": workers,
            "executor.kind": executor.value if executor is not None else None,
        },
    )
    source = str(config_path) if config_path is not None else "built-in defaults (no ./config.yaml)"
    run_with_progress(config, out, force=force, source=source)
