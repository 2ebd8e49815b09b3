"""One avatar through the stage graph: cache lookups, stage runs, failure isolation, publishing.

`run_avatar` is what every executor runs (in this process, a pool worker or a Ray task). It
takes a picklable `AvatarJob` and returns a plain, JSON-ready result dict (the avatar's manifest
entry). It never raises for a stage's failure: the error is recorded and the avatar stops there.
"""

from __future__ import annotations

import errno
import functools
import resource
import time
import traceback
from dataclasses import dataclass
from pathlib import Path
from typing import Any

from pipeline.runner.cache import ArtifactCache, canonical_json, sha256_hex, stage_key
from pipeline.runner.publish import CorruptCacheFile, PublishRefused, publish, unpublish
from pipeline.runner.stage import AVATAR, Artifact, AvatarSpec, Stage, StageContext, StageFailed, StageSettings

CACHE_DIR = ".cache"


def _cpu_seconds() -> float:
    """User + system CPU seconds of this process, every thread, and of its children that finished
    (``ganhead validate`` checks each file in a forked child)."""
    own, kids = resource.getrusage(resource.RUSAGE_SELF), resource.getrusage(resource.RUSAGE_CHILDREN)
    return own.ru_utime + own.ru_stime + kids.ru_utime + kids.ru_stime


@dataclass(frozen=True)
class ModelFiles:
    """The model files a batch uses, and their hash (part of every cache key).

    Attributes:
        head_model: the FLAME-layout head model file, or None for ``$FLAME_MODEL_PATH``/embedded.
        hash: sha256 over the used files' digests (`model_hash`).
        checkpoint: the GANHead checkpoint file (``source.mode`` sample or fit), else None.
        checkpoint_sha256: that file's sha256, else None.
    """

    head_model: Path | None
    hash: str
    checkpoint: Path | None = None
    checkpoint_sha256: str | None = None

    def resources(self) -> dict[str, Any]:
        """Loaders of the shared objects stages may ask for (`StageContext.resource`).

        ``head_model`` always; ``ganhead`` (a `pipeline.model.checkpoint.TrainedModel`) when the graph uses a
        checkpoint.
        """
        out: dict[str, Any] = {
            "head_model": functools.partial(_head_model, self.head_model, self.hash, self.checkpoint_sha256)
        }
        if self.checkpoint is not None and self.checkpoint_sha256 is not None:
            out["ganhead"] = functools.partial(
                _ganhead, self.checkpoint, self.checkpoint_sha256, self.head_model, self.hash
            )
        return out


def model_hash(head_model_sha256: str, checkpoint_sha256: str | None = None) -> str:
    """The model hash of a graph that uses these files (the checkpoint only in sample and fit modes)."""
    facts = {"head_model": head_model_sha256}
    if checkpoint_sha256 is not None:
        facts["checkpoint"] = checkpoint_sha256
    return sha256_hex(canonical_json(facts))


@functools.lru_cache(maxsize=2)
def _head_model(path: Path | None, expected: str, checkpoint_sha256: str | None = None) -> Any:
    """The head model, loaded once per process; it must be the file the run's cache keys name.

    Raises:
        RuntimeError: the file this process finds differs from the one the run hashed.
    """
    from pipeline.model.head_model import load_head_model

    model = load_head_model(path)
    if model_hash(model.sha256, checkpoint_sha256) != expected:
        raise RuntimeError(f"head model {model.source}: differs from the file this run started with")
    return model


@functools.lru_cache(maxsize=1)
def _ganhead(path: Path, sha256: str, head_model: Path | None, expected: str) -> Any:
    """The checkpoint's model, loaded once per process; it must be the file the run hashed.

    Raises:
        RuntimeError: the checkpoint file changed since the run started.
        UserError: it cannot be read or does not fit the head model.
    """
    from pipeline.model.checkpoint import load_trained
    from pipeline.runner.cache import file_sha256

    if file_sha256(path) != sha256:
        raise RuntimeError(f"checkpoint {path}: differs from the file this run started with")
    return load_trained(path, _head_model(head_model, expected, sha256), sha256)


@dataclass(frozen=True)
class AvatarJob:
    """Everything needed to build one avatar anywhere (picklable).

    Attributes:
        spec: the avatar.
        stages: stage classes in run order.
        settings: stage name → its settings.
        out: the run's output folder (``OUT``); the cache is ``OUT/.cache``.
        model: the model files.
        force: rerun every stage even when its result is cached.
        probe: only look results up; stop (status ``pending``) at the first missing one.
        delivered: paths (relative to ``OUT/<id>``) the previous run delivered, per its manifest:
            the only files in ``OUT/<id>`` this run may remove.
    """

    spec: AvatarSpec
    stages: tuple[type[Stage], ...]
    settings: dict[str, StageSettings]
    out: Path
    model: ModelFiles
    force: bool = False
    probe: bool = False
    delivered: tuple[str, ...] = ()


def avatar_artifact(spec: AvatarSpec) -> Artifact:
    """The root artifact ``avatar``: the spec's facts, hashed."""
    facts = spec.facts()
    return Artifact(AVATAR, sha256_hex(canonical_json(facts)), None, facts, {})


def _same_file(delivered: Path, digest: str) -> bool:
    from pipeline.runner.cache import file_sha256

    try:
        return delivered.is_file() and not delivered.is_symlink() and file_sha256(delivered) == digest
    except OSError:
        return False


def describe_error(err: BaseException) -> str:
    """``Type: first line of the message (at file.py:line)``: one line for the manifest."""
    lines = str(err).strip().splitlines()
    frames = traceback.extract_tb(err.__traceback__)
    where = f" (at {Path(frames[-1].filename).name}:{frames[-1].lineno})" if frames else ""
    return f"{type(err).__name__}: {lines[0] if lines else ''}{where}"


def is_disk_full(err: BaseException) -> bool:
    """The error is "no space left on device" (or over quota)."""
    return isinstance(err, OSError) and err.errno in (errno.ENOSPC, errno.EDQUOT)


def run_avatar(job: AvatarJob) -> dict[str, Any]:
    """Build one avatar (or, with ``probe``, report how far its cached results reach).

    A cache entry whose files no longer match their recorded sha256 is removed and its stage
    rerun; such repairs are listed in ``cache_repairs``. A full disk fails the avatar with
    ``disk_full`` set, so the batch can stop.

    Returns:
        ``id``, ``index``, ``seed``, ``source``, ``scan``, ``status`` (``ok``, ``failed`` or
        ``pending``), ``error`` (one line or None), ``issues`` (validation issue ids),
        ``stages`` (name → ``key``, ``cached``, ``seconds``, ``ran``, and ``cpu_seconds`` when it ran:
        CPU time of this process and its finished children), ``artifacts`` (name →
        ``hash``, ``path`` relative to OUT, ``meta``), ``published`` (path relative to
        ``OUT/<id>`` → sha256) for a complete avatar, and ``cache_repairs`` (one line each).
    """
    cache = ArtifactCache(job.out / CACHE_DIR)
    for _attempt in range(3):
        try:
            result = _run_once(job, cache)
            break
        except CorruptCacheFile as err:  # changed between the lookup and the copy: drop it, build again
            cache.reject(err.entry, f"{err.rel}: sha256 differs from the recorded one while publishing")
        except PublishRefused as err:
            result = _failed(job, f"publish: {err}")
            break
        except OSError as err:
            if not is_disk_full(err):
                raise
            result = _failed(job, f"publish: no space left on device ({err.filename or job.out})")
            result["disk_full"] = True
            break
    else:
        result = _failed(job, "publish: cached files kept changing on disk while they were copied")
    result["cache_repairs"] = list(cache.repairs)
    return result


def _failed(job: AvatarJob, error: str) -> dict[str, Any]:
    if not job.probe:
        unpublish(job.out / job.spec.id, job.delivered)
    return {
        **job.spec.facts(),
        "status": "failed",
        "error": error,
        "issues": [],
        "stages": {},
        "artifacts": {},
        "published": {},
    }


def _run_once(job: AvatarJob, cache: ArtifactCache) -> dict[str, Any]:
    spec = job.spec
    artifacts: dict[str, Artifact] = {AVATAR: avatar_artifact(spec)}
    result: dict[str, Any] = {
        **spec.facts(),
        "status": "ok",
        "error": None,
        "issues": [],
        "stages": {},
        "artifacts": {},
        "published": {},
    }
    resources = job.model.resources()
    for stage in job.stages:
        settings = job.settings[stage.name]
        key, facts = stage_key(stage, settings, {i: artifacts[i].hash for i in stage.inputs}, job.model.hash)
        entry = None if job.force and not job.probe else cache.lookup(stage.name, key)
        info: dict[str, Any] = {"key": key, "cached": entry is not None, "seconds": 0.0, "ran": False}
        result["stages"][stage.name] = info
        if entry is None:
            if job.probe:
                result["status"] = "pending"
                return result
            work = cache.workspace(stage.name, key)
            ctx = StageContext(spec, work, job.model.hash, resources)
            start, cpu_start = time.perf_counter(), _cpu_seconds()
            try:
                outputs = stage().run({i: artifacts[i] for i in stage.inputs}, settings, ctx)
                entry = cache.commit(stage, key, facts, work, outputs, time.perf_counter() - start)
            except StageFailed as failed:
                entry = cache.commit(stage, key, facts, work, None, time.perf_counter() - start, failed)
            except Exception as err:  # noqa: BLE001 - one avatar's crash must not stop the batch
                cache.discard(work)
                info.update(seconds=round(time.perf_counter() - start, 4), ran=True)
                error = f"stage {stage.name}: {describe_error(err)}"
                result.update(status="failed", error=error, failed_stage=stage.name)
                if is_disk_full(err):
                    result.update(error=f"stage {stage.name}: no space left on device", disk_full=True)
                unpublish(job.out / spec.id, job.delivered)
                return result
            info["ran"] = True
            info["cpu_seconds"] = round(_cpu_seconds() - cpu_start, 4)
        info["seconds"] = round(entry.seconds, 4)
        if entry.failure is not None:
            result.update(
                status="failed",
                error=f"stage {stage.name}: {entry.failure['message']}",
                issues=entry.failure["issues"],
                failed_stage=stage.name,
            )
            result["failed_entry"] = entry.path.relative_to(job.out).as_posix() if entry.path else None
            if not job.probe:
                unpublish(job.out / spec.id, job.delivered)
            return result
        for name, art in entry.outputs.items():
            artifacts[name] = art
            rel = art.path.relative_to(job.out).as_posix() if art.path else None
            result["artifacts"][name] = {"hash": art.hash, "path": rel, "meta": art.meta}
    published = [artifacts[name] for stage in job.stages for name in stage.publish]
    if job.probe:
        folder = job.out / spec.id
        if not all(_same_file(folder / rel, d) for art in published for rel, d in art.files.items()):
            result["status"] = "pending"
            return result
        result["published"] = {rel: d for art in published for rel, d in sorted(art.files.items())}
        return result
    result["published"] = publish(job.out / spec.id, published, job.delivered)
    return result
