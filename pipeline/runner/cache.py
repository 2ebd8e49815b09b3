"""Content-addressed stage results under ``OUT/.cache/``.

The key of a stage run is sha256 over the canonical JSON of::

    {"stage": name, "version": version, "settings": settings, "inputs": {artifact: hash}, "model": model_hash}

(keys sorted, no whitespace, UTF-8; hashlib's sha256 only, whatever else is installed). An
artifact's hash is sha256 over the canonical JSON of its facts and its files' sha256.

Layout::

    OUT/.cache/lock                       held (flock) by the run using this folder
    OUT/.cache/tmp/<stage>-<key>-<rand>/  stage runs in progress (deleted when a run starts)
    OUT/.cache/<stage>/<key>/entry.json   a finished run: outputs (facts, files, sizes) or its failure
    OUT/.cache/<stage>/<key>/<output>/…   the output artifacts' files

A finished run appears at once: it is built under ``tmp/`` and renamed into place, so a run
killed at any moment leaves either a complete entry or none. A lookup checks that every file is
there with its recorded size and sha256; an entry that fails the check (a file changed on disk,
truncated, replaced by a link) is removed, recorded in `ArtifactCache.repairs` and treated as a
miss, so the stage runs again and the bad bytes are never delivered.
"""

from __future__ import annotations

import contextlib
import errno
import fcntl
import hashlib
import json
import os
import shutil
import tempfile
import time
from collections.abc import Iterator, Mapping
from dataclasses import dataclass
from pathlib import Path
from typing import Any

from pipeline.atomic import atomic_write_text
from pipeline.errors import UserError
from pipeline.runner.stage import Artifact, Stage, StageFailed, StageSettings

ENTRY_FILE = "entry.json"
ENTRY_FORMAT = 1


def canonical_json(value: Any) -> bytes:
    """The canonical JSON bytes of ``value``: sorted keys, no whitespace, UTF-8, no NaN."""
    return json.dumps(value, sort_keys=True, separators=(",", ":"), ensure_ascii=False, allow_nan=False).encode()


def sha256_hex(data: bytes) -> str:
    """sha256 hex digest of ``data``."""
    return hashlib.sha256(data).hexdigest()


def file_sha256(path: Path) -> str:
    """sha256 hex digest of a file's bytes."""
    digest = hashlib.sha256()
    with open(path, "rb") as fh:
        for block in iter(lambda: fh.read(1 << 20), b""):
            digest.update(block)
    return digest.hexdigest()


def stage_key(
    stage: type[Stage], settings: StageSettings, input_hashes: Mapping[str, str], model_hash: str
) -> tuple[str, dict[str, Any]]:
    """The cache key of one stage run and the facts it was computed from.

    Args:
        stage: the stage class (its ``name`` and ``version``).
        settings: its settings (dumped as JSON).
        input_hashes: declared input name → artifact hash.
        model_hash: sha256 of the model files.

    Returns:
        ``(key, facts)``: the sha256 hex and the JSON object it hashes.
    """
    facts = {
        "stage": stage.name,
        "version": stage.version,
        "settings": settings.model_dump(mode="json"),
        "inputs": dict(sorted(input_hashes.items())),
        "model": model_hash,
    }
    return sha256_hex(canonical_json(facts)), facts


def artifact_hash(meta: Mapping[str, Any], files: Mapping[str, str]) -> str:
    """sha256 hex of an artifact: its facts and ``relative path → file sha256``."""
    return sha256_hex(canonical_json({"meta": meta, "files": dict(sorted(files.items()))}))


def hash_folder(folder: Path) -> dict[str, tuple[str, int]]:
    """``relative posix path → (sha256, size)`` of every file below ``folder``.

    Raises:
        ValueError: a symbolic link or other non-regular file is in the folder.
    """
    out: dict[str, tuple[str, int]] = {}
    for path in sorted(folder.rglob("*")):
        if path.is_symlink() or not (path.is_dir() or path.is_file()):
            raise ValueError(f"{path}: stage outputs must be regular files")
        if path.is_file():
            out[path.relative_to(folder).as_posix()] = (file_sha256(path), path.stat().st_size)
    return out


@dataclass(frozen=True)
class CacheEntry:
    """A finished stage run.

    Attributes:
        stage: stage name.
        key: the cache key.
        seconds: how long the run that made it took.
        outputs: output name → artifact (empty when the run failed).
        failure: ``{"message", "issues"}`` when the stage refused (`StageFailed`), else None.
        path: the entry's folder (a failed run's files stay there for inspection).
    """

    stage: str
    key: str
    seconds: float
    outputs: dict[str, Artifact]
    failure: dict[str, Any] | None = None
    path: Path | None = None


class ArtifactCache:
    """The stage results of one output folder (``OUT/.cache``).

    Args:
        root: the cache folder (created).
    """

    def __init__(self, root: Path) -> None:
        self.root = Path(root)
        self.root.mkdir(parents=True, exist_ok=True)
        self.tmp = self.root / "tmp"
        self.repairs: list[str] = []  # one line per rejected entry, in the order found

    def _entry_dir(self, stage: str, key: str) -> Path:
        return self.root / stage / key

    def lookup(self, stage: str, key: str) -> CacheEntry | None:
        """The finished run of ``stage`` with ``key``, or None (also for an incomplete entry)."""
        folder = self._entry_dir(stage, key)
        try:
            data = json.loads((folder / ENTRY_FILE).read_text(encoding="utf-8"))
        except FileNotFoundError:
            return None
        except (OSError, ValueError):
            return None
        if data.get("format") != ENTRY_FORMAT or data.get("key") != key:
            return None
        outputs: dict[str, Artifact] = {}
        try:
            for name, out in data.get("outputs", {}).items():
                path = folder / name
                for rel, (digest, size) in out["files"].items():
                    problem = _file_problem(path, rel, digest, size)
                    if problem is not None:
                        self.reject(folder, f"{name}/{rel}: {problem}")
                        return None
                files = {rel: digest for rel, (digest, _) in out["files"].items()}
                outputs[name] = Artifact(name, out["hash"], path, out["meta"], files)
        except (TypeError, ValueError, KeyError, AttributeError) as err:
            self.reject(folder, f"{ENTRY_FILE}: not a valid entry ({type(err).__name__})")
            return None
        return CacheEntry(stage, key, float(data.get("seconds", 0.0)), outputs, data.get("failure"), folder)

    def reject(self, folder: Path, why: str) -> None:
        """Remove a bad entry (it is recomputed) and record one line about it in `repairs`."""
        rel = folder.relative_to(self.root).as_posix() if folder.is_relative_to(self.root) else str(folder)
        self.repairs.append(f"cache entry {rel}: {why}; recomputed")
        self.tmp.mkdir(parents=True, exist_ok=True)
        trash = Path(tempfile.mkdtemp(prefix="rejected-", dir=self.tmp))
        with contextlib.suppress(OSError):
            os.rename(folder, trash / "entry")
        shutil.rmtree(trash, ignore_errors=True)

    def workspace(self, stage: str, key: str) -> Path:
        """A fresh empty folder for a stage run, inside the cache (renamed into place by `commit`)."""
        self.tmp.mkdir(parents=True, exist_ok=True)
        return Path(tempfile.mkdtemp(prefix=f"{stage}-{key[:16]}-", dir=self.tmp))

    def commit(
        self,
        stage: type[Stage],
        key: str,
        facts: Mapping[str, Any],
        work_dir: Path,
        outputs: Mapping[str, Mapping[str, Any]] | None,
        seconds: float,
        failure: StageFailed | None = None,
    ) -> CacheEntry:
        """Hash a finished run's outputs and move its folder into place, atomically.

        Args:
            stage: the stage class.
            key: its cache key; ``facts`` what the key hashes (kept for inspection).
            work_dir: the folder from `workspace`; ``<work_dir>/<output>/`` holds each output.
            outputs: output name → facts the stage returned; None when it failed.
            seconds: the run's wall time.
            failure: the stage's `StageFailed`, cached as its result.

        Returns:
            the entry (as `lookup` will return it).

        Raises:
            ValueError: the outputs do not match the stage's declared outputs or are not JSON.
        """
        record: dict[str, Any] = {
            "format": ENTRY_FORMAT,
            "stage": stage.name,
            "key": key,
            "facts": dict(facts),
            "seconds": round(seconds, 4),
            "created": time.strftime("%Y-%m-%dT%H:%M:%SZ", time.gmtime()),
            "outputs": {},
            "failure": None,
        }
        if failure is not None:
            record["failure"] = {"message": failure.message, "issues": list(failure.issues)}
        else:
            assert outputs is not None
            if set(outputs) != set(stage.outputs):
                raise ValueError(
                    f"stage {stage.name!r} returned outputs {sorted(outputs)}, but declares {sorted(stage.outputs)}"
                )
            for name in stage.outputs:
                meta = json.loads(canonical_json(dict(outputs[name])))  # fails early on non-JSON facts
                (work_dir / name).mkdir(exist_ok=True)
                files = hash_folder(work_dir / name)
                digests = {rel: d for rel, (d, _) in files.items()}
                record["outputs"][name] = {
                    "hash": artifact_hash(meta, digests),
                    "meta": meta,
                    "files": {rel: [d, size] for rel, (d, size) in files.items()},
                }
        if failure is None:  # drop anything a stage left outside its output folders (a failure keeps all)
            for extra in work_dir.iterdir():
                if extra.name not in record["outputs"]:
                    shutil.rmtree(extra) if extra.is_dir() else extra.unlink()
        _write_json(work_dir / ENTRY_FILE, record)
        final = self._entry_dir(stage.name, key)
        final.parent.mkdir(parents=True, exist_ok=True)
        _rename_dir(work_dir, final, self.tmp)
        entry = self.lookup(stage.name, key)
        if entry is None:
            raise OSError(f"{final}: cache entry vanished right after it was written")
        return entry

    def discard(self, work_dir: Path) -> None:
        """Remove a workspace of a run that raised."""
        shutil.rmtree(work_dir, ignore_errors=True)

    def clean_tmp(self) -> None:
        """Delete stage runs and staged copies left half-done by a killed run (call while holding `lock`)."""
        if self.tmp.is_symlink():  # never follow a link out of the cache
            self.tmp.unlink()
        shutil.rmtree(self.tmp, ignore_errors=True)

    @contextlib.contextmanager
    def lock(self) -> Iterator[None]:
        """Hold the folder's lock for a run.

        Raises:
            UserError: another run holds it.
        """
        fd = os.open(self.root / "lock", os.O_RDWR | os.O_CREAT, 0o644)
        try:
            try:
                fcntl.flock(fd, fcntl.LOCK_EX | fcntl.LOCK_NB)
            except OSError as err:
                if err.errno in (errno.EAGAIN, errno.EACCES):
                    raise UserError(f"{self.root.parent}: another ganhead run is using this output folder") from err
                raise
            yield
        finally:
            os.close(fd)


def _file_problem(folder: Path, rel: str, digest: str, size: int) -> str | None:
    """Why ``folder/rel`` is not the recorded file (None when it is)."""
    path = folder / rel
    if Path(rel).is_absolute() or ".." in Path(rel).parts:
        return "recorded path leaves the entry"
    try:
        info = path.lstat()
    except OSError:
        return "missing"
    import stat

    if not stat.S_ISREG(info.st_mode):
        return "not a regular file"
    if info.st_size != size:
        return f"size {info.st_size} bytes, recorded {size}"
    try:
        actual = file_sha256(path)
    except OSError as err:
        return f"unreadable ({err.strerror})"
    if actual != digest:
        return f"sha256 {actual[:12]}… differs from the recorded {str(digest)[:12]}…"
    return None


def _write_json(path: Path, data: Any) -> None:
    atomic_write_text(path, json.dumps(data, indent=1, sort_keys=True))


def _rename_dir(src: Path, dst: Path, scratch: Path) -> None:
    """Move folder ``src`` to ``dst``, replacing an existing ``dst`` (which is briefly absent)."""
    try:
        os.rename(src, dst)
        return
    except OSError as err:
        if err.errno not in (errno.ENOTEMPTY, errno.EEXIST):
            raise
    old = Path(tempfile.mkdtemp(prefix="replaced-", dir=scratch))
    os.rename(dst, old / "entry")
    os.rename(src, dst)
    shutil.rmtree(old, ignore_errors=True)
