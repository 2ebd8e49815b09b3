"""Crafted FLAME pickles: forged dtypes, broken sparse matrices, arrays larger than their bytes.

Each pickle is written opcode by opcode in the test (a few bytes), loaded in a child process so a
memory-corruption regression would show as a crash, not take pytest down, and must end as one
line and exit 2 (or, inside a scan dataset, as a reported skip).
"""

from __future__ import annotations

import json
import os
import pickle
import struct
import subprocess
import sys
from pathlib import Path

import numpy as np
import pytest
import scipy.sparse as sp

from pipeline.errors import UserError
from pipeline.model.flame_pickle import load_flame_pickle

REPO = Path(__file__).resolve().parents[2]


def _global(module: str, name: str) -> bytes:
    return b"c" + module.encode() + b"\n" + name.encode() + b"\n"


def _str(text: str) -> bytes:
    raw = text.encode()
    return b"X" + struct.pack("<I", len(raw)) + raw


def _int(value: int) -> bytes:
    return b"J" + struct.pack("<i", value)


def _dtype(spec: str, state: bytes) -> bytes:
    """``numpy.dtype(spec, False, True)`` followed by BUILD with the given state tuple."""
    return _global("numpy", "dtype") + _str(spec) + b"\x89\x88\x87R" + state + b"b"


def _dict_of(key: str, value: bytes) -> bytes:
    return b"\x80\x02}" + _str(key) + value + b"s."


def _forged_dtype_pickle() -> bytes:
    """A float64 dtype whose BUILD state adds a field at offset 0 and sets flags 63 (object-like)."""
    object_dtype = _dtype("f8", b"(" + _int(3) + _str("|") + b"NNN" + _int(-1) + _int(-1) + _int(63) + b"t")
    fields = b"}" + _str("x") + b"(" + object_dtype + _int(0) + b"ts"
    state = b"(" + _int(3) + _str("|") + b"N" + b"(" + _str("x") + b"t" + fields + _int(8) + _int(1) + _int(63) + b"t"
    scalar = _global("numpy.core.multiarray", "scalar") + b"(" + _dtype("f8", state) + b"C\x08AAAAAAAA" + b"tR"
    return _dict_of("v_template", scalar)


def _array_claiming(shape: tuple[int, ...], raw: bytes) -> bytes:
    """``_reconstruct(ndarray, ...)`` + BUILD (1, shape, float64, False, raw)."""
    dt = _dtype("f8", b"(" + _int(3) + _str("<") + b"NNN" + _int(-1) + _int(-1) + _int(0) + b"t")
    shape_ops = b"(" + b"".join(_int(n) if n < 2**31 else b"\x8a\x08" + struct.pack("<q", n) for n in shape) + b"t"
    build = b"(" + _int(1) + shape_ops + dt + b"\x89" + b"C" + bytes([len(raw)]) + raw + b"tb"
    rec = (
        _global("numpy.core.multiarray", "_reconstruct")
        + _global("numpy", "ndarray")
        + b"("
        + _int(0)
        + b"tC\x01b\x87R"
    )
    return _dict_of("v_template", rec + build)


def _sparse_with(attr: str, index: int, value: int) -> bytes:
    matrix = sp.csc_matrix(np.eye(4, dtype=np.float64))
    getattr(matrix, attr)[index] = value  # pickling copies __dict__ as it is; no check runs
    return pickle.dumps({"J_regressor": matrix}, protocol=2)


HOSTILE = {
    "forged_dtype": (_forged_dtype_pickle, "refused dtype state with fields"),
    "object_dtype": (lambda: _dict_of("f", _dtype("O", b"(" + _int(3) + b"t")), "refused dtype 'O'"),
    "void_dtype": (lambda: _dict_of("f", _dtype("V8", b"(" + _int(3) + b"t")), "refused dtype"),
    "array_larger_than_bytes": (lambda: _array_claiming((10**9,), b"\0" * 8), "needs 8000000000 bytes"),
    "array_of_2_63_bytes": (lambda: _array_claiming((2**40, 2**22), b"\0" * 8), "needs"),
    "csc_index_out_of_range": (lambda: _sparse_with("indices", 1, 10**6), "refused csc_matrix"),
    "csc_indptr_past_the_data": (lambda: _sparse_with("indptr", 4, 10**6), "refused csc_matrix"),
    "bytes_of_a_petabyte": (lambda: b"\x80\x04\x8e" + struct.pack("<Q", 2**50) + b"xx", "more memory than there is"),
}


def test_crafted_pickles_do_not_crash_the_process_that_loads_them(tmp_path):
    paths = []
    for name, (make, _) in sorted(HOSTILE.items()):
        paths.append(tmp_path / f"{name}.pkl")
        paths[-1].write_bytes(make())
    code = (
        "import sys\nfrom pipeline.errors import UserError\nfrom pipeline.model.flame_pickle import load_flame_pickle\n"
        "for p in sys.argv[1:]:\n    try:\n        load_flame_pickle(p)\n"
        "    except UserError:\n        print('refused')\n"
    )
    env = {**os.environ, "PYTHONPATH": str(REPO)}
    child = subprocess.run([sys.executable, "-c", code, *map(str, paths)], capture_output=True, text=True, env=env,
                           timeout=120)  # fmt: skip
    assert child.returncode == 0, (child.returncode, child.stderr[-2000:])
    assert child.stdout.split() == ["refused"] * len(paths)


@pytest.mark.parametrize("name", sorted(HOSTILE))
def test_crafted_pickle_is_refused_with_one_line(tmp_path, name):
    make, fragment = HOSTILE[name]
    path = tmp_path / f"{name}.pkl"
    path.write_bytes(make())
    with pytest.raises(UserError, match=fragment) as err:
        load_flame_pickle(path)
    assert "\n" not in err.value.message and str(path) in err.value.message


def test_head_export_with_a_crafted_model_exits_2_with_one_line(tmp_path):
    path = tmp_path / "generic_model.pkl"
    path.write_bytes(_forged_dtype_pickle())
    env = {**os.environ, "PYTHONPATH": str(REPO)}
    cmd = [
        sys.executable,
        "-m",
        "pipeline",
        "head",
        "export",
        "--flame-model",
        str(path),
        "--out",
        str(tmp_path / "h.ply"),
    ]
    child = subprocess.run(cmd, capture_output=True, text=True, env=env, timeout=300)
    assert child.returncode == 2, child.stderr[-2000:]
    lines = [line for line in child.stderr.splitlines() if line.strip()]
    assert len(lines) == 1 and "refused dtype" in lines[0] and "Traceback" not in child.stderr


def test_a_valid_sparse_matrix_and_big_endian_array_still_load(tmp_path):
    matrix = sp.csc_matrix(np.arange(12, dtype=np.float64).reshape(3, 4))
    array = np.arange(6, dtype=">f4").reshape(2, 3, order="F")
    for protocol in (2, 5):
        path = tmp_path / f"ok{protocol}.pkl"
        path.write_bytes(pickle.dumps({"J_regressor": matrix, "v": array, "s": np.float64(2.5)}, protocol=protocol))
        back = load_flame_pickle(path)
        assert (back["J_regressor"].toarray() == matrix.toarray()).all()
        assert back["v"].dtype == array.dtype and (back["v"] == array).all() and back["s"] == 2.5


def test_data_prepare_reports_a_crafted_flame_pickle_and_keeps_going(tmp_path):
    sys.path.insert(0, str(REPO / "tests" / "data"))
    from scan_fixtures import save_tiny_model, write_dataset

    from pipeline.model.head_model import load_head_model

    model_file = save_tiny_model(tmp_path / "tiny.npz")
    root = tmp_path / "data"
    write_dataset(root, load_head_model(model_file), [("good", "ply"), ("evil", "ply")])
    (root / "evil" / "evil_flame.npz").unlink()
    (root / "evil" / "evil_flame.pkl").write_bytes(_forged_dtype_pickle())
    out = tmp_path / "cache"
    env = {**os.environ, "PYTHONPATH": str(REPO)}
    cmd = [sys.executable, "-m", "pipeline", "data", "prepare", str(root), "--out", str(out), "--points", "500",
           "--workers", "1", "--flame-model", str(model_file)]  # fmt: skip
    child = subprocess.run(cmd, capture_output=True, text=True, env=env, timeout=300)
    assert child.returncode == 1, child.stderr[-2000:]
    report = json.loads((out / "report.json").read_text())
    assert report["prepared"] == ["good"]
    lines = {s["id"]: s["line"] for s in report["skipped"]}
    assert "refused dtype" in lines["evil"]
