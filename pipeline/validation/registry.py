"""Rules and the registry that holds them.

A rule is one function at the narrowest granularity it needs, wrapped by the `rule` decorator
with its metadata (``name``, ``doc``, ``keywords``, ``applies_to``). The call signature follows
``applies_to``:

- ``AppliesTo.USD_FILE``: ``fn(asset: UsdAsset) -> list[Issue]``, once per USD file (the stage
  may have failed to open);
- ``AppliesTo.USD_STAGE``: ``fn(asset: UsdAsset) -> list[Issue]``, once per ``LOD`` variant;
- ``AppliesTo.USD_PRIM``: ``fn(asset: UsdAsset, prim: Usd.Prim) -> list[Issue]``, for every prim
  whose type is one of ``prim_types`` (schema type names such as ``"Mesh"``), once per variant;
- ``AppliesTo.GLB_FILE``: ``fn(glb: GlbAsset) -> list[Issue]``, once per ``.glb`` file.

`RuleRegistry` is an object, not a global: built-ins come from the literal in `builtin_rules`,
plug-ins from the entry-point group ``ganhead.rules``, read only when the rules are first asked
for. A duplicate name or an entry point that is not a `Rule` is a `RuleRegistryError`.
"""

from __future__ import annotations

import re
from collections.abc import Callable, Iterable
from dataclasses import dataclass, field, replace
from enum import StrEnum
from importlib import metadata

from pipeline.errors import UserError
from pipeline.validation.issue import Issue

ENTRY_POINT_GROUP = "ganhead.rules"
_NAME_RE = re.compile(r"^[A-Za-z][A-Za-z0-9_]*:[A-Z][A-Za-z0-9_]*$")


class AppliesTo(StrEnum):
    """The granularity a rule runs at (see the module docstring for the call signatures)."""

    USD_FILE = "usd_file"
    USD_STAGE = "usd_stage"
    USD_PRIM = "usd_prim"
    GLB_FILE = "glb_file"


class RuleRegistryError(UserError):
    """A rule could not be registered: duplicate name, bad metadata or a broken entry point."""


@dataclass(frozen=True)
class Rule:
    """A registered check: the function plus the metadata the registry and reports use.

    Attributes:
        name: ``namespace:PascalCase``, e.g. ``ganhead:SkelRootPresent``; issue identifiers are
            ``<name>.<ErrorName>``.
        doc: one sentence: what the rule checks and why it matters.
        keywords: suite keywords, e.g. ``{"usd", "skel", "blender", "ci"}``.
        applies_to: the granularity (and so the call signature) of ``fn``.
        fn: the check itself.
        prim_types: for ``USD_PRIM`` rules, the schema type names it runs on.
        source: ``builtin`` or ``entry point <name>``.
    """

    name: str
    doc: str
    keywords: frozenset[str]
    applies_to: AppliesTo
    fn: Callable[..., list[Issue]] = field(repr=False, compare=False)
    prim_types: tuple[str, ...] = ()
    source: str = "builtin"

    def __call__(self, *args: object) -> list[Issue]:
        return self.fn(*args)

    def in_suite(self, suite: frozenset[str] | None) -> bool:
        """True when ``suite`` is None (everything) or shares a keyword with this rule."""
        return suite is None or bool(self.keywords & suite)


def rule(
    *,
    name: str,
    doc: str,
    keywords: Iterable[str],
    applies_to: AppliesTo,
    prim_types: Iterable[str] = (),
) -> Callable[[Callable[..., list[Issue]]], Rule]:
    """Decorator turning a check function into a `Rule` with the given metadata.

    Args:
        name: ``namespace:PascalCase`` rule name.
        doc: one-sentence description.
        keywords: non-empty suite keywords (lower case).
        applies_to: granularity, which fixes the function's signature.
        prim_types: schema type names for ``USD_PRIM`` rules (required there, empty elsewhere).

    Returns:
        A decorator returning the `Rule` (which is still callable like the function).
    """
    kw = frozenset(keywords)
    types = tuple(prim_types)
    if not _NAME_RE.match(name):
        raise RuleRegistryError(f"rule {name!r}: name must look like 'namespace:PascalCase'")
    if not kw or any(k != k.lower() or not k for k in kw):
        raise RuleRegistryError(f"rule {name}: keywords must be a non-empty set of lower-case words")
    if not doc.strip():
        raise RuleRegistryError(f"rule {name}: doc must say what the rule checks")
    if (applies_to is AppliesTo.USD_PRIM) != bool(types):
        raise RuleRegistryError(f"rule {name}: prim_types is required for usd_prim rules and only for them")

    def wrap(fn: Callable[..., list[Issue]]) -> Rule:
        return Rule(name=name, doc=doc.strip(), keywords=kw, applies_to=applies_to, fn=fn, prim_types=types)

    return wrap


def builtin_rules() -> tuple[Rule, ...]:
    """The built-in rules, in report order (one literal list, so it is easy to grep)."""
    from pipeline.validation import rules_files, rules_gltf, rules_parts, rules_skel, rules_usd

    return (
        rules_usd.check_stage_opens,
        rules_usd.check_no_tf_diagnostics,
        rules_usd.check_stage_metadata,
        rules_usd.check_skel_root_present,
        rules_usd.check_avatar_metadata,
        rules_usd.check_lod_variants,
        rules_usd.check_finite_values,
        rules_usd.check_mesh_topology,
        rules_usd.check_subdivision_none,
        rules_usd.check_st_primvar,
        rules_usd.check_uvs_in_range,
        rules_usd.check_triangle_budget,
        rules_skel.check_skeleton_joints,
        rules_skel.check_joint_influences,
        rules_skel.check_joint_indices_in_range,
        rules_skel.check_joint_weights_normalized,
        rules_skel.check_blendshape_targets,
        rules_skel.check_blendshape_offsets,
        rules_skel.check_blendshape_names,
        rules_skel.check_split_weights_in_range,
        rules_skel.check_probe_poses,
        rules_parts.check_avatar_parts,
        rules_files.check_textures_resolve,
        rules_gltf.check_glb_structure,
        rules_gltf.check_glb_accessors,
        rules_gltf.check_glb_skin,
        rules_gltf.check_glb_morph_targets,
        rules_gltf.check_glb_split_weights,
    )


class RuleRegistry:
    """The set of rules a validation run uses.

    Args:
        builtins: include `builtin_rules`.
        entry_points: also read plug-in rules from the ``ganhead.rules`` entry-point group, lazily,
            the first time `rules` (or `get`, `names`, `keywords`) is called.
        rules: extra rules to register now (tests build ``RuleRegistry(builtins=False, rules=[...])``).
    """

    def __init__(self, builtins: bool = True, entry_points: bool = True, rules: Iterable[Rule] = ()) -> None:
        self._rules: dict[str, Rule] = {}
        self._pending_entry_points = entry_points
        if builtins:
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
