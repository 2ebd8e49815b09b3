"""``ganhead bench``: measure speed and memory on this machine (JSON + a table)."""

from __future__ import annotations

from pathlib import Path

import typer
from rich.table import Table

from pipeline.cli._common import console

app = typer.Typer(help="Measure speed and memory on this machine.", invoke_without_command=True)


def _flatten(metrics: dict, prefix: str = "") -> list[tuple[str, object]]:
    """Nested bench results as ``("a.b.c", value)`` rows."""
    rows: list[tuple[str, object]] = []
    for key, value in metrics.items():
        if isinstance(value, dict):
            rows.extend(_flatten(value, f"{prefix}{key}."))
        else:
            rows.append((f"{prefix}{key}", value))
    return rows


@app.callback()
def bench(
    out: Path = typer.Option(Path("bench.json"), "--out", help="Where to write the JSON report."),
    only: list[str] = typer.Option([], "--only", help="Run only these benches (repeatable)."),
    markdown: Path | None = typer.Option(
        None, "--markdown", help="Also write the README's speed table (network, run, fit) to this file."
    ),
) -> None:
    """Run the benchmarks and write a JSON report plus a table on the terminal."""
    from pipeline.atomic import atomic_write_text
    from pipeline.benchmarks import run_benches, speed_markdown, write_json

    report = run_benches(only or None, progress=lambda name: console.print(f"[dim]bench {name} ...[/]"))
    write_json(report, out)
    if markdown is not None:
        atomic_write_text(markdown, speed_markdown(report))
        console.print(f"wrote {markdown}")
    table = Table(title=f"ganhead bench ({report['machine']['cores']} cores, {report['machine']['cpu']})")
    table.add_column("bench")
    table.add_column("metric")
    table.add_column("value", justify="right")
    for name, metrics in report["results"].items():
        for key, value in _flatten(metrics):
            table.add_row(name, key, str(value))
            name = ""
    console.print(table)
    console.print(f"wrote {out}")
