"""``ganhead validate``: the CI gate for exported assets (USD and GLB). Torch-free.

- `Issue`, `Severity`: what a rule reports (identifier ``<rule>.<ErrorName>``, site, message).
- `rule`, `Rule`, `AppliesTo`, `RuleRegistry`: one rule = one function with metadata; the registry
  holds the built-ins (`pipeline.validation.builtin.builtin_rules`) and reads plug-ins from the
  ``ganhead.rules`` entry-point group when first asked.
- `validate_paths` → `Report`; `pipeline.validation.report` writes it as JSON or JUnit XML.

Importing this package is cheap: usd-core is only loaded when rules are listed or run.
"""

from __future__ import annotations

from pipeline.validation.issue import Issue, Severity
from pipeline.validation.registry import ENTRY_POINT_GROUP, AppliesTo, Rule, RuleRegistry, RuleRegistryError, rule
from pipeline.validation.runner import AssetReport, Report, RuleResult, validate_paths

__all__ = [
    "ENTRY_POINT_GROUP",
    "AppliesTo",
    "AssetReport",
    "Issue",
    "Report",
    "Rule",
    "RuleRegistry",
    "RuleRegistryError",
    "RuleResult",
    "Severity",
    "rule",
    "validate_paths",
]
