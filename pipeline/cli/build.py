"""``ganhead build [CONFIG] --from PATH --out DIR``: sampled or fitted codes → the delivered assets of ``ganhead run``.

Register with ``app.add_typer(build.app)`` (no name: the command itself is ``build``).

``--from`` is a codes file or a folder of ``<id>/<id>_codes.safetensors`` (what ``ganhead sample``
/ ``ganhead fit`` write) or ``<id>/<id>_codes.npz`` files (arrays ``z_shape``, ``z_detail``,
``z_color`` and optional ``betas`` (100); `pipeline.build.codes`). The command is ``ganhead run``
with ``source.mode: codes``: every file becomes an avatar of the same stage graph (extract → lod
→ unwrap → bake → rig → export → validate → preview, cached in ``OUT/.cache``) and is delivered
as ``OUT/<id>/<id>.usdc``, ``.glb``, textures and a thumbnail, with ``OUT/manifest.json``. The
other settings come from CONFIG (default ``./config.yaml``, else the built-in defaults) and the
options below. Without ``--checkpoint`` the embedded checkpoint is used.

Exit 0 when every avatar was built and valid, 1 when any failed (the others are still built), 2 on
bad usage or input.
"""

from __future__ import annotations

from pathlib import Path
from typing import Any

import typer

from pipeline.config import config_help
from pipeline.errors import UserError

app = typer.Typer(add_completion=False)

_HELP = """Build the assets of sampled or fitted codes files (what `ganhead sample` and `ganhead fit`
write): `ganhead run` with source.mode codes, so each file goes through the same stages (MISE
extraction, LODs, UV atlases, baked maps, rig from the learned bases, export, validation) and is
delivered as OUT/<id>/<id>.usdc and .glb with OUT/manifest.json."""


def parse_ints(text: str, option: str) -> list[int]:
    """``"30000,10000"`` → ``[30000, 10000]``.

    Raises:
        UserError: an entry that is not a positive integer.
    """
    values = []
    for entry in text.split(","):
        entry = entry.strip()
        if not entry.isdigit() or int(entry) <= 0:
            raise UserError(
                f"{option}: {entry!r}: expected comma-separated positive integers, e.g. {option} 30000,10000"
            )
        values.append(int(entry))
    return values


@app.command("build", help=_HELP)
def build(
    config_path: Path | None = typer.Argument(None, help="Config YAML (default: ./config.yaml, else defaults)."),
    source: Path = typer.Option(..., "--from", help="A codes file, or a folder of <id>/<id>_codes.{safetensors,npz}."),
    out: Path = typer.Option(..., "--out", help="Output folder: OUT/<id>/<id>.usdc, .glb, manifest.json."),
    resolution: int | None = typer.Option(None, "--resolution", help=config_help("extract.resolution")),
    lod_faces: str | None = typer.Option(
        None, "--lod-faces", help=config_help("lod.faces") + " Comma-separated, e.g. 30000,10000."
    ),
    texture_sizes: str | None = typer.Option(
        None, "--texture-sizes", help=config_help("bake.texture_sizes") + " Comma-separated, e.g. 2048,1024."
    ),
    texture_format: str | None = typer.Option(None, "--texture-format", help=config_help("bake.format")),
    padding: int | None = typer.Option(None, "--padding", help=config_help("bake.padding")),
    checkpoint: Path | None = typer.Option(None, "--checkpoint", help="GANHead checkpoint; default: the embedded one."),
    flame_model: Path | None = typer.Option(
        None, "--flame-model", help="Head model (.pkl or .npz); default: embedded."
    ),
    glb: bool | None = typer.Option(None, "--glb/--no-glb", help=config_help("export.gltf")),
    workers: int | None = typer.Option(None, "--workers", help=config_help("executor.workers")),
    force: bool = typer.Option(False, "--force", help="Rebuild every stage, ignoring the cache."),
) -> None:
    from pipeline.cli.run import DEFAULT_CONFIG, apply_options, run_with_progress
    from pipeline.config import Config, load_config

    if config_path is None and DEFAULT_CONFIG.is_file():
        config_path = DEFAULT_CONFIG
    config = load_config(config_path) if config_path is not None else Config()
    options: dict[str, Any] = {
        "source.mode": "codes",
        "source.codes": [str(source)],
        "extract.resolution": resolution,
        "lod.faces": None if lod_faces is None else parse_ints(lod_faces, "--lod-faces"),
        "bake.texture_sizes": None if texture_sizes is None else parse_ints(texture_sizes, "--texture-sizes"),
        "bake.format": texture_format,
        "bake.padding": padding,
        "model.checkpoint": None if checkpoint is None else str(checkpoint),
        "model.head_model": None if flame_model is None else str(flame_model),
        "export.gltf": glb,
        "executor.workers": workers,
    }
    if resolution is not None:
        options["extract.mise_start"] = min(config.extract.mise_start, resolution)
    config = apply_options(config, options)
    run_with_progress(config, out, force=force, source=f"ganhead build --from {source}")
