"""File permissions for atomically written files.

``tempfile.mkstemp`` creates files readable by their owner only (0o600). Files we deliver
(assets, manifests, reports, pictures) must get the permissions a plain ``open(path, "w")``
would give, i.e. ``0o666`` minus the process umask, so studios' shared folders can read them.
"""

from __future__ import annotations

import os


def _read_umask() -> int:
    try:
        with open("/proc/self/status", encoding="ascii") as fh:
            for line in fh:
                if line.startswith("Umask:"):
                    return int(line.split()[1], 8)
    except OSError:
        pass
    mask = os.umask(0o022)  # no /proc: read it by setting and restoring it
    os.umask(mask)
    return mask


def make_shareable(fd: int) -> None:
    """Give the open file ``fd`` the mode a normal ``open()`` would have created it with."""
    os.fchmod(fd, 0o666 & ~_read_umask())
