"""The model-side artifacts between stages, as plain arrays and JSON (`pipeline.runner.asset_io.save_arrays`).

Not a stage module: the formats the GANHead stages write and read, in one place.

- ``codes`` (``sample``, ``fit``): ``z_shape`` (n_s,), ``z_detail`` (n_d,), ``z_color`` (n_c,)
  float32, ``betas`` (100,) float64, and for fitted avatars ``expression`` (50,) and ``pose``
  (15,) float32; facts: ``source``, ``latent_hash``, ``seed`` or ``scan`` and how they were made.
- ``surface`` (``extract``): the full-resolution canonical surface in the model frame:
  ``points`` (V, 3) float32, ``faces`` (F, 3) int32, ``part_ids`` (F,) int32, and T's colour
  ``color`` (V, 3) / N's detail normals ``normal`` (V, 3) float32 at its vertices (what the bake
  interpolates); facts: part names, the grid, evaluation counts.
- ``lods`` (``lod``): per LOD ``lod<k>/{points, faces, part_ids, source_vertex, collapse_map}``
  (`pipeline.geometry.lod.LodLevel`, model frame); facts: names, budgets, counts.
- ``uvs`` (``unwrap``): per LOD ``lod<k>/{uvs, uv_faces}`` (`pipeline.geometry.uv.UvLayout`).

Every fact is deterministic (no timings), so equal inputs give equal artifact hashes. The
networks run on one torch thread (`one_torch_thread`): CPU kernels split reductions by thread
count, so without it ``--workers 1`` (torch's own threads) and a pool (one thread per worker)
would give different bits.
"""

from __future__ import annotations

import contextlib
from collections.abc import Iterator
from pathlib import Path
from typing import Any

import numpy as np

from pipeline.build.codes import AvatarCodes
from pipeline.geometry.lod import LodLevel
from pipeline.geometry.uv import UvLayout
from pipeline.runner.asset_io import load_arrays, save_arrays
from pipeline.runner.stage import Artifact, StageContext

CODE_ARRAYS = ("z_shape", "z_detail", "z_color")
FIT_ARRAYS = ("expression", "pose", "scan_points", "scan_colors", "scan_normals")
CHUNK = 8_192  # points per network call of the stages: cache-sized blocks (`pipeline.model.inference.ROWS`)


# ------------------------------------------------------------------------------------------ codes


def save_codes(folder: Path, codes: AvatarCodes, extra: dict[str, np.ndarray], facts: dict[str, Any]) -> None:
    """Write a ``codes`` artifact.

    Args:
        folder: the stage's output folder.
        codes: the codes and β (``betas`` (100,)).
        extra: further arrays (``expression`` (50,), ``pose`` (15,) of a fit).
        facts: JSON facts (source, seed or scan, …).
    """
    arrays: dict[str, np.ndarray] = {name: np.asarray(getattr(codes, name), np.float32) for name in CODE_ARRAYS}
    arrays["betas"] = np.asarray(codes.betas, np.float64)
    arrays.update({k: np.asarray(v, np.float32) for k, v in extra.items()})
    save_arrays(folder, arrays, facts, name="codes")


def load_codes(artifact: Artifact, avatar_id: str) -> tuple[AvatarCodes, dict[str, np.ndarray]]:
    """The codes of a ``codes`` artifact and its further arrays (``expression``, ``pose``).

    Returns:
        (`AvatarCodes` with ``info`` = the artifact's facts, name → further array).
    """
    assert artifact.path is not None
    arrays, facts = load_arrays(artifact.path, "codes")
    codes = AvatarCodes(
        avatar_id=avatar_id,
        z_shape=arrays["z_shape"].astype(np.float32),
        z_detail=arrays["z_detail"].astype(np.float32),
        z_color=arrays["z_color"].astype(np.float32),
        betas=arrays["betas"].astype(np.float64),
        path=artifact.path,
        info=facts,
    )
    return codes, {k: arrays[k] for k in FIT_ARRAYS if k in arrays}


@contextlib.contextmanager
def one_torch_thread() -> Iterator[None]:
    """Run torch on one thread inside (bit-identical results whatever the process's thread count)."""
    import torch

    before = torch.get_num_threads()
    torch.set_num_threads(1)
    try:
        yield
    finally:
        torch.set_num_threads(before)


def avatar_fields(ctx: StageContext, codes: AvatarCodes) -> Any:
    """The avatar's `pipeline.build.fields.AvatarFields` from the run's checkpoint (resource ``ganhead``)."""
    from pipeline.build.fields import ganhead_fields

    model = ctx.resource("ganhead").model
    return ganhead_fields(model, codes.z_shape, codes.z_detail, codes.z_color, codes.betas, CHUNK)


# ---------------------------------------------------------------------------------------- surface


def save_surface(folder: Path, arrays: dict[str, np.ndarray], facts: dict[str, Any]) -> None:
    """Write a ``surface`` artifact (``points``, ``faces``, ``part_ids``, ``color``, ``normal``)."""
    save_arrays(folder, arrays, facts, name="surface")


def load_surface(artifact: Artifact) -> tuple[dict[str, np.ndarray], dict[str, Any]]:
    """The arrays and facts of a ``surface`` artifact."""
    assert artifact.path is not None
    return load_arrays(artifact.path, "surface")


# ------------------------------------------------------------------------------------------- lods


def save_lods(folder: Path, lods: list[LodLevel]) -> list[dict[str, Any]]:
    """Write a ``lods`` artifact; returns the per-LOD facts (name, budget, faces, points, watertight)."""
    arrays: dict[str, np.ndarray] = {}
    facts = []
    for level in lods:
        for key in ("points", "faces", "part_ids", "source_vertex", "collapse_map"):
            arrays[f"{level.name}/{key}"] = getattr(level, key)
        facts.append(
            {
                "name": level.name,
                "budget": level.budget,
                "faces": level.n_faces,
                "points": level.n_points,
                "watertight": bool(level.watertight),
            }
        )
    part_names = list(lods[0].part_names) if lods else []
    save_arrays(folder, arrays, {"lods": facts, "part_names": part_names}, name="lods")
    return facts


def load_lods(artifact: Artifact) -> list[LodLevel]:
    """The `LodLevel` s of a ``lods`` artifact, finest first."""
    assert artifact.path is not None
    arrays, facts = load_arrays(artifact.path, "lods")
    names = tuple(facts["part_names"])
    return [
        LodLevel(
            name=f["name"],
            points=arrays[f"{f['name']}/points"],
            faces=arrays[f"{f['name']}/faces"],
            part_ids=arrays[f"{f['name']}/part_ids"],
            part_names=names,
            budget=int(f["budget"]),
            source_vertex=arrays[f"{f['name']}/source_vertex"],
            collapse_map=arrays[f"{f['name']}/collapse_map"],
            watertight=bool(f["watertight"]),
        )
        for f in facts["lods"]
    ]


# -------------------------------------------------------------------------------------------- uvs


def save_uvs(folder: Path, names: list[str], layouts: list[UvLayout]) -> list[dict[str, Any]]:
    """Write a ``uvs`` artifact; returns the per-LOD facts (name, size, padding, charts, utilization)."""
    arrays: dict[str, np.ndarray] = {}
    facts = []
    for name, layout in zip(names, layouts, strict=True):
        arrays[f"{name}/uvs"] = layout.uvs
        arrays[f"{name}/uv_faces"] = layout.uv_faces
        facts.append(
            {
                "name": name,
                "size": layout.size,
                "padding": layout.padding,
                "charts": layout.n_charts,
                "utilization": round(float(layout.utilization), 6),
            }
        )
    save_arrays(folder, arrays, {"lods": facts}, name="uvs")
    return facts


def load_uvs(artifact: Artifact) -> list[UvLayout]:
    """The `UvLayout` s of a ``uvs`` artifact, one per LOD, finest first."""
    assert artifact.path is not None
    arrays, facts = load_arrays(artifact.path, "uvs")
    return [
        UvLayout(
            uvs=arrays[f"{f['name']}/uvs"],
            uv_faces=arrays[f"{f['name']}/uv_faces"],
            size=int(f["size"]),
            padding=int(f["padding"]),
            n_charts=int(f["charts"]),
            utilization=float(f["utilization"]),
        )
        for f in facts["lods"]
    ]
