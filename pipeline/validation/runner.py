"""Run the rules over files: `validate_paths(paths, ...) -> Report`.

For a USD file: open it (collecting Tf diagnostics), run the file rules once, then, for every
``LOD`` variant (selected in the session layer, in memory), run the stage rules, the prim rules
on every matching prim and OpenUSD's own validators. A scene of avatars (its defaultPrim of kind
``assembly``: a run's ``crowd.usda``) gets the file rules, `SCENE_RULES` and OpenUSD's
validators over the composed scene, with every payload loaded. Issues found in several variants are
reported once. For a ``.glb``: parse it and run the GLB rules. A rule that raises, or returns
something other than a list of issues, yields an error-severity ``<rule>.RuleCrashed`` issue.

Each asset is validated in a child process with a time and memory limit
(`pipeline.validation.isolation`), so a hostile file that hangs or crashes a library yields one
failed ``ganhead:Validator`` result and the other assets are still reported.
"""

from __future__ import annotations

import time
import traceback
from collections.abc import Callable, Iterable, Mapping, Sequence
from dataclasses import dataclass, field
from pathlib import Path

from pipeline.errors import UserError
from pipeline.validation.context import (
    LOD_VARIANT_SET,
    Diagnostic,
    GlbAsset,
    UsdAsset,
    ValidationOptions,
    capture_diagnostics,
)
from pipeline.validation.isolation import (
    VALIDATOR_DOC,
    VALIDATOR_RULE,
    ValidationLimits,
    limit_issue,
    run_isolated,
)
from pipeline.validation.issue import Issue, Severity
from pipeline.validation.registry import AppliesTo, Rule, RuleRegistry

USD_SUFFIXES = (".usd", ".usda", ".usdc", ".usdz")
GLB_SUFFIXES = (".glb",)
ASSET_SUFFIXES = USD_SUFFIXES + GLB_SUFFIXES
TF_RULE = "ganhead:NoTfDiagnostics"
# The rules that also apply to a scene of avatars (a defaultPrim of kind assembly, OUT/crowd.usda).
SCENE_RULES = frozenset(
    {"ganhead:StageOpens", "ganhead:ReferencedFiles", "ganhead:NoTfDiagnostics", "ganhead:StageMetadata"}
)
# Rules that capture (and either report or deliberately drop) their own Tf diagnostics.
_SELF_CAPTURING = frozenset({"ganhead:NoTfDiagnostics", "ganhead:ProbePoses"})


@dataclass
class RuleResult:
    """What one rule (or OpenUSD validator) found in one asset.

    Attributes:
        rule: the rule or validator name.
        doc: its one-sentence description.
        issues: every issue, deduplicated across LOD variants.
        skipped: why the rule did not run, or None.
        seconds: wall time spent in it, all variants together.
    """

    rule: str
    doc: str
    issues: list[Issue] = field(default_factory=list)
    skipped: str | None = None
    seconds: float = 0.0

    @property
    def failed(self) -> bool:
        """True when any issue is an error."""
        return any(i.severity is Severity.ERROR for i in self.issues)

    @property
    def status(self) -> str:
        """``failed``, ``skipped`` or ``passed``."""
        return "failed" if self.failed else "skipped" if self.skipped else "passed"

    def add(self, issues: Iterable[Issue]) -> None:
        """Append issues not already present (same identifier, site and message)."""
        seen = {(i.identifier, i.site, i.message) for i in self.issues}
        for issue in issues:
            key = (issue.identifier, issue.site, issue.message)
            if key not in seen:
                seen.add(key)
                self.issues.append(issue)


@dataclass
class AssetReport:
    """All rule results for one file.

    Attributes:
        path: the file as the user named it (or as found under a named directory).
        format: ``usd`` or ``glb``.
        results: one entry per rule that applies to the format, in registry order.
        seconds: wall time for the whole file.
    """

    path: str
    format: str
    results: list[RuleResult] = field(default_factory=list)
    seconds: float = 0.0

    @property
    def issues(self) -> list[Issue]:
        """Every issue of every rule."""
        return [i for r in self.results for i in r.issues]

    @property
    def passed(self) -> bool:
        """True when no rule found an error."""
        return not any(r.failed for r in self.results)


@dataclass
class Report:
    """The outcome of a validation run.

    Attributes:
        assets: one report per file, in the order they were found.
        suite: the keyword suite used, or None for every rule.
    """

    assets: list[AssetReport] = field(default_factory=list)
    suite: frozenset[str] | None = None

    @property
    def passed(self) -> bool:
        """True when every asset passed."""
        return all(a.passed for a in self.assets)

    @property
    def issues(self) -> list[Issue]:
        """Every issue of every asset."""
        return [i for a in self.assets for i in a.issues]


def find_assets(paths: Sequence[str | Path]) -> list[tuple[str, Path]]:
    """``(display, path)`` for every asset named, searching directories for USD and GLB files.

    Hidden directories (``.cache`` of a run) are not searched.

    Raises:
        UserError: a path does not exist, a file is not an asset type, or a directory holds none.
    """
    if not paths:
        raise UserError("validate: no PATH given; expected one or more asset files or directories")
    found: list[tuple[str, Path]] = []
    for given in paths:
        path = Path(given)
        if path.is_dir():
            hits = sorted(
                p
                for p in path.rglob("*")
                if p.is_file()
                and p.suffix.lower() in ASSET_SUFFIXES
                and not any(part.startswith(".") for part in p.relative_to(path).parts[:-1])
            )
            if not hits:
                raise UserError(f"{given}: no {'/'.join(ASSET_SUFFIXES)} files in this directory")
            found += [(str(p), p) for p in hits]
        elif path.exists() and not path.is_file():
            raise UserError(f"{given}: not a regular file (a FIFO, device or folder is never opened)")
        elif path.is_file():
            if path.suffix.lower() not in ASSET_SUFFIXES:
                raise UserError(f"{given}: not an asset file; expected one of {', '.join(ASSET_SUFFIXES)}")
            found.append((str(given), path))
        else:
            raise UserError(f"{given}: no such file or directory")
    return found


def known_keywords(registry: RuleRegistry) -> frozenset[str]:
    """Every keyword a suite may name: the rules' and OpenUSD validators'."""
    from pipeline.validation.usd_validators import pxr_validators

    pxr = frozenset().union(*(v.keywords for v in pxr_validators(True)))
    return registry.keywords() | pxr


def parse_suite(text: str | Iterable[str] | None, registry: RuleRegistry) -> frozenset[str] | None:
    """A suite (set of keywords) from ``"usd,skel"`` or an iterable; None means every rule.

    Raises:
        UserError: a keyword no rule carries.
    """
    if text is None:
        return None
    words = text.split(",") if isinstance(text, str) else list(text)
    suite = frozenset(w.strip().lower() for w in words if w.strip())
    if not suite:
        raise UserError("--suite: empty; expected comma-separated keywords such as usd,skel,ci")
    unknown = sorted(suite - known_keywords(registry))
    if unknown:
        known = ", ".join(sorted(registry.keywords() | {"usdchecker"}))
        raise UserError(f"--suite: unknown keyword(s) {', '.join(unknown)}; known: {known}")
    return suite


def _crash_issue(rule: str, site: tuple[str, str], err: BaseException) -> Issue:
    frame = traceback.extract_tb(err.__traceback__)[-1] if err.__traceback__ else None
    where = f" at {Path(frame.filename).name}:{frame.lineno}" if frame else ""
    return Issue(f"{rule}.RuleCrashed", Severity.ERROR, site, f"rule raised {type(err).__name__}: {err}{where}")


class _Runner:
    """Runs one file's rules, accumulating per-rule results."""

    def __init__(self, display: str, rules: list[Rule]) -> None:
        self.display = display
        self.results: dict[str, RuleResult] = {r.name: RuleResult(r.name, r.doc) for r in rules}
        self.stray: list[Issue] = []

    def call(self, rule: Rule, site: tuple[str, str], fn: Callable[[], object]) -> None:
        result = self.results[rule.name]
        diags: list[Diagnostic] = []
        start = time.perf_counter()
        try:
            with capture_diagnostics(diags):
                out = fn()
            if not isinstance(out, list) or not all(isinstance(i, Issue) for i in out):
                out = [
                    Issue(
                        f"{rule.name}.RuleCrashed",
                        Severity.ERROR,
                        site,
                        f"rule returned {type(out).__name__}, expected list[Issue]",
                    )
                ]
        except MemoryError:
            raise  # the whole asset is over its memory limit: ganhead:Validator.ResourceLimit
        except Exception as err:  # noqa: BLE001 - any crash must read as a failure, not a pass
            out = [_crash_issue(rule.name, site, err)]
        result.seconds += time.perf_counter() - start
        result.add(out)
        if rule.name not in _SELF_CAPTURING:
            self.stray += [
                Issue(
                    f"{TF_RULE}.Tf{d.kind.capitalize()}",
                    Severity.ERROR,
                    site,
                    f"Tf {d.kind} while running {rule.name}: {d.message}",
                )
                for d in diags
                if d.kind != "status"
            ]

    def skip(self, rules: Iterable[Rule], why: str) -> None:
        for r in rules:
            self.results[r.name].skipped = why

    def finish(self) -> list[RuleResult]:
        if self.stray:
            if TF_RULE in self.results:
                self.results[TF_RULE].add(self.stray)
                self.results[TF_RULE].skipped = None
        return list(self.results.values())  # registry order (the dict was built from it)


def _open_stage(asset: UsdAsset) -> None:
    from pxr import Tf, Usd

    diags: list[Diagnostic] = []
    with capture_diagnostics(diags):
        try:
            stage = Usd.Stage.Open(str(asset.path), Usd.Stage.LoadAll)
        except Tf.ErrorException as err:
            stage = None
            lines = [ln.strip() for ln in str(err).splitlines() if ln.strip()]
            detail = lines[-1] if lines else "unknown error"
            asset.open_error = detail.split(" : ", 1)[-1].strip("'")
    if stage is None and asset.open_error is None:
        asset.open_error = "usd-core returned no stage"
    asset.stage = stage
    asset.diagnostics = [d for d in diags if asset.open_error is None or d.kind != "error"]


def _prims_by_rule(asset: UsdAsset, rules: list[Rule]) -> list[tuple[Rule, list]]:
    from pxr import Usd

    types = {t: Usd.SchemaRegistry.GetTypeFromName(t) for r in rules for t in r.prim_types}
    prims = list(asset.stage.Traverse(Usd.TraverseInstanceProxies()))
    return [(r, [p for p in prims if any(p.IsA(types[t]) for t in r.prim_types)]) for r in rules]


def _validate_usd(
    display: str,
    path: Path,
    rules: list[Rule],
    options: ValidationOptions,
    suite: frozenset[str] | None,
    pxr_checks: bool,
) -> AssetReport:
    from pxr import Usd

    from pipeline.validation.usd_validators import pxr_validators

    package = path.suffix.lower() == ".usdz"
    file_rules = [r for r in rules if r.applies_to is AppliesTo.USD_FILE]
    stage_rules = [r for r in rules if r.applies_to is AppliesTo.USD_STAGE]
    prim_rules = [r for r in rules if r.applies_to is AppliesTo.USD_PRIM]
    validators = [v for v in pxr_validators(package) if v.in_suite(suite)] if pxr_checks else []
    runner = _Runner(display, [r for r in rules if r.applies_to is not AppliesTo.GLB_FILE])
    pxr_results = {v.name: RuleResult(v.name, v.doc) for v in validators}

    from pipeline.validation.references import MAX_COMPOSED_PRIMS, RefProblem, composed_prims, scan_references

    asset = UsdAsset(path=path, display=display, options=options)
    asset.references = scan_references(path, options.search_paths)
    if not asset.references and composed_prims(path) > MAX_COMPOSED_PRIMS:
        why = f"its references expand to more than {MAX_COMPOSED_PRIMS} prims (nested references); not composed"
        asset.references.append(RefProblem(str(path), "", "", "composition", "ReferenceExplosion", why))
    if any(p.kind == "composition" for p in asset.references):
        asset.open_error = "not opened: its references were refused (see ganhead:ReferencedFiles)"
    else:
        _open_stage(asset)
    root = asset.root()
    scene = root is not None and Usd.ModelAPI(root).GetKind() == "assembly"
    if scene:
        # A scene of avatars (``OUT/crowd.usda``): the avatar rules ran on each avatar's own file;
        # the scene must compose cleanly and pass OpenUSD's validators as composed.
        avatar_rules = [r for r in file_rules + stage_rules + prim_rules if r.name not in SCENE_RULES]
        runner.skip(avatar_rules, "an assembly: avatar rules check avatar files")
        file_rules = [r for r in file_rules if r.name in SCENE_RULES]
    for r in file_rules:
        runner.call(r, (display, ""), lambda r=r: r(asset))
    if asset.stage is None:
        runner.skip(stage_rules + prim_rules, "the stage did not open")
        for res in pxr_results.values():
            res.skipped = "the stage did not open"
        return AssetReport(display, "usd", runner.finish() + list(pxr_results.values()))

    open_diags = list(asset.diagnostics)
    if scene:
        for r in stage_rules:
            if r.name in SCENE_RULES:
                runner.call(r, asset.site(root), lambda r=r: r(asset))
        if validators:
            _run_pxr(asset, package, pxr_results)
        return AssetReport(display, "usd", runner.finish() + list(pxr_results.values()))
    vset = None
    variants: list[str | None] = [None]
    if root is not None and root.GetVariantSets().HasVariantSet(LOD_VARIANT_SET):
        vset = root.GetVariantSets().GetVariantSet(LOD_VARIANT_SET)
        variants = sorted(vset.GetVariantNames(), key=lambda n: (len(n), n)) or [None]
    session = asset.stage.GetSessionLayer()
    switched = False
    try:
        for variant in variants:
            switch: list[Diagnostic] = []
            if variant is not None:
                switched = True
                with capture_diagnostics(switch), Usd.EditContext(asset.stage, session):
                    vset.SetVariantSelection(variant)
            asset.variant = variant
            asset.diagnostics = open_diags + switch
            for r in stage_rules:
                runner.call(r, asset.site(root), lambda r=r: r(asset))
            for r, prims in _prims_by_rule(asset, prim_rules):
                for prim in prims:
                    runner.call(r, asset.site(prim), lambda r=r, prim=prim: r(asset, prim))
            if validators:
                _run_pxr(asset, package, pxr_results)
    finally:
        if switched:
            with Usd.EditContext(asset.stage, session):
                vset.ClearVariantSelection()
        asset.variant = None
    return AssetReport(display, "usd", runner.finish() + list(pxr_results.values()))


def _run_pxr(asset: UsdAsset, package: bool, results: dict[str, RuleResult]) -> None:
    # Tf diagnostics raised inside the validators are captured and dropped: the validators report
    # what they trip over themselves (an unresolvable texture, for example).
    from pipeline.validation.usd_validators import run_pxr_validators

    diags: list[Diagnostic] = []
    start = time.perf_counter()
    try:
        with capture_diagnostics(diags):
            found = run_pxr_validators(asset, package)
    except Exception as err:  # noqa: BLE001 - report, never pass silently
        name = next(iter(results))
        results[name].add([_crash_issue("usdValidation:Context", asset.site(None), err)])
        return
    elapsed = time.perf_counter() - start
    for name, issues in found.items():
        if name in results:
            results[name].add(issues)
            results[name].seconds += elapsed / max(len(results), 1)


def _validate_glb(display: str, path: Path, rules: list[Rule]) -> AssetReport:
    from pipeline.validation.glb import GlbError, read_glb

    glb_rules = [r for r in rules if r.applies_to is AppliesTo.GLB_FILE]
    asset = GlbAsset(path=path, display=display)
    try:
        asset.glb = read_glb(path)
    except GlbError as err:
        asset.parse_error = (err.error, err.message)
    except RecursionError:
        asset.parse_error = ("BadJson", "the JSON chunk is nested too deeply")
    runner = _Runner(display, glb_rules)
    for r in glb_rules:
        runner.call(r, (display, ""), lambda r=r: r(asset))
    if asset.glb is None:
        runner.skip([r for r in glb_rules if not runner.results[r.name].issues], "the GLB did not parse")
    return AssetReport(display, "glb", runner.finish())


def validate_paths(
    paths: Sequence[str | Path],
    *,
    suite: str | Iterable[str] | None = None,
    budgets: Mapping[str, int] | None = None,
    registry: RuleRegistry | None = None,
    pxr_checks: bool = True,
    limits: ValidationLimits | None = ValidationLimits(),
    search_paths: Sequence[str | Path] = (),
) -> Report:
    """Validate every asset under ``paths``.

    Args:
        paths: files (.usd/.usda/.usdc/.usdz/.glb) and directories to search for them.
        suite: keywords (``"usd,skel"`` or an iterable); a rule runs when it carries one of them.
            None runs every rule.
        budgets: LOD name → triangle budget, overriding the assets' ``ganhead:lodFaceBudgets``.
        registry: the rules to use (default: built-ins plus ``ganhead.rules`` entry points).
        pxr_checks: also run OpenUSD's validators (the usdchecker equivalent).
        limits: time and memory for each asset, validated in its own child process; None
            validates in this process (for files this process wrote itself).
        search_paths: folders besides each asset's own that its references may point into.

    Returns:
        The `Report`; ``report.passed`` is False when any rule found an error.

    Raises:
        UserError: a path does not exist or is not an asset, or the suite names an unknown keyword.
    """
    registry = registry if registry is not None else RuleRegistry()
    chosen_suite = parse_suite(suite, registry)
    assets = find_assets(paths)
    rules = registry.rules(chosen_suite)
    options = ValidationOptions(budgets=dict(budgets or {}), search_paths=tuple(Path(p) for p in search_paths))
    report = Report(suite=chosen_suite)
    for display, path in assets:
        start = time.perf_counter()
        fmt = "glb" if path.suffix.lower() in GLB_SUFFIXES else "usd"

        def work(display: str = display, path: Path = path, fmt: str = fmt) -> AssetReport:
            if fmt == "glb":
                return _validate_glb(display, path, rules)
            return _validate_usd(display, path, rules, options, chosen_suite, pxr_checks)

        if limits is None:
            try:
                outcome: tuple[str, object] = ("ok", work())
            except MemoryError:
                outcome = ("ResourceLimit", "ran out of memory")
            except RecursionError:
                outcome = ("ValidatorCrashed", "the validator failed: recursion too deep")
        else:
            outcome = run_isolated(work, limits)
        if outcome[0] == "ok":
            asset_report = outcome[1]
            assert isinstance(asset_report, AssetReport)
        else:
            issue = limit_issue(outcome[0], display, str(outcome[1]))
            asset_report = AssetReport(display, fmt, [RuleResult(VALIDATOR_RULE, VALIDATOR_DOC, [issue])])
        asset_report.seconds = time.perf_counter() - start
        report.assets.append(asset_report)
    return report
