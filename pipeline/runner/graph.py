"""The per-avatar stage graph: which stages a batch job uses and in what order.

Order comes only from declared inputs and outputs: every input must be the root artifact
``avatar`` or the output of exactly one stage in the graph. Which stages are in the graph is
fixed by ``source.mode`` (`MODE_STAGES`), minus ``preview`` when previews are off, plus the
plug-in stages named in ``stages.extra``.
"""

from __future__ import annotations

from collections.abc import Sequence
from dataclasses import dataclass

from pipeline.config import Config
from pipeline.errors import UserError
from pipeline.runner.registry import StageRegistry
from pipeline.runner.stage import AVATAR, Stage, StageSettings

# source.mode -> the built-in stages of that graph (the source stage is named after the mode).
# sample/fit: codes → surface → lods → uvs → textures → asset; the run order follows the inputs:
#   sample|fit (avatar → codes), extract (codes → surface), lod (surface → lods),
#   unwrap (lods → uvs), bake (codes, surface, lods, uvs → textures),
#   rig (codes, surface, lods, uvs, textures → asset)
MODEL_STAGES = ("extract", "lod", "unwrap", "bake", "rig")
MODE_STAGES: dict[str, tuple[str, ...]] = {
    "head": ("head", "export", "validate", "preview"),
    "sample": ("sample", *MODEL_STAGES, "export", "validate", "preview"),
    "fit": ("fit", *MODEL_STAGES, "export", "validate", "preview"),
    "codes": ("read_codes", *MODEL_STAGES, "export", "validate", "preview"),
}


class GraphError(UserError):
    """A stage graph that cannot run: a missing producer, two producers, or a cycle."""


@dataclass(frozen=True)
class StageGraph:
    """Stages in a runnable order.

    Attributes:
        stages: stage classes, each after the producers of its inputs.
        producers: artifact name → the name of the stage that outputs it.
    """

    stages: tuple[type[Stage], ...]
    producers: dict[str, str]

    @property
    def names(self) -> list[str]:
        """Stage names in run order."""
        return [s.name for s in self.stages]

    def downstream(self, name: str) -> list[str]:
        """``name`` and every stage that depends on it, directly or not, in run order."""
        hit = {name}
        for stage in self.stages:
            if any(self.producers.get(i) in hit for i in stage.inputs):
                hit.add(stage.name)
        return [s.name for s in self.stages if s.name in hit]

    @classmethod
    def build(cls, stages: Sequence[type[Stage]]) -> StageGraph:
        """Order ``stages`` by their declared inputs (ties keep the given order).

        Raises:
            GraphError: an artifact output by two stages, an input nobody outputs, or a cycle.
        """
        producers: dict[str, str] = {}
        for stage in stages:
            for out in stage.outputs:
                if out in producers:
                    raise GraphError(
                        f"stage graph: artifact {out!r} is output by both stage {producers[out]!r} and {stage.name!r}"
                    )
                producers[out] = stage.name
        for stage in stages:
            for needed in stage.inputs:
                if needed != AVATAR and needed not in producers:
                    raise GraphError(
                        f"stage graph: stage {stage.name!r} needs artifact {needed!r}, which no stage in the graph "
                        f"outputs (graph: {', '.join(s.name for s in stages)})"
                    )
        done: set[str] = {AVATAR}
        ordered: list[type[Stage]] = []
        pending = list(stages)
        while pending:
            ready = [s for s in pending if set(s.inputs) <= done]
            if not ready:
                raise GraphError(f"stage graph: a cycle among stages {', '.join(s.name for s in pending)}")
            stage = ready[0]
            ordered.append(stage)
            done |= set(stage.outputs)
            pending.remove(stage)
        return cls(tuple(ordered), producers)


def _merged(base: dict, overrides: dict) -> dict:
    """``base`` with ``overrides`` applied key by key, into nested mappings (``export.usd.format``)."""
    out = dict(base)
    for key, value in overrides.items():
        both = isinstance(value, dict) and isinstance(out.get(key), dict)
        out[key] = _merged(out[key], value) if both else value
    return out


def stage_names(config: Config) -> list[str]:
    """The names of the stages a batch job uses, before ordering."""
    names = [n for n in MODE_STAGES[config.source.mode] if n != "preview" or config.preview.enabled]
    return names + [n for n in config.stages.extra if n not in names]


def plan(
    config: Config, registry: StageRegistry, source: str = "config"
) -> tuple[StageGraph, dict[str, StageSettings]]:
    """The ordered graph and each stage's settings for a batch job.

    Args:
        config: the validated job.
        registry: where stage names are looked up.
        source: the config's file name, for messages.

    Raises:
        UserError: a stage of the mode is not registered (a registry without built-ins),
            ``stages.extra`` names an unknown stage, ``stages.settings`` has a bad
            key, or the graph does not connect. One line naming the key.
    """
    from pydantic import ValidationError

    from pipeline.config import format_validation_error

    names = stage_names(config)
    builtin = [n for n in MODE_STAGES[config.source.mode] if n in names]
    missing = [n for n in builtin if n not in registry]
    if missing:
        raise UserError(
            f"{source}: source.mode: {config.source.mode!r} needs the stage(s) {', '.join(missing)}, which this "
            f"stage registry does not hold (they are built-ins of pipeline.stages); use a registry with built-ins, "
            f"or source.mode: head"
        )
    for i, name in enumerate(config.stages.extra):
        if name not in registry:
            known = ", ".join(registry.names())
            raise UserError(f"{source}: stages.extra[{i}]: no stage named {name!r} is registered (known: {known})")
    for name in config.stages.settings:
        if name not in names:
            raise UserError(
                f"{source}: stages.settings.{name}: stage {name!r} is not in the graph ({', '.join(names)}); "
                "add it to stages.extra"
            )
    classes = [registry.get(n) for n in names]
    graph = StageGraph.build(classes)
    settings: dict[str, StageSettings] = {}
    for stage in graph.stages:
        if stage.section is not None and stage.section not in config.section_names():
            raise UserError(
                f"{source}: stage {stage.name!r} declares config section {stage.section!r}, which config.yaml does "
                f"not have (only built-in stages have sections; a plug-in's settings are stages.settings."
                f"{stage.name})"
            )
        try:
            made = stage.settings_from_config(config)
            overrides = config.stages.settings.get(stage.name)
            reads_sections = stage.section is not None or (
                stage.settings_from_config.__func__ is not Stage.settings_from_config.__func__
            )
            if overrides and reads_sections:
                # a built-in reads config sections; stages.settings.<name> then sets any of its fields
                made = stage.Settings.model_validate(_merged(made.model_dump(), overrides))
            settings[stage.name] = made
        except ValidationError as err:
            _, path, message = format_validation_error("@", err).split(": ", 2)
            key = f"stages.settings.{stage.name}" + ("" if path == "<root>" else f".{path}")
            raise UserError(f"{source}: {key}: {message}") from err
    return graph, settings
