"""A synthetic dataset: many scans in parallel, ``index.csv``, ``synth.json`` (bench: `pipeline.benchmarks.synth`).

Layout written (the dataset contract of `pipeline.data`): ``DIR/index.csv`` with
``id,identity,expression,hair_family``, ``DIR/<id>/<id>.ply`` (or ``.obj`` + ``.mtl`` + ``.png``)
and ``DIR/<id>/<id>_flame.npz``, plus ``DIR/synth.json`` (settings and per-scan generator
facts: hair family, expression preset, ARKit weights, skin tone; no timings, so it is
reproducible too). Each scan is a pure function of ``(seed, identity, expression)``, so the bytes
do not depend on the worker count or the order in which workers finish.
"""

from __future__ import annotations

import csv
import io
import json
import time
from collections.abc import Callable, Sequence
from concurrent.futures import ProcessPoolExecutor, as_completed
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

from pipeline.atomic import atomic_write_text
from pipeline.data.synth.params import HAIR_FAMILIES, sample_scan_params
from pipeline.data.synth.scan import DEFAULT_RESOLUTION, FORMATS, build_scan, write_scan
from pipeline.model.head_model import HeadModel

INDEX_NAME = "index.csv"
MANIFEST_NAME = "synth.json"


@dataclass(frozen=True)
class SynthSettings:
    """What defines a synthetic dataset.

    Attributes:
        identities: number of people.
        expressions: expressions per person (the first is neutral).
        seed: dataset seed.
        resolution: marching-cubes voxels along the longest side of each bust.
        fmt: ``"ply"`` (vertex colours) or ``"obj"`` (UV texture PNG).
        families: hair families to draw from.
        texture_size: texture size for ``obj``, pixels.
    """

    identities: int
    expressions: int
    seed: int = 0
    resolution: int = DEFAULT_RESOLUTION
    fmt: str = "ply"
    families: tuple[str, ...] = HAIR_FAMILIES
    texture_size: int = 1024

    def check(self) -> None:
        """Raise ValueError naming the first bad field."""
        if self.identities < 1 or self.expressions < 1:
            raise ValueError(f"identities, expressions: expected >= 1, got {self.identities}, {self.expressions}")
        if self.identities > 100_000 or self.expressions > 99:
            raise ValueError("identities: at most 100000; expressions: at most 99 (ids are NNN_EE)")
        if not 16 <= self.resolution <= 1024:
            raise ValueError(f"resolution: expected 16..1024, got {self.resolution}")
        if self.fmt not in FORMATS:
            raise ValueError(f"format: expected one of {', '.join(FORMATS)}, got {self.fmt!r}")
        bad = [f for f in self.families if f not in HAIR_FAMILIES]
        if bad or not self.families:
            raise ValueError(f"hair: expected some of {', '.join(HAIR_FAMILIES)}, got {', '.join(bad) or 'none'}")


@dataclass
class ScanRecord:
    """What became of one scan.

    Attributes:
        id: scan id.
        identity: 0-based identity.
        expression: expression preset name.
        hair_family: hair family.
        facts: generator facts for ``synth.json`` (reproducible).
        seconds: generation time.
        faces: triangle count.
        watertight: closed and consistently oriented.
        error: why it failed, or "".
    """

    id: str
    identity: int
    expression: str
    hair_family: str
    facts: dict[str, Any] = field(default_factory=dict)
    seconds: float = 0.0
    faces: int = 0
    watertight: bool = False
    error: str = ""


@dataclass
class SynthReport:
    """Result of `synth_dataset`: the records in dataset order and the wall time."""

    out: Path
    records: list[ScanRecord]
    seconds: float

    @property
    def failed(self) -> list[ScanRecord]:
        return [r for r in self.records if r.error]


_WORKER_MODEL: HeadModel | None = None


def _init_worker(model: HeadModel) -> None:
    global _WORKER_MODEL
    _WORKER_MODEL = model
    try:  # one BLAS/torch thread per worker process: the pool is the parallelism
        import torch

        torch.set_num_threads(1)
    except ImportError:  # pragma: no cover - torch is a dependency
        pass


def _facts(params: Any, arkit_names: Sequence[str]) -> dict[str, Any]:
    hair, look = params.hair, params.look
    return {
        "id": params.scan_id,
        "identity": params.identity,
        "expression_index": params.expression_index,
        "expression": params.expression_name,
        "arkit": {str(arkit_names[i]): round(float(w), 4) for i, w in enumerate(params.arkit) if w > 0},
        "hair": {"family": hair.family, "colour": [round(float(c), 3) for c in hair.colour], "bangs": hair.bangs},
        "skin": [round(float(c), 3) for c in look.skin],
        "neckline": look.neckline,
    }


def make_scan(task: tuple[int, int, SynthSettings, str], model: HeadModel | None = None) -> ScanRecord:
    """Generate and write one scan (the unit of parallel work).

    Args:
        task: (identity, expression index, settings, output folder).
        model: the head model (workers use the one their initializer received).

    Returns:
        Its record (``error`` set, nothing raised, when it failed).
    """
    identity, expression, settings, out = task
    model = model if model is not None else _WORKER_MODEL
    assert model is not None, "make_scan: no head model (worker not initialised)"
    t0 = time.perf_counter()
    params = sample_scan_params(model, settings.seed, identity, expression, settings.families)
    record = ScanRecord(
        params.scan_id, identity, params.expression_name, params.hair.family, _facts(params, model.arkit_names)
    )
    try:
        scan = build_scan(model, params, settings.resolution)
        write_scan(scan, Path(out), settings.fmt, colour_fn=scan.colour_fn, texture_size=settings.texture_size)
        record.faces = len(scan.faces)
        record.watertight = scan.watertight
        if not scan.watertight:
            record.error = "marching cubes gave an open mesh"
    except Exception as err:  # one bad scan must not stop the dataset; the reason is reported
        record.error = f"{type(err).__name__}: {err}"
    record.seconds = time.perf_counter() - t0
    return record


def index_csv_text(records: Sequence[ScanRecord]) -> str:
    """The ``index.csv`` of the successful scans (``id,identity,expression,hair_family``)."""
    buf = io.StringIO()
    writer = csv.writer(buf, lineterminator="\n")
    writer.writerow(["id", "identity", "expression", "hair_family"])
    for r in records:
        if not r.error:
            writer.writerow([r.id, f"{r.identity + 1:03d}", r.expression, r.hair_family])
    return buf.getvalue()


def synth_dataset(
    out: str | Path,
    settings: SynthSettings,
    model: HeadModel,
    workers: int = 1,
    progress: bool = False,
    on_record: Callable[[ScanRecord], None] | None = None,
) -> SynthReport:
    """Generate ``settings.identities × settings.expressions`` scans into ``out``.

    Args:
        out: dataset folder (created; scans of the same ids are overwritten).
        settings: the dataset definition.
        model: the head model.
        workers: processes; 1 runs in this process. The bytes written do not depend on it.
        progress: show a rich progress bar (on stderr).
        on_record: called with each finished record (in completion order).

    Returns:
        The report; ``index.csv`` lists only scans that succeeded.
    """
    settings.check()
    out = Path(out)
    out.mkdir(parents=True, exist_ok=True)
    tasks = [(i, e, settings, str(out)) for i in range(settings.identities) for e in range(settings.expressions)]
    t0 = time.perf_counter()
    records: list[ScanRecord] = []
    bar = None
    if progress:
        from rich.progress import BarColumn, MofNCompleteColumn, Progress, TextColumn, TimeRemainingColumn

        from pipeline.console import console

        bar = Progress(TextColumn("synth"), BarColumn(), MofNCompleteColumn(), TimeRemainingColumn(), console=console)
        bar.start()
        job = bar.add_task("synth", total=len(tasks))

    def done(record: ScanRecord) -> None:
        records.append(record)
        if on_record is not None:
            on_record(record)
        if bar is not None:
            bar.advance(job)

    try:
        if workers <= 1 or len(tasks) == 1:
            for task in tasks:
                done(make_scan(task, model))
        else:
            with ProcessPoolExecutor(
                max_workers=min(workers, len(tasks)), initializer=_init_worker, initargs=(model,)
            ) as pool:
                futures = [pool.submit(make_scan, task) for task in tasks]
                for fut in as_completed(futures):
                    done(fut.result())
    finally:
        if bar is not None:
            bar.stop()
    records.sort(key=lambda r: (r.identity, r.facts.get("expression_index", 0)))
    atomic_write_text(out / INDEX_NAME, index_csv_text(records))
    manifest = {
        "generator": "ganhead data synth",
        "settings": {
            "identities": settings.identities,
            "expressions": settings.expressions,
            "seed": settings.seed,
            "resolution": settings.resolution,
            "format": settings.fmt,
            "hair_families": list(settings.families),
        },
        "head_model": {"source": Path(model.source.split(" ")[0]).name, "sha256": model.sha256},
        "frame": "metres, Y up, face towards +Z, subject's left +X, origin at the root joint; scale 1, transl 0",
        "scans": [dict(r.facts, error=r.error) if r.error else r.facts for r in records],
    }
    atomic_write_text(out / MANIFEST_NAME, json.dumps(manifest, indent=1, sort_keys=True) + "\n")
    return SynthReport(out=out, records=records, seconds=time.perf_counter() - t0)
