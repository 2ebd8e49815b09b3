"""What a rule is: `AppliesTo`, `Rule` and the `rule` decorator (and `RuleRegistryError`).

Rule modules (``rules_*.py``, plug-ins) import these from here, never the registry, so the
registry (`pipeline.validation.registry`, which re-exports them) can list the built-in rules
(`pipeline.validation.builtin`) without an import cycle. The call signatures per ``applies_to``
are in the registry's module docstring.
"""

from __future__ import annotations

import re
from collections.abc import Callable, Iterable
from dataclasses import dataclass, field
from enum import StrEnum

from pipeline.errors import UserError
from pipeline.validation.issue import Issue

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
