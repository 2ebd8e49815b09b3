"""Atomically written deliverables get normal permissions (not mkstemp's owner-only 0o600)."""

from __future__ import annotations

import os
import stat

import numpy as np

from pipeline.render.sheet import save_png
from pipeline.runner.publish import staged_path


def _mode(path) -> int:
    return stat.S_IMODE(os.stat(path).st_mode)


def test_pictures_and_published_files_follow_the_umask(tmp_path):
    old = os.umask(0o022)
    try:
        png = save_png(tmp_path / "a.png", np.zeros((4, 4, 3), np.uint8))
        src = tmp_path / "src.bin"
        src.write_bytes(b"x")
        out = tmp_path / "out"
        published = out / "a1" / "dst.bin"
        published.parent.mkdir(parents=True)
        with staged_path(out, published) as tmp:  # how ganhead run publishes every delivered file
            tmp.write_bytes(src.read_bytes())
        assert _mode(png) == 0o644
        assert _mode(published) == 0o644
    finally:
        os.umask(old)
