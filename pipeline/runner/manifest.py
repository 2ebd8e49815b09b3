"""``OUT/manifest.json``: every avatar of a run, written atomically after each one finishes.

Valid against ``schemas/manifest.schema.json``. Paths are relative to ``OUT``; ``hashes`` are
sha256 of the delivered bytes (the exporters and the renderer are byte-stable, so the same
config, seed and model give the same hashes); ``content_hash`` is `AvatarAsset.content_hash`
of the asset the files were made from.
"""

from __future__ import annotations

import json
import time
from collections.abc import Iterable, Mapping
from pathlib import Path
from typing import Any

from pipeline import __version__

MANIFEST_NAME = "manifest.json"
FORMAT = 1
SCHEMA_FILE = Path(__file__).resolve().parents[2] / "schemas" / "manifest.schema.json"


def now() -> str:
    """UTC time as ISO 8601, seconds."""
    return time.strftime("%Y-%m-%dT%H:%M:%SZ", time.gmtime())


def manifest_entry(result: Mapping[str, Any]) -> dict[str, Any]:
    """One avatar's manifest entry from its `run_avatar` result."""
    aid = result["id"]
    arts = result.get("artifacts", {})
    files_meta = arts.get("files", {}).get("meta", {})
    asset_meta = arts.get("asset", {}).get("meta", {})
    thumb_meta = arts.get("thumbnail", {}).get("meta", {})
    report_meta = arts.get("report", {}).get("meta")
    published = result.get("published", {})
    complete = result["status"] == "ok"
    files: dict[str, Any] = {}
    if complete:
        for role in ("usd", "usd_payload", "glb"):
            if files_meta.get(role):
                files[role] = f"{aid}/{files_meta[role]}"
        if files_meta.get("glb_lods"):
            files["glb_lods"] = [f"{aid}/{rel}" for rel in files_meta["glb_lods"]]
        if thumb_meta.get("file"):
            files["thumbnail"] = f"{aid}/{thumb_meta['file']}"
        files["textures"] = sorted(f"{aid}/{rel}" for rel in published if rel.startswith("textures/"))
    if report_meta is not None:
        passed: bool | None = True
    else:
        passed = False if result.get("failed_stage") == "validate" else None
    return {
        "id": aid,
        "index": result["index"],
        "source": result["source"],
        "seed": result["seed"],
        "scan": result.get("scan"),
        "status": result["status"],
        "error": result.get("error"),
        "files": files,
        "hashes": {f"{aid}/{rel}": digest for rel, digest in sorted(published.items())} if complete else {},
        "content_hash": files_meta.get("content_hash") or asset_meta.get("content_hash"),
        "lods": files_meta.get("lods") or asset_meta.get("lods") or [],
        "bytes": files_meta.get("bytes") if complete else None,
        "timings": {name: s["seconds"] for name, s in result.get("stages", {}).items()},
        "stages": {
            name: {
                "key": s["key"],
                "cached": s["cached"],
                "ran": s["ran"],
                "seconds": s["seconds"],
                **({"cpu_seconds": s["cpu_seconds"]} if "cpu_seconds" in s else {}),
            }
            for name, s in result.get("stages", {}).items()
        },
        "artifacts": {name: {"hash": a["hash"], "path": a["path"]} for name, a in arts.items()},
        "validation": {
            "passed": passed,
            "issues": list(result.get("issues", [])),
            "warnings": list((report_meta or {}).get("warnings", [])),
        },
        "failed_stage": result.get("failed_stage"),
        "failed_entry": result.get("failed_entry"),
        "cache_repairs": list(result.get("cache_repairs", [])),
        "attempts": list(result.get("attempts", [])),
    }


def pending_entry(facts: Mapping[str, Any]) -> dict[str, Any]:
    """The entry of an avatar not built (yet)."""
    return manifest_entry({**facts, "status": "pending"})


def build_manifest(
    header: Mapping[str, Any], entries: Iterable[Mapping[str, Any]], contact_sheet: Mapping[str, Any] | None
) -> dict[str, Any]:
    """The manifest document: run facts, a summary and the entries in index order."""
    avatars = sorted(entries, key=lambda e: e["index"])
    runs = [s for e in avatars for s in e["stages"].values()]
    summary = {
        "ok": sum(e["status"] == "ok" for e in avatars),
        "failed": sum(e["status"] == "failed" for e in avatars),
        "pending": sum(e["status"] == "pending" for e in avatars),
        "stage_runs": sum(s["ran"] for s in runs),
        "stage_cached": sum(s["cached"] for s in runs),
    }
    return {
        "format": FORMAT,
        "generator": f"ganhead-pipeline {__version__}",
        **header,
        "updated": now(),
        "complete": summary["pending"] == 0,
        "summary": summary,
        "contact_sheet": dict(contact_sheet) if contact_sheet else None,
        "avatars": avatars,
    }


def write_manifest(out: Path, manifest: Mapping[str, Any]) -> Path:
    """Write ``OUT/manifest.json`` atomically (temporary file in ``OUT/.cache/tmp``, fsync, rename)."""
    from pipeline.runner.publish import staged_path

    path = Path(out) / MANIFEST_NAME
    text = json.dumps(manifest, indent=1, sort_keys=False, allow_nan=False) + "\n"
    with staged_path(Path(out), path) as tmp:
        tmp.write_text(text, encoding="utf-8")
    return path


def read_manifest(out: Path) -> dict[str, Any] | None:
    """The manifest in ``out``, or None when there is none or it does not parse."""
    try:
        data = json.loads((Path(out) / MANIFEST_NAME).read_text(encoding="utf-8"))
    except (OSError, ValueError):
        return None
    return data if isinstance(data, dict) else None


def manifest_schema() -> dict[str, Any]:
    """``schemas/manifest.schema.json`` of this checkout."""
    return json.loads(SCHEMA_FILE.read_text(encoding="utf-8"))
