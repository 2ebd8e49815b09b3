"""External tools the tests drive (Blender's python, node's glTF validator, Ray).

In CI (``CI=true``) a missing tool fails the test; elsewhere it skips, saying how to install it.
"""

from __future__ import annotations

import os
from pathlib import Path

import pytest

REPO = Path(__file__).resolve().parents[2]


def missing_tool(message: str) -> None:
    """Fail under ``CI=true``, else skip; ``message`` says what is missing and how to get it."""
    if os.environ.get("CI") == "true":
        pytest.fail(f"CI=true but {message}")
    pytest.skip(message)


def blender_python() -> Path:
    """The Blender venv's python: ``$GANHEAD_BLENDER_PYTHON`` or ``<repo>/.venv-blender/bin/python``."""
    configured = os.environ.get("GANHEAD_BLENDER_PYTHON")
    python = Path(configured) if configured else REPO / ".venv-blender" / "bin" / "python"
    if not python.exists():
        source = "GANHEAD_BLENDER_PYTHON" if configured else "the default .venv-blender"
        missing_tool(f"no Blender python at {python} ({source}): run `bash .ci/setup_blender.sh`")
    return python
