"""The batch runner: per-avatar stage graph, content-addressed cache, executors, manifest.

- `StageRegistry` (`registry`): built-in stages + the ``ganhead.stages`` entry points, read lazily.
- `StageGraph`, `plan` (`graph`): the stages of ``source.mode`` in the order their inputs give.
- `ArtifactCache` (`cache`): stage results under ``OUT/.cache`` keyed by
  sha256(stage, version, settings, input hashes, model hash).
- `LocalExecutor`, `RayExecutor` (`executors`): where avatars are built.
- `run_batch` (`batch`): config in, ``OUT/`` (assets, manifest, contact sheet) out.
"""

from __future__ import annotations

import importlib
from typing import TYPE_CHECKING, Any

# name → module; imported on first use, so that importing the stage API (`pipeline.runner.stage`,
# which stages subclass) does not import the batch machinery above the stages
_EXPORTS = {
    "BatchResult": "batch",
    "avatar_seed": "batch",
    "run_batch": "batch",
    "ArtifactCache": "cache",
    "stage_key": "cache",
    "LocalExecutor": "executors",
    "RayExecutor": "executors",
    "make_executor": "executors",
    "MODE_STAGES": "graph",
    "GraphError": "graph",
    "StageGraph": "graph",
    "plan": "graph",
    "ENTRY_POINT_GROUP": "registry",
    "StageRegistry": "registry",
    "StageRegistryError": "registry",
    "Artifact": "stage",
    "AvatarSpec": "stage",
    "Stage": "stage",
    "StageContext": "stage",
    "StageFailed": "stage",
    "StageSettings": "stage",
}

if TYPE_CHECKING:
    from pipeline.runner.batch import BatchResult, avatar_seed, run_batch
    from pipeline.runner.cache import ArtifactCache, stage_key
    from pipeline.runner.executors import LocalExecutor, RayExecutor, make_executor
    from pipeline.runner.graph import MODE_STAGES, GraphError, StageGraph, plan
    from pipeline.runner.registry import ENTRY_POINT_GROUP, StageRegistry, StageRegistryError
    from pipeline.runner.stage import Artifact, AvatarSpec, Stage, StageContext, StageFailed, StageSettings


def __getattr__(name: str) -> Any:
    if name not in _EXPORTS:
        raise AttributeError(f"module {__name__!r} has no attribute {name!r}")
    value = getattr(importlib.import_module(f"{__name__}.{_EXPORTS[name]}"), name)
    globals()[name] = value
    return value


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
    "make_executor",
    "plan",
    "run_batch",
    "stage_key",
]
