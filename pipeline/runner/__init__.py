"""The batch runner: per-avatar stage graph, content-addressed cache, executors, manifest.

- `StageRegistry` (`registry`): built-in stages + the ``ganhead.stages`` entry points, read lazily.
- `StageGraph`, `plan` (`graph`): the stages of ``source.mode`` in the order their inputs give.
- `ArtifactCache` (`cache`): stage results under ``OUT/.cache`` keyed by
  sha256(stage, version, settings, input hashes, model hash).
- `LocalExecutor`, `RayExecutor` (`executors`): where avatars are built.
- `run_batch` (`batch`): config in, ``OUT/`` (assets, manifest, contact sheet) out.
- `bench_run` (`bench`): avatars/minute with 1 and 2 workers and per-stage times.
"""

from __future__ import annotations

from pipeline.runner.batch import BatchResult, avatar_seed, run_batch
from pipeline.runner.bench import bench_run
from pipeline.runner.cache import ArtifactCache, stage_key
from pipeline.runner.executors import LocalExecutor, RayExecutor, make_executor
from pipeline.runner.graph import MODE_STAGES, GraphError, StageGraph, plan
from pipeline.runner.registry import ENTRY_POINT_GROUP, StageRegistry, StageRegistryError
from pipeline.runner.stage import Artifact, AvatarSpec, Stage, StageContext, StageFailed, StageSettings

__all__ = [
    "ENTRY_POINT_GROUP",
    "MODE_STAGES",
    "Artifact",
    "ArtifactCache",
    "AvatarSpec",
    "BatchResult",
    "GraphError",
    "LocalExecutor",
    "RayExecutor",
    "Stage",
    "StageContext",
    "StageFailed",
    "StageGraph",
    "StageRegistry",
    "StageRegistryError",
    "StageSettings",
    "avatar_seed",
    "bench_run",
    "make_executor",
    "plan",
    "run_batch",
    "stage_key",
]
