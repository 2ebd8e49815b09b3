"""``ganhead config check|schema``: validate a config, regenerate the JSON schema."""

from __future__ import annotations

from pathlib import Path

import typer

from pipeline.atomic import atomic_write_text
from pipeline.config import SCHEMA_PATH, effective_yaml, load_config, schema_text

app = typer.Typer(help="Check a config file or regenerate schemas/config.schema.json.", no_args_is_help=True)


@app.command("check")
def check(config: Path = typer.Argument(Path("config.yaml"), help="Config file to validate.")) -> None:
    """Validate CONFIG and print the effective settings (defaults filled in) as YAML."""
    settings = load_config(config)
    typer.echo(f"# {config}: valid")
    typer.echo(effective_yaml(settings), nl=False)


@app.command("schema")
def schema(
    out: Path = typer.Option(SCHEMA_PATH, "--out", help="Where to write the JSON schema."),
) -> None:
    """Regenerate the config JSON schema from pipeline/config.py (the only definition)."""
    out.parent.mkdir(parents=True, exist_ok=True)
    atomic_write_text(out, schema_text())
    typer.echo(f"wrote {out}")
