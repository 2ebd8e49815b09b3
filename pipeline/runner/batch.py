"""`run_batch`: a batch job from config to ``OUT/`` (manifest, assets, previews, contact sheet).

1. Plan: the stage graph for ``source.mode`` and every stage's settings (`pipeline.runner.graph`);
   the model files and their hash. Any problem here is a `UserError` before work starts.
2. Lock ``OUT/.cache``, delete what a killed run left half-done (``OUT/.cache/tmp``: workspaces
   and staged copies; no temporary file is ever written among the user's files).
3. Build every selected avatar with the executor; avatars outside ``batch.only`` are only looked
   up in the cache. Each result goes into ``OUT/manifest.json`` as it arrives. A full disk stops
   the batch: the manifest keeps what was delivered and the run ends with one line (exit 2).
4. Draw the contact sheet from the finished avatars' thumbnails; read each delivered avatar's
   parameters back into the manifest; write ``OUT/crowd.usda``, ``OUT/manifest.csv`` and the
   review page ``OUT/index.html`` (`pipeline.delivery`).

Per-avatar seeds: ``sha256("ganhead-avatar:<batch seed>:<index>")``, first 4 bytes, 31 bits.
"""

from __future__ import annotations

import contextlib
import errno
import hashlib
import os
import re
import time
from collections.abc import Mapping
from dataclasses import dataclass
from pathlib import Path
from typing import Any, Protocol

from pipeline.config import ID_DIGITS, Config
from pipeline.errors import UserError
from pipeline.runner.avatar import CACHE_DIR, AvatarJob, ModelFiles, is_disk_full, model_hash, run_avatar
from pipeline.runner.cache import ArtifactCache, canonical_json, file_sha256, sha256_hex
from pipeline.runner.executors import Executor, make_executor
from pipeline.runner.graph import MODE_STAGES, StageGraph, plan
from pipeline.runner.manifest import build_manifest, manifest_entry, now, read_manifest, write_manifest
from pipeline.runner.publish import staged_path
from pipeline.runner.registry import StageRegistry
from pipeline.runner.stage import AvatarSpec

CONTACT_SHEET = "contact_sheet.png"
SHEET_MAX = 100  # avatars drawn on the contact sheet (the first ones in index order)
_WRITE_EVERY_S = 2.0  # manifest rewrite interval for large batches (every result for small ones)
_SMALL_BATCH = 256


class Progress(Protocol):
    """What `run_batch` reports while it works (the CLI draws rich progress bars from it)."""

    def start(self, total: int, stages: list[str]) -> None:
        """``total`` avatars will be reported; ``stages`` is the graph in run order."""

    def avatar_done(self, entry: Mapping[str, Any]) -> None:
        """One avatar finished (its manifest entry)."""


@dataclass
class BatchResult:
    """What a batch run did.

    Attributes:
        out: the output folder.
        manifest: the manifest as written.
        graph: the stage graph used.
        seconds: wall time.
    """

    out: Path
    manifest: dict[str, Any]
    graph: StageGraph
    seconds: float

    @property
    def avatars(self) -> list[dict[str, Any]]:
        """The manifest entries."""
        return self.manifest["avatars"]

    @property
    def failed(self) -> list[str]:
        """Ids of the avatars that failed."""
        return [a["id"] for a in self.avatars if a["status"] == "failed"]

    @property
    def stage_runs(self) -> int:
        """Stage runs that did work (not cache hits)."""
        return int(self.manifest["summary"]["stage_runs"])


SAFE_ID = re.compile(r"[A-Za-z][A-Za-z0-9_]{0,63}")  # an id an input may name: a file name and a USD prim name


def avatar_seed(batch_seed: int, index: int) -> int:
    """Avatar ``index``'s seed, derived from the batch seed (31-bit, sha256-based, stable everywhere)."""
    digest = hashlib.sha256(f"ganhead-avatar:{batch_seed}:{index}".encode()).digest()
    return int.from_bytes(digest[:4], "big") & 0x7FFFFFFF


def avatar_specs(config: Config, source: str = "config", registry: StageRegistry | None = None) -> list[AvatarSpec]:
    """Every avatar of the batch: one per input the source stage lists, else ``batch.count`` of them.

    The source stage is the first stage of ``source.mode`` (`MODE_STAGES`), looked up in
    ``registry`` (default: built-ins + entry points); `Stage.avatar_inputs` lists its inputs (the
    ``fit`` stage: one scan per avatar).

    Raises:
        UserError: the source stage's inputs cannot be listed (mode ``fit``: a ``source.scans``
            entry that does not exist or holds no scan).
    """
    batch = config.batch
    registry = registry if registry is not None else StageRegistry()
    name = MODE_STAGES[config.source.mode][0]
    inputs = registry.get(name).avatar_inputs(config, source) if name in registry else None
    if inputs is not None:
        mode = config.source.mode
        ids = [f"{batch.id_prefix}_{i:0{ID_DIGITS}d}" for i in range(len(inputs))]
        named = [getattr(ref, "avatar_id", None) for ref in inputs]  # inputs that name their avatar (codes files)
        if all(isinstance(n, str) and SAFE_ID.fullmatch(n) for n in named) and len(set(named)) == len(named):
            ids = named
        return [AvatarSpec(ids[i], i, avatar_seed(batch.seed, i), mode, ref.mesh, ref) for i, ref in enumerate(inputs)]
    return [
        AvatarSpec(batch.avatar_id(i), i, avatar_seed(batch.seed, i), config.source.mode) for i in range(batch.count)
    ]


def model_files(config: Config, source: str = "config") -> ModelFiles:
    """The model files the graph uses, hashed (the GANHead checkpoint in modes ``sample`` and ``fit``).

    Raises:
        UserError: the head model file does not exist; or mode ``sample``/``fit`` and the checkpoint
            is missing (one line naming its path and how to make one) or unreadable.
    """
    from pipeline.model.head_model import resolve_model_path

    path, _ = resolve_model_path(config.model.head_model)
    if not path.is_file():
        raise UserError(f"{source}: model.head_model: {path}: file not found")
    head_sha = file_sha256(path)
    if config.source.mode == "head":
        return ModelFiles(config.model.head_model, model_hash(head_sha))
    checkpoint = checkpoint_file(config, source)
    ckpt_sha = file_sha256(checkpoint)
    return ModelFiles(config.model.head_model, model_hash(head_sha, ckpt_sha), checkpoint, ckpt_sha)


def checkpoint_file(config: Config, source: str = "config") -> Path:
    """The GANHead checkpoint of a ``sample``/``fit`` job: ``model.checkpoint``, else the embedded one; checked.

    Raises:
        UserError: one line naming the missing file, the key and how to train one; or the
            checkpoint's own one-line error when it cannot be read.
    """
    from pipeline.model import checkpoint as ckpt_module

    mode = config.source.mode
    hint = ckpt_module.TRAIN_HINT.replace("then pass --checkpoint ", "then set model.checkpoint: ")
    if config.model.checkpoint is not None:
        path = Path(config.model.checkpoint)
        if not path.is_file():
            raise UserError(f"{source}: model.checkpoint: {path}: file not found (source.mode: {mode}); {hint}")
    else:
        path = ckpt_module.EMBEDDED_CHECKPOINT
        if not path.is_file():
            raise UserError(
                f"{source}: source.mode: {mode} needs a GANHead checkpoint, and the embedded one ({path}) does not "
                f"exist yet; {hint}, or use source.mode: head"
            )
    ckpt_module.load_checkpoint(path)  # a broken file: one line now, not one failure per avatar
    return path


def _contact_sheet(
    out: Path, entries: list[dict[str, Any]], title: str, previous: Mapping[str, Any] | None
) -> dict | None:
    """Draw ``OUT/contact_sheet.png`` unless the same thumbnails already made the one there."""
    from pipeline.render.sheet import contact_sheet, save_png

    shown = [e for e in entries if e["status"] == "ok" and "thumbnail" in e["files"]][:SHEET_MAX]
    path = out / CONTACT_SHEET
    if not shown:  # a sheet of an earlier run must not stand for this one
        path.unlink(missing_ok=True)
        return None
    facts = {"title": title, "tiles": [[e["id"], e["hashes"][e["files"]["thumbnail"]]] for e in shown]}
    key = sha256_hex(canonical_json(facts))
    if previous and previous.get("key") == key and path.is_file() and file_sha256(path) == previous.get("sha256"):
        return dict(previous)
    import numpy as np
    from PIL import Image

    images = []
    for e in shown:
        with Image.open(out / e["files"]["thumbnail"]) as img:
            images.append(np.asarray(img.convert("RGB")))
    columns = 4 if len(images) <= 16 else int(np.ceil(np.sqrt(len(images))))
    with staged_path(out, path) as tmp:
        save_png(tmp, contact_sheet(images, [e["id"] for e in shown], columns=columns, title=title))
    return {"file": CONTACT_SHEET, "sha256": file_sha256(path), "key": key, "avatars": len(shown)}


def _delivery(
    out: Path,
    entries: dict[str, dict[str, Any]],
    header: Mapping[str, Any],
    sheet: Mapping[str, Any] | None,
    previous: Mapping[str, Any] | None,
    title: str,
) -> dict[str, Any]:
    """Per-avatar ``params`` into ``entries``, then the crowd scene, the CSV and the review page."""
    from pipeline.delivery import add_params, delivery_files, delivery_record
    from pipeline.runner.publish import PublishRefused, check_real_folder, staged_path

    problems = add_params(out, entries.values(), previous)
    draft = build_manifest({**header, "finished": None}, entries.values(), sheet)
    files = delivery_files(draft, title)
    before = (previous or {}).get("delivery") or {}
    for rel, data in files.items():
        dest = out / rel
        try:
            check_real_folder(out, dest.parent)
            if dest.is_symlink() or (dest.exists() and not dest.is_file()):
                raise PublishRefused(f"{dest}: is a symbolic link or not a file; left alone")
        except PublishRefused as err:
            problems.append(str(err))
            continue
        if data is None:
            if rel in before.values():  # ours from an earlier run: it must not stand for this one
                dest.unlink(missing_ok=True)
            continue
        if dest.is_file() and dest.stat().st_size == len(data) and dest.read_bytes() == data:
            continue
        dest.parent.mkdir(parents=True, exist_ok=True)
        with staged_path(out, dest) as tmp:
            tmp.write_bytes(data)
    return {**delivery_record(files), "problems": problems}


def run_batch(
    config: Config,
    out: str | Path,
    *,
    registry: StageRegistry | None = None,
    executor: Executor | None = None,
    force: bool = False,
    progress: Progress | None = None,
    source: str = "config",
) -> BatchResult:
    """Run a batch job.

    Args:
        config: the validated job (``batch.only`` limits which avatars are built).
        out: the output folder (created).
        registry: the stages (default: built-ins + ``ganhead.stages`` entry points).
        executor: where avatars are built (default: from ``config.executor``).
        force: rerun every stage of the selected avatars, ignoring cached results.
        progress: receives a call per finished avatar.
        source: the config's file name, for messages.

    Returns:
        what was done; ``result.failed`` lists the avatars that failed (the batch went on past them).

    Raises:
        UserError: a config the graph cannot run, a missing model file, a folder in use.
    """
    start = time.perf_counter()
    out = Path(out)
    registry = registry if registry is not None else StageRegistry()
    graph, settings = plan(config, registry, source)
    model = model_files(config, source)
    if executor is None:
        executor = make_executor(config.executor.kind, config.executor.workers, config.executor.ray_address)
    specs = avatar_specs(config, source, registry)
    selected = set(config.batch.only) or {s.id for s in specs}
    if out.exists() and not out.is_dir():
        raise UserError(f"--out {out}: exists and is not a folder")
    try:
        out.mkdir(parents=True, exist_ok=True)
        cache = ArtifactCache(out / CACHE_DIR)
        probe = cache.root / f".writable-{os.getpid()}"
        probe.write_bytes(b"")
        probe.unlink()
    except OSError as err:
        raise UserError(f"--out {out}: cannot write there ({err.strerror or err})") from err
    for s in specs:
        if s.id in selected and (out / s.id).is_symlink():
            raise UserError(f"--out {out}: {s.id} is a symbolic link; ganhead run writes only into real folders")
    header = {
        "config": {"file": source, "hash": sha256_hex(canonical_json(config.model_dump(mode="json", by_alias=True)))},
        "model_hash": model.hash,
        "batch": {
            "count": len(specs),
            "seed": config.batch.seed,
            "id_prefix": config.batch.id_prefix,
            "source": config.source.mode,
            "only": sorted(config.batch.only),
        },
        "stages": graph.names,
        "executor": {"kind": config.executor.kind, "workers": executor.workers},
        "started": now(),
    }
    try:
        return _run_locked(config, out, cache, graph, settings, model, executor, specs, selected, header,
                           force, progress, start)  # fmt: skip
    except OSError as err:
        if is_disk_full(err):
            raise UserError(f"--out {out}: the disk is full ({err.filename or out}); {_DISK_FULL_HINT}") from err
        if err.errno in (errno.EACCES, errno.EPERM, errno.EROFS):
            raise UserError(f"--out {out}: cannot write there ({err.strerror}: {err.filename})") from err
        raise


_DISK_FULL_HINT = "the manifest lists what was delivered before; free space and run again to resume"


def _delivered(previous: Mapping[str, Any] | None, aid: str) -> tuple[str, ...]:
    """Paths (relative to ``OUT/<id>``) that the previous manifest says were delivered for ``aid``."""
    prefix = f"{aid}/"
    for entry in (previous or {}).get("avatars", []) if isinstance(previous, dict) else []:
        if isinstance(entry, dict) and entry.get("id") == aid and isinstance(entry.get("hashes"), dict):
            return tuple(
                sorted(k[len(prefix) :] for k in entry["hashes"] if isinstance(k, str) and k.startswith(prefix))
            )
    return ()


def _run_locked(
    config: Config,
    out: Path,
    cache: ArtifactCache,
    graph: StageGraph,
    settings: dict[str, Any],
    model: ModelFiles,
    executor: Executor,
    specs: list[AvatarSpec],
    selected: set[str],
    header: dict[str, Any],
    force: bool,
    progress: Progress | None,
    start: float,
) -> BatchResult:
    with cache.lock():
        cache.clean_tmp()
        previous = read_manifest(out)
        jobs = {
            s.id: AvatarJob(
                s, graph.stages, settings, out, model, force=force, probe=s.id not in selected,
                delivered=_delivered(previous, s.id),
            )
            for s in specs
        }  # fmt: skip
        entries = {s.id: manifest_entry({**s.facts(), "status": "pending"}) for s in specs}
        if progress is not None:
            progress.start(len(selected), graph.names)
        for job in jobs.values():  # avatars outside --only: what the cache already holds
            if job.probe:
                entries[job.spec.id] = manifest_entry(run_avatar(job))
        last_write = 0.0

        def write(final: bool = False, sheet: Mapping[str, Any] | None = None) -> dict[str, Any]:
            nonlocal last_write
            doc = build_manifest({**header, "finished": now() if final else None}, entries.values(), sheet)
            if final or len(entries) <= _SMALL_BATCH or time.monotonic() - last_write > _WRITE_EVERY_S:
                write_manifest(out, doc)
                last_write = time.monotonic()
            return doc

        write()
        disk_full: str | None = None
        try:
            results = executor.run([j for j in jobs.values() if not j.probe])
            for result in results:
                entries[result["id"]] = manifest_entry(result)
                write()
                if progress is not None:
                    progress.avatar_done(entries[result["id"]])
                if result.get("disk_full"):  # every next avatar would fail the same way: stop here
                    disk_full = f"{result['id']}: {result['error']}"
                    with contextlib.suppress(Exception):
                        results.close()  # type: ignore[attr-defined]
                    break
        finally:
            with contextlib.suppress(OSError) if disk_full else contextlib.nullcontext():
                write()  # what is done stays recorded, even on Ctrl-C
        if disk_full:
            raise UserError(f"--out {out}: the disk is full ({disk_full}); {_DISK_FULL_HINT}")
        sheet = None
        title = f"ganhead run: {len(specs)} avatars, seed {config.batch.seed}, source {config.source.mode}"
        if config.preview.enabled:
            prev_sheet = (previous or {}).get("contact_sheet")
            sheet = _contact_sheet(out, sorted(entries.values(), key=lambda e: e["index"]), title, prev_sheet)
        header["delivery"] = _delivery(out, entries, header, sheet, previous, title)
        manifest = write(final=True, sheet=sheet)
    return BatchResult(out, manifest, graph, time.perf_counter() - start)
