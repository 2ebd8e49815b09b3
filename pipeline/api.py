"""The stable facade for stage and rule authors: import from here, not from the modules behind it.

This module changes least: names are added, never removed or changed without a deprecation.

- `Stage`, `StageSettings`, `StageContext`, `StageFailed`, `Artifact`, `AvatarSpec`: write a
  pipeline stage (`pipeline.runner.stage`) and register it under the ``ganhead.stages``
  entry-point group; `ConfigFieldError` points a Settings validator's error below a field,
  `shared_field` reuses another Settings model's field (its default, checks and description).
- `AvatarAsset` (and its parts): the one hand-off between the model side and the exporters.
- `Issue`, `Severity`, `rule`, `AppliesTo`, `UsdAsset`, `GlbAsset`: write a validation rule
  (`pipeline.validation`) and register it under ``ganhead.rules``; `RuleRegistry` and
  `validate_paths` run rules from Python.
- `AVATAR_PARTS`, `split_parts`: an avatar's parts and each LOD split into one mesh per part.

README.md "Extending the pipeline" shows a complete plug-in package.
"""

from __future__ import annotations

from pipeline.asset import AVATAR_PARTS, AvatarAsset, BlendShape, LodMesh, PartMesh, RigMaps, Skeleton, split_parts
from pipeline.runner.stage import (
    Artifact,
    AvatarSpec,
    ConfigFieldError,
    Stage,
    StageContext,
    StageFailed,
    StageSettings,
    shared_field,
)
from pipeline.validation import AppliesTo, Issue, RuleRegistry, Severity, rule, validate_paths
from pipeline.validation.context import GlbAsset, UsdAsset

__all__ = [
    "AVATAR_PARTS",
    "AppliesTo",
    "Artifact",
    "AvatarAsset",
    "AvatarSpec",
    "BlendShape",
    "ConfigFieldError",
    "GlbAsset",
    "Issue",
    "LodMesh",
    "PartMesh",
    "RigMaps",
    "RuleRegistry",
    "Severity",
    "Skeleton",
    "Stage",
    "StageContext",
    "StageFailed",
    "StageSettings",
    "UsdAsset",
    "rule",
    "shared_field",
    "split_parts",
    "validate_paths",
]
