"""A seeded fuzz test of ``ganhead validate``: bit flips, truncations and JSON / text edits of a
valid GLB and USDA. Whatever the bytes, every file gets a report, nothing hangs past its limit,
and ganhead's own GLB reader never crashes (no ``RuleCrashed``, no ``ValidatorCrashed``).

Bounded: a fixed number of mutants (seeded, so a failure reproduces), each under a time limit.
"""

from __future__ import annotations

import json
import random
import shutil
import struct
from pathlib import Path

from pipeline.validation import validate_paths
from pipeline.validation.isolation import ValidationLimits

SEED = 14
GLB_MUTANTS = 24
USDA_MUTANTS = 10
LIMITS = ValidationLimits(seconds=60, memory_mb=2048)
HOSTILE_VALUES = ["x", -1, 2**62, 1e308, None, [], {}, [[[[0]]]], True, "1e400", {"uri": "/etc/passwd"}]


def _flip_bits(rng: random.Random, data: bytes) -> bytes:
    out = bytearray(data)
    for _ in range(rng.randint(1, 16)):
        i = rng.randrange(len(out))
        out[i] ^= 1 << rng.randrange(8)
    return bytes(out)


def _truncate(rng: random.Random, data: bytes) -> bytes:
    return data[: rng.randrange(len(data))]


def _glb_chunks(data: bytes) -> tuple[dict, bytes]:
    (jlen,) = struct.unpack_from("<I", data, 12)
    doc = json.loads(data[20 : 20 + jlen])
    rest = data[20 + jlen :]
    binary = rest[8:] if len(rest) >= 8 else b""
    return doc, binary


def _pack(doc: dict, binary: bytes) -> bytes:
    text = json.dumps(doc).encode()
    text += b" " * (-len(text) % 4)
    chunks = struct.pack("<II", len(text), 0x4E4F534A) + text
    if binary:
        chunks += struct.pack("<II", len(binary), 0x004E4942) + binary
    return struct.pack("<III", 0x46546C67, 2, 12 + len(chunks)) + chunks


def _containers(value, path=()):
    yield path, value
    if isinstance(value, dict):
        for k, v in value.items():
            yield from _containers(v, (*path, k))
    elif isinstance(value, list):
        for i, v in enumerate(value):
            yield from _containers(v, (*path, i))


def _edit_json(rng: random.Random, data: bytes) -> bytes:
    doc, binary = _glb_chunks(data)
    for _ in range(rng.randint(1, 4)):
        paths = [p for p, _ in _containers(doc) if p]
        target = rng.choice(paths)
        parent = doc
        for key in target[:-1]:
            parent = parent[key]
        if rng.random() < 0.2 and isinstance(parent, dict):
            del parent[target[-1]]
        else:
            parent[target[-1]] = rng.choice(HOSTILE_VALUES)
    return _pack(doc, binary)


def _edit_text(rng: random.Random, data: bytes) -> bytes:
    lines = data.decode().splitlines(keepends=True)
    for _ in range(rng.randint(1, 4)):
        i = rng.randrange(len(lines))
        choice = rng.randrange(4)
        if choice == 0:
            del lines[i]
        elif choice == 1:
            lines.insert(i, lines[i])
        elif choice == 2:
            lines[i] = lines[i].replace("0", rng.choice(["nan", "1e400", "-1", "inf"]), 1)
        else:
            lines[i] = lines[i].replace("@", "@../../", 1)
    return "".join(lines).encode()


def test_mutated_glb_and_usda_are_all_reported_and_nothing_crashes_or_hangs(clean_exports, tmp_path: Path):
    rng = random.Random(SEED)
    glb = clean_exports["glb"].read_bytes()
    usda_src = clean_exports["usda"]
    usda = usda_src.read_bytes()
    folder = tmp_path / "fuzz"
    shutil.copytree(usda_src.parent, folder)
    files: list[Path] = []
    for i in range(GLB_MUTANTS):
        mutate = (_flip_bits, _truncate, _edit_json)[i % 3]
        path = folder / f"m{i:02d}_{mutate.__name__.strip('_')}.glb"
        path.write_bytes(mutate(rng, glb))
        files.append(path)
    for i in range(USDA_MUTANTS):
        mutate = (_flip_bits, _truncate, _edit_text)[i % 3]
        path = folder / f"u{i:02d}_{mutate.__name__.strip('_')}.usda"
        path.write_bytes(mutate(rng, usda))
        files.append(path)

    report = validate_paths(files, limits=LIMITS)

    assert [a.path for a in report.assets] == [str(p) for p in files]  # every file, in order
    for asset in report.assets:
        ids = {i.identifier for i in asset.issues}
        assert "ganhead:Validator.ValidatorTimeout" not in ids, (asset.path, ids)
        assert asset.results, asset.path
        if asset.format == "glb":  # ganhead's own reader: a crash here is a bug
            assert not any(i.endswith(".RuleCrashed") or "ValidatorCrashed" in i for i in ids), (asset.path, ids)
    assert not report.passed  # mutants that pass would mean the mutations did nothing
