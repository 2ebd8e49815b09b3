"""Loading one scan (`load_scan`): read by its suffix, checked, normalised into the model frame."""

from __future__ import annotations

from pathlib import Path

import numpy as np

from pipeline.data.scans.common import (
    FACEVERSE_FLIP,
    FITTED_EXTENT_M,
    HEAD_EXTENT_M,
    MESH_SUFFIXES,
    SAFE_ID,
    UNIT_FACTORS,
    ScanError,
    is_safe_id,
)
from pipeline.data.scans.flame_params import FlameParams, load_flame_params
from pipeline.data.scans.obj import read_obj
from pipeline.data.scans.ply_gltf import read_trimesh
from pipeline.data.scans.records import Normalization, Scan, _MeshData


def _check_mesh(path: Path, data: _MeshData) -> None:
    v, f = data.vertices, data.faces
    if v.ndim != 2 or v.shape[1] != 3 or len(v) == 0:
        raise ScanError(path, "vertices", f"expected (V, 3) positions, got shape {v.shape}")
    bad = ~np.isfinite(v).all(axis=1)
    if bad.any():
        raise ScanError(
            path, "vertices", f"{int(bad.sum())} vertices have NaN/Inf coordinates (first: {int(np.argmax(bad))})"
        )
    if len(f) == 0:
        raise ScanError(path, "faces", "no faces")
    if f.min() < 0 or f.max() >= len(v):
        raise ScanError(path, "faces", f"vertex index out of range 0..{len(v) - 1}")
    if data.vertex_colors is not None:
        if data.vertex_colors.shape != (len(v), 3):
            raise ScanError(path, "vertex_colors", f"expected ({len(v)}, 3), got {data.vertex_colors.shape}")
        if not np.isfinite(data.vertex_colors).all():
            raise ScanError(path, "vertex_colors", "contains NaN or Inf")
    if data.uvs is not None:
        if not np.isfinite(data.uvs).all():
            raise ScanError(path, "uvs", "texture coordinates contain NaN or Inf")
        if data.uv_faces is None or data.uv_faces.shape != f.shape or data.uv_faces.max() >= len(data.uvs):
            raise ScanError(path, "uv_faces", "texture coordinate indices do not match the faces")
    if data.texture is not None and not np.isfinite(data.texture).all():
        raise ScanError(path, "texture", "contains NaN or Inf")


def _normalization(path: Path, vertices: np.ndarray, params: FlameParams | None, layout: str) -> Normalization:
    used = vertices
    rotation = np.eye(3)
    pre = np.zeros(3)
    rules = []
    if layout == "faceverse":
        rotation = FACEVERSE_FLIP.copy()
        flipped = used @ rotation.T
        pre = np.array([0.0, 0.0, -(flipped[:, 2].max() + flipped[:, 2].min()) / 2])
        rules.append("faceverse: flip y/z, centre z")
    if params is not None:
        scale = 1.0 / params.scale
        translation = (pre - params.transl.astype(np.float64)) / params.scale
        rules.append("flame: (p - transl) / scale")
    else:
        extent = float((used.max(axis=0) - used.min(axis=0)).max())
        unit = next(((f, n) for f, n in UNIT_FACTORS if HEAD_EXTENT_M[0] <= extent * f < HEAD_EXTENT_M[1]), None)
        if unit is None:
            raise ScanError(
                path,
                "vertices",
                f"the scan is {extent:.4g} units across; no unit (m, dm, cm, mm) makes that "
                f"{HEAD_EXTENT_M[0]}-{HEAD_EXTENT_M[1]} m, as a head or bust is",
            )
        scale = unit[0]
        moved = used @ rotation.T + pre
        lo, hi = moved.min(axis=0), moved.max(axis=0)
        centre = (lo + hi) / 2
        translation = scale * (pre - np.array([centre[0], 0.0, centre[2]]))
        rules.append(f"units: {unit[1]}, bbox centred in x/z")
    return Normalization(rotation, float(scale), translation, "; ".join(rules))


def load_scan(
    mesh_path: str | Path,
    params_path: str | Path | None = None,
    *,
    scan_id: str | None = None,
    layout: str = "ganhead",
    root: str | Path | None = None,
    check_inside: bool = True,
) -> Scan:
    """Read one scan and its FLAME parameters, validate it and move it into the model frame.

    Args:
        mesh_path: ``.obj``, ``.ply``, ``.glb`` or ``.gltf`` file.
        params_path: FLAME parameters (``.npz``, ``.json``, ``.pkl``), or None for an unfitted scan.
        scan_id: the id (default: the file stem); must be safe as a file name.
        layout: ``"ganhead"`` or ``"faceverse"`` (selects GANHead's flip, see the module docstring).
        root: folder that referenced files must stay inside (default: the mesh's folder).
        check_inside: run the winding-number decidability check (and flip inward-wound faces).

    Returns:
        The `Scan`, in the model frame.

    Raises:
        ScanError: with the one-line reason.
    """
    from pipeline.data.occupancy import check_inside as run_inside_check

    mesh_path = Path(mesh_path)
    scan_id = scan_id if scan_id is not None else mesh_path.stem
    if not is_safe_id(scan_id):
        raise ScanError(mesh_path, "id", f"{scan_id!r} is not a safe scan id ({SAFE_ID.pattern}, no '..')")
    if layout not in ("ganhead", "faceverse"):
        raise ValueError(f"layout: expected 'ganhead' or 'faceverse', got {layout!r}")
    suffix = mesh_path.suffix.lower()
    if suffix not in MESH_SUFFIXES:
        raise ScanError(
            mesh_path, "format", f"unsupported mesh format {suffix!r} (expected {', '.join(MESH_SUFFIXES)})"
        )
    if not mesh_path.is_file():
        raise ScanError(mesh_path, "file", "not found")
    data = read_obj(mesh_path, root) if suffix == ".obj" else read_trimesh(mesh_path, root)
    _check_mesh(mesh_path, data)
    params = None
    if params_path is not None:
        params = load_flame_params(params_path)
        data.files.append(Path(params_path))
    norm = _normalization(mesh_path, data.vertices, params, layout)
    vertices = norm.to_model(data.vertices)
    faces = data.faces
    uv_faces = data.uv_faces
    if params is not None:
        extent = float((vertices.max(axis=0) - vertices.min(axis=0)).max())
        if not FITTED_EXTENT_M[0] <= extent <= FITTED_EXTENT_M[1]:
            raise ScanError(
                params_path or mesh_path,
                "scale",
                f"with scale {params.scale:g} and transl {params.transl.tolist()} the scan is {extent:.3g} m across; "
                f"expected a head ({FITTED_EXTENT_M[0]}-{FITTED_EXTENT_M[1]} m)",
            )
    warnings = list(data.warnings)
    if check_inside:
        result = run_inside_check(vertices, faces)
        if not result.decidable:
            raise ScanError(mesh_path, "faces", result.reason)
        if result.inverted:
            faces = faces[:, ::-1].copy()
            uv_faces = None if uv_faces is None else uv_faces[:, ::-1].copy()
            warnings.append("faces were wound inwards and have been flipped")
    return Scan(
        id=scan_id,
        vertices=vertices,
        faces=np.ascontiguousarray(faces, np.int64),
        vertex_colors=data.vertex_colors,
        uvs=data.uvs,
        uv_faces=uv_faces,
        texture=data.texture,
        flame=params,
        source=mesh_path,
        normalization=norm,
        files=tuple(dict.fromkeys(data.files)),
        layout=layout,
        warnings=tuple(dict.fromkeys(warnings)),
    )
