"""The built-in pipeline stages, one per module, registered by name in `BUILTIN_STAGES`.

Each stage is a small class with declared metadata (`pipeline.api.Stage`); heavy imports
(usd-core, the renderer, the exporters) happen inside ``run``, so importing this package is cheap.
Plug-in stages register through the ``ganhead.stages`` entry-point group instead
(`pipeline.runner.registry`).
"""

from __future__ import annotations

from pipeline.runner.stage import Stage
from pipeline.stages.export import ExportStage
from pipeline.stages.preview import PreviewStage
from pipeline.stages.source import HeadStage
from pipeline.stages.validate import ValidateStage

BUILTIN_STAGES: dict[str, type[Stage]] = {
    "head": HeadStage,
    "export": ExportStage,
    "validate": ValidateStage,
    "preview": PreviewStage,
}

__all__ = ["BUILTIN_STAGES", "ExportStage", "HeadStage", "PreviewStage", "ValidateStage"]
