"""A 2-node Ray cluster on this machine loses its worker node mid-run: the avatar that was on it
is retried on the other node, the retry is recorded in the manifest, and the batch completes.

The cluster is two raylets started like two ``ray start`` calls (`ray.cluster_utils.Cluster`);
the worker node is killed while a test-only stage holds its avatar there.
"""

from __future__ import annotations

import importlib.util
import json
import os
import threading
import time
from collections.abc import Mapping
from pathlib import Path

import jsonschema
import pytest

from pipeline.runner import run_batch
from pipeline.runner.cache import file_sha256
from pipeline.runner.manifest import manifest_schema
from pipeline.runner.stage import Artifact, Stage, StageContext, StageSettings
from pipeline.testing.tools import missing_tool

from .conftest import tiny_config
from .test_failures import registry_with

REPO = Path(__file__).resolve().parents[2]


class HoldSettings(StageSettings):
    """Where to hold: the node id, and the folder the held avatar announces itself in."""

    node: str = ""
    marker: str = ""


class HoldOnNodeStage(Stage):
    """Test-only: on node ``settings.node`` write a marker and wait (to be killed); elsewhere pass."""

    name = "hold"
    version = 1
    Settings = HoldSettings
    inputs = ("asset",)
    outputs = ("held",)

    def run(self, inputs: Mapping[str, Artifact], settings: HoldSettings, ctx: StageContext) -> dict[str, dict]:
        import ray

        if ray.is_initialized() and ray.get_runtime_context().get_node_id() == settings.node:
            (Path(settings.marker) / ctx.avatar.id).write_text("held\n")
            time.sleep(300)
        (ctx.output_dir("held") / "ok.txt").write_text("passed\n")
        return {"held": {}}


def test_an_avatar_whose_node_dies_is_retried_on_the_other_node(tmp_path, monkeypatch):
    if importlib.util.find_spec("ray") is None:
        missing_tool("ray is not installed (pip install -e '.[ray]')")
    import ray
    from ray.cluster_utils import Cluster

    from pipeline.runner.executors import RayExecutor

    paths = (str(REPO), str(REPO / "tests"), os.environ.get("PYTHONPATH"))  # the nodes import this test's stage
    monkeypatch.setenv("PYTHONPATH", os.pathsep.join(p for p in paths if p))
    cluster = Cluster(initialize_head=True, head_node_args={"num_cpus": 1, "include_dashboard": False})
    try:
        worker = cluster.add_node(num_cpus=1)
        marker = tmp_path / "held"
        marker.mkdir()
        config = tiny_config(
            stages={"extra": ["hold"], "settings": {"hold": {"node": worker.node_id, "marker": str(marker)}}},
            executor={"kind": "ray", "workers": 2},
        )
        out = tmp_path / "out"
        outcome: dict = {}

        def run() -> None:
            try:
                outcome["result"] = run_batch(
                    config, out, registry=registry_with(HoldOnNodeStage), executor=RayExecutor(2, cluster.address)
                )
            except BaseException as err:  # noqa: BLE001 - reported by the main thread
                outcome["error"] = err

        thread = threading.Thread(target=run)
        thread.start()
        deadline = time.monotonic() + 150
        while not any(marker.iterdir()) and thread.is_alive() and time.monotonic() < deadline:
            time.sleep(0.1)
        held = [p.name for p in marker.iterdir()]
        assert held, f"no avatar ran on the worker node ({outcome})"
        cluster.remove_node(worker)  # the worker node's raylet and its workers die
        thread.join(240)
        assert not thread.is_alive() and "error" not in outcome, outcome
    finally:
        ray.shutdown()
        cluster.shutdown()

    doc = json.loads((out / "manifest.json").read_text())
    jsonschema.Draft202012Validator(manifest_schema()).validate(doc)
    assert [a["status"] for a in doc["avatars"]] == ["ok", "ok"]
    by_id = {a["id"]: a for a in doc["avatars"]}
    (lost,) = held
    assert len(by_id[lost]["attempts"]) == 1 and "NodeDiedError" in by_id[lost]["attempts"][0]
    assert all(not a["attempts"] for i, a in by_id.items() if i != lost)
    for a in doc["avatars"]:
        for rel, digest in a["hashes"].items():
            assert file_sha256(out / rel) == digest


@pytest.mark.parametrize("name", ["NodeDiedError", "WorkerCrashedError"])
def test_lost_nodes_and_workers_are_retried_but_avatar_errors_are_not(name):
    from pipeline.runner.executors import lost

    assert lost(type(name, (Exception,), {})())
    assert not lost(RuntimeError("a stage raised"))
