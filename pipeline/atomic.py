"""Atomic file writes: a temporary file in the destination's folder, then ``os.replace``.

What every writer here guarantees:

- A reader of the destination sees the old file or the complete new one, never a partial one: the
  new content goes to a temporary file in the same folder (same filesystem), which is renamed over
  the destination in one step.
- Temporary names are unique per process and call (`tempfile.mkstemp`) and hidden:
  ``.<name>.<random>.tmp<suffix>``. A crash leaves only such dot files behind, never a partial
  destination. (``ganhead run`` writes into ``OUT`` through `pipeline.runner.publish.staged_path`
  instead, whose temporary files live in ``OUT/.cache/tmp``, so none is left among a user's files.)
- On any exception (``KeyboardInterrupt`` included) the temporary file is removed, the destination
  is left as it was and the exception is re-raised.
- The new file gets the permissions a plain ``open(path, "w")`` would give (``0o666`` minus the
  umask, `pipeline.fileperm.make_shareable`), not mkstemp's owner-only ``0o600``, even when the
  writer recreated the temporary file itself (USD layers, for instance).
- Its data is on disk (``fsync``) before the rename, unless the caller passes ``fsync=False``.

The destination's folder must exist; these functions create no folders.
"""

from __future__ import annotations

import contextlib
import os
import tempfile
from collections.abc import Iterator
from pathlib import Path

from pipeline.fileperm import make_shareable


@contextlib.contextmanager
def atomic_path(path: str | os.PathLike[str], suffix: str = "", *, fsync: bool = True) -> Iterator[Path]:
    """Yield a fresh temporary path next to ``path``; on success it is renamed onto ``path``.

    For writers that need a file name (``np.savez``, PIL, safetensors, USD, OpenImageIO). The file
    exists (empty) when yielded; the writer may overwrite or recreate it.

    Args:
        path: the destination file.
        suffix: ending of the temporary name after ``.tmp``, for libraries that pick the format from
            the extension (``".npz"`` keeps ``np.savez`` from appending one, ``".usda"``, ``".png"``).
        fsync: flush the file to disk before the rename.

    Yields:
        The temporary path to write.
    """
    dest = Path(path)
    fd, name = tempfile.mkstemp(prefix=f".{dest.name}.", suffix=f".tmp{suffix}", dir=dest.parent)
    os.close(fd)
    tmp = Path(name)
    try:
        yield tmp
        fd = os.open(tmp, os.O_RDONLY)  # the writer may have replaced the file: set its mode now
        try:
            make_shareable(fd)
            if fsync:
                os.fsync(fd)
        finally:
            os.close(fd)
        os.replace(tmp, dest)
    except BaseException:
        with contextlib.suppress(FileNotFoundError):
            tmp.unlink()
        raise


def atomic_write_bytes(path: str | os.PathLike[str], data: bytes, *, fsync: bool = True) -> Path:
    """Write ``data`` to ``path`` atomically; returns ``path`` as a `Path`."""
    with atomic_path(path, fsync=fsync) as tmp:
        tmp.write_bytes(data)
    return Path(path)


def atomic_write_text(path: str | os.PathLike[str], text: str, encoding: str = "utf-8", *, fsync: bool = True) -> Path:
    """Write ``text`` to ``path`` atomically, encoded as ``encoding`` (no newline translation)."""
    return atomic_write_bytes(path, text.encode(encoding), fsync=fsync)
