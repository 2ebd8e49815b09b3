"""``ganhead sample`` and ``ganhead fit``: new avatars from a trained GANHead, or avatars fitted to scans.

Register with ``app.add_typer(sample.app)`` (no name: the commands are ``sample`` and ``fit``).

- ``ganhead sample --count N --seed S --out DIR [--checkpoint PATH] [--truncation T]
  [--interpolate A B --steps K]`` writes each avatar's canonical mesh with vertex colours as
  ``DIR/<id>/<id>.ply`` (metres, the head model's frame, neutral shape), its codes as
  ``DIR/<id>/<id>_codes.safetensors`` and ``DIR/samples.json``.
- ``ganhead fit SCAN... --out DIR [--checkpoint PATH]`` fits codes (and β, θ, ψ) to each scan and
  writes ``DIR/<id>/<id>.ply`` (canonical pose, the scan's own β), ``<id>_codes.safetensors`` and
  ``<id>_fit.json`` with the losses before and after. SCAN is a prepared ``<id>.npz`` (``ganhead
  data prepare``), a scan folder ``<id>/`` or its mesh file, next to ``<id>_flame.npz``.

Without ``--checkpoint`` the embedded checkpoint is used; when there is none, the command stops
with one line naming the missing file and how to train one. Exit 1 when a scan could not be
fitted (the others are still written), 2 on bad usage or input.
"""

from __future__ import annotations

import json
from pathlib import Path
from typing import Any

import typer

from pipeline.atomic import atomic_write_text
from pipeline.build.codes import write_codes
from pipeline.cli._common import console
from pipeline.config import config_default, config_help
from pipeline.errors import UserError, WorkFailed

app = typer.Typer(add_completion=False)

FLAME_MODEL_HELP = "Head model (.pkl FLAME or .npz); default: $FLAME_MODEL_PATH, then the embedded one."
CHECKPOINT_HELP = "GANHead checkpoint (.safetensors); default: the embedded one."
MESH_SUFFIXES = (".obj", ".ply", ".glb", ".gltf")


def _load(checkpoint: Path | None, flame_model: Path | None) -> tuple[Any, Any, Any, Path]:
    """(checkpoint, model, head model, checkpoint path); the checkpoint is resolved first."""
    from pipeline.model.checkpoint import load_checkpoint, model_from_checkpoint, resolve_checkpoint
    from pipeline.model.head_model import load_head_model

    path = resolve_checkpoint(checkpoint)
    ckpt = load_checkpoint(path)
    head = load_head_model(flame_model)
    return ckpt, model_from_checkpoint(ckpt, head), head, path


def _write_json(path: Path, data: dict[str, Any]) -> None:
    atomic_write_text(path, json.dumps(data, indent=2, sort_keys=True) + "\n")


JAW_OPEN = 0.35  # radians added to the canonical jaw for the sheet's second view


def _tiles(model: Any, mesh: Any, size: int) -> list[Any]:
    """Two renders of a quick mesh: the canonical pose and the jaw opened by `JAW_OPEN` (metres)."""
    import torch

    from pipeline.model.flame import canonical_pose
    from pipeline.render.camera import frame_head
    from pipeline.render.raster import render_mesh

    verts = torch.from_numpy(mesh.vertices)[None]
    pose = canonical_pose(1)
    pose[0, 6] += JAW_OPEN
    with torch.no_grad():
        subject = model.subject(torch.zeros(1, 100), None, pose)
        opened = model.deformer.deform(verts, subject)[0].numpy()
    tiles = []
    canonical_m = model.frame.to_metres(mesh.vertices)
    camera = frame_head(canonical_m, yaw_deg=25.0)
    for points in (canonical_m, model.frame.to_metres(opened)):
        tiles.append(render_mesh(points, mesh.faces, vertex_colors=mesh.colors, camera=camera, size=(size, size)))
    return tiles


def _mesh(model: Any, codes: Any, resolution: int, betas: Any = None) -> Any:
    from pipeline.model.extract_quick import extract_quick

    return extract_quick(model, codes, betas=betas, resolution=resolution)


_SAMPLE_HELP = """Sample new avatars from a trained GANHead (--sampler mixture: noise around the trained codes,
gaussian: a per-dimension Gaussian over them; noise scaled by --truncation) and write each one's
canonical mesh with vertex colours as DIR/<id>/<id>.ply (metres). Avatar i of --seed S is avatar i
of `ganhead run` with batch.seed S and the same source settings. --interpolate A B --steps K
instead writes K avatars along the line between two codes (a training scan id, #<row>, seed:<S>
or mean). Deterministic for a seed."""


@app.command("sample", help=_SAMPLE_HELP)
def sample(
    out: Path = typer.Option(..., "--out", help="Output folder: DIR/<id>/<id>.ply, DIR/samples.json."),
    count: int = typer.Option(4, "--count", min=1, help="Avatars to sample."),
    seed: int = typer.Option(0, "--seed", min=0, help="Avatar i of seed S is the same whatever --count is."),
    checkpoint: Path | None = typer.Option(None, "--checkpoint", help=CHECKPOINT_HELP),
    truncation: float = typer.Option(
        config_default("source.truncation"), "--truncation", min=0.0, help=config_help("source.truncation")
    ),
    sampler: str = typer.Option(config_default("source.sampler"), "--sampler", help=config_help("source.sampler")),
    interpolate: tuple[str, str] | None = typer.Option(
        None, "--interpolate", help="Two codes A B to interpolate between (scan id, #row, seed:S or mean)."
    ),
    steps: int = typer.Option(5, "--steps", min=2, help="Avatars along an --interpolate line, endpoints included."),
    resolution: int = typer.Option(80, "--resolution", min=16, max=256, help="Grid samples per axis of the mesh."),
    sheet: Path | None = typer.Option(
        None, "--sheet", help="Also write a contact sheet PNG: each avatar canonical and with the jaw opened."
    ),
    flame_model: Path | None = typer.Option(None, "--flame-model", help=FLAME_MODEL_HELP),
    threads: int = typer.Option(0, "--threads", min=0, help="Torch CPU threads (0 = torch's default)."),
) -> None:
    from pipeline.cli.train import set_threads
    from pipeline.model.extract_quick import write_ply
    from pipeline.model.sampling import interpolate_codes, resolve_code, sample_betas, sample_codes, select

    set_threads(threads)
    ckpt, model, _, path = _load(checkpoint, flame_model)
    if interpolate is not None:
        a = resolve_code(interpolate[0], model, ckpt.code_stats, ckpt.scan_ids, truncation)
        b = resolve_code(interpolate[1], model, ckpt.code_stats, ckpt.scan_ids, truncation)
        codes = interpolate_codes(a, b, steps)
        ids = [f"interp_{k:03d}" for k in range(steps)]
        info = [{"interpolate": list(interpolate), "weight": k / (steps - 1)} for k in range(steps)]
    else:
        codes = sample_codes(ckpt.code_stats, seed, count, truncation, sampler=sampler)
        betas = [sample_betas(seed, i, truncation) for i in range(count)]
        ids = [f"sample_s{seed}_{i:03d}" for i in range(count)]
        info = [{"seed": seed, "index": i, "truncation": truncation, "sampler": sampler} for i in range(count)]
    out.mkdir(parents=True, exist_ok=True)
    records = []
    tiles, labels = [], []
    for k, avatar in enumerate(ids):
        mesh = _mesh(model, select(codes, k), resolution)
        if sheet is not None:
            tiles += _tiles(model, mesh, 256)
            labels += [avatar, f"{avatar} jaw +{JAW_OPEN}"]
        folder = out / avatar
        folder.mkdir(exist_ok=True)
        ply = write_ply(folder / f"{avatar}.ply", model.frame.to_metres(mesh.vertices), mesh.faces, mesh.colors)
        meta = {"id": avatar, "checkpoint": str(path), "frame": "metres, neutral canonical pose", **info[k]}
        extra = {} if interpolate is not None else {"betas": betas[k]}
        write_codes(folder / f"{avatar}_codes.safetensors", select(codes, k), meta, extra)
        records.append({**meta, "mesh": ply.relative_to(out).as_posix(), "vertices": len(mesh.vertices)})
        console.print(f"{avatar}: {len(mesh.vertices)} vertices, {len(mesh.faces)} faces → {ply}", markup=False)
    _write_json(out / "samples.json", {"checkpoint": str(path), "avatars": records})
    if sheet is not None:
        from pipeline.render.sheet import contact_sheet, save_png

        title = f"ganhead sample: {path.name}, seed {seed}, truncation {truncation}"
        sheet.parent.mkdir(parents=True, exist_ok=True)
        save_png(sheet, contact_sheet(tiles, labels, columns=4, title=title))
        console.print(f"sheet → {sheet}", markup=False)


# ----------------------------------------------------------------------------------------------
# fit


def _scan_files(path: Path) -> tuple[Path, Path | None, str]:
    """(mesh, FLAME parameters or None, id) of a scan folder or mesh file."""
    if path.is_dir():
        mesh = next((path / f"{path.name}{s}" for s in MESH_SUFFIXES if (path / f"{path.name}{s}").is_file()), None)
        if mesh is None:
            raise UserError(f"{path}: no {path.name}.obj/.ply/.glb/.gltf in the scan folder")
    else:
        mesh = path
    stem = mesh.stem
    params = next(
        (
            mesh.parent / f"{stem}_flame{s}"
            for s in (".npz", ".json", ".pkl")
            if (mesh.parent / f"{stem}_flame{s}").is_file()
        ),
        None,
    )
    return mesh, params, stem


def _target(path: Path, frame: Any, head: Any, points: int, seed: int) -> tuple[str, Any]:
    """(scan id, FitTarget) of a prepared .npz, a scan folder or a mesh file."""
    import numpy as np

    from pipeline.data.scans import ScanError, is_safe_id
    from pipeline.training.dataset import FIT_KEYS, fit_target_from_arrays, load_prepared

    if not path.exists():
        raise UserError(f"{path}: scan not found")
    if path.suffix.lower() == ".npz":
        if not is_safe_id(path.stem):
            raise UserError(f"{path}: {path.stem!r} is not a safe scan id (letters, digits, '_', '.', '-')")
        arrays = load_prepared(path, FIT_KEYS)
        return path.stem, fit_target_from_arrays(arrays, frame, str(path))
    if path.is_file() and path.suffix.lower() not in MESH_SUFFIXES:
        raise UserError(f"{path}: expected a prepared .npz, a scan folder or a mesh ({', '.join(MESH_SUFFIXES)})")
    from pipeline.data.prepare import HeadFit, PrepareSettings, prepare_scan
    from pipeline.data.scans import load_scan

    mesh, params, scan_id = _scan_files(path)
    if params is None:
        raise UserError(f"{mesh}: no {scan_id}_flame.npz next to it; run `ganhead data fit-flame` on its dataset first")
    try:
        scan = load_scan(mesh, params, scan_id=scan_id, root=mesh.parent)
        arrays = prepare_scan(scan, HeadFit(head), PrepareSettings(points=points, seed=seed))
    except ScanError as err:
        raise WorkFailed(err.line) from err
    return scan_id, fit_target_from_arrays({k: np.asarray(v) for k, v in arrays.items()}, frame, str(mesh))


_FIT_HELP = """Fit a trained GANHead to scans (paper eq. 16): the networks stay frozen; z_shape, then
z_detail and z_color are optimised against the scan's samples, with β, θ, ψ starting from its
FLAME-layout fit (<id>_flame.npz) and refined. SCAN is a prepared <id>.npz, a scan folder or its
mesh. Writes DIR/<id>/<id>.ply (canonical pose, the scan's β, metres), <id>_codes.safetensors and
<id>_fit.json with the losses before and after fitting."""


@app.command("fit", help=_FIT_HELP)
def fit(
    scans: list[Path] = typer.Argument(..., help="Prepared .npz files, scan folders or mesh files.", metavar="SCAN"),
    out: Path = typer.Option(..., "--out", help="Output folder: DIR/<id>/..."),
    checkpoint: Path | None = typer.Option(None, "--checkpoint", help=CHECKPOINT_HELP),
    steps: int = typer.Option(config_default("fit.steps"), "--steps", min=0, help=config_help("fit.steps")),
    appearance_steps: int = typer.Option(
        config_default("fit.appearance_steps"), "--appearance-steps", min=0, help=config_help("fit.appearance_steps")
    ),
    refine_flame: bool = typer.Option(
        config_default("fit.refine_flame"), "--refine-flame/--keep-flame", help=config_help("fit.refine_flame")
    ),
    points: int = typer.Option(config_default("fit.points"), "--points", min=100, help=config_help("fit.points")),
    resolution: int = typer.Option(80, "--resolution", min=16, max=256, help="Grid samples per axis of the mesh."),
    seed: int = typer.Option(0, "--seed", min=0, help="Seed of the sample draws."),
    flame_model: Path | None = typer.Option(None, "--flame-model", help=FLAME_MODEL_HELP),
    threads: int = typer.Option(0, "--threads", min=0, help="Torch CPU threads (0 = torch's default)."),
) -> None:
    from rich.table import Table

    from pipeline.cli.train import set_threads
    from pipeline.model.extract_quick import write_ply
    from pipeline.model.fitting import FitConfig, fit_scan
    from pipeline.model.sampling import mean_codes

    set_threads(threads)
    ckpt, model, head, path = _load(checkpoint, flame_model)
    config = FitConfig(steps_geometry=steps, steps_appearance=appearance_steps, optimize_flame=refine_flame, seed=seed)
    out.mkdir(parents=True, exist_ok=True)
    table = Table(title="ganhead fit: losses before → after")
    for col in ("scan", "occupancy", "occ accuracy", "normal", "color"):
        table.add_column(col, justify="left" if col == "scan" else "right")
    failed: list[str] = []
    for scan_path in scans:
        try:
            scan_id, target = _target(scan_path, model.frame, head, points, seed)
        except WorkFailed as err:
            console.print(f"skipped {err.message}", markup=False, highlight=False)
            failed.append(str(scan_path))
            continue
        result = fit_scan(model, target, mean_codes(ckpt.code_stats), config)
        folder = out / scan_id
        folder.mkdir(exist_ok=True)
        mesh = _mesh(model, result.codes, resolution, betas=result.betas)
        ply = write_ply(folder / f"{scan_id}.ply", model.frame.to_metres(mesh.vertices), mesh.faces, mesh.colors)
        meta = {
            "id": scan_id,
            "checkpoint": str(path),
            "scan": str(scan_path),
            "frame": "metres, canonical pose, own β",
        }
        extra = {"betas": result.betas, "expression": result.expression, "pose": result.pose}
        write_codes(folder / f"{scan_id}_codes.safetensors", result.codes, meta, extra)
        _write_json(
            folder / f"{scan_id}_fit.json",
            {
                **meta,
                "config": config.__dict__,
                "before": result.before,
                "after": result.after,
                "betas": result.betas.reshape(-1).tolist(),
                "expression": result.expression.reshape(-1).tolist(),
                "pose": result.pose.reshape(-1).tolist(),
                "history": result.history,
                "mesh": ply.name,
            },
        )
        b, a = result.before, result.after
        table.add_row(
            scan_id,
            *(f"{b[k]:.4g} → {a[k]:.4g}" for k in ("occupancy", "occ_accuracy", "normal", "color")),
        )
    console.print(table)
    if failed:
        raise WorkFailed(f"{len(failed)} of {len(scans)} scan(s) could not be fitted: {', '.join(failed)}")
