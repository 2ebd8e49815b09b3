"""Build one avatar: fields → canonical surface → LODs → rig → UV atlases → baked maps → `AvatarAsset`.

Composes `pipeline.geometry` (extract, lod, rig, uv, bake) over the callables of
`pipeline.build.fields` without the batch runner, so the steps can be used and tested alone:

1. **extract**: MISE + marching cubes of G at D(x, β) in a cube around the subject's canonical
   FLAME (largest extent × ``margin``), the head and its parts (eyes) kept (model frame);
2. **lod**: per-part quadric simplification to ``lod.faces``;
3. **fields**: T's colour and N's normals at the full-resolution surface's vertices (the bake
   interpolates them; one network pass instead of one per texel);
4. **rig**: C(D(x, β)) at every LOD vertex → 4 skin influences, ``exp_*``, ``pose_*`` and ARKit
   shapes (metres), the skeleton at J(β) bound in the canonical pose;
5. **texture**, per LOD (LODs in parallel threads): an xatlas atlas packed for the LOD's texture
   size (unwrap), then albedo and tangent-space normal maps baked from the full-resolution surface
   and written with OpenImageIO into ``<out_dir>/maps``.

The rig runs before the textures because the normal map is relative to the asset's own bind points
and normals (what the exporters' tangents are computed from). Frames: fields and geometry in the
model frame; the asset in metres, Y up, face +Z (`pipeline.asset`).

Each step is a function (`extract_canonical`, `rig_lods` / `lod_bind_points`, `unwrap_lod`,
`bake_lod`, `lod_mesh`) that `build_from_fields` composes here and the ``ganhead run`` stages
(`pipeline.stages.extract` … `pipeline.stages.rig`) call one per stage, with their results cached
in between, so both build the same avatar.
"""

from __future__ import annotations

import hashlib
import time
from collections.abc import Callable
from concurrent.futures import ThreadPoolExecutor
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any, Literal

import numpy as np

from pipeline.asset import AvatarAsset, LodMesh, RigMaps, Skeleton
from pipeline.build.codes import AvatarCodes
from pipeline.build.fields import AvatarFields, ganhead_fields
from pipeline.build.parts import bust_extraction, compose_parts
from pipeline.build.textures import write_maps
from pipeline.config import BakeSettings, ExtractSettings, LodSettings
from pipeline.errors import UserError, WorkFailed
from pipeline.geometry.attributes import vertex_normals
from pipeline.geometry.bake import BakedMaps, SurfaceLocator, bake_maps, surface_locator
from pipeline.geometry.extract import DEFAULT_NEAR, Surface, extract_surface, grid_around, refinement_levels
from pipeline.geometry.lod import LodLevel, build_lods
from pipeline.geometry.rig import LearnedBases, LodRig, bind_points, evaluate_bases, rig_lod, skeleton_from_joints
from pipeline.geometry.uv import DEFAULT_MAX_CHART_FRACTION, UvLayout, unwrap

Progress = Callable[[str, float], None]
STAGES = ("extract", "lod", "fields", "rig", "texture")


@dataclass(frozen=True)
class BuildSettings:
    """How an avatar is built; the first three sections are those of ``config.yaml``.

    Attributes:
        extract: final grid resolution and MISE start.
        lod: triangle budgets, finest first.
        bake: texture size per LOD, file format, chart padding.
        margin: extraction cube side / largest extent of the canonical FLAME (reference: 1.1).
        near: MISE refinement margin around the iso-level at the coarsest level, logit units.
        dilation: MISE active-cell dilation per level, cells.
        final_dilation: the dilation of MISE's last level (the surface is known there; 0 refines only
            the cells around it, about 40 % fewer evaluations for under 0.1 cell of change).
        min_part_fraction: extra components (eyes) are kept when their area ≥ this × the head's.
        sample_at: ``grid``: bake from a per-face lattice at the extraction grid's spacing
            (or the texel size, whichever is coarser); ``texels``: project every texel.
        max_chart_fraction: largest xatlas chart as a share of the LOD's area (meshes > 20k faces).
        chunk: points per network call.
        threads: LODs unwrapped and baked at the same time (numpy and xatlas release the GIL).
    """

    extract: ExtractSettings = field(default_factory=ExtractSettings)
    lod: LodSettings = field(default_factory=LodSettings)
    bake: BakeSettings = field(default_factory=BakeSettings)
    margin: float = 1.1
    near: float = DEFAULT_NEAR
    dilation: int = 1
    final_dilation: int = 0
    min_part_fraction: float = 0.005
    sample_at: Literal["grid", "texels"] = "grid"
    max_chart_fraction: float = DEFAULT_MAX_CHART_FRACTION
    chunk: int = 8_192
    threads: int = 2

    def __post_init__(self) -> None:
        if len(self.lod.faces) != len(self.bake.texture_sizes):
            raise UserError(
                f"bake.texture_sizes: needs one size per LOD: lod.faces has {len(self.lod.faces)} entries, "
                f"bake.texture_sizes has {len(self.bake.texture_sizes)}"
            )


def build_settings(
    resolution: int | None = None,
    lod_faces: list[int] | None = None,
    texture_sizes: list[int] | None = None,
    **extra: Any,
) -> BuildSettings:
    """`BuildSettings` from the common overrides, validated by the config models.

    Args:
        resolution: final grid resolution (MISE starts at min(32, resolution)).
        lod_faces: triangle budgets, strictly decreasing.
        texture_sizes: texture sizes per LOD (powers of two).
        **extra: further fields: ``mise_start``, ``texture_format``, ``padding`` or any
            `BuildSettings` attribute.

    Raises:
        UserError: a value the config models reject (one line naming it).
    """
    from pydantic import ValidationError

    extract_kw: dict[str, Any] = {}
    if resolution is not None:
        extract_kw["resolution"] = resolution
        extract_kw["mise_start"] = min(extra.pop("mise_start", 32), resolution)
    elif "mise_start" in extra:
        extract_kw["mise_start"] = extra.pop("mise_start")
    bake_kw: dict[str, Any] = {}
    if texture_sizes is not None:
        bake_kw["texture_sizes"] = texture_sizes
    if "texture_format" in extra:
        bake_kw["format"] = extra.pop("texture_format")
    if "padding" in extra:
        bake_kw["padding"] = extra.pop("padding")
    try:
        return BuildSettings(
            extract=ExtractSettings(**extract_kw),
            lod=LodSettings(**({"faces": lod_faces} if lod_faces is not None else {})),
            bake=BakeSettings(**bake_kw),
            **extra,
        )
    except ValidationError as err:
        first = err.errors()[0]
        where = ".".join(str(x) for x in first["loc"])
        raise UserError(f"build settings: {where}: {first['msg']}") from None


def rig_maps_of(head_model: Any) -> RigMaps | None:
    """The head model's ARKit maps as `RigMaps`, or None when it has none."""
    if head_model is None or head_model.arkit_to_expression is None or head_model.arkit_to_pose is None:
        return None
    if not head_model.arkit_names:
        return None
    return RigMaps(
        tuple(head_model.arkit_names),
        np.asarray(head_model.arkit_to_expression, dtype=np.float32),
        np.asarray(head_model.arkit_to_pose, dtype=np.float32),
    )


class _Clock:
    def __init__(self, progress: Progress | None) -> None:
        self.times: dict[str, float] = dict.fromkeys(STAGES, 0.0)
        self.progress = progress
        self._start = time.perf_counter()

    def lap(self, stage: str) -> None:
        now = time.perf_counter()
        self.times[stage] += now - self._start
        self._start = now
        if self.progress is not None:
            self.progress(stage, self.times[stage])


# ------------------------------------------------------------------------------------ the steps
# Each step is a function the batch runner's stages (`pipeline.stages.extract` … `rig`) call too,
# so `build_from_fields` and ``ganhead run`` build the same avatar from the same fields.


def extract_canonical(fields: AvatarFields, settings: BuildSettings) -> Surface:
    """Step 1: MISE + marching cubes of G in the cube around the subject's canonical FLAME, split into parts.

    With a part head the surface comes back as skin, eyeballs, hair and clothing
    (`pipeline.build.parts.compose_parts`).

    Args:
        fields: the avatar's fields (occupancy, FLAME vertices and eye anchors, model frame).
        settings: ``extract`` (resolution, MISE start), ``margin``, ``near``, ``dilation``,
            ``final_dilation``, ``min_part_fraction``, ``chunk``.

    Returns:
        The `Surface` (model frame); empty arrays when the occupancy has no surface in the grid.
    """
    ext = settings.extract
    occupancy = fields.occupancy
    if fields.parts is None:
        grid = grid_around(fields.flame_vertices, ext.resolution, settings.margin)
    else:  # a part-aware model: the whole bust, cut flat below the neck
        grid, occupancy = bust_extraction(fields, ext.resolution)
    surface = extract_surface(
        occupancy,
        grid,
        start=ext.mise_start,
        near=settings.near,
        dilation=settings.dilation,
        final_dilation=settings.final_dilation,
        min_part_fraction=settings.min_part_fraction,
        anchors=fields.anchors,
        drop_unanchored=bool(fields.anchors),  # blobs in empty space are not parts; eyeballs are
        chunk=settings.chunk,
    )
    return compose_parts(surface, fields)


EYE_JOINTS = {"left_eye": 3, "right_eye": 4}


def rigid_joints(level: LodLevel) -> np.ndarray:
    """(V,) int64 eye joint of each eyeball vertex of a LOD (by its part), -1 elsewhere."""
    out = np.full(level.n_points, -1, np.int64)
    for part, faces in level.part_faces().items():
        if part in EYE_JOINTS:
            out[np.unique(level.faces[faces])] = EYE_JOINTS[part]
    return out


def lod_bases(
    fields: AvatarFields, points: np.ndarray, chunk: int, rigid: np.ndarray | None = None
) -> tuple[np.ndarray, LearnedBases]:
    """C(D(x, β)) at a LOD's vertices.

    Args:
        fields: the avatar's fields.
        points: (V, 3) float LOD vertices, model frame.
        chunk: points per network call.

    Returns:
        (V, 3) float64 the vertices in metres (asset frame) and the bases there (metres).
    """
    frame = fields.frame
    bases = evaluate_bases(fields.bases, points, frame.scale, chunk)
    if rigid is not None and (rigid >= 0).any():  # eyeballs: weight 1 on their eye joint, no shapes
        sel = np.nonzero(rigid >= 0)[0]
        bases.weights[sel] = 0.0
        bases.weights[sel, rigid[sel]] = 1.0
        bases.expression[sel] = 0.0
        bases.pose[sel] = 0.0
    return np.asarray(frame.to_metres(np.asarray(points, dtype=np.float64)), dtype=np.float64), bases


def lod_bind_points(
    fields: AvatarFields, points: np.ndarray, chunk: int, rigid: np.ndarray | None = None
) -> np.ndarray:
    """(V, 3) float32 a LOD's bind points in metres: exactly `LodRig.points` of `rig_lods`."""
    canonical_m, bases = lod_bases(fields, points, chunk, rigid)
    return bind_points(canonical_m, bases).astype(np.float32)


def rig_lods(
    fields: AvatarFields,
    lod_points: list[np.ndarray],
    chunk: int,
    rig_maps: RigMaps | None,
    rigid: list[np.ndarray] | None = None,
) -> tuple[Skeleton, list[LodRig]]:
    """Step 4: the skeleton at J(β) and, per LOD, skin weights, bind points and blendshapes.

    Args:
        fields: the avatar's fields (bases, rest joints).
        lod_points: (V_k, 3) float vertices of each LOD, model frame.
        chunk: points per network call.
        rig_maps: ARKit maps (None: no ARKit shapes).
        rigid: per LOD, `rigid_joints` (eyeball vertices on their eye joint), or None.

    Returns:
        The `Skeleton` and one `LodRig` per LOD (asset frame, metres).
    """
    skeleton = skeleton_from_joints(fields.joints)
    rigs = []
    for k, points in enumerate(lod_points):
        canonical_m, bases = lod_bases(fields, points, chunk, None if rigid is None else rigid[k])
        rigs.append(rig_lod(canonical_m, bases, skeleton, rig_maps))
    return skeleton, rigs


def unwrap_lod(
    points: np.ndarray, faces: np.ndarray, size: int, padding: int, max_chart_fraction: float | None
) -> UvLayout:
    """Step 5a: the xatlas atlas of one LOD, packed for its texture ``size`` with ``padding`` texels."""
    return unwrap(points, faces, size, padding, max_chart_fraction=max_chart_fraction)


def bake_lod(
    points: np.ndarray,
    faces: np.ndarray,
    bind: np.ndarray,
    layout: UvLayout,
    locator: SurfaceLocator,
    src_color: np.ndarray,
    src_normal: np.ndarray,
    padding: int,
    spacing: float | None,
) -> tuple[np.ndarray, BakedMaps]:
    """Step 5b: albedo and tangent-space normal maps of one LOD, relative to its bind points' normals.

    Args:
        points: (V, 3) float LOD vertices, model frame (what texels project from).
        faces: (F, 3) int LOD triangles.
        bind: (V, 3) float32 the LOD's bind points in metres (`lod_bind_points`, the asset's points).
        layout: its atlas (`unwrap_lod`).
        locator: the full-resolution surface (`surface_locator`, model frame).
        src_color: (V_src, 3) colour at the surface's vertices.
        src_normal: (V_src, 3) detail normals there.
        padding: chart dilation, texels (``bake.padding``).
        spacing: bake lattice spacing (model units; the extraction grid's), or None for every texel.

    Returns:
        (V, 3) float32 the asset's vertex normals (of ``bind``) and the `BakedMaps`.
    """
    normals = vertex_normals(bind, faces)
    maps = bake_maps(
        points,
        faces,
        normals,
        layout.uvs,
        layout.uv_faces,
        layout.size,
        locator,
        src_color,
        src_normal,
        padding=padding,
        tangent_points=bind,
        sample_spacing=spacing,
    )
    return normals, maps


def lod_mesh(
    name: str,
    faces: np.ndarray,
    face_parts: dict[str, np.ndarray],
    rig: LodRig,
    layout: UvLayout,
    normals: np.ndarray,
    textures: dict[str, Path],
) -> LodMesh:
    """One LOD of the asset from its rig, atlas, normals and texture files (asset frame)."""
    return LodMesh(
        name=name,
        points=rig.points,
        faces=np.asarray(faces).astype(np.int32),
        uvs=layout.uvs,
        uv_faces=layout.uv_faces,
        joint_indices=rig.joint_indices,
        joint_weights=rig.joint_weights,
        normals=normals,
        blendshapes=rig.blendshapes,
        textures=textures,
        face_parts=face_parts,
    )


def lod_facts(level: LodLevel, layout: UvLayout, maps: BakedMaps) -> dict[str, Any]:
    """What ``metadata["build"]["lods"]`` records of one LOD (no timings)."""
    return {
        "name": level.name,
        "budget": level.budget,
        "faces": level.n_faces,
        "points": level.n_points,
        "watertight": level.watertight,
        "charts": layout.n_charts,
        "texture_size": layout.size,
        "texel_coverage": round(float(maps.covered.mean()), 4),
        "bake_samples": maps.n_samples,
    }


def surface_facts(surface: Surface, settings: BuildSettings) -> dict[str, Any]:
    """What ``metadata["build"]`` records of the extraction (no timings)."""
    ext = settings.extract
    return {
        "resolution": ext.resolution,
        "mise_start": ext.resolution // 2 ** refinement_levels(ext.resolution, ext.mise_start),
        "evaluations": surface.n_evaluations,
        "dense_evaluations": surface.n_dense,
        "evaluation_ratio": round(surface.evaluation_ratio, 5),
        "surface_faces": int(surface.faces.shape[0]),
        "surface_points": int(surface.points.shape[0]),
        "watertight": surface.watertight,
        "parts": list(surface.part_names),
    }


def asset_metadata(
    betas: np.ndarray, budgets: list[int], meshes: list[LodMesh], metadata: dict[str, Any] | None
) -> dict[str, Any]:
    """``AvatarAsset.metadata`` before ``build``: β, the LOD budgets and reached counts, then ``metadata``."""
    return {
        "betas": [float(b) for b in np.asarray(betas, dtype=np.float32)],
        "lod_face_budgets": [int(b) for b in budgets],
        "lod_faces": [m.n_faces for m in meshes],
        **(metadata or {}),
    }


def build_from_fields(
    fields: AvatarFields,
    settings: BuildSettings,
    out_dir: str | Path,
    *,
    asset_id: str = "avatar",
    rig_maps: RigMaps | None = None,
    metadata: dict[str, Any] | None = None,
    progress: Progress | None = None,
) -> AvatarAsset:
    """Build an `AvatarAsset` from an avatar's fields.

    Args:
        fields: the callables and facts of the avatar (`pipeline.build.fields`).
        settings: resolutions, budgets, texture sizes.
        out_dir: the baked maps go to ``<out_dir>/maps/<lod>_{albedo,normal}.<ext>``.
        asset_id: USD-safe identifier.
        rig_maps: ARKit maps for the ARKit shapes (None: none are made).
        metadata: extra facts merged into ``asset.metadata`` (source, seed, latent_hash, …).
        progress: called as ``progress(stage, seconds so far)`` after each step.

    Returns:
        The asset; ``metadata["build"]`` holds per-stage seconds, evaluation counts and LOD facts.

    Raises:
        WorkFailed: the occupancy has no surface inside the extraction grid.
    """
    clock = _Clock(progress)
    surface = extract_canonical(fields, settings)
    if surface.faces.shape[0] == 0:
        raise WorkFailed(f"asset {asset_id}: the occupancy has no surface inside the extraction grid")
    clock.lap("extract")

    lods = build_lods(surface.points, surface.faces, surface.part_ids, surface.part_names, settings.lod.faces)
    clock.lap("lod")

    src_color, src_normal = fields.surface(surface.points)
    locator = surface_locator(surface.points, surface.faces)
    clock.lap("fields")

    rigid = [rigid_joints(level) for level in lods]
    skeleton, rigs = rig_lods(fields, [level.points for level in lods], settings.chunk, rig_maps, rigid)
    clock.lap("rig")

    maps_dir = Path(out_dir) / "maps"
    spacing = surface.grid.spacing if settings.sample_at == "grid" else None

    def texture(job: tuple[LodLevel, LodRig, int]) -> tuple[LodMesh, dict[str, Any]]:
        level, rig, size = job
        t0 = time.perf_counter()
        padding = settings.bake.padding
        layout = unwrap_lod(level.points, level.faces, size, padding, settings.max_chart_fraction)
        t1 = time.perf_counter()
        normals, maps = bake_lod(
            level.points, level.faces, rig.points, layout, locator, src_color, src_normal, padding, spacing
        )
        textures = write_maps(maps, maps_dir, level.name, settings.bake.format)
        mesh = lod_mesh(level.name, level.faces, level.part_faces(), rig, layout, normals, textures)
        facts = {
            **lod_facts(level, layout, maps),
            "unwrap_seconds": round(t1 - t0, 3),
            "bake_seconds": round(time.perf_counter() - t1, 3),
        }
        return mesh, facts

    jobs = list(zip(lods, rigs, settings.bake.texture_sizes, strict=True))
    if settings.threads > 1 and len(jobs) > 1:  # numpy and xatlas release the GIL: LODs overlap
        with ThreadPoolExecutor(max_workers=settings.threads) as pool:
            results = list(pool.map(texture, jobs))
    else:
        results = [texture(job) for job in jobs]
    meshes = [mesh for mesh, _ in results]
    lod_info = [facts for _, facts in results]
    clock.lap("texture")

    build_info = {
        "seconds": {k: round(v, 3) for k, v in clock.times.items()},
        "total_seconds": round(sum(clock.times.values()), 3),
        **surface_facts(surface, settings),
        "lods": lod_info,
    }
    meta = {**asset_metadata(fields.betas, settings.lod.faces, meshes, metadata), "build": build_info}
    return AvatarAsset(asset_id=asset_id, lods=meshes, skeleton=skeleton, rig_maps=rig_maps, metadata=meta)


def model_digest(model: Any) -> str:
    """sha256 (hex, first 16) of a torch module's state dict, keys sorted: stable across runs."""
    digest = hashlib.sha256()
    for name, tensor in sorted(model.state_dict().items()):
        digest.update(name.encode())
        digest.update(tensor.detach().cpu().contiguous().numpy().tobytes())
    return digest.hexdigest()[:16]


def latent_hash(codes: AvatarCodes) -> str:
    """sha256 (hex, first 16) over the codes and β as float32."""
    digest = hashlib.sha256()
    for arr in (codes.z_shape, codes.z_detail, codes.z_color, codes.betas):
        digest.update(np.ascontiguousarray(arr, dtype=np.float32).tobytes())
    return digest.hexdigest()[:16]


def build_avatar(
    model: Any,
    codes: AvatarCodes,
    settings: BuildSettings | None = None,
    out_dir: str | Path = ".",
    *,
    head_model: Any = None,
    progress: Progress | None = None,
    model_hash: str | None = None,
) -> AvatarAsset:
    """Build the `AvatarAsset` of one sampled or fitted GANHead avatar.

    Args:
        model: the `GANHead` (trained, or an untrained preset for tests).
        codes: the avatar's z_shape, z_detail, z_color and β (`pipeline.build.codes`).
        settings: defaults = ``config.yaml``'s (256³, 30k/10k/3k/800, 2048/1024/512/256, png8).
        out_dir: baked maps go to ``<out_dir>/maps``.
        head_model: the head model the model was built with (for the ARKit maps); None loads
            the default head model.
        progress: ``progress(stage, seconds)`` after each step.
        model_hash: recorded as ``metadata["model_hash"]``; None = `model_digest`.

    Returns:
        The asset (metres, Y up, face +Z), ready for `exporters.usd.export_usd` / `export_glb`.

    Raises:
        UserError: codes that do not fit the model's code sizes.
        WorkFailed: no surface inside the extraction grid.
    """
    from pipeline.model.head_model import load_head_model

    preset = model.preset
    for key, want in (("z_shape", preset.dim_shape), ("z_detail", preset.dim_detail), ("z_color", preset.dim_color)):
        got = getattr(codes, key).shape[0]
        if got != want:
            raise UserError(f"{codes.path}: {key}: expected {want} values for preset {preset.name!r}, got {got}")
    settings = settings or BuildSettings()
    head = head_model if head_model is not None else load_head_model()
    fields = ganhead_fields(model, codes.z_shape, codes.z_detail, codes.z_color, codes.betas, settings.chunk)
    info = codes.info
    source = "fit" if info.get("scan") else "sample"
    metadata: dict[str, Any] = {
        "source": source,
        "latent_hash": latent_hash(codes),
        "model_hash": model_hash or model_digest(model),
    }
    if isinstance(info.get("seed"), int) and not isinstance(info.get("seed"), bool):
        metadata["seed"] = int(info["seed"])
    if info.get("scan"):
        metadata["scan"] = str(info["scan"])
    return build_from_fields(
        fields,
        settings,
        out_dir,
        asset_id=codes.avatar_id,
        rig_maps=rig_maps_of(head),
        metadata=metadata,
        progress=progress,
    )


def load_model(checkpoint: str | Path | None, untrained_preset: str | None = None, head_model: Any = None) -> Any:
    """The GANHead to build with: a checkpoint, or an untrained preset (tests only).

    Args:
        checkpoint: a checkpoint file; None = the embedded one (`pipeline.model.checkpoint`).
        untrained_preset: build ``GANHead.from_preset(name, 1, seed=0)`` instead (untrained
            weights: the avatar is meaningless; for tests of the build itself).
        head_model: the head model; None = the default.

    Raises:
        UserError: one line naming the missing or unreadable checkpoint.
    """
    from pipeline.model.ganhead import GANHead

    if untrained_preset is not None:
        return GANHead.from_preset(untrained_preset, 1, head_model=head_model, seed=0).eval()
    from pipeline.model.checkpoint import load_checkpoint, model_from_checkpoint, resolve_checkpoint

    path = resolve_checkpoint(checkpoint)
    return model_from_checkpoint(load_checkpoint(path), head_model)


# ---------------------------------------------------------------------------------------- bench


def _chamfer(a: np.ndarray, b: np.ndarray) -> float:
    """Symmetric mean nearest-neighbour distance between two point sets."""
    from scipy.spatial import cKDTree

    da, _ = cKDTree(b).query(a, workers=-1)
    db, _ = cKDTree(a).query(b, workers=-1)
    return float(0.5 * (da.mean() + db.mean()))


def bench_build(
    resolution: int = 256,
    dense: bool = True,
    build: bool = True,
    start: int = 32,
    samples: int = 400_000,
    lattice: int = 129,
) -> dict[str, Any]:
    """Speed of the asset build and MISE's savings, at the defaults, on this machine.

    No trained checkpoint exists yet, so the occupancy is analytic and head-like: the embedded
    head model's template in the canonical pose as a signed distance (×50 per model unit, sign by
    fast winding number) sampled on a ``lattice``³ grid and interpolated
    (`pipeline.build.fields.template_fields`). Measured:

    - MISE against a dense grid at ``resolution``: evaluations, ratio, Chamfer distance between
      the two surfaces as a fraction of the head size (largest extent);
    - ``template_*``: the whole build at the defaults on the analytic fields;
    - ``small_*``: the same surface, but colour, normals and bases from an untrained ``small``
      GANHead (real network costs), and the small G's throughput, from which
      ``small_extract_seconds_estimate`` (MISE evaluations / throughput + marching cubes) and
      ``small_build_seconds_estimate`` (the build from codes to `AvatarAsset`) follow.

    Args:
        resolution: final grid resolution.
        dense: also evaluate the dense grid (ratio and Chamfer).
        build: also time the full builds.
        start: coarsest MISE resolution.
        samples: surface samples of the analytic signed distance.
        lattice: lattice of the analytic field (0 = exact evaluation, much slower).

    Returns:
        flat metrics (seconds, counts, ratios).
    """
    import dataclasses
    import tempfile

    import torch

    from pipeline.build.fields import template_fields
    from pipeline.geometry.extract import dense_occupancy, mise_occupancy, surface_from_grid
    from pipeline.model.ganhead import GANHead
    from pipeline.model.head_model import load_head_model

    head = load_head_model()
    t0 = time.perf_counter()
    fields = template_fields(head, samples=samples, lattice=lattice or None)
    out: dict[str, Any] = {
        "resolution": resolution,
        "torch_threads": torch.get_num_threads(),
        "analytic_setup_seconds": round(time.perf_counter() - t0, 2),
    }
    grid = grid_around(fields.flame_vertices, resolution, 1.1)
    t0 = time.perf_counter()
    mise = mise_occupancy(fields.occupancy, grid, start)
    out["mise_seconds"] = round(time.perf_counter() - t0, 2)
    out["mise_evaluations"] = mise.n_evaluations
    out["dense_evaluations"] = grid.n_points
    out["mise_ratio"] = round(mise.n_evaluations / grid.n_points, 4)
    t0 = time.perf_counter()
    surf_m = surface_from_grid(mise, anchors=fields.anchors)
    mc_seconds = time.perf_counter() - t0
    out["marching_cubes_seconds"] = round(mc_seconds, 2)
    out["surface_faces"] = int(surf_m.faces.shape[0])
    out["watertight"] = surf_m.watertight
    if dense:
        t0 = time.perf_counter()
        full = dense_occupancy(fields.occupancy, grid)
        out["dense_seconds"] = round(time.perf_counter() - t0, 2)
        surf_d = surface_from_grid(full, anchors=fields.anchors)
        size = float(np.max(np.ptp(surf_d.points, axis=0)))
        chamfer = _chamfer(surf_m.points, surf_d.points)
        out["chamfer_model_units"] = round(chamfer, 7)
        out["chamfer_fraction_of_head"] = round(chamfer / size, 7)
        out["identical_to_dense"] = bool(
            np.array_equal(surf_m.points, surf_d.points) and np.array_equal(surf_m.faces, surf_d.faces)
        )
    if build:
        settings = BuildSettings(extract=ExtractSettings(resolution=resolution, mise_start=min(start, resolution)))
        maps = rig_maps_of(head)
        with tempfile.TemporaryDirectory() as tmp:
            t0 = time.perf_counter()
            asset = build_from_fields(fields, settings, tmp, asset_id="bench", rig_maps=maps)
            out["template_build_seconds"] = round(time.perf_counter() - t0, 2)
            for stage, sec in asset.metadata["build"]["seconds"].items():
                out[f"template_{stage}_seconds"] = sec
            out["template_lod_faces"] = ",".join(str(n) for n in asset.metadata["lod_faces"])
            model = GANHead.from_preset("small", 1, head_model=head, seed=0).eval()
            p = model.preset
            net = ganhead_fields(model, np.zeros(p.dim_shape), np.zeros(p.dim_detail), np.zeros(p.dim_color))
            probe = grid.points(np.random.default_rng(0).integers(0, resolution + 1, (262_144, 3)))
            net.occupancy(probe[:4096])  # warm up
            t0 = time.perf_counter()
            net.occupancy(probe)
            rate = probe.shape[0] / (time.perf_counter() - t0)
            out["small_occupancy_points_per_second"] = round(rate)
            hybrid = dataclasses.replace(
                fields, color=net.color, normal=net.normal, bases=net.bases, surface=net.surface
            )
            t0 = time.perf_counter()
            asset = build_from_fields(hybrid, settings, tmp, asset_id="bench_small", rig_maps=maps)
            total = time.perf_counter() - t0
            seconds = asset.metadata["build"]["seconds"]
            for stage, sec in seconds.items():
                if stage != "extract":
                    out[f"small_{stage}_seconds"] = sec
            extract = mise.n_evaluations / rate + mc_seconds
            out["small_extract_seconds_estimate"] = round(extract, 2)
            out["small_build_seconds_estimate"] = round(total - seconds["extract"] + extract, 2)
    return out
