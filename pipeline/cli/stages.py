"""``ganhead stages list``: the registered pipeline stages (built-ins and ``ganhead.stages`` plug-ins).

Register with ``app.add_typer(stages.app, name="stages")``.
"""

from __future__ import annotations

import typer

app = typer.Typer(help="Pipeline stages: what `ganhead run` can put in an avatar's graph.", no_args_is_help=True)


@app.command("list")
def list_stages() -> None:
    """Print every registered stage: name, version, inputs -> outputs, origin and what it does."""
    from pipeline.cli.run import make_registry

    registry = make_registry()
    rows = [
        (
            cls.name,
            f"v{cls.version}",
            f"{', '.join(cls.inputs) or '-'} -> {', '.join(cls.outputs)}",
            registry.origin(cls.name),
            cls.summary(),
        )
        for cls in registry
    ]
    widths = [max(len(r[i]) for r in rows) for i in range(4)]
    for row in rows:
        typer.echo("  ".join(cell.ljust(w) for cell, w in zip(row[:4], widths, strict=True)) + "  " + row[4])
