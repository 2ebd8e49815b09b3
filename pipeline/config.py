"""The batch-job configuration (``config.yaml``), assembled from the stages' own Settings.

A section of ``config.yaml`` is either the runner's (``batch``, ``model``, ``source``, ``stages``,
``executor``: defined here) or a built-in stage's: the stage names it in `Stage.section` and its
``Settings`` *is* the section (``fit``, ``extract``, ``lod``, ``bake``, ``export``, ``validate``,
``preview``). `config_model` puts them together, so each setting's default, type, constraints and
description are written once, in the stage that uses it, and feed validation, ``ganhead config
check``, the JSON schema (``schemas/config.schema.json``, `config_schema`, which also lists each
registered stage's ``stages.settings.<name>``, plug-ins included) and the help of CLI options
(`config_help`). A stage that needs a setting another stage's section owns copies that field
(`pipeline.runner.stage.shared_field`). Unknown keys are errors. YAML is read with
``yaml.safe_load`` only; the config never names Python classes.
"""

from __future__ import annotations

import json
import re
from collections.abc import Iterable
from pathlib import Path
from typing import Any, Literal

import yaml
from pydantic import BaseModel, ConfigDict, Field, ValidationError, create_model, field_validator, model_validator

from pipeline.errors import UserError
from pipeline.model.samplers import DEFAULT_SAMPLER, DEFAULT_TRUNCATION, SAMPLERS
from pipeline.runner.stage import ConfigFieldError, Stage, shared_field
from pipeline.stages import BUILTIN_STAGES
from pipeline.stages.sample import SampleSettings

__all__ = [
    "DEFAULT_SAMPLER",
    "DEFAULT_TRUNCATION",
    "SAMPLERS",
    "Config",
    "ConfigFieldError",
    "config_from_dict",
    "config_help",
    "config_model",
    "config_schema",
    "load_config",
]

SCHEMA_PATH = Path("schemas") / "config.schema.json"  # relative to the repository root
ID_DIGITS = 5  # avatar ids are <prefix>_<index>, the index zero-padded to this width (count ≤ 100000)


class _Section(BaseModel):
    model_config = ConfigDict(extra="forbid", validate_default=True)


class BatchSettings(_Section):
    """How many avatars to make and how they are named."""

    count: int = Field(8, ge=1, le=100_000, description="Number of avatars to sample.")
    seed: int = Field(0, ge=0, description="Batch seed; each avatar's seed is derived from it and its index.")
    id_prefix: str = Field(
        "avatar",
        pattern=r"^[A-Za-z][A-Za-z0-9_]{0,31}$",
        description="Prefix of avatar ids (letters, digits, underscore; it becomes file and USD prim names).",
    )
    only: list[str] = Field(
        default_factory=list,
        description="Avatar ids to build (e.g. avatar_00003); the others keep their finished results. "
        "Empty: every avatar.",
    )

    def avatar_id(self, index: int) -> str:
        """The sanitised id of avatar ``index``: ``<id_prefix>_<index, 5 digits>`` (a file and USD prim name)."""
        if not 0 <= index < self.count:
            raise ValueError(f"avatar index {index} is outside the batch (count {self.count})")
        return f"{self.id_prefix}_{index:0{ID_DIGITS}d}"

    def ids(self) -> list[str]:
        """Every avatar id of the batch, in index order."""
        return [self.avatar_id(i) for i in range(self.count)]

    @model_validator(mode="after")
    def _only_names_batch_ids(self) -> BatchSettings:
        for i, name in enumerate(self.only):
            match = re.fullmatch(rf"{re.escape(self.id_prefix)}_(\d{{{ID_DIGITS}}})", name)
            if match is None or int(match.group(1)) >= self.count:
                last = self.avatar_id(self.count - 1)
                raise ConfigFieldError(
                    f"only[{i}]", f"{name!r} is not an avatar of this batch (expected {self.avatar_id(0)} … {last})"
                )
        return self


class ModelSettings(_Section):
    """Which head model and checkpoint to use."""

    head_model: Path | None = Field(
        None,
        description="FLAME-layout head model (.pkl or .npz); empty: $FLAME_MODEL_PATH, then the embedded one.",
    )
    checkpoint: Path | None = Field(None, description="GANHead checkpoint (.safetensors); empty: the embedded one.")


class SourceSettings(_Section):
    """Where each avatar comes from (the sampling knobs are the ``sample`` stage's)."""

    mode: Literal["sample", "fit", "head", "codes"] = Field(
        "sample",
        description="sample: new avatars from the model; fit: fit the scans below; head: the head model; "
        "codes: build the codes files below (what `ganhead sample` and `ganhead fit` write; `ganhead build`).",
    )
    scans: list[Path] = Field(default_factory=list, description="Scan files or folders to fit (mode: fit).")
    codes: list[Path] = Field(
        default_factory=list,
        description="Codes files, or folders of <id>/<id>_codes.safetensors|npz, to build (mode: codes).",
    )
    truncation: float = shared_field(SampleSettings, "truncation")
    sampler: Literal["mixture", "gaussian"] = shared_field(SampleSettings, "sampler")

    @model_validator(mode="after")
    def _scans_for_fit(self) -> SourceSettings:
        if self.mode == "fit" and not self.scans:
            raise ConfigFieldError("scans", "mode 'fit' needs at least one scan")
        if self.mode == "codes" and not self.codes:
            raise ConfigFieldError("codes", "mode 'codes' needs at least one codes file or folder")
        return self


class StagesSettings(_Section):
    """Plug-in stages (entry-point group ``ganhead.stages``) added to each avatar's stage graph."""

    extra: list[str] = Field(
        default_factory=list,
        description="Names of registered stages to add to the graph (see `ganhead stages list`); "
        "their declared inputs place them.",
    )
    settings: dict[str, dict[str, Any]] = Field(
        default_factory=dict,
        description="Settings per stage name, checked against that stage's own Settings model: a plug-in "
        "stage's settings, or fields of a built-in stage applied over its config section.",
    )

    @field_validator("extra")
    @classmethod
    def _unique(cls, v: list[str]) -> list[str]:
        for i, name in enumerate(v):
            if name in v[:i]:
                raise ConfigFieldError(f"[{i}]", f"stage {name!r} is listed twice")
        return v


class ExecutorSettings(_Section):
    """Where the work runs."""

    kind: Literal["local", "ray"] = Field("local", description="local process pool, or Ray (extra 'ray').")
    workers: int | None = Field(None, ge=1, le=512, description="Parallel workers; empty: the number of cores.")
    ray_address: str | None = Field(
        None,
        description="Ray cluster to use (auto, ray://host:10001); its nodes must see the output folder at the "
        "same path. Empty: start Ray on this machine.",
    )


# the runner's sections: (model, description), before and after the stages' sections
RUNNER_SECTIONS_FIRST: dict[str, tuple[type[BaseModel], str]] = {
    "batch": (BatchSettings, "Avatars to make."),
    "model": (ModelSettings, "Head model and checkpoint."),
    "source": (SourceSettings, "Sample or fit."),
}
RUNNER_SECTIONS_LAST: dict[str, tuple[type[BaseModel], str]] = {
    "stages": (StagesSettings, "Plug-in stages."),
    "executor": (ExecutorSettings, "Execution."),
}


def _attribute(section: str) -> str:
    """The Python attribute of config section ``section`` (``validate`` is taken by pydantic)."""
    return f"{section}_" if hasattr(BaseModel, section) else section


def _alias(section: str) -> dict[str, str]:
    """The ``Field`` keywords that give attribute `_attribute` (``section``) the key ``section``."""
    return {"alias": section} if _attribute(section) != section else {}


class JobConfig(_Section):
    """A ganhead batch job (`config_model` adds the sections; `Config` is the built-in one)."""

    def section(self, name: str) -> BaseModel:
        """The section called ``name`` in ``config.yaml`` (``config.section("validate")``).

        Raises:
            AttributeError: no such section.
        """
        return getattr(self, _attribute(name))

    @classmethod
    def section_names(cls) -> list[str]:
        """The top-level keys of ``config.yaml``, in order."""
        return [info.alias or name for name, info in cls.model_fields.items()]

    @model_validator(mode="after")
    def _one_texture_size_per_lod(self) -> JobConfig:
        lod, bake = getattr(self, "lod", None), getattr(self, "bake", None)
        if lod is not None and bake is not None and len(lod.faces) != len(bake.texture_sizes):
            raise ConfigFieldError(
                "bake.texture_sizes",
                f"needs one size per LOD: lod.faces has {len(lod.faces)} entries, "
                f"bake.texture_sizes has {len(bake.texture_sizes)}",
            )
        return self


def _summary(model: type[BaseModel]) -> str:
    doc = (model.__doc__ or "").strip()
    return doc.splitlines()[0].strip() if doc else ""


def config_model(stages: Iterable[type[Stage]], stages_section: type[BaseModel] = StagesSettings) -> type[JobConfig]:
    """The config model of a batch job whose built-in stages are ``stages``.

    Args:
        stages: stage classes; each one with a `Stage.section` adds that section, its ``Settings``,
            in the given order, between the runner's ``batch``/``model``/``source`` and
            ``stages``/``executor``. The section's description is the first line of the Settings
            docstring.
        stages_section: the model of the ``stages`` section (`config_schema` types its settings).

    Raises:
        ValueError: two stages, or a stage and the runner, claim the same section.
    """
    fields: dict[str, Any] = {}
    owners: dict[str, str] = {}

    def add(name: str, model: type[BaseModel], description: str, owner: str) -> None:
        if name in owners:
            raise ValueError(f"config section {name!r} is claimed by both {owners[name]} and {owner}")
        owners[name] = owner
        fields[_attribute(name)] = (model, Field(default_factory=model, description=description, **_alias(name)))

    for name, (model, description) in RUNNER_SECTIONS_FIRST.items():
        add(name, model, description, "the runner")
    for stage in stages:
        if stage.section is not None:
            add(stage.section, stage.Settings, _summary(stage.Settings), f"stage {stage.name!r}")
    for name, (model, description) in {**RUNNER_SECTIONS_LAST, "stages": (stages_section, "Plug-in stages.")}.items():
        add(name, model, description, "the runner")
    return create_model("Config", __base__=JobConfig, __module__=__name__, __doc__="A ganhead batch job.", **fields)


Config = config_model(BUILTIN_STAGES.values())


def _format_loc(loc: tuple[Any, ...]) -> str:
    out = ""
    for part in loc:
        if isinstance(part, int):
            out += f"[{part}]"
        else:
            out += ("." if out else "") + str(part)
    return out


def _join(path: str, sub: str) -> str:
    if not path:
        return sub
    return path + sub if sub.startswith("[") else f"{path}.{sub}"


def format_validation_error(source: str, err: ValidationError) -> str:
    """The first error as one line: ``FILE: key.path[i]: problem``."""
    first = err.errors()[0]
    loc = tuple(p for p in first["loc"] if not (isinstance(p, str) and p.startswith("function-")))
    path = _format_loc(loc)
    cause = first.get("ctx", {}).get("error")
    if isinstance(cause, ConfigFieldError):
        return f"{source}: {_join(path, cause.subpath)}: {cause.message}"
    kind = first["type"]
    if kind == "extra_forbidden":
        message = "unknown key"
    elif kind == "missing":
        message = "required key is missing"
    else:
        message = first["msg"].removeprefix("Value error, ")
        if "input" in first and kind not in ("model_type", "dict_type"):
            message += f" (got {first['input']!r})"
    more = len(err.errors()) - 1
    suffix = f" (and {more} more error{'s' if more > 1 else ''})" if more else ""
    return f"{source}: {path or '<root>'}: {message}{suffix}"


def config_from_dict(data: Any, source: str = "config") -> Config:
    """Validate a parsed YAML document. Raises `UserError` with one line naming the key path."""
    if data is None:
        data = {}
    if not isinstance(data, dict):
        raise UserError(f"{source}: <root>: expected a mapping of sections, got {type(data).__name__}")
    try:
        return Config.model_validate(data)
    except ValidationError as err:
        raise UserError(format_validation_error(source, err)) from err


MAX_YAML_BYTES = 1 << 20
MAX_YAML_DEPTH = 32
MAX_YAML_NODES = 100_000  # nodes after expanding every alias


def _check_yaml_shape(path: Path, text: str) -> None:
    """Refuse a config that is huge, nested deeper than `MAX_YAML_DEPTH`, or that expands to more
    than `MAX_YAML_NODES` nodes through aliases (an alias bomb), from the parser's events, before
    anything is built.

    Raises:
        UserError: one line naming the file, the line and the limit.
    """
    if len(text) > MAX_YAML_BYTES:
        raise UserError(f"{path}: {len(text)} bytes; a config may have at most {MAX_YAML_BYTES}")
    sizes: dict[str, int] = {}  # anchor → expanded node count
    stack: list[list] = [[None, 0]]  # [anchor, expanded nodes so far] per open collection
    total = 0
    for event in yaml.parse(text, Loader=yaml.SafeLoader):
        line = event.start_mark.line + 1
        if isinstance(event, (yaml.MappingStartEvent, yaml.SequenceStartEvent)):
            stack.append([event.anchor, 1])
            if len(stack) - 1 > MAX_YAML_DEPTH:
                raise UserError(f"{path}: line {line}: nested deeper than {MAX_YAML_DEPTH} levels")
            continue
        if isinstance(event, (yaml.MappingEndEvent, yaml.SequenceEndEvent)):
            anchor, size = stack.pop()
            if anchor:
                sizes[anchor] = size
            stack[-1][1] += size
            continue
        if isinstance(event, yaml.ScalarEvent):
            size = 1
            if event.anchor:
                sizes[event.anchor] = 1
        elif isinstance(event, yaml.AliasEvent):
            size = sizes.get(event.anchor, 1)
        else:
            continue
        stack[-1][1] += size
        total = sum(n for _, n in stack)
        if total > MAX_YAML_NODES:
            raise UserError(
                f"{path}: line {line}: expands to more than {MAX_YAML_NODES} values through aliases (*name)"
            )


def load_config(path: str | Path | None) -> Config:
    """Read and validate a config file; ``None`` gives the defaults.

    Raises:
        UserError: the file is missing, is not YAML, or has a bad key (one line: file, key path, problem).
    """
    if path is None:
        return Config()
    path = Path(path)
    if not path.is_file():
        raise UserError(f"{path}: config file not found")
    try:
        text = path.read_text(encoding="utf-8")
        _check_yaml_shape(path, text)
        data = yaml.safe_load(text)
    except RecursionError as err:
        raise UserError(f"{path}: not valid YAML (nested too deeply)") from err
    except yaml.YAMLError as err:
        mark = getattr(err, "problem_mark", None)
        where = f"line {mark.line + 1}: " if mark is not None else ""
        problem = getattr(err, "problem", None) or str(err)
        raise UserError(f"{path}: {where}not valid YAML ({problem})") from err
    except UnicodeDecodeError as err:
        raise UserError(f"{path}: not a UTF-8 text file") from err
    return config_from_dict(data, str(path))


def config_schema(stages: Iterable[type[Stage]] | None = None) -> dict[str, Any]:
    """The JSON schema of `Config` (what ``schemas/config.schema.json`` holds).

    Args:
        stages: the registered stages whose ``stages.settings.<name>`` the schema describes (a
            registry's, plug-ins included); None: the built-in stages (the committed schema).
    """
    stages = list(BUILTIN_STAGES.values()) if stages is None else list(stages)
    table = create_model(
        "StageSettingsTable",
        __base__=_Section,
        __module__=__name__,
        __doc__="Settings per stage name, checked against that stage's own Settings model.",
        **{
            _attribute(s.name): (
                s.Settings,
                Field(default_factory=s.Settings, description=s.summary(), **_alias(s.name)),
            )
            for s in sorted(stages, key=lambda s: s.name)
        },
    )
    typed = create_model(
        "StagesSettings",
        __base__=StagesSettings,
        __module__=__name__,
        __doc__=StagesSettings.__doc__,
        settings=(table, Field(default_factory=table, description=StagesSettings.model_fields["settings"].description)),
    )
    builtin = [s for s in stages if s.section is not None] or list(BUILTIN_STAGES.values())
    schema = config_model(builtin, stages_section=typed).model_json_schema()
    table_schema = schema["$defs"]["StageSettingsTable"]["properties"]
    for stage in stages:
        if stage.section is not None or stage.settings_from_config.__func__ is not Stage.settings_from_config.__func__:
            # a built-in fed by config sections: stages.settings.<name> only overrides fields, none is required
            ref = table_schema[stage.name]["$ref"].rsplit("/", 1)[-1]
            schema["$defs"][ref].pop("required", None)
    schema["$schema"] = "https://json-schema.org/draft/2020-12/schema"
    schema["title"] = "ganhead-pipeline config"
    return schema


def schema_text(stages: Iterable[type[Stage]] | None = None) -> str:
    """The schema file's exact text (sorted keys, 2-space indent, trailing newline); ``stages``: `config_schema`."""
    return json.dumps(config_schema(stages), indent=2, sort_keys=True) + "\n"


def effective_yaml(config: BaseModel) -> str:
    """The effective settings (defaults filled in) as YAML."""
    return yaml.safe_dump(json.loads(config.model_dump_json(by_alias=True)), sort_keys=False)


def _field(dotted: str) -> Any:
    model: Any = Config
    *sections, key = dotted.split(".")
    for name in sections:
        model = model.model_fields[_attribute(name)].annotation
    return model.model_fields[_attribute(key)]


def config_help(dotted: str) -> str:
    """A CLI option's help: the description of config key ``dotted`` (``"batch.count"``) and the key.

    Raises:
        KeyError: no such config key.
    """
    return f"{(_field(dotted).description or '').rstrip('.')} ({dotted})."


def config_default(dotted: str) -> Any:
    """The default of config key ``dotted`` (``"fit.steps"``), for a CLI option that sets the same thing.

    Raises:
        KeyError: no such config key.
    """
    return _field(dotted).get_default(call_default_factory=True)


def _type_text(prop: dict[str, Any]) -> str:
    """A short type for the reference table, from a property of the JSON schema."""
    if "anyOf" in prop:
        return " or ".join(_type_text(p) for p in prop["anyOf"])
    if "enum" in prop:
        return " \\| ".join(json.dumps(v) for v in prop["enum"])
    kind = prop.get("type", "object")
    if kind == "array":
        kind = f"list of {_type_text(prop.get('items', {}))}"
    elif kind == "object" and "additionalProperties" in prop:
        kind = "mapping"
    bounds = [
        f"{word} {prop[key]}"
        for key, word in (
            ("minimum", "≥"),
            ("exclusiveMinimum", ">"),
            ("maximum", "≤"),
            ("exclusiveMaximum", "<"),
            ("minItems", "items ≥"),
            ("maxItems", "items ≤"),
        )
        if key in prop
    ]
    if "pattern" in prop:
        bounds.append(f"matching `{prop['pattern']}`")
    return kind + (f" ({', '.join(bounds)})" if bounds else "")


def config_reference() -> str:
    """``docs/config.md``: every key of ``config.yaml`` with its type, default and description.

    Generated from the same models as validation and the schema (``ganhead config docs``), so it
    cannot drift from them.
    """
    owners = {stage.section: stage.name for stage in BUILTIN_STAGES.values() if stage.section}
    lines = [
        "# `config.yaml` reference",
        "",
        "Generated by `ganhead config docs` from the models that validate a config (`pipeline/config.py`",
        "assembles the runner's sections and each built-in stage's `Settings`); do not edit by hand.",
        "`ganhead config check CONFIG` prints a config's effective settings, `schemas/config.schema.json`",
        "is the same information for editors. Plug-in stages' settings go under `stages.settings.<name>`.",
    ]

    def rows(model: type[BaseModel], prefix: str) -> list[str]:
        props = model.model_json_schema()["properties"]
        out = []
        for name, info in model.model_fields.items():
            key = f"{prefix}{info.alias or name}"
            sub = info.annotation
            if isinstance(sub, type) and issubclass(sub, BaseModel):
                out += rows(sub, key + ".")
                continue
            default = json.dumps(info.get_default(call_default_factory=True), default=str)
            description = (info.description or "").replace("|", "\\|").replace("\n", " ")
            out.append(f"| `{key}` | {_type_text(props[name])} | `{default}` | {description} |")
        return out

    for number, (name, info) in enumerate(Config.model_fields.items(), 1):
        section = info.alias or name
        owner = f"the `{owners[section]}` stage's Settings" if section in owners else "the runner"
        lines += ["", f"## {number}. `{section}`: {info.description}", "", f"Defined by {owner}.", ""]
        lines += ["| key | type | default | description |", "|---|---|---|---|"]
        lines += rows(info.annotation, f"{section}.")
    return "\n".join(lines) + "\n"
