"""Hostile inputs outside the validator: a YAML alias bomb or a 100k-deep YAML as the config, a
13500² PNG as a scan's texture, wrong value types in a head model, a checkpoint whose metadata asks
for a huge tensor. Each is the smallest file that shows it, written here; each must end as one
line (exit 2) or a skipped scan, without the work or the memory a decoded file would need."""

from __future__ import annotations

import json
import os
import struct
import subprocess
import sys
import zlib
from pathlib import Path

import numpy as np
import pytest

REPO = Path(__file__).resolve().parents[1]
ENV = {**os.environ, "PYTHONPATH": str(REPO)}


def _cli(capsys, *args: str) -> str:
    """Run ``ganhead ARGS`` in this process; it must exit 2 with one line on stderr (returned)."""
    from pipeline.cli import main

    assert main(list(args)) == 2
    return _one_line(subprocess.CompletedProcess(args, 2, "", capsys.readouterr().err))


def _one_line(child: subprocess.CompletedProcess) -> str:
    assert child.returncode == 2, child.stderr[-2000:]
    assert "Traceback" not in child.stderr
    lines = [line for line in child.stderr.splitlines() if line.strip()]
    assert len(lines) == 1, lines
    return lines[0]


def _alias_bomb() -> str:
    """Nine levels of nine aliases each: 341 bytes that expand to 9**9 values."""
    text = "a: &a [x, x, x, x, x, x, x, x, x]\n"
    for level in range(1, 10):
        name, prev = chr(97 + level), chr(96 + level)
        text += f"{name}: &{name} [" + ", ".join([f"*{prev}"] * 9) + "]\n"
    return text + "batch: {only: *j}\n"


@pytest.mark.parametrize(
    ("text", "fragment"),
    [
        (_alias_bomb(), "through aliases"),
        ("batch: " + "[" * 100_000 + "]" * 100_000 + "\n", "nested deeper than"),
        ("batch:\n" + "".join(" " * (2 * i) + "-\n" for i in range(1, 100)), "nested deeper than"),
    ],
    ids=["alias_bomb", "100k_deep_flow", "100_deep_block"],
)
def test_a_hostile_yaml_config_is_one_line_and_exit_2(tmp_path, capsys, text, fragment):
    path = tmp_path / "config.yaml"
    path.write_text(text)
    line = _cli(capsys, "config", "check", str(path))
    assert str(path) in line and fragment in line


def _png_1bit(width: int, height: int) -> bytes:
    def chunk(kind: bytes, data: bytes) -> bytes:
        return struct.pack(">I", len(data)) + kind + data + struct.pack(">I", zlib.crc32(kind + data) & 0xFFFFFFFF)

    row = b"\0" * (1 + (width + 7) // 8)
    comp = zlib.compressobj(9)
    data = b"".join(comp.compress(row) for _ in range(height)) + comp.flush()
    ihdr = struct.pack(">IIBBBBB", width, height, 1, 0, 0, 0, 0)
    return b"\x89PNG\r\n\x1a\n" + chunk(b"IHDR", ihdr) + chunk(b"IDAT", data) + chunk(b"IEND", b"")


def test_a_13500_squared_png_texture_is_refused_from_its_header(tmp_path):
    png = tmp_path / "skin.png"
    png.write_bytes(_png_1bit(13500, 13500))  # about 30 KB; 13500² float RGB would be 2 GB
    code = (
        "import resource, sys\n"
        "from pipeline.data.scans import ScanError, read_texture\n"
        "before = resource.getrusage(resource.RUSAGE_SELF).ru_maxrss\n"
        "try:\n    read_texture(sys.argv[1])\nexcept ScanError as err:\n    print(str(err))\n"
        "print(resource.getrusage(resource.RUSAGE_SELF).ru_maxrss - before)\n"
    )
    cmd = [sys.executable, "-c", code, str(png)]
    child = subprocess.run(cmd, capture_output=True, text=True, env=ENV, timeout=600)
    assert child.returncode == 0, child.stderr[-2000:]
    lines = child.stdout.strip().splitlines()
    assert len(lines) == 2, (lines, child.stderr[-2000:])
    message, growth_kib = lines
    assert "texture" in message and "not decoded" in message
    assert int(growth_kib) < 100 * 1024  # decoding would add 180 MB (1 byte a pixel) before any conversion


@pytest.mark.parametrize(
    ("key", "value"),
    [("v_template", np.array([["a", "b", "c"]])), ("f", np.array([[0.5, "x", None]], dtype=object))],
    ids=["strings", "objects"],
)
def test_wrong_value_types_in_a_head_model_are_one_line(tmp_path, capsys, key, value):
    from pipeline.testing.tiny_head import tiny_head_model

    model = tiny_head_model()
    path = model.save_npz(tmp_path / "head.npz")
    with np.load(path) as npz:
        arrays = {k: npz[k] for k in npz.files}
    arrays[key] = value
    bad = tmp_path / "bad.npz"
    np.savez(bad, **arrays)
    line = _cli(capsys, "head", "export", "--flame-model", str(bad), "--out", str(tmp_path / "h.ply"))
    assert str(bad) in line and key in line


def test_a_safetensors_header_claiming_a_57_gb_tensor_is_one_line(tmp_path):
    from pipeline.errors import UserError
    from pipeline.model.checkpoint import load_checkpoint

    header = {"big": {"dtype": "F32", "shape": [120_000, 120_000], "data_offsets": [0, 57_600_000_000]}}
    raw = json.dumps(header).encode()
    ckpt = tmp_path / "huge.safetensors"
    ckpt.write_bytes(struct.pack("<Q", len(raw)) + raw + b"\0" * 64)
    with pytest.raises(UserError) as err:
        load_checkpoint(ckpt)
    assert str(ckpt) in err.value.message and "\n" not in err.value.message


def test_checkpoint_metadata_asking_for_huge_networks_is_refused_before_they_are_built(tmp_path):
    from safetensors import safe_open
    from safetensors.torch import save_file

    from pipeline.errors import UserError
    from pipeline.model.checkpoint import load_checkpoint, model_from_checkpoint
    from pipeline.testing.tiny_ganhead import write_tiny_checkpoint

    src = write_tiny_checkpoint(tmp_path / "tiny.safetensors")
    with safe_open(str(src), "pt") as fh:
        meta = fh.metadata()
        tensors = {k: fh.get_tensor(k) for k in fh.keys()}  # noqa: SIM118
    doc = json.loads(meta["ganhead"])
    doc["preset"]["color"]["width"] = 200_000  # 200000² float32 per layer: 160 GB
    meta["ganhead"] = json.dumps(doc)
    bad = tmp_path / "bad.safetensors"
    save_file(tensors, str(bad), metadata=meta)
    with pytest.raises(UserError) as err:
        model_from_checkpoint(load_checkpoint(bad))
    assert str(bad) in err.value.message and "far larger tensors" in err.value.message


def test_an_output_path_that_cannot_be_written_is_one_line(tmp_path, capsys):
    blocker = tmp_path / "a_file"
    blocker.write_text("x")
    line = _cli(capsys, "head", "export", "--out", str(blocker / "head.ply"))
    assert str(blocker) in line


def test_a_full_disk_while_writing_is_one_line(tmp_path, capsys, monkeypatch):
    import errno

    import pipeline.model.head_mesh as head_mesh

    out = tmp_path / "head.ply"

    def full(*args, **kwargs):
        raise OSError(errno.ENOSPC, "No space left on device", str(out))

    monkeypatch.setattr(head_mesh, "write_mesh", full)
    line = _cli(capsys, "head", "export", "--out", str(out))
    assert "disk is full" in line and str(out) in line
