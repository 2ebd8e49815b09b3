"""``OUT/index.html`` in a real headless browser (Debian's chromium over the DevTools protocol).

The page is served from ``OUT`` on 127.0.0.1 (the 3D view fetches glb files, which browsers
refuse to ``file://`` pages). It must load with no console error, show a card per avatar, load
every card's glb in the viewer (5 bones, every morph target, both textures), move a morph target
with its slider, filter and sort by status, and leave a screenshot as a test artifact. Without a
browser the offline checks still run: every path the page names exists under ``OUT`` and no
file it loads names a remote URL.
"""

from __future__ import annotations

import json
import re
import shutil
from pathlib import Path

import numpy as np
import pytest
from PIL import Image

from pipeline.delivery import delivery_files
from pipeline.delivery.review import REVIEW_DIR, WEB_FILES
from pipeline.testing.browser import Chromium, serve
from pipeline.validation.glb import read_glb

from .conftest import REPO, artifact_dir, manifest

VIEWER = "document.getElementById('viewer')"


def glb_textures(path: Path) -> int:
    """Distinct textures the glb's materials use (albedo, and the normal map unless it was flat)."""
    glb = read_glb(path)
    used = set()
    for m in glb.json["materials"]:
        for ref in (m.get("pbrMetallicRoughness", {}).get("baseColorTexture"), m.get("normalTexture")):
            if ref is not None:
                used.add(ref["index"])
    return len(used)


def glb_targets(path: Path) -> int:
    """Morph targets over every mesh of a glb (as the exporter wrote them)."""
    glb = read_glb(path)
    return sum(len(p.get("targets", [])) for m in glb.json["meshes"] for p in m["primitives"][:1])


def test_page_is_offline_and_names_only_files_under_out(delivered_run: Path):
    page = (delivered_run / "index.html").read_text(encoding="utf-8")
    refs = re.findall(r'(?:src|href)="([^"]+)"', page)
    assert refs and all("://" not in r for r in refs if not r.startswith("data:"))
    for ref in refs:
        if not ref.startswith("data:"):
            assert (delivered_run / ref).is_file(), ref
    data = json.loads(re.search(r'<script id="ganhead-manifest" type="application/json">(.*?)</script>', page).group(1))
    for a in data["avatars"]:
        for role in ("glb", "thumbnail", "usd"):
            assert (delivered_run / a["files"][role]).is_file()
    for name in ("review.js", "review.css"):
        text = (delivered_run / REVIEW_DIR / name).read_text(encoding="utf-8")
        assert not re.search(r"https?://(?!localhost[:/])", text), name  # only the "serve it here" hint
    bundle = (delivered_run / REVIEW_DIR / "viewer.bundle.js").read_text(encoding="utf-8")
    assert not re.search(r"""(fetch|import)\(\s*["'`]https?:""", bundle)


def test_vendored_viewer_is_the_pinned_three_with_its_licence():
    lock = json.loads((REPO / "tools" / "review_viewer" / "package-lock.json").read_text())
    version = lock["packages"]["node_modules/three"]["version"]
    web = REPO / "pipeline" / "delivery" / "web"
    assert set(WEB_FILES) <= {p.name for p in web.iterdir()}
    assert f"three.js {version} (MIT" in (web / "viewer.bundle.js").read_text(encoding="utf-8")[:200]
    assert (
        "MIT License" in (web / "THREE_LICENSE.txt").read_text()
        and "three.js authors" in (web / "THREE_LICENSE.txt").read_text()
    )
    assert (web / "viewer.bundle.js").stat().st_size < 1_000_000  # small: one viewer, no framework


@pytest.fixture(scope="module")
def review_out(delivered_run: Path, tmp_path_factory: pytest.TempPathFactory) -> Path:
    """The run's OUT with its review page made again from a manifest where one avatar failed
    validation (so the page has a failed card to filter for)."""
    out = tmp_path_factory.mktemp("review") / "out"
    shutil.copytree(delivered_run, out, ignore=shutil.ignore_patterns(".cache"))
    m = manifest(out)
    bad = m["avatars"][1]
    bad.update(status="failed", error="validate: 1 error issue")
    bad["validation"] = {"passed": False, "issues": ["ganhead:MeshTopology.ZeroAreaFace"], "warnings": []}
    for rel, data in delivery_files(m, "test").items():
        if rel.startswith(REVIEW_DIR) or rel == "index.html":
            (out / rel).write_bytes(data)
    return out


def test_review_page_in_chromium(review_out: Path, tmp_path: Path):
    m = manifest(review_out)
    ids = [a["id"] for a in m["avatars"]]
    with serve(review_out) as base, Chromium() as browser:
        browser.navigate(base + "index.html")
        browser.wait_for("document.body.dataset.ready === 'true'")
        assert browser.evaluate("[...document.querySelectorAll('.card')].map(c => c.dataset.id)") == ids
        statuses = browser.evaluate("[...document.querySelectorAll('.card')].map(c => c.dataset.status)")
        assert statuses == ["passed", "failed", "passed"]
        assert "ganhead:MeshTopology.ZeroAreaFace" in browser.evaluate(
            "document.querySelector('#card-avatar_00001').innerText"
        )
        assert browser.wait_for("document.querySelector('#card-avatar_00000 img.thumb').naturalWidth") == 64
        browser.screenshot(artifact_dir("review_page.png", tmp_path))

        # every card's viewer loads its glb: the skeleton, every morph target, every texture it uses
        for a in m["avatars"]:
            browser.evaluate(f"document.querySelector('#card-{a['id']} .view3d').click()")
            state = browser.wait_for(
                f"(d => d.dataset.avatar === '{a['id']}' && d.dataset.state !== 'loading' && d.dataset.state)({VIEWER})"
            )
            info = browser.evaluate(f"Object.assign({{}}, {VIEWER}.dataset)")
            assert state == "loaded", info
            assert info["bones"] == "jaw,left_eye,neck,right_eye,root"
            assert int(info["morphs"]) == glb_targets(review_out / a["files"]["glb"])
            assert int(info["meshes"]) == len(a["params"]["parts"])
            assert int(info["textures"]) == glb_textures(review_out / a["files"]["glb"]) >= 1
            n_sliders = browser.evaluate("document.querySelectorAll('#morphs input[type=range]').length")
            assert n_sliders == int(info["morphs"])

        # a slider moves a morph target: the influence follows and the rendered face changes
        grab = (
            "(c => { const g = document.createElement('canvas'); g.width = c.width; g.height = c.height;"
            " const x = g.getContext('2d'); x.drawImage(c, 0, 0);"
            " return x.getImageData(0, 0, c.width, c.height).data; })"
            "(document.getElementById('viewer-canvas'))"
        )
        browser.evaluate(f"window.__before = {grab}; true")
        moved = browser.evaluate(
            "(() => { const s = document.querySelector('#morphs input[data-morph=\"Head/jawOpen\"]');"
            " s.value = '1'; s.dispatchEvent(new Event('input')); return s.dataset.morph; })()"
        )
        assert moved == "Head/jawOpen"
        assert browser.evaluate(f"{VIEWER}.dataset.lastInfluence") == "1"
        changed = browser.evaluate(  # fraction of pixels whose colour changed by more than 8/255
            f"(a => {{ const b = window.__before; let n = 0; for (let i = 0; i < a.length; i += 4) {{"
            f" const d = Math.max(Math.abs(a[i] - b[i]), Math.abs(a[i + 1] - b[i + 1]), Math.abs(a[i + 2] - b[i + 2]));"
            f" if (d > 8) n++; }}"
            f" return n / (a.length / 4); }})({grab})"
        )
        assert changed > 0.002, changed  # the jaw opened on screen
        browser.screenshot(artifact_dir("review_viewer.png", tmp_path))
        browser.evaluate("document.getElementById('viewer-close').click()")

        # filter and sort by status
        def shown() -> list[str]:
            return browser.evaluate("[...document.querySelectorAll('#cards .card')].map(c => c.dataset.id)")

        def choose(select: str, value: str) -> None:
            browser.evaluate(
                f"(s => {{ s.value = '{value}'; s.dispatchEvent(new Event('change')); }})"
                f"(document.getElementById('{select}'))"
            )

        choose("filter-status", "failed")
        assert shown() == ["avatar_00001"]
        choose("filter-status", "passed")
        assert shown() == ["avatar_00000", "avatar_00002"]
        choose("filter-status", "all")
        choose("sort-key", "status")
        assert shown()[0] == "avatar_00001"
        choose("sort-key", "skin")
        lum = {a["id"]: np.dot(a["params"]["skin_tone"]["rgb"], [0.2126, 0.7152, 0.0722]) for a in m["avatars"]}
        assert shown() == sorted(lum, key=lambda i: -lum[i])
        assert browser.errors() == []
    shot = Image.open(artifact_dir("review_page.png", tmp_path))
    assert shot.size == (1400, 1000) and np.asarray(shot.convert("L")).std() > 10


def test_page_opened_from_disk_shows_the_cards_and_says_how_to_see_3d(delivered_run: Path):
    with Chromium() as browser:
        browser.navigate((delivered_run / "index.html").as_uri())
        browser.wait_for("document.body.dataset.ready === 'true'")
        assert browser.evaluate("document.querySelectorAll('.card').length") == 3
        browser.evaluate("document.querySelector('.card .view3d').click()")
        assert browser.evaluate(f"{VIEWER}.dataset.state") == "error"
        assert browser.evaluate(f"{VIEWER}.dataset.error") == "file-url"
        note = browser.evaluate("document.getElementById('viewer-note').textContent")
        assert "ganhead review" in note and "python -m http.server" in note
        assert browser.errors() == []  # nothing was fetched that could fail
