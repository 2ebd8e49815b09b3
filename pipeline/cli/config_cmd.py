"""``ganhead config check|schema``: validate a config, regenerate the JSON schema."""

from __future__ import annotations

from pathlib import Path

import typer

from pipeline.atomic import atomic_write_text
from pipeline.config import SCHEMA_PATH, config_reference, effective_yaml, load_config, schema_text

REFERENCE_PATH = Path("docs") / "config.md"  # relative to the repository root
app = typer.Typer(
    help="Check a config file, regenerate schemas/config.schema.json or docs/config.md.", no_args_is_help=True
)


@app.command("check")
def check(config: Path = typer.Argument(Path("config.yaml"), help="Config file to validate.")) -> None:
    """Validate CONFIG as `ganhead run` would (its stage graph and every stage's settings, plug-ins
    included) and print the effective settings (defaults filled in) as YAML."""
    from pipeline.runner.graph import plan
    from pipeline.runner.registry import StageRegistry

    settings = load_config(config)
    plan(settings, StageRegistry(), str(config))
    typer.echo(f"# {config}: valid")
    typer.echo(effective_yaml(settings), nl=False)


@app.command("schema")
def schema(
    out: Path = typer.Option(SCHEMA_PATH, "--out", help="Where to write the JSON schema."),
) -> None:
    """Regenerate the config JSON schema from the stages' Settings and the runner's sections
    (``stages.settings`` lists every registered stage, plug-ins included)."""
    from pipeline.runner.registry import StageRegistry

    out.parent.mkdir(parents=True, exist_ok=True)
    atomic_write_text(out, schema_text(list(StageRegistry())))
    typer.echo(f"wrote {out}")


@app.command("docs")
def docs(
    out: Path = typer.Option(REFERENCE_PATH, "--out", help="Where to write the reference (Markdown)."),
) -> None:
    """Regenerate the config reference: every key with its type, default and description."""
    out.parent.mkdir(parents=True, exist_ok=True)
    atomic_write_text(out, config_reference())
    typer.echo(f"wrote {out}")
