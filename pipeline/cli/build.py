"""``ganhead build --from DIR --out DIR``: sampled or fitted codes → rigged, textured USD + GLB assets.

Register with ``app.add_typer(build.app)`` (no name: the command itself is ``build``).

``--from`` is a folder of ``<id>/<id>_codes.safetensors`` (what ``ganhead sample`` / ``ganhead
fit`` write) or ``<id>/<id>_codes.npz`` files (arrays ``z_shape``, ``z_detail``, ``z_color`` and
optional ``betas`` (100), ``seed``, ``scan``), or one such file. Each avatar is built without the
batch runner (MISE extraction, LODs, rig from the learned bases, UV atlases, baked maps;
`pipeline.build.avatar`) and written as ``OUT/<id>/<id>.usdc`` (textures in ``OUT/<id>/textures``)
and ``OUT/<id>/<id>.glb`` (lod0); the baked masters in the chosen format stay in
``OUT/<id>/maps``. Without ``--checkpoint`` the embedded checkpoint is used; when there is none
the command stops with one line naming the missing file. ``--untrained-preset NAME`` (hidden;
**for tests only**) builds from freshly initialised weights instead, so the build itself can be
tested before a model is trained: the avatars are meaningless.

Exit 0 when every avatar was written, 1 when any failed (the others are still written), 2 on
bad usage or input.
"""

from __future__ import annotations

from pathlib import Path
from typing import Any

import typer

from pipeline.cli._common import console
from pipeline.errors import UserError, WorkFailed

app = typer.Typer(add_completion=False)

_HELP = """Build rigged, textured assets from sampled or fitted codes: MISE extraction of the canonical
surface, LODs, skin weights and expression/pose/ARKit blendshapes from the learned bases, UV
atlases, baked albedo and normal maps; writes OUT/<id>/<id>.usdc and .glb per avatar."""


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


def _glb_asset(asset: Any, usd_folder: Path) -> Any:
    """The asset with PNG textures for glTF: the 8-bit copies the USD export wrote, when the masters are not PNG."""
    import dataclasses

    lods = []
    for lod in asset.lods:
        textures = {}
        for role, path in lod.textures.items():
            png = usd_folder / "textures" / f"{lod.name}_{role}.png"
            textures[role] = path if Path(path).suffix.lower() == ".png" else png
        lods.append(dataclasses.replace(lod, textures=textures))
    return dataclasses.replace(asset, lods=lods)


@app.command("build", help=_HELP)
def build(
    source: Path = typer.Option(..., "--from", help="Folder of <id>/<id>_codes.{safetensors,npz}, or one such file."),
    out: Path = typer.Option(..., "--out", help="Output folder: OUT/<id>/<id>.usdc, .glb, textures/, maps/."),
    resolution: int = typer.Option(256, "--resolution", min=16, max=1024, help="Final MISE grid resolution."),
    lod_faces: str = typer.Option("30000,10000,3000,800", "--lod-faces", help="Triangle budget per LOD."),
    texture_sizes: str = typer.Option("2048,1024,512,256", "--texture-sizes", help="Texture size per LOD."),
    texture_format: str = typer.Option("png8", "--texture-format", help="Baked maps: png8, png16 or exr."),
    padding: int = typer.Option(4, "--padding", min=0, max=64, help="Chart padding and dilation, pixels."),
    checkpoint: Path | None = typer.Option(None, "--checkpoint", help="GANHead checkpoint; default: the embedded one."),
    flame_model: Path | None = typer.Option(
        None, "--flame-model", help="Head model (.pkl or .npz); default: embedded."
    ),
    glb: bool = typer.Option(True, "--glb/--no-glb", help="Also write OUT/<id>/<id>.glb (lod0)."),
    untrained_preset: str | None = typer.Option(
        None,
        "--untrained-preset",
        hidden=True,
        help="FOR TESTS ONLY: build with an untrained model of this preset (small, paper).",
    ),
    threads: int = typer.Option(0, "--threads", min=0, help="Torch CPU threads (0 = torch's default)."),
) -> None:
    import exporters.usd  # noqa: F401  (registers the USD schema before any stage exists)
    from exporters.gltf import export_glb
    from exporters.usd import export_usd
    from pipeline.build.avatar import build_avatar, build_settings, load_model, model_digest
    from pipeline.build.codes import find_codes, read_codes
    from pipeline.model.head_model import load_head_model

    if threads:
        import torch

        torch.set_num_threads(threads)
    settings = build_settings(
        resolution,
        parse_ints(lod_faces, "--lod-faces"),
        parse_ints(texture_sizes, "--texture-sizes"),
        texture_format=texture_format,
        padding=padding,
    )
    head = load_head_model(flame_model)
    model = load_model(checkpoint, untrained_preset, head)
    digest = model_digest(model)
    files = find_codes(source)
    out.mkdir(parents=True, exist_ok=True)
    failed: list[str] = []
    for path in files:
        try:
            codes = read_codes(path)
            folder = out / codes.avatar_id
            console.print(f"[bold]{codes.avatar_id}[/] ← {path}")

            def progress(stage: str, seconds: float, avatar: str = codes.avatar_id) -> None:
                console.print(f"  {avatar} {stage}: {seconds:.1f} s", markup=False, highlight=False)

            asset = build_avatar(model, codes, settings, folder, head_model=head, progress=progress, model_hash=digest)
            usd = export_usd(asset, folder / f"{codes.avatar_id}.usdc")
            written = [usd]
            if glb:
                written.append(export_glb(_glb_asset(asset, folder), folder / f"{codes.avatar_id}.glb"))
            faces = "/".join(str(n) for n in asset.metadata["lod_faces"])
            total = asset.metadata["build"]["total_seconds"]
            names = ", ".join(str(p) for p in written)
            console.print(f"  wrote {names} (faces {faces}, {total:.1f} s)", markup=False, highlight=False)
        except (UserError, WorkFailed) as err:
            failed.append(f"{path}: {err.message}")
            console.print(f"  failed: {err.message}", markup=False, highlight=False)
    if failed:
        raise WorkFailed(f"{len(failed)} of {len(files)} avatars failed; first: {failed[0]}")
