"""The registry that holds the rules (what a rule is: `pipeline.validation.rule_spec`).

A rule is one function at the narrowest granularity it needs, wrapped by the `rule` decorator
with its metadata (``name``, ``doc``, ``keywords``, ``applies_to``). The call signature follows
``applies_to``:

- ``AppliesTo.USD_FILE``: ``fn(asset: UsdAsset) -> list[Issue]``, once per USD file (the stage
  may have failed to open);
- ``AppliesTo.USD_STAGE``: ``fn(asset: UsdAsset) -> list[Issue]``, once per ``LOD`` variant;
- ``AppliesTo.USD_PRIM``: ``fn(asset: UsdAsset, prim: Usd.Prim) -> list[Issue]``, for every prim
  whose type is one of ``prim_types`` (schema type names such as ``"Mesh"``), once per variant;
- ``AppliesTo.GLB_FILE``: ``fn(glb: GlbAsset) -> list[Issue]``, once per ``.glb`` file.

`RuleRegistry` is an object, not a global: built-ins come from the literal in
`pipeline.validation.builtin.builtin_rules`, plug-ins from the entry-point group ``ganhead.rules``,
read only when the rules are first asked for. A duplicate name or an entry point that is not a
`Rule` is a `RuleRegistryError`. Rule modules import `rule` and `AppliesTo` from
`pipeline.validation.rule_spec` (re-exported here), so the registry and the rules form no cycle.
"""

from __future__ import annotations

from collections.abc import Iterable
from dataclasses import replace
from importlib import metadata

from pipeline.validation.rule_spec import AppliesTo, Rule, RuleRegistryError, rule

__all__ = ["ENTRY_POINT_GROUP", "AppliesTo", "Rule", "RuleRegistry", "RuleRegistryError", "rule"]

ENTRY_POINT_GROUP = "ganhead.rules"


class RuleRegistry:
    """The set of rules a validation run uses.

    Args:
        builtins: include `pipeline.validation.builtin.builtin_rules`.
        entry_points: also read plug-in rules from the ``ganhead.rules`` entry-point group, lazily,
            the first time `rules` (or `get`, `names`, `keywords`) is called.
        rules: extra rules to register now (tests build ``RuleRegistry(builtins=False, rules=[...])``).
    """

    def __init__(self, builtins: bool = True, entry_points: bool = True, rules: Iterable[Rule] = ()) -> None:
        self._rules: dict[str, Rule] = {}
        self._pending_entry_points = entry_points
        if builtins:
            from pipeline.validation.builtin import builtin_rules

            for r in builtin_rules():
                self.add(r)
        for r in rules:
            self.add(r)

    def add(self, new: Rule) -> None:
        """Register ``new``; a second rule with the same name is a `RuleRegistryError`."""
        if not isinstance(new, Rule):
            raise RuleRegistryError(f"expected a Rule made with @rule, got {type(new).__name__}")
        old = self._rules.get(new.name)
        if old is not None:
            raise RuleRegistryError(f"rule {new.name} is registered twice ({old.source} and {new.source})")
        self._rules[new.name] = new

    def _load_entry_points(self) -> None:
        if not self._pending_entry_points:
            return
        self._pending_entry_points = False
        for ep in metadata.entry_points(group=ENTRY_POINT_GROUP):
            where = f"entry point {ep.name} ({ep.value}) in group {ENTRY_POINT_GROUP}"
            try:
                loaded = ep.load()
            except Exception as err:  # noqa: BLE001 - a plug-in may fail in any way; name it
                raise RuleRegistryError(f"{where}: failed to load: {type(err).__name__}: {err}") from err
            items = list(loaded) if isinstance(loaded, list | tuple) else [loaded]
            for item in items:
                if not isinstance(item, Rule):
                    raise RuleRegistryError(
                        f"{where}: expected a Rule made with @pipeline.validation.rule (or a list of them), "
                        f"got {type(item).__name__}"
                    )
                self.add(replace(item, source=f"entry point {ep.name}"))

    def rules(self, suite: frozenset[str] | None = None, applies_to: AppliesTo | None = None) -> list[Rule]:
        """Registered rules in registration order, filtered by suite keywords and granularity."""
        self._load_entry_points()
        return [
            r for r in self._rules.values() if r.in_suite(suite) and (applies_to is None or r.applies_to is applies_to)
        ]

    def get(self, name: str) -> Rule:
        """The rule called ``name``; KeyError names it."""
        self._load_entry_points()
        try:
            return self._rules[name]
        except KeyError:
            raise KeyError(f"no rule named {name!r}") from None

    def names(self) -> list[str]:
        """Every registered rule name, in registration order."""
        return [r.name for r in self.rules()]

    def keywords(self) -> frozenset[str]:
        """Every keyword some registered rule carries."""
        return frozenset().union(*(r.keywords for r in self.rules()))
