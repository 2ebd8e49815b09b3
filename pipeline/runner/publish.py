"""Delivering a finished avatar's artifacts into ``OUT/<id>/``, atomically, and sweeping leftovers.

Each file is copied to a temporary name in its destination folder and renamed over the final
name, so a reader (or a run killed mid-copy) never sees a half-written file; a file already
there with the right content is left alone. Files in ``OUT/<id>/`` that the avatar no longer has
are removed. Temporary names (`pipeline.atomic`) start with a dot and end in ``.tmp`` (``.partial``
from older versions); `sweep_partials` deletes those a killed run left behind.
"""

from __future__ import annotations

import os
import re
import shutil
from collections.abc import Iterable
from pathlib import Path

from pipeline.atomic import atomic_path
from pipeline.runner.cache import file_sha256
from pipeline.runner.stage import Artifact

# temporary names written into OUT by pipeline.atomic (copies, the manifest, the contact sheet); .partial: older copies
_TEMP_NAME = re.compile(r"^\..+\.(partial|tmp)$")


def copy_atomic(src: Path, dst: Path) -> None:
    """Copy ``src`` to ``dst`` through a temporary file in ``dst``'s folder."""
    dst.parent.mkdir(parents=True, exist_ok=True)
    with atomic_path(dst) as tmp:
        shutil.copyfile(src, tmp)


def publish(folder: Path, artifacts: Iterable[Artifact]) -> dict[str, str]:
    """Make ``folder`` hold exactly the files of ``artifacts``.

    Args:
        folder: ``OUT/<id>``.
        artifacts: the avatar's published artifacts (their files' relative paths must not clash).

    Returns:
        relative posix path → sha256 of every file now in ``folder``.

    Raises:
        ValueError: two artifacts deliver the same relative path.
    """
    wanted: dict[str, tuple[Path, str]] = {}
    for art in artifacts:
        assert art.path is not None
        for rel, digest in art.files.items():
            if rel in wanted:
                raise ValueError(f"{folder.name}: artifacts {art.name!r} and another both deliver {rel!r}")
            wanted[rel] = (art.path / rel, digest)
    folder.mkdir(parents=True, exist_ok=True)
    for rel, (src, digest) in sorted(wanted.items()):
        dst = folder / rel
        if dst.is_file() and not dst.is_symlink() and dst.stat().st_size == src.stat().st_size:
            if file_sha256(dst) == digest:
                continue
        copy_atomic(src, dst)
    for path in sorted(folder.rglob("*"), reverse=True):  # children before their folders
        rel = path.relative_to(folder).as_posix()
        if path.is_dir() and not path.is_symlink():
            if not any(path.iterdir()):
                path.rmdir()
        elif rel not in wanted:
            path.unlink()
    return {rel: digest for rel, (_, digest) in sorted(wanted.items())}


def unpublish(folder: Path) -> None:
    """Remove ``OUT/<id>/`` of an avatar that did not complete (stale files must not look valid)."""
    if folder.is_dir() and not folder.is_symlink():
        shutil.rmtree(folder)


def sweep_partials(out: Path) -> list[Path]:
    """Delete temporary files a killed run left in ``out`` (not under ``.cache``); returns them."""
    removed: list[Path] = []
    for top, dirs, files in os.walk(out):
        if Path(top) == out and ".cache" in dirs:
            dirs.remove(".cache")
        for name in files:
            if _TEMP_NAME.match(name):
                path = Path(top) / name
                path.unlink()
                removed.append(path)
    return removed
