"""The batch-job configuration (``config.yaml``): the single definition of every setting.

``schemas/config.schema.json`` is generated from these models (``ganhead config schema``), so
editors can complete and check config files. Unknown keys are errors. YAML is read with
``yaml.safe_load`` only; the config never names Python classes.
"""

from __future__ import annotations

import json
import re
from pathlib import Path
from typing import Any, Literal

import yaml
from pydantic import BaseModel, ConfigDict, Field, ValidationError, field_validator, model_validator

from pipeline.errors import UserError

SAMPLERS = ("mixture", "gaussian")  # how new avatars' codes are drawn (`pipeline.model.sampling`)
DEFAULT_SAMPLER = "mixture"
DEFAULT_TRUNCATION = 0.7  # t of `ganhead run`, `ganhead sample` and `ganhead eval generate`

SCHEMA_PATH = Path("schemas") / "config.schema.json"  # relative to the repository root
ID_DIGITS = 5  # avatar ids are <prefix>_<index>, the index zero-padded to this width (count ≤ 100000)


class ConfigFieldError(ValueError):
    """A validation error that points below the field it was raised on (e.g. a list index)."""

    def __init__(self, subpath: str, message: str) -> None:
        super().__init__(message)
        self.subpath = subpath
        self.message = message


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
    """Where each avatar comes from."""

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
    truncation: float = Field(
        DEFAULT_TRUNCATION,
        ge=0.0,
        le=2.0,
        description="Diversity factor: scales the latent distribution when sampling (0: the trained codes "
        "themselves, or the mean for gaussian).",
    )
    sampler: Literal["mixture", "gaussian"] = Field(
        DEFAULT_SAMPLER,
        description="mixture: noise around the trained codes, a crowd covers them all (every hair family and "
        "skin tone) before one repeats; gaussian: the paper's per-dimension Gaussian over the codes.",
    )

    @model_validator(mode="after")
    def _scans_for_fit(self) -> SourceSettings:
        if self.mode == "fit" and not self.scans:
            raise ConfigFieldError("scans", "mode 'fit' needs at least one scan")
        if self.mode == "codes" and not self.codes:
            raise ConfigFieldError("codes", "mode 'codes' needs at least one codes file or folder")
        return self


class FitSettings(_Section):
    """Fitting GANHead to scans (source.mode fit, paper eq. 16)."""

    steps: int = Field(150, ge=0, le=100_000, description="Adam steps of the geometry phase (z_shape, β, θ, ψ).")
    appearance_steps: int = Field(
        150, ge=0, le=100_000, description="Adam steps of the appearance phase (z_detail, z_color)."
    )
    refine_flame: bool = Field(True, description="Also optimise the FLAME-layout β, θ, ψ (else keep the scan's fit).")
    points: int = Field(
        20_000, ge=100, le=2_000_000, description="Samples per set prepared from each scan (occupancy, surface)."
    )
    batch: int = Field(
        2000, ge=16, le=100_000, description="Near-surface and surface samples per Adam step (uniform ones: 1/8)."
    )
    flame_iterations: int = Field(
        400, ge=10, le=100_000, description="FLAME-layout fitting steps for scans without parameters."
    )
    albedo: Literal["scan", "model"] = Field(
        "scan",
        description="Where a fitted avatar's albedo and detail normals come from: projected from the scan itself "
        "(scan) or the model's T and N (model). Skeleton, weights and blendshapes always come from the learned bases.",
    )


class ExtractSettings(_Section):
    """Canonical mesh extraction (MISE + marching cubes)."""

    resolution: int = Field(256, ge=16, le=1024, description="Final grid resolution per axis.")
    mise_start: int = Field(32, ge=8, le=256, description="Coarsest MISE grid resolution per axis.")

    @model_validator(mode="after")
    def _start_below_final(self) -> ExtractSettings:
        if self.mise_start > self.resolution:
            raise ConfigFieldError(
                "mise_start",
                f"must not exceed extract.resolution (got {self.mise_start} > {self.resolution})",
            )
        return self


def _strictly_decreasing(values: list[int], name: str) -> list[int]:
    for i in range(1, len(values)):
        if values[i] >= values[i - 1]:
            raise ConfigFieldError(
                f"[{i}]",
                f"must be smaller than {name}[{i - 1}] (got {values[i]} >= {values[i - 1]})",
            )
    return values


class LodSettings(_Section):
    """Levels of detail: triangle budgets, finest first."""

    faces: list[int] = Field(
        default_factory=lambda: [30000, 10000, 3000, 800],
        min_length=1,
        max_length=8,
        description="Triangle budget per LOD, strictly decreasing (lod0 first).",
    )

    @field_validator("faces")
    @classmethod
    def _decreasing(cls, v: list[int]) -> list[int]:
        for i, n in enumerate(v):
            if n < 16:
                raise ConfigFieldError(f"[{i}]", f"must be at least 16 triangles (got {n})")
        return _strictly_decreasing(v, "lod.faces")


class BakeSettings(_Section):
    """Texture baking."""

    texture_sizes: list[int] = Field(
        default_factory=lambda: [2048, 1024, 512, 256],
        min_length=1,
        max_length=8,
        description="Texture size in pixels per LOD (a power of two), one per lod.faces entry.",
    )
    format: Literal["png8", "png16", "exr"] = Field("png8", description="Texture file format.")
    padding: int = Field(4, ge=0, le=64, description="Dilation past chart edges, in pixels.")

    @field_validator("texture_sizes")
    @classmethod
    def _powers_of_two(cls, v: list[int]) -> list[int]:
        for i, n in enumerate(v):
            if n < 16 or n > 8192 or n & (n - 1):
                raise ConfigFieldError(f"[{i}]", f"must be a power of two between 16 and 8192 (got {n})")
        return v


class UsdExportSettings(_Section):
    """USD output."""

    format: Literal["usdc", "usda", "usdz"] = Field("usdc", description="USD file format of the asset.")
    blendshape_weights: Literal["split", "signed"] = Field(
        "split",
        description="split: each signed FLAME shape becomes _pos/_neg shapes with weights in [0, 1] "
        "(DCC-safe); "
        "signed: one shape with signed weights.",
    )
    payload: bool = Field(
        True,
        description="<id>.usdc is a light interface layer (kind, assetInfo, extentsHint) whose root carries a payload "
        "to <id>_payload.usdc, the full asset: a crowd or DCC opens it unloaded without reading any geometry. false: "
        "one file.",
    )
    up_axis: Literal["Y", "Z"] = Field(
        "Y",
        description="Y: the asset frame (Y up, face +Z, like glTF); Z: rotated +90 deg about X for Omniverse and "
        "Isaac Sim (points, normals, blendshapes, skeleton and animation alike). The glb stays Y up.",
    )


class BlendshapeLods(_Section):
    """How many LODs, finest first, carry each blendshape set (0: none; a LOD without a set still skins)."""

    expression: int = Field(1, ge=0, le=8, description="FLAME expression shapes exp_00..49 (_pos/_neg when split).")
    pose: int = Field(1, ge=0, le=8, description="FLAME pose correctives pose_00..35 (see export.pose_min_peak_mm).")
    arkit: int = Field(1, ge=0, le=8, description="The 52 ARKit shapes (jaw and eye rotations baked in).")


def _usd_blendshape_lods() -> BlendshapeLods:
    return BlendshapeLods(expression=1, pose=1, arkit=0)


def _gltf_blendshape_lods() -> BlendshapeLods:
    return BlendshapeLods(expression=0, pose=0, arkit=1)


class ExportSettings(_Section):
    """Asset files to write."""

    usd: UsdExportSettings = Field(default_factory=UsdExportSettings, description="USD output.")
    gltf: bool = Field(
        True, description="Also write glTF 2.0 binaries for engines: <id>.glb (lod0) and <id>_lod1.glb ... per LOD."
    )
    gltf_embed_textures: bool = Field(
        False,
        description="Store the maps inside every glb (self-contained files) instead of referencing the "
        "textures/ files the USD asset uses (each map then stored once per delivery).",
    )
    gltf_quantize: bool = Field(
        True,
        description="KHR_mesh_quantization: morph-target displacements as normalised int16 (0.03 mm steps, "
        "half the bytes of the glb's largest part). On by default because Blender 5.0.1's importer reads it "
        "(tested in CI); turn off for loaders without the extension.",
    )
    gltf_sparse_morphs: bool = Field(
        True,
        description="Morph targets as glTF sparse accessors (only the points they move). Godot 3.2.3's importer reads "
        "sparse and quantised morph targets as zero displacement (measured in CI): for Godot 3 set this and "
        "gltf_quantize to false (dense float targets, several times the bytes).",
    )
    blendshape_min_offset_mm: float = Field(
        0.05,
        ge=0.0,
        le=10.0,
        description="Sparse blendshapes: a point is written in a shape only if it moves at least this much (mm) "
        "at weight 1; stated in every file (ganhead:blendshapeMinOffset, asset.extras.ganhead) and checked by "
        "ganhead validate. 0 keeps every non-zero offset.",
    )
    usd_blendshapes: BlendshapeLods = Field(
        default_factory=_usd_blendshape_lods,
        description="Blendshape sets of the USD asset per LOD. Default: the FLAME rig (expressions and pose "
        "correctives, what `ganhead animate` drives) on lod0; coarser LODs skin without shapes.",
    )
    gltf_blendshapes: BlendshapeLods = Field(
        default_factory=_gltf_blendshape_lods,
        description="Morph-target sets of the glbs per LOD. Default: the ARKit-52 shapes (what face capture drives "
        "in engines) on lod0.",
    )
    pose_min_peak_mm: float = Field(
        1.0,
        ge=0.0,
        le=100.0,
        description="A pose corrective is written only if it moves some point by at least this much (mm) at the "
        "pose feature's full reach; leaving one out moves no point by more at any pose. 0 keeps every one.",
    )
    albedo_jpeg_quality: int | None = Field(
        85,
        ge=1,
        le=100,
        description="Deliver the albedo maps as baseline JPEG at this quality (a third of the PNG's bytes); null: "
        "PNG. Normal maps are always lossless PNG.",
    )
    normal_map_lods: int = Field(
        2,
        ge=0,
        le=8,
        description="How many LODs, finest first, get their normal map; coarser ones shade with their mesh normals "
        "(the material says flat). Default: lod0 and lod1.",
    )


class PreviewSettings(_Section):
    """Thumbnails and the contact sheet."""

    enabled: bool = Field(True, description="Render a thumbnail per avatar and a contact sheet.")
    size: int = Field(256, ge=64, le=2048, description="Thumbnail size in pixels.")


class ValidateSettings(_Section):
    """Validation of every exported asset (a failure stops that avatar's later stages)."""

    suite: str | None = Field(
        None,
        description="Comma-separated rule keywords as for `ganhead validate --suite` (e.g. ci); empty: every rule.",
    )
    usd_checks: bool = Field(True, description="Also run OpenUSD's own validators (the usdchecker equivalent).")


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
        "stage's settings, or fields of a built-in stage that have no config key (e.g. extract.margin, "
        "extract.near, extract.dilation, bake.sample_at), applied over its config section.",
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


class Config(_Section):
    """A ganhead batch job."""

    batch: BatchSettings = Field(default_factory=BatchSettings, description="Avatars to make.")
    model: ModelSettings = Field(default_factory=ModelSettings, description="Head model and checkpoint.")
    source: SourceSettings = Field(default_factory=SourceSettings, description="Sample or fit.")
    fit: FitSettings = Field(default_factory=FitSettings, description="Scan fitting (source.mode fit).")
    extract: ExtractSettings = Field(default_factory=ExtractSettings, description="Mesh extraction.")
    lod: LodSettings = Field(default_factory=LodSettings, description="Levels of detail.")
    bake: BakeSettings = Field(default_factory=BakeSettings, description="Texture baking.")
    export: ExportSettings = Field(default_factory=ExportSettings, description="Asset files.")
    preview: PreviewSettings = Field(default_factory=PreviewSettings, description="Previews.")
    validate_: ValidateSettings = Field(
        default_factory=ValidateSettings, alias="validate", description="Validation of the exported assets."
    )
    stages: StagesSettings = Field(default_factory=StagesSettings, description="Plug-in stages.")
    executor: ExecutorSettings = Field(default_factory=ExecutorSettings, description="Execution.")

    @model_validator(mode="after")
    def _one_texture_size_per_lod(self) -> Config:
        n_lod, n_tex = len(self.lod.faces), len(self.bake.texture_sizes)
        if n_lod != n_tex:
            raise ConfigFieldError(
                "bake.texture_sizes",
                f"needs one size per LOD: lod.faces has {n_lod} entries, bake.texture_sizes has {n_tex}",
            )
        return self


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


def config_schema() -> dict[str, Any]:
    """The JSON schema of `Config` (what ``schemas/config.schema.json`` holds)."""
    schema = Config.model_json_schema()
    schema["$schema"] = "https://json-schema.org/draft/2020-12/schema"
    schema["title"] = "ganhead-pipeline config"
    return schema


def schema_text() -> str:
    """The schema file's exact text (sorted keys, 2-space indent, trailing newline)."""
    return json.dumps(config_schema(), indent=2, sort_keys=True) + "\n"


def effective_yaml(config: Config) -> str:
    """The effective settings (defaults filled in) as YAML."""
    return yaml.safe_dump(json.loads(config.model_dump_json(by_alias=True)), sort_keys=False)


def config_field(dotted: str) -> Any:
    """A stage Settings field defined by the config key ``dotted`` (e.g. ``"lod.faces"``, ``"export.usd.format"``).

    The default, the constraints and the description are the config model's, with the key appended
    to the description, so a setting a config section feeds is written once, here::

        class LodSettings(StageSettings):
            faces: list[int] = config_field("lod.faces")

    Raises:
        KeyError: no such config key.
    """
    import copy

    model: Any = Config
    *sections, key = dotted.split(".")
    for name in sections:
        model = model.model_fields[name].annotation
    info = copy.deepcopy(model.model_fields[key])
    info.description = f"{(info.description or '').rstrip('.')} ({dotted})."
    return info
