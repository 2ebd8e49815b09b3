"""The crowd-level delivery of a run, written by ``ganhead run`` after the avatars.

- `add_params`: per-avatar parameters (β summary, skin tone, parts, extent, file sizes) read
  back from each delivered USD into the manifest entry's ``params`` (`pipeline.delivery.facts`);
- `write_delivery`: ``OUT/crowd.usda`` (`pipeline.delivery.crowd`), ``OUT/manifest.csv``
  (`pipeline.delivery.table`) and ``OUT/index.html`` with ``OUT/review/``
  (`pipeline.delivery.review`).

Every file is written atomically and only when its bytes change, so a rerun that changes nothing
rewrites nothing; a crowd file with no avatar to show is removed rather than left stale.
"""

from __future__ import annotations

from collections.abc import Iterable, Mapping, MutableMapping
from pathlib import Path
from typing import Any

from pipeline.atomic import atomic_write_bytes
from pipeline.delivery.crowd import CROWD_FILE, crowd_usda
from pipeline.delivery.facts import PARAMS_VERSION, avatar_params, file_sizes
from pipeline.delivery.review import REVIEW_FILE, review_files
from pipeline.delivery.table import manifest_csv

CSV_FILE = "manifest.csv"


def add_params(
    out: Path, entries: Iterable[MutableMapping[str, Any]], previous: Mapping[str, Any] | None = None
) -> list[str]:
    """Set ``entry["params"]`` of every delivered avatar (status ok with a USD file).

    Facts of an avatar whose delivered files have the same hashes as in ``previous`` (the
    manifest of the last run) are taken from there instead of reopening its USD.

    Returns:
        one line per avatar whose USD could not be read (its ``params`` stay unset).
    """
    out = Path(out)
    before = {e.get("id"): e for e in (previous or {}).get("avatars", []) if isinstance(e, dict)}
    problems = []
    for entry in entries:
        files = entry.get("files") or {}
        if entry.get("status") != "ok" or not files.get("usd"):
            entry.pop("params", None)
            continue
        old = before.get(entry["id"]) or {}
        old_params = old.get("params") or {}
        if old_params.get("version") == PARAMS_VERSION and old.get("hashes") == entry.get("hashes"):
            facts = {k: v for k, v in old_params.items() if k != "sizes"}
        else:
            try:
                facts = avatar_params(out / files["usd"])
            except (ValueError, OSError) as err:
                problems.append(f"{entry['id']}: parameters not read: {err}")
                entry.pop("params", None)
                continue
        entry["params"] = {**facts, "sizes": file_sizes(out, files)}
    return problems


def _write_if_changed(path: Path, data: bytes) -> None:
    if path.is_file() and not path.is_symlink() and path.stat().st_size == len(data) and path.read_bytes() == data:
        return
    path.parent.mkdir(parents=True, exist_ok=True)
    atomic_write_bytes(path, data)


def write_delivery(out: Path, manifest: Mapping[str, Any], title: str) -> dict[str, str | None]:
    """Write the crowd scene, the CSV and the review page for ``manifest``'s avatars.

    Args:
        out: the run's folder.
        manifest: the manifest document as it will be written (entries with ``params``).
        title: the crowd layer's documentation line.

    Returns:
        ``crowd`` / ``csv`` / ``review``: each file's path relative to ``out``, ``crowd`` None
        when no avatar was delivered.
    """
    out = Path(out)
    avatars = list(manifest.get("avatars", []))
    crowd = crowd_usda(avatars, title)
    crowd_path = out / CROWD_FILE
    if crowd is None:
        crowd_path.unlink(missing_ok=True)
    else:
        _write_if_changed(crowd_path, crowd.encode("utf-8"))
    _write_if_changed(out / CSV_FILE, manifest_csv(avatars).encode("utf-8"))
    links = {"manifest.json": "manifest.json", CSV_FILE: CSV_FILE}
    if crowd is not None:
        links[CROWD_FILE] = CROWD_FILE
    sheet = manifest.get("contact_sheet")
    if sheet and sheet.get("file"):
        links["contact sheet"] = sheet["file"]
    for rel, data in review_files(manifest, links).items():
        _write_if_changed(out / rel, data)
    return {"crowd": None if crowd is None else CROWD_FILE, "csv": CSV_FILE, "review": REVIEW_FILE}
