"""The stable facade for stage and rule authors: import from here, not from the modules behind it.

This module changes least: names are added, never removed or changed without a deprecation.

- `Stage`, `StageSettings`, `StageContext`, `StageFailed`, `Artifact`, `AvatarSpec`: write a
  pipeline stage (`pipeline.runner.stage`) and register it under the ``ganhead.stages``
  entry-point group.
- `AvatarAsset` (and its parts): the one hand-off between the model side and the exporters.
- `Issue`, `Severity`, `rule`: write a validation rule (`pipeline.validation`) and register it
  under ``ganhead.rules``.
"""

from __future__ import annotations

from pipeline.asset import AvatarAsset, BlendShape, LodMesh, RigMaps, Skeleton
from pipeline.runner.stage import Artifact, AvatarSpec, Stage, StageContext, StageFailed, StageSettings
from pipeline.validation import Issue, Severity, rule

__all__ = [
    "Artifact",
    "AvatarAsset",
    "AvatarSpec",
    "BlendShape",
    "Issue",
    "LodMesh",
    "RigMaps",
    "Severity",
    "Skeleton",
    "Stage",
    "StageContext",
    "StageFailed",
    "StageSettings",
    "rule",
]
