"""The crowd layout: every delivered avatar on a grid, with a LOD per placement, as ``OUT/crowd.usda``.

Avatars are placed in index order, row by row, ``ceil(sqrt(n))`` to a row, centred on the origin
left to right. The first row stands at the origin facing the viewer; each further row stands one
cell behind the previous one (towards -Z when the avatars are Y up and face +Z; towards +Y when
they are Z up and face -Y) and uses the next coarser LOD, the way a crowd is dressed for a camera
in front of it: row 0 shows ``lod0``, row 1 ``lod1``, … down to the coarsest LOD. A cell is the
largest avatar's footprint (its lod0 box) plus `MARGIN` metres.
"""

from __future__ import annotations

import math
from collections.abc import Mapping, Sequence
from pathlib import Path
from typing import Any

from exporters.usd.crowd import Placement, crowd_text

CROWD_FILE = "crowd.usda"
MARGIN = 0.15  # metres between neighbouring avatars' boxes


def crowd_placements(entries: Sequence[Mapping[str, Any]]) -> tuple[list[Placement], str, float]:
    """The placements of the delivered avatars, and the crowd's up axis and metres per unit.

    Args:
        entries: manifest entries (index order); those with status ``ok``, a USD file and
            ``params`` (`pipeline.delivery.facts.avatar_params`) are placed.

    Returns:
        (placements, up axis ``Y`` or ``Z``, metres per unit) — the axis and unit of the first
        placed avatar (every avatar of a run shares them).
    """
    placed = [e for e in entries if e.get("status") == "ok" and e.get("files", {}).get("usd") and e.get("params")]
    if not placed:
        return [], "Y", 1.0
    up = placed[0]["params"].get("up_axis", "Y")
    mpu = float(placed[0]["params"].get("meters_per_unit", 1.0))
    # the ground plane's two axes: across (x) and depth (z for Y up, y for Z up)
    depth_axis = 2 if up == "Y" else 1
    width = max(e["params"]["extent"]["max"][0] - e["params"]["extent"]["min"][0] for e in placed)
    depth = max(e["params"]["extent"]["max"][depth_axis] - e["params"]["extent"]["min"][depth_axis] for e in placed)
    cell_x = width + MARGIN / mpu
    cell_d = depth + MARGIN / mpu
    columns = math.ceil(math.sqrt(len(placed)))
    back = -1.0 if up == "Y" else 1.0  # rows recede away from the faces
    placements = []
    for i, entry in enumerate(placed):
        row, col = divmod(i, columns)
        in_row = min(columns, len(placed) - row * columns)
        x = (col - (in_row - 1) / 2.0) * cell_x
        d = back * row * cell_d
        position = (round(x, 5), 0.0, round(d, 5)) if up == "Y" else (round(x, 5), round(d, 5), 0.0)
        lods = entry["params"].get("lods") or ["lod0"]
        box = entry["params"]["extent"]
        extent = (tuple(map(float, box["min"])), tuple(map(float, box["max"])))
        lod = lods[min(row, len(lods) - 1)]
        placements.append(Placement(entry["id"], "./" + entry["files"]["usd"], lod, position, extent))
    return placements, up, mpu


def crowd_usda(entries: Sequence[Mapping[str, Any]], title: str) -> str | None:
    """The text of ``OUT/crowd.usda`` for these manifest entries, or None when no avatar was delivered."""
    placements, up, mpu = crowd_placements(entries)
    if not placements:
        return None
    doc = f"{title}: {len(placements)} avatars as payloads on a grid; row k selects LOD k (coarsest at the back)"
    return crowd_text(Path(CROWD_FILE), placements, up_axis=up, meters_per_unit=mpu, doc=doc)
