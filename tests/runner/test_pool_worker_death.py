"""A local pool worker killed mid-avatar (SIGKILL, as the OOM killer does): the avatar is tried
once more in a new pool, the lost try is recorded in the manifest, and the batch completes."""

from __future__ import annotations

import json
import os
import signal
from collections.abc import Mapping
from pathlib import Path

import jsonschema

from pipeline.runner import LocalExecutor, run_batch
from pipeline.runner.cache import file_sha256
from pipeline.runner.manifest import manifest_schema
from pipeline.runner.stage import Artifact, Stage, StageContext, StageSettings

from .conftest import tiny_config
from .test_failures import registry_with

VICTIM = "avatar_00001"


class DieOnceSettings(StageSettings):
    """The folder that remembers which avatars already died once."""

    marker: str = ""


class DieOnceStage(Stage):
    """Test-only: the first time it runs for `VICTIM`, its worker process is SIGKILLed."""

    name = "die_once"
    version = 1
    Settings = DieOnceSettings
    inputs = ("asset",)
    outputs = ("survived",)

    def run(self, inputs: Mapping[str, Artifact], settings: DieOnceSettings, ctx: StageContext) -> dict[str, dict]:
        mark = Path(settings.marker) / ctx.avatar.id
        if ctx.avatar.id == VICTIM and not mark.exists():
            mark.write_text("died\n")
            os.kill(os.getpid(), signal.SIGKILL)
        (ctx.output_dir("survived") / "ok.txt").write_text("ok\n")
        return {"survived": {}}


def test_an_avatar_whose_pool_worker_is_killed_is_tried_again(tmp_path):
    marker = tmp_path / "marks"
    marker.mkdir()
    config = tiny_config(
        stages={"extra": ["die_once"], "settings": {"die_once": {"marker": str(marker)}}}, executor={"workers": 2}
    )
    out = tmp_path / "out"
    result = run_batch(config, out, registry=registry_with(DieOnceStage), executor=LocalExecutor(2))
    assert not result.failed
    doc = json.loads((out / "manifest.json").read_text())
    jsonschema.Draft202012Validator(manifest_schema()).validate(doc)
    by_id = {a["id"]: a for a in doc["avatars"]}
    assert (marker / VICTIM).is_file()
    assert len(by_id[VICTIM]["attempts"]) == 1 and "worker process died" in by_id[VICTIM]["attempts"][0]
    for a in doc["avatars"]:
        for rel, digest in a["hashes"].items():
            assert file_sha256(out / rel) == digest
