"""GANHead checkpoints, the reading side: find, parse and check a checkpoint file, build its model.

The one checkpoint loader: inference (`pipeline.build`, `pipeline.runner`, `pipeline.eval`, the
CLI) reads checkpoints here; `pipeline.training.checkpoint` writes them (and re-exports these
names). The file format is described there. Loading never runs an arbitrary unpickle:
``.safetensors`` is parsed by safetensors (data only); a ``.pt`` / ``.pth`` / ``.ckpt`` / ``.pkl``
file is read only with ``torch.load(weights_only=True)`` and must hold
``{"tensors": {name: Tensor}, "metadata": json_str}``. Any other file type is a `UserError`.
"""

from __future__ import annotations

import contextlib
import dataclasses
import json
from collections.abc import Iterator
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import torch

from pipeline.errors import UserError
from pipeline.model.deformer import ModelFrame
from pipeline.model.ganhead import GANHead
from pipeline.model.head_model import HeadModel, load_head_model
from pipeline.model.presets import GeneratorSpec, MLPSpec, Preset, RootFindingSpec
from pipeline.model.sampling import CodeStatistics

FORMAT = "ganhead-checkpoint"
FORMAT_VERSION = 1
SAFETENSORS_SUFFIXES = (".safetensors",)
WEIGHTS_ONLY_SUFFIXES = (".pt", ".pth", ".ckpt", ".pkl")
EMBEDDED_CHECKPOINT = Path(__file__).resolve().parent / "data" / "ganhead_small.safetensors"
TRAIN_HINT = (
    "train one with `ganhead data synth --out DATA`, `ganhead data prepare DATA --out CACHE`, "
    "`ganhead train --data CACHE --stage 1 --out RUN` and `ganhead train --data CACHE --stage 2 --out RUN`, "
    "then pass --checkpoint RUN/stage2/last.safetensors"
)


@dataclass
class Checkpoint:
    """The contents of a checkpoint file, parsed and checked.

    Attributes:
        preset: the model sizes (possibly a ``dataclasses.replace`` variant of a named preset).
        n_codes: rows of each code table (training scans).
        stage: the training stage that wrote it (1 or 2; 0 = not from training).
        step: optimiser steps taken in that stage.
        frame: the model frame (metres → model units).
        head_model_sha256: digest of the head model the FLAME part was built from.
        scan_ids: the training scan of each code row (may be empty).
        model_state: the `GANHead` state dict (CPU tensors).
        code_stats: per-dimension statistics of the code tables.
        optimizer_state: ``{index: {key: Tensor}}`` per-parameter optimiser state, or empty.
        optimizer_groups: the optimiser's param groups (JSON values), or empty.
        param_names: names of the optimised parameters, in optimiser order.
        rng: named RNG states (``"torch"``: uint8 tensor).
        train_config: the training configuration (JSON).
        extra: free JSON facts (e.g. the last losses).
        path: the file it was read from.
    """

    preset: Preset
    n_codes: int
    stage: int
    step: int
    frame: ModelFrame
    head_model_sha256: str
    scan_ids: list[str]
    model_state: dict[str, torch.Tensor]
    code_stats: CodeStatistics
    optimizer_state: dict[int, dict[str, torch.Tensor]] = field(default_factory=dict)
    optimizer_groups: list[dict[str, Any]] = field(default_factory=list)
    param_names: list[str] = field(default_factory=list)
    rng: dict[str, torch.Tensor] = field(default_factory=dict)
    train_config: dict[str, Any] = field(default_factory=dict)
    extra: dict[str, Any] = field(default_factory=dict)
    path: Path | None = None

    def optimizer_state_dict(self) -> dict[str, Any]:
        """The optimiser state in ``torch.optim.Optimizer.load_state_dict`` form."""
        groups = []
        for group in self.optimizer_groups:
            g = dict(group)
            if isinstance(g.get("betas"), list):
                g["betas"] = tuple(g["betas"])
            groups.append(g)
        return {"state": {k: dict(v) for k, v in self.optimizer_state.items()}, "param_groups": groups}


# ----------------------------------------------------------------------------------------------
# Preset and frame (de)serialisation


def preset_to_dict(preset: Preset) -> dict[str, Any]:
    """A JSON-ready dict of every field of ``preset`` (nested specs included)."""
    return dataclasses.asdict(preset)


def preset_from_dict(data: dict[str, Any]) -> Preset:
    """Rebuild a `Preset` written by `preset_to_dict`.

    Raises:
        UserError: a field is missing or has the wrong type.
    """

    def spec(cls: type, values: Any) -> Any:
        if not isinstance(values, dict):
            raise TypeError(f"{cls.__name__}: expected an object, got {type(values).__name__}")
        kwargs = {}
        for f in dataclasses.fields(cls):
            if f.name in values:
                value = values[f.name]
                kwargs[f.name] = tuple(value) if isinstance(value, list) else value
        return cls(**kwargs)

    try:
        kwargs = {k: v for k, v in data.items() if k not in ("generator", "roots", *_MLP_FIELDS)}
        return Preset(
            **kwargs,
            generator=spec(GeneratorSpec, data["generator"]),
            roots=spec(RootFindingSpec, data.get("roots", {})),
            **{name: spec(MLPSpec, data[name]) for name in _MLP_FIELDS},
        )
    except (KeyError, TypeError, ValueError) as err:
        raise UserError(f"checkpoint preset: not a valid preset description ({err})") from err


_MLP_FIELDS = ("occupancy", "normal", "color", "bases", "deshape")


def head_model_digest(model: HeadModel) -> str:
    """The head model's identity: its file's sha256, or a digest of its arrays (in-memory models)."""
    from pipeline.model.head_model import model_digest

    return model_digest(model)


# ----------------------------------------------------------------------------------------------
# Loading


def _read_safetensors(path: Path) -> tuple[dict[str, torch.Tensor], str]:
    from safetensors import SafetensorError
    from safetensors.torch import safe_open

    try:
        with safe_open(str(path), framework="pt", device="cpu") as fh:
            meta = fh.metadata() or {}
            tensors = {k: fh.get_tensor(k) for k in fh.keys()}  # noqa: SIM118 (safe_open is not a Mapping)
    except (SafetensorError, OSError, ValueError) as err:
        raise UserError(f"{path}: not a readable safetensors checkpoint ({err})") from err
    if meta.get("format") != FORMAT or "ganhead" not in meta:
        raise UserError(f"{path}: safetensors file without GANHead checkpoint metadata (expected format {FORMAT!r})")
    return tensors, meta["ganhead"]


def _read_weights_only(path: Path) -> tuple[dict[str, torch.Tensor], str]:
    import pickle

    try:
        data = torch.load(path, map_location="cpu", weights_only=True)
    except (pickle.UnpicklingError, RuntimeError, EOFError, OSError, ValueError, AttributeError, TypeError) as err:
        first = str(err).strip().splitlines()[0] if str(err).strip() else type(err).__name__
        raise UserError(
            f"{path}: refused: not a weights-only checkpoint (torch.load(weights_only=True) failed: {first})"
        ) from err
    ok = (
        isinstance(data, dict)
        and isinstance(data.get("tensors"), dict)
        and isinstance(data.get("metadata"), str)
        and all(isinstance(k, str) and isinstance(v, torch.Tensor) for k, v in data["tensors"].items())
    )
    if not ok:
        raise UserError(f'{path}: expected {{"tensors": {{name: Tensor}}, "metadata": json}} in a weights-only file')
    return data["tensors"], data["metadata"]


def load_checkpoint(path: str | Path) -> Checkpoint:
    """Read and check a checkpoint (no model is built; see `model_from_checkpoint`).

    Args:
        path: a ``.safetensors`` checkpoint, or a weights-only ``.pt``/``.pth``/``.ckpt``/``.pkl``.

    Raises:
        UserError: missing file, unsupported type, refused pickle, or inconsistent contents.
    """
    path = Path(path)
    if not path.is_file():
        raise UserError(f"{path}: checkpoint file not found")
    suffix = path.suffix.lower()
    if suffix in SAFETENSORS_SUFFIXES:
        tensors, meta_json = _read_safetensors(path)
    elif suffix in WEIGHTS_ONLY_SUFFIXES:
        tensors, meta_json = _read_weights_only(path)
    else:
        known = ", ".join(SAFETENSORS_SUFFIXES + WEIGHTS_ONLY_SUFFIXES)
        raise UserError(f"{path}: unsupported checkpoint type {suffix or '(none)'!r} (expected one of {known})")
    try:
        meta = json.loads(meta_json)
    except json.JSONDecodeError as err:
        raise UserError(f"{path}: checkpoint metadata is not valid JSON ({err})") from err
    if not isinstance(meta, dict) or meta.get("format") != FORMAT:
        raise UserError(f"{path}: not a GANHead checkpoint (metadata format must be {FORMAT!r})")
    if int(meta.get("version", -1)) > FORMAT_VERSION:
        raise UserError(f"{path}: checkpoint format version {meta['version']} is newer than {FORMAT_VERSION}")
    try:
        frame_d = meta["frame"]
        frame = ModelFrame(scale=float(frame_d["scale"]), origin=tuple(float(x) for x in frame_d["origin"]))
        model_state = {k[len("model/") :]: v for k, v in tensors.items() if k.startswith("model/")}
        stats = CodeStatistics.from_tensors(
            {k[len("stats/") :]: v for k, v in tensors.items() if k.startswith("stats/")}
        ).with_rows(model_state)
        optim_state: dict[int, dict[str, torch.Tensor]] = {}
        for k, v in tensors.items():
            if k.startswith("optim/"):
                _, index, key = k.split("/", 2)
                optim_state.setdefault(int(index), {})[key] = v
        ckpt = Checkpoint(
            preset=preset_from_dict(meta["preset"]),
            n_codes=int(meta["n_codes"]),
            stage=int(meta.get("stage", 0)),
            step=int(meta.get("step", 0)),
            frame=frame,
            head_model_sha256=str(meta.get("head_model_sha256", "")),
            scan_ids=[str(s) for s in meta.get("scan_ids", [])],
            model_state=model_state,
            code_stats=stats,
            optimizer_state=dict(sorted(optim_state.items())),
            optimizer_groups=list(meta.get("optimizer_groups", [])),
            param_names=[str(n) for n in meta.get("param_names", [])],
            rng={k[len("rng/") :]: v for k, v in tensors.items() if k.startswith("rng/")},
            train_config=dict(meta.get("train_config", {})),
            extra=dict(meta.get("extra", {})),
            path=path,
        )
    except (KeyError, TypeError, ValueError) as err:
        raise UserError(f"{path}: checkpoint metadata incomplete or malformed ({type(err).__name__}: {err})") from err
    if not model_state:
        raise UserError(f"{path}: checkpoint holds no model tensors")
    if ckpt.scan_ids and len(ckpt.scan_ids) != ckpt.n_codes:
        raise UserError(f"{path}: {len(ckpt.scan_ids)} scan ids for {ckpt.n_codes} code rows")
    return ckpt


BUILD_SLACK_BYTES = 2 << 30  # what building a model may allocate beyond 4x the weights it will load


@contextlib.contextmanager
def _address_space_limit(extra: int) -> Iterator[None]:
    """Cap this process's address space at its current size plus ``extra`` bytes while the block runs.

    The model a checkpoint's metadata describes is built before its weights are loaded; the cap
    turns metadata that asks for huge tensors into a MemoryError instead of swapping or the OOM
    killer. Only the soft limit changes, and it is restored afterwards. No-op where /proc or
    ``resource`` is missing.
    """
    try:
        import resource

        with open("/proc/self/status", encoding="ascii") as fh:
            size = next(int(line.split()[1]) * 1024 for line in fh if line.startswith("VmSize:"))
        soft, hard = resource.getrlimit(resource.RLIMIT_AS)
    except (ImportError, OSError, StopIteration, ValueError):
        yield
        return
    limit = size + extra
    if hard != resource.RLIM_INFINITY:
        limit = min(limit, hard)
    if soft != resource.RLIM_INFINITY:
        limit = min(limit, soft)
    resource.setrlimit(resource.RLIMIT_AS, (limit, hard))
    try:
        yield
    finally:
        resource.setrlimit(resource.RLIMIT_AS, (soft, hard))


def model_from_checkpoint(ckpt: Checkpoint, head_model: HeadModel | None = None) -> GANHead:
    """Build the `GANHead` of a checkpoint (CPU, eval mode, weights loaded strictly).

    Args:
        ckpt: from `load_checkpoint`.
        head_model: the head model it was trained with; None loads the default
            (``$FLAME_MODEL_PATH``, else the embedded one).

    Raises:
        UserError: the head model differs from the one recorded, or the weights do not fit.
    """
    where = ckpt.path or "checkpoint"
    model = head_model if head_model is not None else load_head_model()
    digest = head_model_digest(model)
    if ckpt.head_model_sha256 and digest != ckpt.head_model_sha256:
        raise UserError(
            f"{where}: trained with head model sha256 {ckpt.head_model_sha256[:12]}…, but the loaded head model "
            f"({model.source or 'in memory'}) is {digest[:12]}…; pass the same head model (--flame-model or "
            "$FLAME_MODEL_PATH)"
        )
    stored = sum(t.numel() * t.element_size() for t in ckpt.model_state.values())
    budget = 4 * stored + BUILD_SLACK_BYTES
    try:
        with _address_space_limit(budget):
            net = GANHead(ckpt.preset, ckpt.n_codes, model, ckpt.frame)
    except (MemoryError, RuntimeError) as err:
        if not isinstance(err, MemoryError) and "alloc" not in str(err).lower():
            raise
        raise UserError(
            f"{where}: its metadata (preset, n_codes) asks for far larger tensors than the {stored / 2**20:.0f} MiB "
            "of weights the file holds; not built"
        ) from err
    try:
        net.load_state_dict(ckpt.model_state, strict=True)
    except RuntimeError as err:
        first = str(err).splitlines()[0]
        raise UserError(f"{where}: weights do not fit preset {ckpt.preset.name!r} ({first})") from err
    return net.eval()


@dataclass(frozen=True)
class TrainedModel:
    """A loaded GANHead checkpoint: its model and the facts sampling, fitting and reports need.

    Attributes:
        model: the `GANHead` (CPU, eval mode).
        code_stats: statistics and rows of its trained codes (`pipeline.model.sampling`).
        path: the checkpoint file.
        sha256: its sha256 when the caller hashed it (the runner does), else "".
        step: training steps recorded in it.
        stage: training stage recorded in it.
        scan_ids: the training scan of each code row.
    """

    model: GANHead
    code_stats: CodeStatistics
    path: Path
    sha256: str = ""
    step: int = 0
    stage: int = 0
    scan_ids: tuple[str, ...] = ()


def load_trained(path: str | Path, head_model: HeadModel | None = None, sha256: str = "") -> TrainedModel:
    """Read a checkpoint and build its model for ``head_model`` (`load_checkpoint`, `model_from_checkpoint`).

    Raises:
        UserError: unreadable checkpoint, or a head model other than the one it was trained with.
    """
    ckpt = load_checkpoint(path)
    model = model_from_checkpoint(ckpt, head_model)
    return TrainedModel(model, ckpt.code_stats, Path(path), sha256, ckpt.step, ckpt.stage, tuple(ckpt.scan_ids))


def resolve_checkpoint(path: str | Path | None) -> Path:
    """The checkpoint to use: ``path``, else the embedded one.

    Raises:
        UserError: one line naming the missing file and how to make one.
    """
    if path is not None:
        p = Path(path)
        if not p.is_file():
            raise UserError(f"{p}: --checkpoint file not found; {TRAIN_HINT}")
        return p
    if not EMBEDDED_CHECKPOINT.is_file():
        raise UserError(f"{EMBEDDED_CHECKPOINT}: no embedded GANHead checkpoint yet; {TRAIN_HINT}")
    return EMBEDDED_CHECKPOINT
