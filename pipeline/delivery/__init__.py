"""The crowd-level delivery of a run, written by ``ganhead run`` after the avatars.

- `add_params`: per-avatar parameters (β summary, skin tone, parts, extent, file sizes) read
  back from each delivered USD into the manifest entry's ``params`` (`pipeline.delivery.facts`);
- `delivery_files`: the bytes of ``OUT/crowd.usda`` (`pipeline.delivery.crowd`),
  ``OUT/manifest.csv`` (`pipeline.delivery.table`) and ``OUT/index.html`` with ``OUT/review/``
  (`pipeline.delivery.review`).

The runner writes the files (atomically, through its staging folder, never through a link, and
only when their bytes change, so a rerun that changes nothing rewrites nothing).
"""

from __future__ import annotations

from collections.abc import Iterable, Mapping, MutableMapping
from pathlib import Path
from typing import Any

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
            except Exception as err:  # noqa: BLE001 - one unreadable avatar must not lose the run's summary files
                detail = " ".join(str(err).split())[-300:]
                problems.append(f"{entry['id']}: {files['usd']}: parameters not read: {type(err).__name__}: {detail}")
                entry.pop("params", None)
                continue
        entry["params"] = {**facts, "sizes": file_sizes(out, files)}
    return problems


def delivery_files(manifest: Mapping[str, Any], title: str) -> dict[str, bytes | None]:
    """The crowd scene, the CSV and the review page for ``manifest``'s avatars, as bytes to write.

    Args:
        manifest: the manifest document as it will be written (entries with ``params``).
        title: the crowd layer's documentation line.

    Returns:
        path relative to ``OUT`` → the file's bytes, or None for ``crowd.usda`` when no avatar
        was delivered (a crowd file of an earlier run must then go). The runner writes them
        (`pipeline.runner.batch`), unchanged files left alone.
    """
    avatars = list(manifest.get("avatars", []))
    crowd = crowd_usda(avatars, title)
    files: dict[str, bytes | None] = {CROWD_FILE: None if crowd is None else crowd.encode("utf-8")}
    files[CSV_FILE] = manifest_csv(avatars).encode("utf-8")
    links = {"manifest.json": "manifest.json", CSV_FILE: CSV_FILE}
    if crowd is not None:
        links[CROWD_FILE] = CROWD_FILE
    sheet = manifest.get("contact_sheet")
    if sheet and sheet.get("file"):
        links["contact sheet"] = sheet["file"]
    files.update(review_files(manifest, links))
    return files


def delivery_record(files: Mapping[str, bytes | None]) -> dict[str, str | None]:
    """The manifest's ``delivery`` paths for `delivery_files`' result."""
    return {"crowd": CROWD_FILE if files.get(CROWD_FILE) is not None else None, "csv": CSV_FILE, "review": REVIEW_FILE}
