"""The `Stage` base class and what a stage sees: `Artifact`, `StageContext`, `StageFailed`.

A stage is a small class with declared metadata and one method::

    class ExportStage(Stage):
        \"\"\"Write the asset as USD and glTF.\"\"\"

        name = "export"
        version = 1
        Settings = ExportSettings          # pydantic, extra="forbid"
        inputs = ("asset",)
        outputs = ("files",)
        publish = ("files",)               # copied into OUT/<id>/ once the avatar is complete

        def run(self, inputs, settings, ctx):
            folder = ctx.output_dir("files")
            ...                            # read inputs["asset"].path, write files into folder
            return {"files": {"usd": "avatar_00000.usdc"}}   # per output: small JSON facts

The runner orders stages by their declared inputs, keys each run by
sha256(name, version, settings, input artifact hashes, model hash) and caches the outputs
(`pipeline.runner.cache`). ``run`` must be deterministic: the same inputs and settings give the
same files. Bump ``version`` whenever the bytes a stage writes change.
"""

from __future__ import annotations

import abc
import copy
import inspect
import re
from collections.abc import Callable, Mapping
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any, ClassVar, Protocol

from pydantic import BaseModel, ConfigDict

NAME_PATTERN = re.compile(r"^[a-z][a-z0-9_]{0,31}$")
AVATAR = "avatar"  # the root artifact every graph starts from: the avatar's id, index and seed


class StageSettings(BaseModel):
    """Base of a stage's ``Settings``: unknown keys are errors; instances are immutable.

    A built-in stage's Settings *is* its section of ``config.yaml`` (`Stage.section`): its fields,
    defaults, constraints and descriptions are the config's, and its docstring's first line is the
    section's description (`pipeline.config` assembles the config model from them). A plug-in
    stage's Settings is checked against ``stages.settings.<name>``.
    """

    model_config = ConfigDict(extra="forbid", frozen=True, validate_default=True)


class ConfigFieldError(ValueError):
    """A settings validation error that points below the field it was raised on (e.g. a list index).

    Raised in a Settings validator, it becomes one line naming ``<field><subpath>`` (``lod.faces[1]``).
    """

    def __init__(self, subpath: str, message: str) -> None:
        super().__init__(message)
        self.subpath = subpath
        self.message = message


def shared_field(settings: type[BaseModel], name: str) -> Any:
    """Field ``name`` of another Settings model, for a stage that needs a setting another one owns.

    The default, the constraints, the validators carried by its type and the description are the
    owner's, so the setting stays defined once::

        class UnwrapSettings(StageSettings):
            texture_sizes: TextureSizes = shared_field(BakeSettings, "texture_sizes")

    Raises:
        KeyError: ``settings`` has no field ``name``.
    """
    return copy.deepcopy(settings.model_fields[name])


@dataclass(frozen=True)
class Artifact:
    """One stage output: a folder of files in the cache, addressed by its content hash.

    Attributes:
        name: the artifact name a stage declared in ``outputs`` (``asset``, ``files`` …).
        hash: sha256 hex of the artifact's facts and file hashes (stable across runs and machines).
        path: the folder holding its files (read-only for consumers), or None for ``avatar``.
        meta: small JSON facts the producing stage returned (counts, ids, validation summary).
        files: path relative to ``path`` → sha256 hex of the file.
    """

    name: str
    hash: str
    path: Path | None
    meta: dict[str, Any] = field(default_factory=dict)
    files: dict[str, str] = field(default_factory=dict)


class AvatarInput(Protocol):
    """What the graph's source stage lists for one avatar (`Stage.avatar_inputs`).

    The ``fit`` stage lists a `pipeline.stages.fit.ScanRef` per scan.

    Attributes:
        mesh: the file the avatar is made from (recorded as `AvatarSpec.scan`).
    """

    @property
    def mesh(self) -> str:
        """The file the avatar is made from."""

    def facts(self) -> dict[str, Any]:
        """The JSON form (part of the ``avatar`` artifact's facts, so a changed input is rebuilt)."""


@dataclass(frozen=True)
class AvatarSpec:
    """Which avatar a graph builds (the facts of the ``avatar`` root artifact).

    Attributes:
        id: sanitised id, ``<prefix>_<index>``: a file name and a USD prim name.
        index: position in the batch.
        seed: the avatar's seed, derived from the batch seed and the index.
        source: ``sample``, ``fit`` or ``head``.
        scan: the scan file this avatar fits (mode ``fit``), else None.
        scan_ref: what the source stage listed for it (mode ``fit``: the scan's files and content
            hash, a `pipeline.stages.fit.ScanRef`), else None.
    """

    id: str
    index: int
    seed: int
    source: str
    scan: str | None = None
    scan_ref: AvatarInput | None = None

    def facts(self) -> dict[str, Any]:
        """The JSON form hashed into the ``avatar`` artifact (``scan_ref`` only when there is one)."""
        out: dict[str, Any] = {
            "id": self.id,
            "index": self.index,
            "seed": self.seed,
            "source": self.source,
            "scan": self.scan,
        }
        if self.scan_ref is not None:
            out["scan_ref"] = self.scan_ref.facts()
        return out


class StageFailed(Exception):
    """A stage's deliberate verdict that this avatar cannot go on (e.g. validation found errors).

    Unlike other exceptions it is deterministic, so the runner caches it: a rerun with nothing
    changed reports the same failure without redoing the work.

    Attributes:
        message: one line for the manifest and the terminal.
        issues: issue identifiers (validation), recorded in the manifest.
    """

    def __init__(self, message: str, issues: list[str] | None = None) -> None:
        super().__init__(message)
        self.message = message
        self.issues = list(issues or [])


@dataclass
class StageContext:
    """What a running stage may use besides its inputs and settings.

    Attributes:
        avatar: the avatar being built.
        work_dir: a fresh, empty folder owned by this stage run; outputs go in `output_dir`.
        model_hash: sha256 of the model files (part of every cache key).
        resources: lazily loaded, per-process shared objects (``head_model`` …), by name.
    """

    avatar: AvatarSpec
    work_dir: Path
    model_hash: str
    resources: Mapping[str, Callable[[], Any]] = field(default_factory=dict)

    def output_dir(self, name: str) -> Path:
        """The folder for output artifact ``name`` (created; inside `work_dir`)."""
        folder = self.work_dir / name
        folder.mkdir(parents=True, exist_ok=True)
        return folder

    def resource(self, name: str) -> Any:
        """A shared object such as ``head_model``, loaded once per process.

        Raises:
            KeyError: no resource of that name is available to this run.
        """
        if name not in self.resources:
            raise KeyError(f"stage resource {name!r} is not available (have: {', '.join(sorted(self.resources))})")
        return self.resources[name]()


class Stage(abc.ABC):
    """Base class of pipeline stages; subclasses declare the class attributes and `run`.

    Attributes:
        name: unique stage name: lower case, digits, underscores (module = CLI verb = config key).
        version: bump when the bytes the stage writes change (invalidates cached results).
        Settings: the pydantic model of its settings (`StageSettings` subclass, extra="forbid").
        inputs: artifact names it reads (``avatar`` or other stages' outputs).
        outputs: artifact names it writes, one folder each.
        publish: outputs whose files are delivered into ``OUT/<id>/`` when the avatar completes.
        section: built-in stages only: the top-level ``config.yaml`` section that is this stage's
            ``Settings`` (``lod``, ``bake`` …); None: its settings are ``stages.settings.<name>``.
    """

    name: ClassVar[str] = ""
    version: ClassVar[int] = 0
    Settings: ClassVar[type[StageSettings]] = StageSettings
    section: ClassVar[str | None] = None
    inputs: ClassVar[tuple[str, ...]] = ()
    outputs: ClassVar[tuple[str, ...]] = ()
    publish: ClassVar[tuple[str, ...]] = ()

    @classmethod
    def settings_from_config(cls, config: Any) -> StageSettings:
        """This stage's settings for a batch job (``config``: a validated `pipeline.config.Config`).

        Default: the config section named `section` (which *is* a ``Settings`` instance), else
        ``stages.settings.<name>``. A built-in stage that needs a setting another stage's section
        owns overrides this.
        """
        if cls.section is not None:
            return config.section(cls.section)
        return cls.Settings.model_validate(config.stages.settings.get(cls.name, {}))

    @classmethod
    def avatar_inputs(cls, config: Any, source: str = "config") -> list[AvatarInput] | None:
        """When this stage is the graph's source: one input per avatar of the batch, in order.

        Default None: the batch has ``batch.count`` avatars. The ``fit`` stage lists the scans of
        ``source.scans``.

        Raises:
            UserError: the config names inputs that do not exist (one line naming the key).
        """
        return None

    @classmethod
    def summary(cls) -> str:
        """The one-line docstring (what ``ganhead stages list`` prints)."""
        doc = (cls.__doc__ or "").strip()
        return doc.splitlines()[0].strip() if doc and cls.__doc__ is not Stage.__doc__ else ""

    @abc.abstractmethod
    def run(self, inputs: Mapping[str, Artifact], settings: StageSettings, ctx: StageContext) -> dict[str, dict]:
        """Build this stage's outputs for one avatar.

        Args:
            inputs: declared input name → artifact (read its ``path``/``meta``; never write to it).
            settings: an instance of ``Settings``.
            ctx: the avatar, a fresh work folder (`StageContext.output_dir`) and shared resources.

        Returns:
            declared output name → JSON-serialisable facts about it (hashed with its files).

        Raises:
            StageFailed: a deliberate, deterministic refusal (cached and recorded in the manifest).
        """


def check_stage_class(obj: object, origin: str) -> type[Stage]:
    """Check a stage class's declared metadata; returns it.

    Args:
        obj: what a registry was given.
        origin: where it came from, for messages (``builtin`` or ``entry point x = mod:Cls``).

    Raises:
        TypeError: not a `Stage` subclass, or bad metadata; the message names ``origin``.
    """
    if not (isinstance(obj, type) and issubclass(obj, Stage)) or obj is Stage:
        raise TypeError(f"{origin}: expected a subclass of pipeline.api.Stage, got {obj!r}")
    where = f"{origin}: stage {obj.__qualname__}"
    if not isinstance(obj.name, str) or not NAME_PATTERN.match(obj.name):
        raise TypeError(f"{where}: name must match {NAME_PATTERN.pattern}, got {obj.name!r}")
    if obj.name == AVATAR:
        raise TypeError(f"{where}: name {AVATAR!r} is reserved for the root artifact")
    if type(obj.version) is not int or obj.version < 1:
        raise TypeError(f"{where}: version must be an int >= 1, got {obj.version!r}")
    settings = obj.Settings
    if not (isinstance(settings, type) and issubclass(settings, BaseModel)):
        raise TypeError(f"{where}: Settings must be a pydantic model class, got {settings!r}")
    if settings.model_config.get("extra") != "forbid":
        raise TypeError(f"{where}: Settings must forbid unknown keys (model_config extra='forbid')")
    for attr in ("inputs", "outputs", "publish"):
        names = getattr(obj, attr)
        if not isinstance(names, tuple) or not all(isinstance(n, str) and NAME_PATTERN.match(n) for n in names):
            raise TypeError(f"{where}: {attr} must be a tuple of artifact names, got {names!r}")
        if len(set(names)) != len(names):
            raise TypeError(f"{where}: {attr} names an artifact twice: {names!r}")
    if obj.section is not None and not (isinstance(obj.section, str) and NAME_PATTERN.match(obj.section)):
        raise TypeError(f"{where}: section must be None or a config key matching {NAME_PATTERN.pattern}")
    if not obj.outputs:
        raise TypeError(f"{where}: declares no outputs")
    if AVATAR in obj.outputs:
        raise TypeError(f"{where}: cannot output the root artifact {AVATAR!r}")
    if set(obj.inputs) & set(obj.outputs):
        raise TypeError(f"{where}: an artifact is both input and output: {sorted(set(obj.inputs) & set(obj.outputs))}")
    if not set(obj.publish) <= set(obj.outputs):
        raise TypeError(
            f"{where}: publish names artifacts it does not output: {sorted(set(obj.publish) - set(obj.outputs))}"
        )
    if inspect.isabstract(obj):
        raise TypeError(f"{where}: does not define run(inputs, settings, ctx)")
    if not obj.summary():
        raise TypeError(f"{where}: needs a one-line docstring (ganhead stages list prints it)")
    return obj
