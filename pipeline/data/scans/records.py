"""What ingest produces: `Normalization` (scan frame → model frame), `Scan` (a normalised,
textured mesh) and the raw mesh record the readers return.
"""

from __future__ import annotations

from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import numpy as np

from pipeline.data.scans.flame_params import FlameParams


@dataclass(frozen=True)
class Normalization:
    """The map from the scan file's frame and units into the model frame: ``v = scale · R · p + translation``.

    Attributes:
        rotation: (3, 3) float64 proper rotation (identity, or FaceVerse's y/z flip).
        scale: model metres per scan unit.
        translation: (3,) float64 metres.
        rule: how it was chosen, e.g. ``"flame"`` or ``"units:mm, centred x/z"``.
    """

    rotation: np.ndarray
    scale: float
    translation: np.ndarray
    rule: str

    def to_model(self, points: np.ndarray) -> np.ndarray:
        """(N, 3) scan-frame points → (N, 3) float64 model-frame points (metres)."""
        return self.scale * (np.asarray(points, np.float64) @ self.rotation.T) + self.translation

    def to_scan(self, points: np.ndarray) -> np.ndarray:
        """(N, 3) model-frame points (metres) → (N, 3) float64 points in the scan file's frame and units."""
        return ((np.asarray(points, np.float64) - self.translation) / self.scale) @ self.rotation

    def to_dict(self) -> dict[str, Any]:
        return {
            "rotation": self.rotation.tolist(),
            "scale": self.scale,
            "translation": self.translation.tolist(),
            "rule": self.rule,
        }


@dataclass
class Scan:
    """One textured scan in the model frame.

    Attributes:
        id: the scan id (safe as a file name).
        vertices: (V, 3) float64 positions, model frame (metres, Y up, face +Z).
        faces: (F, 3) int64 triangles, wound outwards.
        vertex_colors: (V, 3) float32 RGB in [0, 1] as stored in the file (not linearised), or None.
        uvs: (T, 2) float32 texture coordinates (origin bottom-left, v up), or None.
        uv_faces: (F, 3) int64 indices into ``uvs`` per face corner, or None.
        texture: (H, W, 3) float32 RGB in [0, 1], row 0 at the top (v = 1), or None.
        flame: the FLAME parameters, or None (unfitted).
        source: the mesh file.
        normalization: what mapped the file's points into the model frame.
        files: every file that was read (mesh, materials, textures, parameters).
        layout: ``"ganhead"`` (ours) or ``"faceverse"``.
        warnings: things that were repaired or ignored (flipped faces, ignored face colours …).
    """

    id: str
    vertices: np.ndarray
    faces: np.ndarray
    vertex_colors: np.ndarray | None
    uvs: np.ndarray | None
    uv_faces: np.ndarray | None
    texture: np.ndarray | None
    flame: FlameParams | None
    source: Path
    normalization: Normalization
    files: tuple[Path, ...] = ()
    layout: str = "ganhead"
    warnings: tuple[str, ...] = ()

    @property
    def has_color(self) -> bool:
        """True when colours can be sampled (a texture with UVs, or vertex colours)."""
        return (self.texture is not None and self.uvs is not None) or self.vertex_colors is not None


@dataclass
class _MeshData:
    """A mesh as read, in the file's frame and units (internal)."""

    vertices: np.ndarray
    faces: np.ndarray
    vertex_colors: np.ndarray | None = None
    uvs: np.ndarray | None = None
    uv_faces: np.ndarray | None = None
    texture: np.ndarray | None = None
    files: list[Path] = field(default_factory=list)
    warnings: list[str] = field(default_factory=list)
