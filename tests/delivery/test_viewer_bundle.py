"""The vendored viewer bundle (``pipeline/delivery/web/viewer.bundle.js``) is exactly what the pinned
npm packages build (``tools/review_viewer``: three.js and esbuild from its lock file).

Needs node and ``tools/review_viewer/node_modules`` (``bash .ci/setup_node.sh``); fails under
``CI=true`` without them and skips elsewhere.
"""

from __future__ import annotations

import shutil
import subprocess
from pathlib import Path

from pipeline.testing.tools import missing_tool

from .conftest import REPO

VIEWER = REPO / "tools" / "review_viewer"
WEB = REPO / "pipeline" / "delivery" / "web"


def test_vendored_bundle_is_what_the_pinned_packages_build(tmp_path: Path):
    node = shutil.which("node")
    if node is None or not (VIEWER / "node_modules" / "three" / "package.json").is_file():
        missing_tool("node or tools/review_viewer/node_modules is missing: run `bash .ci/setup_node.sh`")
    run = subprocess.run([node, "build.mjs", str(tmp_path)], cwd=VIEWER, capture_output=True, text=True, timeout=120)
    assert run.returncode == 0, run.stderr[-2000:]
    for name in ("viewer.bundle.js", "THREE_LICENSE.txt"):
        assert (tmp_path / name).read_bytes() == (WEB / name).read_bytes(), f"{name}: rebuild it (npm run build)"
