"""Delivering a finished avatar's artifacts into ``OUT/<id>/``, atomically, touching nothing foreign.

- Each file is written to a fresh folder under ``OUT/.cache/tmp/`` (the run's own scratch space,
  deleted when a run starts) and renamed over its final name, so a reader, or a run killed
  mid-copy, never sees a half-written file, and no temporary file is ever left among the user's
  files. Only when ``OUT/.cache`` is on another filesystem does the temporary name go next to the
  destination (`pipeline.atomic`).
- A copy is checked against the sha256 its cache entry recorded before it is renamed into place
  (`CorruptCacheFile` otherwise); a file already there with the right content is left alone.
- The only files removed are those the previous run delivered (the manifest's ``hashes``) and this
  one no longer does; other files in ``OUT/<id>/`` are the user's and stay.
- Nothing is written or removed through a symbolic link: an ``OUT/<id>`` that is a link, or a link
  on the way to a delivered file, refuses the avatar (`PublishRefused`).
"""

from __future__ import annotations

import contextlib
import hashlib
import os
import shutil
import stat
import tempfile
from collections.abc import Iterable, Iterator
from pathlib import Path

from pipeline.atomic import atomic_path
from pipeline.fileperm import make_shareable
from pipeline.runner.cache import file_sha256
from pipeline.runner.stage import Artifact

STAGING = Path(".cache") / "tmp"


class PublishRefused(Exception):
    """A destination is (or lies under) a symbolic link or another non-regular file; nothing was written there."""


class CorruptCacheFile(Exception):
    """A cached file's bytes differ from the sha256 its entry recorded (found while copying it out).

    Attributes:
        entry: the cache entry folder holding the file.
        rel: the file, relative to its artifact folder.
    """

    def __init__(self, entry: Path, rel: str, message: str) -> None:
        super().__init__(message)
        self.entry = entry
        self.rel = rel


def check_real_folder(out: Path, folder: Path) -> None:
    """Raise `PublishRefused` when ``folder`` or any folder between ``out`` and it is a symbolic link."""
    rel = folder.relative_to(out)
    current = out
    for part in rel.parts:
        current = current / part
        if current.is_symlink():
            raise PublishRefused(f"{current}: is a symbolic link; ganhead run writes only into real folders in --out")
        if current.exists() and not current.is_dir():
            raise PublishRefused(f"{current}: exists and is not a folder")


@contextlib.contextmanager
def staged_path(out: Path, dest: Path) -> Iterator[Path]:
    """Yield a temporary path (named like ``dest``) in the run's scratch space; renamed onto ``dest`` on success.

    The temporary file lives in ``OUT/.cache/tmp/<random>/`` (same filesystem as ``OUT``), fsync'd
    and made shareable before the rename. On any exception nothing is left and ``dest`` is untouched.
    """
    staging = out / STAGING
    staging.mkdir(parents=True, exist_ok=True)
    if os.stat(staging).st_dev != os.stat(dest.parent).st_dev:  # .cache elsewhere: rename would not be atomic
        with atomic_path(dest, suffix=dest.suffix) as tmp:
            yield tmp
        return
    scratch = Path(tempfile.mkdtemp(prefix="stage-", dir=staging))
    tmp = scratch / dest.name
    try:
        tmp.touch()
        yield tmp
        fd = os.open(tmp, os.O_RDONLY)
        try:
            make_shareable(fd)
            os.fsync(fd)
        finally:
            os.close(fd)
        os.replace(tmp, dest)
    finally:
        shutil.rmtree(scratch, ignore_errors=True)


def _copy_checked(out: Path, src: Path, dst: Path, digest: str, entry: Path, rel: str) -> None:
    with staged_path(out, dst) as tmp:
        hasher = hashlib.sha256()
        with open(src, "rb") as fin, open(tmp, "wb") as fout:
            for block in iter(lambda: fin.read(1 << 20), b""):
                hasher.update(block)
                fout.write(block)
        if hasher.hexdigest() != digest:
            raise CorruptCacheFile(entry, rel, f"{src}: sha256 differs from its cache entry's record")


def _safe_rel(rel: str) -> bool:
    p = Path(rel)
    return bool(rel) and not p.is_absolute() and ".." not in p.parts


def _remove_delivered(folder: Path, rels: Iterable[str]) -> None:
    """Remove files an earlier run delivered (regular files only, never through a link), then emptied folders."""
    emptied: set[Path] = set()
    for rel in sorted(rels):
        if not _safe_rel(rel):
            continue
        path = folder / rel
        try:
            check_real_folder(folder, path.parent)
            info = path.lstat()
        except (PublishRefused, OSError):
            continue
        if stat.S_ISREG(info.st_mode):
            path.unlink()
            emptied.update(p for p in path.parents if p != folder and p.is_relative_to(folder))
    for parent in sorted(emptied, key=lambda p: len(p.parts), reverse=True):
        with contextlib.suppress(OSError):  # not empty: the user's files are in it
            parent.rmdir()


def publish(folder: Path, artifacts: Iterable[Artifact], delivered: Iterable[str] = ()) -> dict[str, str]:
    """Make ``folder`` hold the files of ``artifacts``, and drop what an earlier run delivered and they no longer have.

    Args:
        folder: ``OUT/<id>``.
        artifacts: the avatar's published artifacts (their files' relative paths must not clash).
        delivered: relative paths the previous run delivered into ``folder`` (its manifest's hashes).

    Returns:
        relative posix path → sha256 of every file delivered.

    Raises:
        ValueError: two artifacts deliver the same relative path.
        PublishRefused: ``folder`` or a folder on the way to a file is a link, or a destination is
            a link or not a regular file.
        CorruptCacheFile: a cached file no longer has its recorded sha256 (nothing of it was delivered).
    """
    out = folder.parent
    wanted: dict[str, tuple[Path, str, Artifact]] = {}
    for art in artifacts:
        assert art.path is not None
        for rel, digest in art.files.items():
            if rel in wanted:
                raise ValueError(f"{folder.name}: artifacts {art.name!r} and another both deliver {rel!r}")
            wanted[rel] = (art.path / rel, digest, art)
    check_real_folder(out, folder)
    folder.mkdir(exist_ok=True)
    for rel, (src, digest, art) in sorted(wanted.items()):
        dst = folder / rel
        check_real_folder(out, dst.parent)
        dst.parent.mkdir(parents=True, exist_ok=True)
        check_real_folder(out, dst.parent)
        if dst.is_symlink() or (dst.exists() and not dst.is_file()):
            raise PublishRefused(f"{dst}: is a symbolic link or not a regular file; not replaced")
        if dst.is_file() and dst.stat().st_size == src.stat().st_size and file_sha256(dst) == digest:
            continue
        assert art.path is not None
        _copy_checked(out, src, dst, digest, art.path.parent, rel)
    _remove_delivered(folder, set(delivered) - set(wanted))
    return {rel: digest for rel, (_, digest, _) in sorted(wanted.items())}


def unpublish(folder: Path, delivered: Iterable[str] = ()) -> None:
    """Remove what earlier runs delivered into ``OUT/<id>/`` for an avatar that did not complete.

    Stale files must not look valid; files ganhead did not deliver, and anything behind a link, stay.
    """
    if folder.is_symlink() or not folder.is_dir():
        return
    _remove_delivered(folder, delivered)
    with contextlib.suppress(OSError):
        folder.rmdir()
