"""The registry and runner contract: rules are objects in an object registry, plug-ins come from the
``ganhead.rules`` entry-point group only when rules are needed, a crashing rule fails loudly, and
the validator never pulls in torch."""

from __future__ import annotations

import subprocess
import sys
import textwrap
from importlib import metadata
from pathlib import Path

import pytest

from pipeline.validation import AppliesTo, Issue, RuleRegistry, RuleRegistryError, Severity, rule, validate_paths
from pipeline.validation import registry as registry_module


def _stage_rule(name: str, body):
    @rule(name=name, doc="A test rule.", keywords={"usd", "test"}, applies_to=AppliesTo.USD_STAGE)
    def check(asset):
        return body(asset)

    return check


def test_a_registry_without_builtins_holds_only_what_it_is_given() -> None:
    a = _stage_rule("test:First", lambda asset: [])
    b = _stage_rule("test:Second", lambda asset: [])
    registry = RuleRegistry(builtins=False, entry_points=False, rules=[a, b])
    assert registry.names() == ["test:First", "test:Second"]
    assert registry.keywords() == {"usd", "test"}


def test_duplicate_names_are_an_error() -> None:
    a = _stage_rule("test:Same", lambda asset: [])
    with pytest.raises(RuleRegistryError, match="test:Same is registered twice"):
        RuleRegistry(builtins=False, entry_points=False, rules=[a, a])


@pytest.mark.parametrize(
    ("kwargs", "message"),
    [
        ({"name": "NoNamespace"}, "namespace:PascalCase"),
        ({"keywords": set()}, "non-empty"),
        ({"keywords": {"USD"}}, "lower-case"),
        ({"doc": "  "}, "doc"),
        ({"applies_to": AppliesTo.USD_PRIM}, "prim_types"),
    ],
)
def test_bad_rule_metadata_is_rejected(kwargs, message: str) -> None:
    meta = {"name": "test:Ok", "doc": "A rule.", "keywords": {"usd"}, "applies_to": AppliesTo.USD_STAGE} | kwargs
    with pytest.raises(RuleRegistryError, match=message):
        rule(**meta)


@pytest.fixture
def plugin(tmp_path: Path, monkeypatch: pytest.MonkeyPatch):
    """Install fake ``ganhead.rules`` entry points pointing at a module written to ``tmp_path``."""
    module = tmp_path / "fake_ganhead_plugin.py"
    module.write_text(
        textwrap.dedent(
            """
            from pipeline.validation import AppliesTo, rule

            @rule(name="acme:AlwaysFine", doc="Never complains.", keywords={"usd", "acme"},
                  applies_to=AppliesTo.USD_STAGE)
            def check_fine(asset):
                return []

            @rule(name="ganhead:StageOpens", doc="Clashes with a built-in.", keywords={"usd"},
                  applies_to=AppliesTo.USD_FILE)
            def check_clash(asset):
                return []

            not_a_rule = 42
            """
        )
    )
    monkeypatch.syspath_prepend(str(tmp_path))
    calls: list[str] = []

    def install(*targets: str) -> list[str]:
        eps = [
            metadata.EntryPoint(name=f"ep{i}", value=f"fake_ganhead_plugin:{t}", group="ganhead.rules")
            for i, t in enumerate(targets)
        ]

        def fake_entry_points(group: str):
            calls.append(group)
            return eps if group == "ganhead.rules" else []

        monkeypatch.setattr(registry_module.metadata, "entry_points", fake_entry_points)
        return calls

    return install


def test_entry_point_rules_load_lazily(plugin) -> None:
    calls = plugin("check_fine")
    registry = RuleRegistry()
    assert calls == []  # constructing the registry reads nothing
    assert "acme:AlwaysFine" in registry.names()
    assert calls == ["ganhead.rules"]
    assert registry.get("acme:AlwaysFine").source == "entry point ep0"


def test_an_entry_point_that_is_not_a_rule_is_an_error(plugin) -> None:
    plugin("not_a_rule")
    with pytest.raises(RuleRegistryError, match=r"entry point ep0 \(fake_ganhead_plugin:not_a_rule\).*got int"):
        RuleRegistry().names()


def test_an_entry_point_clashing_with_a_builtin_is_an_error(plugin) -> None:
    plugin("check_clash")
    with pytest.raises(RuleRegistryError, match="ganhead:StageOpens is registered twice"):
        RuleRegistry().names()


def test_a_crashing_rule_fails_with_rule_crashed(clean_exports: dict[str, Path]) -> None:
    def boom(asset):
        raise ValueError("kaboom")

    registry = RuleRegistry(
        builtins=False,
        entry_points=False,
        rules=[_stage_rule("test:Crashes", boom), _stage_rule("test:ReturnsNone", lambda asset: None)],
    )
    report = validate_paths([clean_exports["usdc"]], registry=registry, pxr_checks=False)
    assert not report.passed
    issues = {i.identifier: i for i in report.issues}
    assert set(issues) == {"test:Crashes.RuleCrashed", "test:ReturnsNone.RuleCrashed"}
    assert all(i.severity is Severity.ERROR for i in issues.values())
    assert "ValueError: kaboom" in issues["test:Crashes.RuleCrashed"].message
    assert "returned NoneType" in issues["test:ReturnsNone.RuleCrashed"].message
    assert issues["test:Crashes.RuleCrashed"].site == (str(clean_exports["usdc"]), "/toy")


def test_a_rule_sees_every_lod_variant(clean_exports: dict[str, Path]) -> None:
    seen: list[str | None] = []

    def record(asset) -> list[Issue]:
        seen.append(asset.variant)
        return []

    registry = RuleRegistry(builtins=False, entry_points=False, rules=[_stage_rule("test:Record", record)])
    validate_paths([clean_exports["usdc"]], registry=registry, pxr_checks=False, limits=None)  # seen: this process
    assert seen == ["lod0", "lod1"]


def test_tf_warnings_raised_by_any_rule_fail_the_asset(clean_exports: dict[str, Path]) -> None:
    from pxr import Tf

    from pipeline.validation.rules_usd import check_no_tf_diagnostics

    def warns(asset) -> list[Issue]:
        Tf.Warn("something odd in the stage")
        return []

    registry = RuleRegistry(
        builtins=False, entry_points=False, rules=[check_no_tf_diagnostics, _stage_rule("test:Warns", warns)]
    )
    report = validate_paths([clean_exports["usdc"]], registry=registry, pxr_checks=False)
    assert [(i.identifier, i.severity) for i in report.issues] == [
        ("ganhead:NoTfDiagnostics.TfWarning", Severity.ERROR)
    ]
    assert "while running test:Warns: something odd in the stage" in report.issues[0].message


def test_the_validator_never_imports_torch(clean_exports: dict[str, Path]) -> None:
    code = textwrap.dedent(
        f"""
        import sys
        import pipeline.validation
        assert "torch" not in sys.modules and "pxr" not in sys.modules, "import must stay light"
        from pipeline.validation import validate_paths
        report = validate_paths([{str(clean_exports["usdc"])!r}, {str(clean_exports["glb"])!r}])
        assert report.passed
        import pipeline.cli.validate
        print("torch" in sys.modules)
        """
    )
    root = Path(__file__).resolve().parents[2]
    out = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True, cwd=root, check=True)
    assert out.stdout.strip() == "False"
