"""One failing avatar is isolated: recorded in the manifest with its error, the others complete, exit 1."""

from __future__ import annotations

import json
import shutil
from collections.abc import Mapping
from pathlib import Path

import jsonschema
import pytest

from pipeline.runner import StageRegistry, run_batch
from pipeline.runner.manifest import manifest_schema
from pipeline.runner.stage import Artifact, Stage, StageContext, StageFailed, StageSettings
from pipeline.stages import BUILTIN_STAGES
from pipeline.stages.export import ExportStage

from .conftest import tiny_config, write_config

BAD = "avatar_00001"


class ExplodeStage(Stage):
    """Test-only: raise for one avatar."""

    name = "explode"
    version = 1
    Settings = StageSettings
    inputs = ("asset",)
    outputs = ("boom",)

    def run(self, inputs: Mapping[str, Artifact], settings: StageSettings, ctx: StageContext) -> dict[str, dict]:
        if ctx.avatar.id == BAD:
            raise RuntimeError("exploded on purpose")
        (ctx.output_dir("boom") / "ok.txt").write_text("fine\n")
        return {"boom": {}}


class RefuseStage(Stage):
    """Test-only: refuse one avatar with a deterministic verdict (cached like a result)."""

    name = "refuse"
    version = 1
    Settings = StageSettings
    inputs = ("asset",)
    outputs = ("verdict",)
    calls = 0

    def run(self, inputs: Mapping[str, Artifact], settings: StageSettings, ctx: StageContext) -> dict[str, dict]:
        RefuseStage.calls += 1
        if ctx.avatar.id == BAD:
            raise StageFailed("refused on purpose", issues=["test:Refuse.OnPurpose"])
        return {"verdict": {"ok": True}}


class BreakTextureExport(ExportStage):
    """Test-only: the real export, then the lod0 albedo of one avatar is deleted (validation must catch it)."""

    def run(self, inputs, settings, ctx):
        out = super().run(inputs, settings, ctx)
        if ctx.avatar.id == BAD:
            (ctx.output_dir("files") / "textures" / f"{ctx.avatar.id}_lod0_albedo.jpg").unlink()
        return out


def registry_with(*extra: type[Stage], replace: Mapping[str, type[Stage]] | None = None) -> StageRegistry:
    registry = StageRegistry(builtins=False, entry_points=False)
    for name, cls in BUILTIN_STAGES.items():
        registry.register((replace or {}).get(name, cls), "test")
    for cls in extra:
        registry.register(cls, "test")
    return registry


def _copy(finished_run: Path, tmp_path: Path) -> Path:
    out = tmp_path / "out"
    shutil.copytree(finished_run, out)
    return out


def _validate_schema(out: Path) -> dict:
    doc = json.loads((out / "manifest.json").read_text())
    jsonschema.Draft202012Validator(manifest_schema()).validate(doc)
    return doc


def test_a_crashing_stage_fails_only_its_avatar(finished_run: Path, tmp_path: Path):
    out = _copy(finished_run, tmp_path)
    result = run_batch(tiny_config(stages={"extra": ["explode"]}), out, registry=registry_with(ExplodeStage))
    assert result.failed == [BAD]
    good, bad = result.avatars
    assert good["status"] == "ok" and (out / good["id"] / f"{good['id']}.usdc").is_file()
    assert bad["status"] == "failed" and bad["failed_stage"] == "explode"
    assert bad["error"].startswith("stage explode: RuntimeError: exploded on purpose (at test_failures.py:")
    assert "preview" in bad["stages"] and "explode" in bad["stages"]
    assert not (out / BAD).exists()  # nothing half-done is delivered
    _validate_schema(out)


def test_a_crashing_avatar_makes_the_cli_exit_1(finished_run: Path, tmp_path: Path, cli_main, monkeypatch, capsys):
    import pipeline.cli.run as run_cli

    out = _copy(finished_run, tmp_path)
    config = write_config(tmp_path / "tiny.yaml", stages={"extra": ["explode"]})
    monkeypatch.setattr(run_cli, "make_registry", lambda: registry_with(ExplodeStage))
    assert cli_main(["run", str(config), "--out", str(out)]) == 1
    err = capsys.readouterr().err
    assert f"failed {BAD}: stage explode: RuntimeError" in err
    assert err.strip().splitlines()[-1] == f"error: 1 of 2 avatars failed (see {out / 'manifest.json'})"


def test_a_refusal_is_cached_and_recorded(finished_run: Path, tmp_path: Path):
    out = _copy(finished_run, tmp_path)
    config = tiny_config(stages={"extra": ["refuse"]})
    RefuseStage.calls = 0
    first = run_batch(config, out, registry=registry_with(RefuseStage))
    assert first.failed == [BAD] and RefuseStage.calls == 2
    again = run_batch(config, out, registry=registry_with(RefuseStage))
    assert again.failed == [BAD] and RefuseStage.calls == 2 and again.stage_runs == 0  # the verdict came from cache
    bad = again.avatars[1]
    assert bad["error"] == "stage refuse: refused on purpose" and bad["validation"]["issues"] == [
        "test:Refuse.OnPurpose"
    ]
    assert bad["stages"]["refuse"]["cached"]
    _validate_schema(out)


def test_a_failed_validation_stops_the_avatar_and_records_issue_ids(tmp_path: Path):
    out = tmp_path / "out"
    result = run_batch(tiny_config(), out, registry=registry_with(replace={"export": BreakTextureExport}))
    assert result.failed == [BAD]
    bad = result.avatars[1]
    assert bad["failed_stage"] == "validate" and bad["validation"]["passed"] is False
    assert bad["validation"]["issues"] and all("." in i for i in bad["validation"]["issues"])
    assert "ganhead:TexturesResolve.MissingTexture" in bad["validation"]["issues"]
    assert bad["error"].startswith("stage validate: validation failed: ")
    assert "preview" not in bad["stages"]  # nothing downstream of a failed validation ran
    assert bad["files"] == {} and not (out / BAD).exists()
    assert (out / bad["failed_entry"] / "report" / "validation.json").is_file()  # kept for inspection
    assert result.avatars[0]["status"] == "ok" and result.avatars[0]["validation"]["passed"] is True
    sheet = _validate_schema(out)["contact_sheet"]
    assert sheet["avatars"] == 1


@pytest.mark.parametrize("bad_settings", [{"explode": {"colour": 1}}, {"nope": {}}])
def test_bad_plugin_settings_are_one_line(bad_settings, tmp_path: Path):
    from pipeline.errors import UserError

    config = tiny_config(stages={"extra": ["explode"], "settings": bad_settings})
    with pytest.raises(UserError) as err:
        run_batch(config, tmp_path / "out", registry=registry_with(ExplodeStage), source="job.yaml")
    assert err.value.message.startswith(f"job.yaml: stages.settings.{next(iter(bad_settings))}")
    assert "\n" not in err.value.message


def test_stages_settings_reach_the_fields_of_built_in_stages():
    """stages.settings.<built-in> still applies over its config section; a wrong key is one line."""
    from pipeline.errors import UserError
    from pipeline.runner import StageRegistry, plan

    registry = StageRegistry(entry_points=False)
    config = tiny_config(
        source={"mode": "sample"},
        stages={"settings": {"extract": {"margin": 1.3, "dilation": 2}, "bake": {"sample_at": "texels"}}},
    )
    _, settings = plan(config, registry, "job.yaml")
    assert settings["extract"].margin == 1.3 and settings["extract"].dilation == 2
    assert settings["extract"].resolution == config.extract.resolution  # the config section still applies
    assert settings["bake"].sample_at == "texels"
    for bad, key in (({"extract": {"margin": 0.5}}, "margin"), ({"extract": {"bogus": 1}}, "bogus")):
        with pytest.raises(UserError) as err:
            plan(tiny_config(source={"mode": "sample"}, stages={"settings": bad}), registry, "job.yaml")
        assert (
            err.value.message.startswith(f"job.yaml: stages.settings.extract.{key}") and "\n" not in err.value.message
        )
