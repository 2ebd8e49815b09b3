"""``ganhead run`` in a folder people use: foreign files, links, a corrupted cache, a full disk, no write access.

Each case crafts the smallest hostile situation in a copy of a finished tiny run and checks what a
user would notice: nothing that is not ganhead's own is deleted or written through, bad cached
bytes are never delivered, and a failure is one line.
"""

from __future__ import annotations

import errno
import json
from pathlib import Path

import jsonschema
import pytest

from pipeline.runner import publish as publish_module
from pipeline.runner.cache import file_sha256
from pipeline.runner.manifest import manifest_schema
from pipeline.runner.publish import CorruptCacheFile, publish
from pipeline.runner.stage import Artifact

from .conftest import write_config

IDS = ["avatar_00000", "avatar_00001"]


def _manifest(out: Path) -> dict:
    return json.loads((out / "manifest.json").read_text())


def _one_line(capsys) -> str:
    """The error line (after any progress bars): one line, no traceback."""
    err = capsys.readouterr().err
    assert "Traceback" not in err
    lines = [line for line in err.splitlines() if line.strip() and "━" not in line]
    assert len(lines) == 1, lines
    return lines[0]


def test_a_cached_file_changed_on_disk_is_recomputed_reported_and_never_delivered(copy_run, cli_main, capsys):
    out, config = copy_run()
    before = _manifest(out)["avatars"][0]
    glb_rel = before["files"]["glb"]
    (cached,) = (out / ".cache" / "export").glob(f"*/files/{Path(glb_rel).name}")
    data = bytearray(cached.read_bytes())
    data[-8:-4] = b"\x00\x00\xc0\x7f"  # a float32 NaN in the binary chunk, same size
    cached.write_bytes(bytes(data))
    (out / glb_rel).write_bytes(bytes(data))  # and the delivered copy, as if it had been published
    assert cli_main(["run", str(config), "--out", str(out)]) == 0
    assert f"warning: {IDS[0]}: cache entry export/" in capsys.readouterr().err
    after = _manifest(out)
    jsonschema.Draft202012Validator(manifest_schema()).validate(after)
    entry = after["avatars"][0]
    assert entry["stages"]["export"]["ran"] and not entry["stages"]["export"]["cached"]
    assert any("sha256" in line and "recomputed" in line for line in entry["cache_repairs"]), entry["cache_repairs"]
    assert entry["hashes"][glb_rel] == before["hashes"][glb_rel] == file_sha256(out / glb_rel)
    assert after["avatars"][1]["cache_repairs"] == []


def test_publish_refuses_a_cache_file_that_changed_after_the_lookup(tmp_path):
    entry = tmp_path / "out" / ".cache" / "export" / "k"
    (entry / "files").mkdir(parents=True)
    (entry / "files" / "a.glb").write_bytes(b"changed")
    art = Artifact("files", "0" * 64, entry / "files", {}, {"a.glb": "f" * 64})
    folder = tmp_path / "out" / "avatar_00000"
    folder.mkdir()
    (folder / "a.glb").write_bytes(b"old good bytes")
    with pytest.raises(CorruptCacheFile):
        publish(folder, [art])
    assert (folder / "a.glb").read_bytes() == b"old good bytes"
    assert not any((tmp_path / "out" / ".cache" / "tmp").rglob("*.glb"))


def test_foreign_temporary_files_and_user_files_are_left_alone(copy_run, cli_main, tmp_path):
    out, config = copy_run()
    foreign = [
        out / ".notes.tmp",
        out / IDS[0] / ".draft.glb.x1.tmp",
        out / IDS[0] / "notes.txt",
        out / "mine" / ".render.partial",
        out / IDS[1] / "textures" / "hand_painted.png",
    ]
    for path in foreign:
        path.parent.mkdir(parents=True, exist_ok=True)
        path.write_text("mine")
    other = write_config(tmp_path / "other.yaml", preview={"size": 72}, bake={"texture_sizes": [64, 32]})
    assert cli_main(["run", str(other), "--out", str(out), "--force"]) == 0
    assert all(p.read_text() == "mine" for p in foreign)
    m = _manifest(out)
    for a in m["avatars"]:
        for rel, digest in a["hashes"].items():
            assert file_sha256(out / rel) == digest


def test_an_avatar_folder_that_is_a_link_is_refused_and_nothing_behind_it_is_touched(copy_run, cli_main, capsys):
    out, config = copy_run()
    elsewhere = out.parent / "elsewhere"
    elsewhere.mkdir()
    (elsewhere / f"{IDS[0]}.glb").write_text("not yours")
    (elsewhere / ".x.tmp").write_text("not yours")
    for path in sorted((out / IDS[0]).rglob("*"), reverse=True):
        path.rmdir() if path.is_dir() else path.unlink()
    (out / IDS[0]).rmdir()
    (out / IDS[0]).symlink_to(elsewhere, target_is_directory=True)
    assert cli_main(["run", str(config), "--out", str(out), "--force"]) == 2
    line = _one_line(capsys)
    assert IDS[0] in line and "symbolic link" in line
    assert sorted(p.name for p in elsewhere.iterdir()) == [".x.tmp", f"{IDS[0]}.glb"]
    assert all(p.read_text() == "not yours" for p in elsewhere.iterdir())


def test_a_link_inside_an_avatar_folder_fails_that_avatar_without_writing_through_it(copy_run, cli_main):
    out, config = copy_run()
    elsewhere = out.parent / "elsewhere"
    elsewhere.mkdir()
    textures = out / IDS[1] / "textures"
    for path in textures.iterdir():
        path.unlink()
    textures.rmdir()
    textures.symlink_to(elsewhere, target_is_directory=True)
    assert cli_main(["run", str(config), "--out", str(out), "--force"]) == 1
    m = _manifest(out)
    assert m["avatars"][0]["status"] == "ok"
    bad = m["avatars"][1]
    assert bad["status"] == "failed" and "symbolic link" in bad["error"]
    assert list(elsewhere.iterdir()) == [] and textures.is_symlink()


def test_a_full_disk_stops_the_run_with_one_line_and_a_consistent_manifest(copy_run, cli_main, capsys, monkeypatch):
    out, config = copy_run()
    config = write_config(out.parent / "four.yaml", batch={"count": 4})
    real_copy = publish_module._copy_checked

    def copy_or_fail(out_dir, src, dst, digest, entry, rel):
        if "avatar_00002" in dst.parts:  # the first avatar that is not delivered yet
            raise OSError(errno.ENOSPC, "No space left on device", str(dst))
        return real_copy(out_dir, src, dst, digest, entry, rel)

    monkeypatch.setattr(publish_module, "_copy_checked", copy_or_fail)
    assert cli_main(["run", str(config), "--out", str(out), "--force", "--workers", "1"]) == 2
    line = _one_line(capsys)
    assert "disk is full" in line and "avatar_00002" in line
    m = _manifest(out)
    jsonschema.Draft202012Validator(manifest_schema()).validate(m)
    assert [a["status"] for a in m["avatars"]] == ["ok", "ok", "failed", "pending"]
    for a in m["avatars"][:2]:
        for rel, digest in a["hashes"].items():
            assert file_sha256(out / rel) == digest
    assert not (out / "avatar_00002").exists() and not (out / "avatar_00003").exists()
    assert not [p for p in out.rglob("*.tmp*") if ".cache" not in p.parts]


def test_an_unwritable_out_is_one_line_and_exit_2(cli_main, capsys, tmp_path):
    config = write_config(tmp_path / "tiny.yaml")
    blocker = tmp_path / "a_file"
    blocker.write_text("x")
    for out in (blocker / "out", Path("/sys/ganhead_out")):
        assert cli_main(["run", str(config), "--out", str(out)]) == 2
        line = _one_line(capsys)
        assert str(out) in line and "Traceback" not in line
