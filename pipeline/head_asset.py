"""The FLAME-layout head model as an `AvatarAsset` (numpy only; no torch).

- identity: β applied to the template (``v_template + shapedirs[..., :B] @ β``); joints from the
  regressor; the bind pose is the zero pose (mouth as modelled, ψ = 0);
- lod0 is the full head mesh with the model's UVs (``vt``/``ft``, xatlas when absent); coarser
  LODs come from the pipeline's one simplifier (`pipeline.geometry.lod.simplify_mesh`): each LOD
  vertex takes the mean of the lod0 vertices collapsed into it (`collapse_average`: skin weights,
  blendshape offsets, colours) and gets its own atlas (`pipeline.geometry.uv.unwrap`, packed for
  its texture size, as every GANHead LOD);
- skin weights reduced to 4 sorted, normalised influences;
- blendshapes: ``exp_00..49`` = ``shapedirs[:, :, 300:350]``, ``pose_00..35`` = ``posedirs``, and,
  when the model has ARKit maps, the 52 ARKit units, each the deformation of ARKit weight 1
  (ψ part through the expression shapes plus the baked joint rotation of jaw/eye units, skinned
  with the asset's own 4-influence LBS), so an ARKit-only consumer sees the jaw open;
- textures: a procedural albedo (skin tone, lip tint from the lip landmarks, eyes) rasterised into
  each LOD's UV layout (`pipeline.geometry.bake.bake_vertex_colors`) and a flat tangent-space
  normal map, 8-bit PNGs in ``texture_dir``, LOD k at ``texture_sizes[k]`` (``bake.texture_sizes``,
  the same rule as every other mode).

Frame: metres, Y up, face towards +Z (the head model's frame is the asset frame).
"""

from __future__ import annotations

import hashlib
import re
from collections.abc import Sequence
from pathlib import Path
from typing import Protocol

import numpy as np

from exporters.textures import write_image
from pipeline.asset import JOINT_NAMES, AvatarAsset, LodMesh, RigMaps, Skeleton
from pipeline.asset_names import EXPRESSION_NAMES, POSE_NAMES
from pipeline.errors import UserError
from pipeline.geometry.attributes import sparse_shape, top_influences, vertex_normals
from pipeline.geometry.bake import FLAT_NORMAL, bake_vertex_colors
from pipeline.geometry.lod import build_lods, collapse_average
from pipeline.geometry.skinning import skin_lod
from pipeline.geometry.uv import DEFAULT_PADDING, unwrap

EXPRESSION_COLUMNS = slice(300, 350)
DEFAULT_LOD_FRACTIONS = (0.5, 0.25, 0.1)  # lod1..lod3 triangle budgets as fractions of lod0
DEFAULT_SKIN_TONE = (0.90, 0.72, 0.60)
LIP_TINT = np.array([0.62, 0.28, 0.30])


class HeadModelLike(Protocol):
    """The fields of `pipeline.model.head_model.HeadModel` this module reads."""

    v_template: np.ndarray
    faces: np.ndarray
    shapedirs: np.ndarray
    posedirs: np.ndarray
    j_regressor: np.ndarray
    weights: np.ndarray
    parents: np.ndarray
    uvs: np.ndarray | None
    uv_faces: np.ndarray | None
    part_ids: np.ndarray | None
    part_names: tuple[str, ...]
    landmarks: dict[str, int]
    arkit_names: tuple[str, ...]
    arkit_to_expression: np.ndarray | None
    arkit_to_pose: np.ndarray | None
    sha256: str


# ---------------------------------------------------------------------------------------- helpers


def albedo_vertex_colors(
    points: np.ndarray, model: HeadModelLike, skin_tone: Sequence[float] = DEFAULT_SKIN_TONE
) -> np.ndarray:
    """(V, 3) float32 albedo per vertex: skin tone, a lip tint around the lip landmarks, eyes.

    Args:
        points: (V, 3) the model's vertices (metres, asset frame).
        model: supplies ``landmarks`` (``upper_lip``, ``lower_lip``, ``mouth_left/right``) and parts.
        skin_tone: linear-ish RGB in [0, 1].
    """
    colors = np.tile(np.asarray(skin_tone, dtype=np.float64), (points.shape[0], 1))
    lm = model.landmarks
    lips = [lm[k] for k in ("upper_lip", "lower_lip") if k in lm]
    if lips:
        centre = points[lips].mean(axis=0)
        half_width = (
            0.5 * float(np.linalg.norm(points[lm["mouth_left"]] - points[lm["mouth_right"]]))
            if {"mouth_left", "mouth_right"} <= lm.keys()
            else 0.025
        )
        height = (
            max(0.008, abs(float(points[lm["upper_lip"], 1] - points[lm["lower_lip"], 1]))) if len(lips) == 2 else 0.012
        )
        d = (points - centre) / np.array([1.1 * max(half_width, 1e-3), height, 0.02])
        mask = np.exp(-(np.sum(d**2, axis=1) ** 2))[:, None]
        colors = colors * (1 - 0.5 * mask) + LIP_TINT * 0.5 * mask
    if model.part_ids is not None:
        for side in ("left_eye", "right_eye"):
            if side not in model.part_names:
                continue
            idx = np.nonzero(np.asarray(model.part_ids) == model.part_names.index(side))[0]
            if idx.size == 0:
                continue
            eye = points[idx]
            radius = max(float(np.ptp(eye[:, 1])) / 2, 1e-3)
            front = eye[:, 2] - eye[:, 2].max()
            iris = np.clip(1.0 + front / (0.35 * radius), 0.0, 1.0)[:, None]
            colors[idx] = np.array([0.92, 0.90, 0.88]) * (1 - iris) + np.array([0.25, 0.16, 0.10]) * iris
    return np.clip(colors, 0.0, 1.0).astype(np.float32)


def _face_parts(model: HeadModelLike, faces: np.ndarray, vertex_parts: np.ndarray | None) -> dict[str, np.ndarray]:
    if vertex_parts is None or not model.part_names:
        return {"skin": np.arange(len(faces), dtype=np.int32)}
    face_part = vertex_parts[faces[:, 0]]
    return {
        name: np.nonzero(face_part == i)[0].astype(np.int32)
        for i, name in enumerate(model.part_names)
        if np.any(face_part == i)
    }


def _write_lod_textures(
    name: str, uvs: np.ndarray, uv_faces: np.ndarray, faces: np.ndarray, colors: np.ndarray, size: int, folder: Path
) -> dict[str, Path]:
    albedo = bake_vertex_colors(uvs, uv_faces, faces, colors, size)
    normal = np.broadcast_to(np.asarray(FLAT_NORMAL, np.float32), (size, size, 3))
    return {
        "albedo": write_image(albedo, folder / f"{name}_albedo.png"),
        "normal": write_image(normal, folder / f"{name}_normal.png", color_space="raw"),
    }


def _check_model(model: HeadModelLike) -> None:
    v = model.v_template.shape[0]
    if tuple(model.parents.tolist()) != (-1, 0, 1, 1, 1) or model.weights.shape != (v, len(JOINT_NAMES)):
        raise UserError(
            "head model: kintree/weights: expected the FLAME joints (root, neck, jaw, left eye, right eye), "
            f"got parents {model.parents.tolist()} and weights {model.weights.shape}"
        )


def _betas(model: HeadModelLike, betas: np.ndarray | None, betas_seed: int | None, n_betas: int) -> np.ndarray:
    if betas is not None:
        beta = np.asarray(betas, dtype=np.float64).reshape(-1)
        if beta.shape[0] > 300 or not np.isfinite(beta).all():
            raise UserError(f"betas: expected at most 300 finite identity coefficients, got {beta.shape[0]}")
        return beta
    if betas_seed is None:
        return np.zeros(n_betas)
    return np.random.default_rng(betas_seed).standard_normal(n_betas)


# ------------------------------------------------------------------------------------------- main


def head_asset(
    model: HeadModelLike,
    texture_dir: str | Path,
    *,
    asset_id: str = "head",
    betas: np.ndarray | None = None,
    betas_seed: int | None = None,
    n_betas: int = 100,
    lod_face_budgets: Sequence[int] | None = None,
    texture_sizes: Sequence[int] = (512,),
    skin_tone: Sequence[float] = DEFAULT_SKIN_TONE,
    padding: int = DEFAULT_PADDING,
    texture_size: int | None = None,
) -> AvatarAsset:
    """Turn a FLAME-layout head model into a rigged, textured AvatarAsset.

    Args:
        model: the head model (`pipeline.model.head_model.HeadModel`), metres, asset frame.
        texture_dir: folder for ``<lod>_albedo.png`` and ``<lod>_normal.png``.
        asset_id: USD-safe identifier (letters, digits, underscores; not starting with a digit).
        betas: (B,) float identity coefficients (B ≤ 300); overrides ``betas_seed``.
        betas_seed: seed of β ~ N(0, I) with ``n_betas`` entries; None and no betas → β = 0.
        n_betas: length of the sampled β.
        lod_face_budgets: triangle budgets of lod1, lod2, …; default 50 %, 25 %, 10 % of lod0.
            Budgets not below the previous LOD's are skipped.
        texture_sizes: albedo/normal size in pixels per entry of ``lod_face_budgets`` (as
            ``bake.texture_sizes`` pairs with ``lod.faces``): lod0 takes the first, a simplified
            LOD its budget's; the last repeats when there are fewer sizes than budgets.
        skin_tone: albedo RGB in [0, 1].
        padding: gap around the xatlas charts of the simplified LODs, texels.
        texture_size: shorthand for ``texture_sizes=[texture_size]`` (every LOD that size).

    Returns:
        the asset: lod0 (full mesh) and the coarser LODs, skeleton at J(β), rig maps when the
        model has ARKit maps, metadata (source ``head``, seed, latent_hash, betas, model_hash,
        lod_face_budgets).
    """
    if not re.fullmatch(r"[A-Za-z_][A-Za-z0-9_]*", asset_id):
        raise UserError(
            f"asset_id: expected letters, digits and underscores (not starting with a digit), got {asset_id!r}"
        )
    _check_model(model)
    texture_dir = Path(texture_dir)
    beta = _betas(model, betas, betas_seed, n_betas)
    v_shaped = model.v_template.astype(np.float64) + model.shapedirs[:, :, : beta.shape[0]].astype(np.float64) @ beta
    faces = np.asarray(model.faces, dtype=np.int32)

    joints = np.asarray(model.j_regressor, dtype=np.float64) @ v_shaped
    parents = np.asarray(model.parents, dtype=np.int64)
    bind = np.tile(np.eye(4), (len(JOINT_NAMES), 1, 1))
    bind[:, :3, 3] = joints
    rest = bind.copy()
    rest[1:, :3, 3] = joints[1:] - joints[parents[1:]]
    skeleton = Skeleton(JOINT_NAMES, parents.copy(), bind, rest)

    # dense lod0 offsets (V, 3) per shape, in export order
    dense: list[tuple[str, str, np.ndarray]] = []
    expr = model.shapedirs[:, :, EXPRESSION_COLUMNS].astype(np.float64)
    dense += [(name, "expression", expr[:, :, i]) for i, name in enumerate(EXPRESSION_NAMES)]
    dense += [(name, "pose", model.posedirs[:, :, i].astype(np.float64)) for i, name in enumerate(POSE_NAMES)]
    ji0, jw0 = top_influences(model.weights)
    lod0_points = v_shaped.astype(np.float32)

    rig_maps = RigMaps.of_head_model(model)
    if rig_maps is not None:
        base = LodMesh(
            "lod0", lod0_points, faces, np.zeros((1, 2), np.float32), np.zeros_like(faces), ji0, jw0,
            blendshapes=[sparse_shape(n, d, g, 0.0) for n, g, d in dense],
        )  # fmt: skip
        n_e = min(expr.shape[2], rig_maps.arkit_to_expression.shape[1])
        for i, name in enumerate(rig_maps.arkit_names):
            psi = rig_maps.arkit_to_expression[i].astype(np.float64)
            if np.any(rig_maps.arkit_to_pose[i] != 0):  # joint units: bake the skinned rotation
                moved = skin_lod(base, skeleton, rig_maps.arkit_to_pose[i], psi)
                dense.append((name, "arkit", moved - lod0_points.astype(np.float64)))
            else:  # pure expression units are linear in ψ
                dense.append((name, "arkit", expr[:, :, :n_e] @ psi[:n_e]))

    colors0 = albedo_vertex_colors(v_shaped, model, skin_tone).astype(np.float64)
    parts0 = None if model.part_ids is None else np.asarray(model.part_ids, dtype=np.int64)
    sizes = [int(texture_size)] if texture_size is not None else [int(size) for size in texture_sizes] or [512]

    def size_of(k: int) -> int:
        return sizes[min(k, len(sizes) - 1)]

    if model.uvs is not None and model.uv_faces is not None:
        uvs0, uv_faces0 = np.asarray(model.uvs, np.float32), np.asarray(model.uv_faces, np.int32)
    else:
        layout = unwrap(lod0_points, faces, size_of(0), padding)
        uvs0, uv_faces0 = layout.uvs, layout.uv_faces

    lods = [
        LodMesh(
            name="lod0",
            points=lod0_points,
            faces=faces,
            uvs=uvs0,
            uv_faces=uv_faces0,
            joint_indices=ji0,
            joint_weights=jw0,
            normals=vertex_normals(lod0_points, faces),
            blendshapes=[sparse_shape(n, d, g) for n, g, d in dense],
            textures=_write_lod_textures("lod0", uvs0, uv_faces0, faces, colors0, size_of(0), texture_dir),
            face_parts=_face_parts(model, faces, parts0),
        )
    ]

    budgets = (
        [int(round(f * len(faces))) for f in DEFAULT_LOD_FRACTIONS]
        if lod_face_budgets is None
        else list(lod_face_budgets)
    )
    written_budgets = [len(faces)]
    kept = [(i, int(b)) for i, b in enumerate(budgets) if 4 <= b < len(faces)]
    kept = [(i, b) for k, (i, b) in enumerate(kept) if k == 0 or b < kept[k - 1][1]]
    names = model.part_names if parts0 is not None and model.part_names else ("skin",)
    face_part0 = None if parts0 is None or not model.part_names else parts0[faces[:, 0]]
    levels = build_lods(v_shaped, faces, face_part0, names, [b for _, b in kept]) if kept else []
    for (index, budget), level in zip(kept, levels, strict=True):
        avg = collapse_average(level.collapse_map, level.n_points)
        ji, jw = top_influences(avg @ model.weights.astype(np.float64))
        name = f"lod{len(lods)}"
        size = size_of(index)
        layout = unwrap(level.points, level.faces, size, padding)
        lods.append(
            LodMesh(
                name=name,
                points=level.points,
                faces=level.faces,
                uvs=layout.uvs,
                uv_faces=layout.uv_faces,
                joint_indices=ji,
                joint_weights=jw,
                normals=vertex_normals(level.points, level.faces),
                blendshapes=[sparse_shape(n, avg @ d, g) for n, g, d in dense],
                textures=_write_lod_textures(
                    name, layout.uvs, layout.uv_faces, level.faces, avg @ colors0, size, texture_dir
                ),
                face_parts=level.part_faces(),
            )
        )
        written_budgets.append(budget)

    beta32 = beta.astype(np.float32)
    return AvatarAsset(
        asset_id=asset_id,
        lods=lods,
        skeleton=skeleton,
        rig_maps=rig_maps,
        metadata={
            "source": "head",
            "seed": betas_seed if betas is None else None,
            "latent_hash": hashlib.sha256(beta32.tobytes()).hexdigest()[:16],
            "betas": [float(b) for b in beta32],
            "model_hash": model.sha256,
            "lod_face_budgets": written_budgets,
        },
    )
