"""``ganhead animate ASSET --flame SEQ --out FILE [--fps F]``: a SkelAnimation for an exported asset.

Register with ``app.add_typer(animate.app)`` (no name: the command itself is ``animate``).
"""

from __future__ import annotations

from pathlib import Path

import typer

from pipeline.cli._common import console
from pipeline.errors import UserError

app = typer.Typer(add_completion=False)

_HELP = (
    "Write FILE: a USD stage that REFERENCES the asset (by a relative path; nothing is copied) and adds a "
    "SkelAnimation: joint rotations from θ, blendshape weights from ψ and FLAME's pose features (_pos/_neg "
    "weights in [0, 1] for split-mode assets). Opening FILE (Blender's USD import, usdview, Omniverse) gives "
    "the whole asset playing the animation; keep FILE and ASSET together.\n\n"
    "SEQ is a FLAME sequence (.npz with pose (T,15) or FLAME-style *_pose keys, expression (T,E) and optional "
    "fps; or .json with the same keys), an ARKit-52 weight CSV as recorded by face-capture apps (Live Link "
    "Face: Timecode, BlendShapeCount, EyeBlinkLeft … TongueOut, HeadYaw/HeadPitch/HeadRoll), mapped through "
    "the asset's ARKit rig maps, or the word 'demo' (4 s: speech-like jaw, head turn, blinks, smile)."
)


@app.command(
    "animate", help=_HELP, short_help="Animate an exported asset with a FLAME sequence, ARKit CSV or the demo."
)
def animate(
    asset: Path = typer.Argument(..., help="Exported asset (.usd/.usda/.usdc/.usdz) from the USD exporter."),
    flame: str = typer.Option(..., "--flame", help="FLAME .npz/.json sequence, an ARKit .csv, or 'demo'."),
    out: Path = typer.Option(..., "--out", help="Animation file to write (.usd/.usda/.usdc)."),
    fps: float | None = typer.Option(
        None,
        "--fps",
        help="Frame rate of the written animation. Sequences with their own rate (npz/json fps, CSV "
        "timecodes) are resampled to it; for a CSV without timecodes it is the recording rate "
        "(default 60); the demo is generated at it (default 30).",
    ),
) -> None:
    from exporters.usd.animate import read_asset_rig, write_animation_file
    from pipeline.animation.arkit_csv import load_arkit_csv
    from pipeline.animation.demo import demo_sequence
    from pipeline.animation.sequence import load_sequence

    if fps is not None and not fps > 0:
        raise UserError(f"--fps: expected a positive frame rate, got {fps}")
    rig = read_asset_rig(asset)

    def maps(what: str):
        if rig.rig_maps is None:
            raise UserError(
                f"{asset}: {rig.root_path}: no ARKit rig maps "
                f"(ganhead:arkitToExpression/arkitToPose); {what} needs them"
            )
        return rig.rig_maps

    if flame == "demo":
        sequence = demo_sequence(maps("--flame demo"), fps or 30.0)
        where = "demo sequence"
    else:
        seq_path = Path(flame)
        where = str(seq_path)
        if seq_path.suffix.lower() == ".csv":
            sequence = load_arkit_csv(seq_path, maps("an ARKit CSV"), fps)
        else:
            sequence = load_sequence(seq_path)
        if fps is not None and abs(sequence.fps - fps) > 1e-9:
            sequence = sequence.resampled(fps)
    written = write_animation_file(asset, out, sequence, where)
    console.print(
        f"wrote {written}: {sequence.n_frames} frames at {sequence.fps:g} fps, referencing {asset}", soft_wrap=True
    )
