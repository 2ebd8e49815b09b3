"""``OUT/index.html``: the review page of a run — contact sheet, a card per avatar, a 3D view of each glb.

The page is static and needs no network: its data (the manifest's avatars, without per-run
timings) is embedded as JSON, its script and style and the three.js viewer bundle are copied to
``OUT/review/`` (`WEB_FILES`, from ``pipeline/delivery/web/``; the bundle is built by
``tools/review_viewer`` from pinned npm packages, three.js's licence beside it), and every image
and glb it shows is a relative path under ``OUT``. The 3D view reads the glb with ``fetch``,
which browsers refuse to a page opened from disk (``file://``); served (``ganhead review OUT``,
`pipeline.delivery.serve`, or any static server) everything works, and from disk everything but the
3D view does (it then says how to serve the folder). Nothing time-dependent is written, so an
unchanged run gives byte-identical files.
"""

from __future__ import annotations

import html
import json
from collections.abc import Mapping
from importlib import resources
from pathlib import Path
from typing import Any

REVIEW_FILE = "index.html"
REVIEW_DIR = "review"
WEB_FILES = ("review.js", "review.css", "viewer.bundle.js", "THREE_LICENSE.txt")
# manifest entry fields the page shows (timings and cache facts change from run to run)
_AVATAR_FIELDS = ("id", "index", "source", "seed", "scan", "status", "error", "files", "lods", "validation", "params")


def web_file(name: str) -> bytes:
    """The bytes of a packaged web file (one of `WEB_FILES`)."""
    return (resources.files("pipeline.delivery") / "web" / name).read_bytes()


def page_data(manifest: Mapping[str, Any]) -> dict[str, Any]:
    """What the page embeds: run facts and each avatar's shown fields (no times, no cache facts)."""
    summary = manifest.get("summary", {})
    return {
        "batch": manifest.get("batch"),
        "model_hash": manifest.get("model_hash"),
        # the config's hash, not its file name: the same job run from another folder gives the same page
        "config_hash": (manifest.get("config") or {}).get("hash"),
        "stages": manifest.get("stages"),
        "summary": {k: summary.get(k) for k in ("ok", "failed", "pending")},
        "avatars": [{k: a.get(k) for k in _AVATAR_FIELDS} for a in manifest.get("avatars", [])],
    }


def review_html(manifest: Mapping[str, Any], links: Mapping[str, str]) -> str:
    """The page's HTML.

    Args:
        manifest: the run's manifest document (avatars with ``params``).
        links: label → path relative to ``OUT`` of the run's other files (manifest, CSV, crowd,
            contact sheet); shown in the header.
    """
    data = page_data(manifest)
    # "<" escaped so that no string in the data can close the script element
    blob = json.dumps(data, sort_keys=True, separators=(",", ":"), allow_nan=False).replace("<", "\\u003c")
    batch = data.get("batch") or {}
    s = data["summary"]
    title = f"ganhead run — {len(data['avatars'])} avatars, seed {batch.get('seed')}, source {batch.get('source')}"
    link_html = " ".join(f'<a href="{html.escape(p)}">{html.escape(label)}</a>' for label, p in links.items())
    sheet = links.get("contact sheet")
    sheet_html = (
        f'<details class="sheet" open><summary>contact sheet</summary>'
        f'<img src="{html.escape(sheet)}" alt="contact sheet of the run"></details>'
        if sheet
        else ""
    )
    model = html.escape(str(data.get("model_hash") or "")[:12])
    return f"""<!doctype html>
<html lang="en">
<head>
<meta charset="utf-8">
<meta name="viewport" content="width=device-width, initial-scale=1">
<link rel="icon" href="data:,">
<title>{html.escape(title)}</title>
<link rel="stylesheet" href="{REVIEW_DIR}/review.css">
</head>
<body data-ready="false">
<h1>{html.escape(title)}</h1>
<p class="summary">{s["ok"]} ok, {s["failed"]} failed, {s["pending"]} not built · model {model} ·
stages {html.escape(" → ".join(data.get("stages") or []))}<br>{link_html}</p>
{sheet_html}
<div class="toolbar">
<label>status <select id="filter-status">
<option value="all">all</option><option value="passed">passed</option><option value="warnings">warnings</option>
<option value="failed">failed</option><option value="pending">not built</option></select></label>
<label>sort by <select id="sort-key">
<option value="index">index</option><option value="id">id</option><option value="status">status (failed first)</option>
<option value="faces">lod0 faces</option><option value="size">total file size</option>
<option value="skin">skin tone (light first)</option><option value="beta">‖β‖</option></select></label>
<label>id <input type="search" id="search" placeholder="filter ids"></label>
<span id="shown"></span>
</div>
<main id="cards"></main>
<dialog id="viewer" data-state="closed">
<div class="viewer-body">
<div class="viewer-head"><h2 id="viewer-title"></h2><button type="button" id="viewer-close">close</button></div>
<canvas id="viewer-canvas"></canvas>
<div class="morph-panel"><p id="viewer-note"></p>
<input type="search" id="morph-filter" placeholder="filter morph targets"><div id="morphs"></div></div>
</div>
</dialog>
<script id="ganhead-manifest" type="application/json">{blob}</script>
<script src="{REVIEW_DIR}/viewer.bundle.js"></script>
<script src="{REVIEW_DIR}/review.js"></script>
</body>
</html>
"""


def review_files(manifest: Mapping[str, Any], links: Mapping[str, str]) -> dict[str, bytes]:
    """Every file of the review page: path relative to ``OUT`` → bytes."""
    files = {f"{REVIEW_DIR}/{name}": web_file(name) for name in WEB_FILES}
    files[REVIEW_FILE] = review_html(manifest, links).encode("utf-8")
    return files


def review_dir(out: Path) -> Path:
    """``OUT/review``."""
    return Path(out) / REVIEW_DIR
