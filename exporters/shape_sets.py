"""Which blendshape sets each LOD carries (expression, pose correctives, ARKit), and which pose
correctives are worth writing.

Engines strip morph targets from distant LODs (a head a few hundred pixels tall shows no
pose corrective), so a set can stop at a LOD: ``lods["pose"] = 1`` writes the pose correctives
on lod0 only, ``lods["expression"] = 2`` the expression shapes on lod0 and lod1. A LOD without a
set still skins and poses through its joints; only that set's shapes are absent (a USD mesh's
``skel:blendShapes`` lists what it has; a glb states its LOD's sets in
``asset.extras.ganhead.blendshapeSets``).

A pose corrective (FLAME's 36-d feature R − I, nine entries per joint of neck, jaw, left_eye,
right_eye) is written only when it moves some point of the LOD by at least ``pose_min_peak``
metres at the feature's full reach (1 for an off-diagonal entry, 2 for a diagonal one): leaving
one out changes no point by more than that at any pose. Learned bases give every entry a small,
nearly uniform residue (the embedded head model itself has correctives on two jaw entries only),
and these shapes would otherwise store every point of the LOD.

Pure Python (no pxr), shared by the USD and glTF exporters.
"""

from __future__ import annotations

from collections.abc import Mapping, Sequence
from dataclasses import dataclass, field
from typing import TypeVar

import numpy as np

from pipeline.asset_names import POSE_NAMES

SETS = ("expression", "pose", "arkit")
EVERY_LOD = 1 << 16
POSE_DIAGONAL = (0, 4, 8)  # entries of each joint's flattened 3x3 block of R - I on its diagonal
T = TypeVar("T")


def _every_lod() -> dict[str, int]:
    return dict.fromkeys(SETS, EVERY_LOD)


@dataclass(frozen=True)
class ShapeSets:
    """Blendshape sets per LOD.

    Attributes:
        lods: set name (``expression``, ``pose``, ``arkit``) → how many LODs, finest first,
            carry it (0: none; missing: every LOD).
        pose_min_peak: metres; a pose corrective that moves no point this far at full reach is
            left out (0 keeps every one).
    """

    lods: Mapping[str, int] = field(default_factory=_every_lod)
    pose_min_peak: float = 0.0

    def carries(self, group: str, lod_index: int) -> bool:
        """True when the LOD at ``lod_index`` (0 = lod0) carries set ``group``."""
        return lod_index < int(self.lods.get(group, EVERY_LOD))

    def select(self, shapes: Sequence[T], lod_index: int) -> list[T]:
        """The shapes (`pipeline.asset.BlendShape`: ``name``, ``group``, ``offsets`` in metres at
        unit coefficient) written on the LOD at ``lod_index``, in order."""
        out = []
        for shape in shapes:
            group = shape.group  # type: ignore[attr-defined]
            if not self.carries(group, lod_index):
                continue
            if group == "pose" and self.pose_min_peak > 0 and pose_peak(shape) < self.pose_min_peak:
                continue
            out.append(shape)
        return out

    def by_lod(self, lod_names: Sequence[str]) -> dict[str, list[str]]:
        """LOD name → the sets it carries (for the files' metadata)."""
        return {name: [g for g in SETS if self.carries(g, i)] for i, name in enumerate(lod_names)}


def pose_peak(shape: object) -> float:
    """Metres: the largest offset of a pose corrective at its feature's full reach (2 on the diagonal, else 1)."""
    offsets = np.asarray(shape.offsets, dtype=np.float64)  # type: ignore[attr-defined]
    if not len(offsets):
        return 0.0
    name = shape.name  # type: ignore[attr-defined]
    reach = 2.0 if name in POSE_NAMES and POSE_NAMES.index(name) % 9 in POSE_DIAGONAL else 1.0
    return float(np.linalg.norm(offsets, axis=1).max()) * reach
