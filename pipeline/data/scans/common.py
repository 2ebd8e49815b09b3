"""What every part of scan ingest shares: id and file-name rules, limits, `ScanError` and
`SkippedScan`, and the containment of referenced files inside the dataset folder.
"""

from __future__ import annotations

import re
from dataclasses import dataclass
from pathlib import Path

import numpy as np

SAFE_ID = re.compile(r"^[A-Za-z0-9][A-Za-z0-9_.-]{0,63}$")
MESH_SUFFIXES = (".obj", ".ply", ".glb", ".gltf")
PARAM_SUFFIXES = (".npz", ".json", ".pkl")
INDEX_COLUMNS = ("id", "identity", "expression", "hair_family")
N_BETAS = 100
N_EXPRESSION = 50
POSE_DIM = 15
UNIT_FACTORS: tuple[tuple[float, str], ...] = ((1.0, "m"), (0.1, "dm"), (0.01, "cm"), (0.001, "mm"))
HEAD_EXTENT_M = (0.1, 1.0)  # longest bbox side of a head or bust, metres (unit detection)
FITTED_EXTENT_M = (0.05, 2.0)  # sanity range after applying FLAME scale/transl
MAX_TEXTURE_PIXELS = 1 << 26  # all textures of one scan together (float32 RGB: 768 MiB)
DEFAULT_KD = 0.8  # MTL's default diffuse colour, for faces without a material in a coloured file
FACEVERSE_FLIP = np.diag([1.0, -1.0, -1.0])


class ScanError(Exception):
    """A scan that cannot be used: ``<path>: <field>: <what was wrong>``."""

    def __init__(self, path: str | Path, field: str, what: str) -> None:
        self.path = str(path)
        self.field = field
        self.what = what
        super().__init__(self.line)

    @property
    def line(self) -> str:
        """The one-line reason."""
        return f"{self.path}: {self.field}: {self.what}"


@dataclass(frozen=True)
class SkippedScan:
    """A scan left out of a dataset run, with its one-line reason.

    Attributes:
        id: the scan id as found (may be unsafe; never used as a file name).
        path: the file or folder at fault.
        field: what in it was wrong (a key, a line, ``faces``, ``vertices`` …).
        reason: what was wrong.
    """

    id: str
    path: str
    field: str
    reason: str

    @property
    def line(self) -> str:
        """``<path>: <field>: <reason>``."""
        return f"{self.path}: {self.field}: {self.reason}"

    @classmethod
    def from_error(cls, scan_id: str, err: ScanError) -> SkippedScan:
        return cls(scan_id, err.path, err.field, err.what)

    def to_dict(self) -> dict[str, str]:
        return {"id": self.id, "path": self.path, "field": self.field, "reason": self.reason, "line": self.line}


def is_safe_id(scan_id: str) -> bool:
    """True when ``scan_id`` may become a file name: `SAFE_ID`, no ``..``."""
    return bool(SAFE_ID.match(scan_id)) and ".." not in scan_id


def _inside(path: Path, root: Path) -> bool:
    try:
        return path.resolve().is_relative_to(root.resolve())
    except (OSError, RuntimeError):
        return False


def _find_referenced(ref: str, base: Path, root: Path) -> Path | None:
    """A file named in an OBJ/MTL/PLY: relative to ``base``, else its bare name in ``base``; inside ``root``."""
    ref = ref.strip().strip('"').replace("\\", "/")
    if not ref:
        return None
    absolute = ref.startswith("/") or re.match(r"^[A-Za-z]:/", ref) is not None
    candidates = [Path(ref) if absolute else base / ref, base / ref.rsplit("/", 1)[-1]]
    for cand in candidates:
        if cand.is_file() and _inside(cand, root):
            return cand
    return None
