"""pipeline.atomic: whole-file replacement, clean failure, normal permissions, exact bytes."""

from __future__ import annotations

import os
import stat
from pathlib import Path

import numpy as np
import pytest

from pipeline.atomic import atomic_path, atomic_write_bytes, atomic_write_text


class Boom(Exception):
    pass


def _mode(path: Path) -> int:
    return stat.S_IMODE(os.stat(path).st_mode)


@pytest.fixture(params=[0o022, 0o027, 0o002])
def umask(request):
    old = os.umask(request.param)
    try:
        yield request.param
    finally:
        os.umask(old)


def test_destination_is_replaced_whole(tmp_path):
    dest = tmp_path / "a.bin"
    dest.write_bytes(b"old content that is longer than the new one" * 100)
    old_inode = dest.stat().st_ino
    assert atomic_write_bytes(dest, b"new") == dest
    assert dest.read_bytes() == b"new"  # not truncated-and-overwritten in place: a new file
    assert dest.stat().st_ino != old_inode
    assert sorted(p.name for p in tmp_path.iterdir()) == ["a.bin"]


def test_destination_appears_only_on_success(tmp_path):
    dest = tmp_path / "new.json"
    with atomic_path(dest) as tmp:
        tmp.write_text("{}")
        assert not dest.exists()  # nothing at the final name while writing
        assert tmp.parent == tmp_path and tmp.name.startswith(".new.json.") and tmp.name.endswith(".tmp")
    assert dest.read_text() == "{}"
    assert not tmp.exists()


@pytest.mark.parametrize("error", [Boom, KeyboardInterrupt])
def test_exception_leaves_old_file_and_no_temp(tmp_path, error):
    dest = tmp_path / "keep.txt"
    dest.write_bytes(b"original")
    old_inode = dest.stat().st_ino
    with pytest.raises(error):
        with atomic_path(dest) as tmp:
            tmp.write_bytes(b"half writ")
            raise error()
    assert dest.read_bytes() == b"original"
    assert dest.stat().st_ino == old_inode
    assert sorted(p.name for p in tmp_path.iterdir()) == ["keep.txt"]


def test_exception_without_old_file_leaves_nothing(tmp_path):
    with pytest.raises(Boom):
        with atomic_path(tmp_path / "x.npz", suffix=".npz") as tmp:
            np.savez(tmp, a=np.arange(3))
            raise Boom()
    assert list(tmp_path.iterdir()) == []


def test_writer_may_delete_the_temp_file_then_the_error_is_kept(tmp_path):
    dest = tmp_path / "d.txt"
    with pytest.raises(FileNotFoundError):
        with atomic_path(dest) as tmp:
            tmp.unlink()  # a writer that failed and cleaned up after itself, silently
    assert list(tmp_path.iterdir()) == []


def test_permissions_follow_the_umask(tmp_path, umask):
    expected = 0o666 & ~umask
    assert _mode(atomic_write_bytes(tmp_path / "b.bin", b"x")) == expected
    assert _mode(atomic_write_text(tmp_path / "t.txt", "x")) == expected
    with atomic_path(tmp_path / "p.npz", suffix=".npz") as tmp:
        np.savez(tmp, a=np.zeros(2))
    assert _mode(tmp_path / "p.npz") == expected


def test_permissions_when_the_writer_recreates_the_file(tmp_path, umask):
    dest = tmp_path / "layer.usda"
    with atomic_path(dest, suffix=".usda") as tmp:
        tmp.unlink()  # like USD: write elsewhere, rename over the temporary name, owner-only mode
        fd = os.open(tmp, os.O_WRONLY | os.O_CREAT | os.O_EXCL, 0o600)
        os.write(fd, b"#usda 1.0\n")
        os.close(fd)
    assert dest.read_bytes() == b"#usda 1.0\n"
    assert _mode(dest) == 0o666 & ~umask


def test_text_round_trip_is_exact(tmp_path):
    text = "α→β ✓ 日本\r\nline two\nno newline translation\r"
    dest = atomic_write_text(tmp_path / "u.txt", text)
    assert dest.read_bytes() == text.encode("utf-8")
    with open(dest, encoding="utf-8", newline="") as fh:
        assert fh.read() == text
    latin = atomic_write_text(tmp_path / "l.txt", "café", encoding="latin-1")
    assert latin.read_bytes() == b"caf\xe9"


def test_bytes_round_trip_is_exact(tmp_path):
    data = bytes(range(256)) * 1000
    assert atomic_write_bytes(str(tmp_path / "b.bin"), data).read_bytes() == data


def test_suffix_keeps_the_format_library_happy(tmp_path):
    dest = tmp_path / "arrays.npz"
    with atomic_path(dest, suffix=".npz") as tmp:
        assert tmp.name.startswith(".arrays.npz.") and tmp.name.endswith(".tmp.npz")
        np.savez(tmp, a=np.arange(5))  # would write "<tmp>.npz" if the name lacked the suffix
    assert sorted(p.name for p in tmp_path.iterdir()) == ["arrays.npz"]
    with np.load(dest) as data:
        assert data["a"].tolist() == [0, 1, 2, 3, 4]


def test_temporary_names_are_unique_per_call(tmp_path):
    dest = tmp_path / "same.txt"
    with atomic_path(dest) as first, atomic_path(dest) as second:
        assert first != second
        first.write_text("first")
        second.write_text("second")
    assert dest.read_text() == "first"  # the outer context finishes last and wins
    assert sorted(p.name for p in tmp_path.iterdir()) == ["same.txt"]
