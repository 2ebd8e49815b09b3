"""`StageRegistry`: the stages a run may use, as an object (no process-global state).

Built-ins come from the literal ``BUILTIN_STAGES`` in `pipeline.stages`; plug-ins from the
``ganhead.stages`` entry-point group, read with ``importlib.metadata.entry_points`` only when the
registry is first asked for a stage (never at import). An entry point must load a `Stage`
subclass; a name registered twice is an error naming both origins.
"""

from __future__ import annotations

import importlib.metadata
from collections.abc import Iterator

from pipeline.errors import UserError
from pipeline.runner.stage import Stage, check_stage_class

ENTRY_POINT_GROUP = "ganhead.stages"


class StageRegistryError(UserError):
    """A stage that cannot be registered: wrong type, bad metadata or a duplicate name."""


class StageRegistry:
    """Stages by name.

    Args:
        builtins: include ``pipeline.stages.BUILTIN_STAGES``.
        entry_points: include the ``ganhead.stages`` entry points (read lazily).

    Example::

        registry = StageRegistry(builtins=False, entry_points=False)
        registry.register(MyStage)
        registry.get("my_stage")
    """

    def __init__(self, builtins: bool = True, entry_points: bool = True) -> None:
        self._stages: dict[str, type[Stage]] = {}
        self._origins: dict[str, str] = {}
        self._builtins_pending = builtins
        self._entry_points_pending = entry_points

    def register(self, stage: type[Stage], origin: str = "registered in code") -> type[Stage]:
        """Add a stage class; returns it (usable as a decorator).

        Raises:
            StageRegistryError: not a valid stage class, or its name is taken (both origins named).
        """
        try:
            cls = check_stage_class(stage, origin)
        except TypeError as err:
            raise StageRegistryError(str(err)) from err
        if cls.name in self._stages and self._stages[cls.name] is not cls:
            other = self._stages[cls.name]
            raise StageRegistryError(
                f"stage name {cls.name!r} registered twice: {_describe(other)} ({self._origins[cls.name]}) "
                f"and {_describe(cls)} ({origin})"
            )
        self._stages[cls.name] = cls
        self._origins[cls.name] = origin
        return cls

    def _load(self) -> None:
        if self._builtins_pending:
            self._builtins_pending = False
            from pipeline.stages import BUILTIN_STAGES

            for name, cls in BUILTIN_STAGES.items():
                if getattr(cls, "name", None) != name:
                    raise StageRegistryError(f"BUILTIN_STAGES: key {name!r} names stage {cls!r} whose name differs")
                self.register(cls, "builtin")
        if self._entry_points_pending:
            self._entry_points_pending = False
            for ep in importlib.metadata.entry_points(group=ENTRY_POINT_GROUP):
                origin = f"entry point {ep.name} = {ep.value} (group {ENTRY_POINT_GROUP})"
                try:
                    obj = ep.load()
                except Exception as err:  # noqa: BLE001 - a broken plug-in must name itself
                    raise StageRegistryError(f"{origin}: cannot be loaded: {type(err).__name__}: {err}") from err
                cls = self.register(obj, origin)
                if cls.name != ep.name:
                    raise StageRegistryError(f"{origin}: the entry point name differs from the stage name {cls.name!r}")

    def get(self, name: str) -> type[Stage]:
        """The stage class called ``name``.

        Raises:
            StageRegistryError: no such stage (the message lists the known ones).
        """
        self._load()
        if name not in self._stages:
            known = ", ".join(sorted(self._stages)) or "none"
            raise StageRegistryError(f"no stage named {name!r} is registered (known: {known})")
        return self._stages[name]

    def origin(self, name: str) -> str:
        """Where stage ``name`` came from (``builtin`` or the entry point)."""
        self.get(name)
        return self._origins[name]

    def names(self) -> list[str]:
        """Every registered stage name, sorted."""
        self._load()
        return sorted(self._stages)

    def __contains__(self, name: object) -> bool:
        self._load()
        return name in self._stages

    def __iter__(self) -> Iterator[type[Stage]]:
        self._load()
        return iter([self._stages[n] for n in sorted(self._stages)])

    def __len__(self) -> int:
        self._load()
        return len(self._stages)


def _describe(cls: type) -> str:
    return f"{cls.__module__}:{cls.__qualname__}"
