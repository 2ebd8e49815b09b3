"""The built-in pipeline stages, one per module, registered by name in `BUILTIN_STAGES`.

Each stage is a small class with declared metadata (`pipeline.api.Stage`); heavy imports
(usd-core, the renderer, the exporters, torch) happen inside ``run``, so importing this package is
cheap. Per ``source.mode`` (`pipeline.runner.graph.MODE_STAGES`):

- ``head``: head → export → validate → preview;
- ``sample`` / ``fit`` / ``codes``: sample | fit | read_codes (codes) → extract (surface) → lod (lods) → unwrap (uvs) →
  bake (textures) → rig (asset) → export → validate → preview.
Plug-in stages register through the ``ganhead.stages`` entry-point group instead
(`pipeline.runner.registry`).
"""

from __future__ import annotations

from pipeline.runner.stage import Stage
from pipeline.stages.bake import BakeStage
from pipeline.stages.codes_file import CodesFileStage
from pipeline.stages.export import ExportStage
from pipeline.stages.extract import ExtractStage
from pipeline.stages.fit import FitStage
from pipeline.stages.lod import LodStage
from pipeline.stages.preview import PreviewStage
from pipeline.stages.rig import RigStage
from pipeline.stages.sample import SampleStage
from pipeline.stages.source import HeadStage
from pipeline.stages.unwrap import UnwrapStage
from pipeline.stages.validate import ValidateStage

BUILTIN_STAGES: dict[str, type[Stage]] = {
    "head": HeadStage,
    "sample": SampleStage,
    "fit": FitStage,
    "read_codes": CodesFileStage,
    "extract": ExtractStage,
    "lod": LodStage,
    "unwrap": UnwrapStage,
    "bake": BakeStage,
    "rig": RigStage,
    "export": ExportStage,
    "validate": ValidateStage,
    "preview": PreviewStage,
}

__all__ = [
    "BUILTIN_STAGES",
    "BakeStage",
    "CodesFileStage",
    "ExportStage",
    "ExtractStage",
    "FitStage",
    "HeadStage",
    "LodStage",
    "PreviewStage",
    "RigStage",
    "SampleStage",
    "UnwrapStage",
    "ValidateStage",
]
