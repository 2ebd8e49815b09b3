"""``OUT/manifest.csv``: one row per avatar with the parameters a producer sorts a crowd by.

The columns are `COLUMNS` followed by ``size_<role>`` for every file role the manifest lists
(``size_usd``, ``size_glb``, ``size_textures``, …, ``size_total``; bytes). Lists are joined with
``;``. Values come only from the manifest entries (``params`` included), so the table and
``manifest.json`` always agree.
"""

from __future__ import annotations

import csv
import io
from collections.abc import Mapping, Sequence
from typing import Any

from pipeline.delivery.facts import BETA_HEAD

COLUMNS = [
    "id",
    "index",
    "status",
    "source",
    "seed",
    "scan",
    "validation_passed",
    "issues",
    "warnings",
    "beta_count",
    "beta_norm",
    *[f"beta_{i}" for i in range(BETA_HEAD)],
    "skin_tone",
    "parts",
    "hair",
    "lods",
    "lod_faces",
    "texture_sizes",
    "usd",
    "glb",
    "error",
]


def _cell(value: Any) -> str:
    if value is None:
        return ""
    if isinstance(value, bool):
        return "true" if value else "false"
    if isinstance(value, list | tuple):
        return ";".join(_cell(v) for v in value)
    return str(value)


def row(entry: Mapping[str, Any]) -> dict[str, Any]:
    """One manifest entry as a CSV row (column → value; sizes as ``size_<role>``)."""
    params = entry.get("params") or {}
    betas = params.get("betas") or {}
    head = list(betas.get("head") or [])
    validation = entry.get("validation") or {}
    lods = entry.get("lods") or []
    out: dict[str, Any] = {
        "id": entry["id"],
        "index": entry["index"],
        "status": entry["status"],
        "source": entry.get("source"),
        "seed": entry.get("seed"),
        "scan": entry.get("scan"),
        "validation_passed": validation.get("passed"),
        "issues": validation.get("issues", []),
        "warnings": validation.get("warnings", []),
        "beta_count": betas.get("count"),
        "beta_norm": betas.get("norm"),
        **{f"beta_{i}": head[i] if i < len(head) else None for i in range(BETA_HEAD)},
        "skin_tone": (params.get("skin_tone") or {}).get("hex"),
        "parts": params.get("parts", []),
        "hair": params.get("hair"),
        "lods": [lod["name"] for lod in lods],
        "lod_faces": [lod["faces"] for lod in lods],
        "texture_sizes": [lod.get("texture_size") for lod in lods],
        "usd": entry.get("files", {}).get("usd"),
        "glb": entry.get("files", {}).get("glb"),
        "error": entry.get("error"),
    }
    for role, size in (params.get("sizes") or {}).items():
        out[f"size_{role}"] = size
    return out


def manifest_csv(entries: Sequence[Mapping[str, Any]]) -> str:
    """The CSV text (header + one row per entry, in the given order; ``\\n`` line ends)."""
    rows = [row(e) for e in entries]
    size_roles = sorted({k for r in rows for k in r if k.startswith("size_")} - {"size_total"})
    header = COLUMNS + size_roles + ["size_total"]
    buf = io.StringIO()
    writer = csv.DictWriter(buf, fieldnames=header, lineterminator="\n", extrasaction="ignore")
    writer.writeheader()
    for r in rows:
        writer.writerow({k: _cell(r.get(k)) for k in header})
    return buf.getvalue()
