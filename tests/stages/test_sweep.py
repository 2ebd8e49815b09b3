"""Every registered stage (built-ins and entry points, none left out) runs on a tiny config and keeps its contract."""

from __future__ import annotations

import json
from pathlib import Path

import pytest

from pipeline.config import Config
from pipeline.runner import MODE_STAGES, StageRegistry, plan
from pipeline.runner.avatar import AvatarJob, avatar_artifact, run_avatar
from pipeline.runner.batch import avatar_specs, model_files
from pipeline.runner.cache import ArtifactCache
from pipeline.runner.stage import AVATAR, StageContext, check_stage_class

REGISTRY = StageRegistry()


def _upstream(graph, name: str) -> list[str]:
    """The stages ``name`` needs, transitively, in run order (not ``name`` itself)."""
    need: set[str] = set()
    todo = [name]
    by_name = {s.name: s for s in graph.stages}
    while todo:
        for artifact in by_name[todo.pop()].inputs:
            producer = graph.producers.get(artifact)
            if producer and producer not in need:
                need.add(producer)
                todo.append(producer)
    return [n for n in graph.names if n in need]


def _config_for(name: str, request: pytest.FixtureRequest) -> Config:
    """The tiny job whose graph holds ``name``: head mode, else sample, fit or codes; plug-ins join head mode."""
    for mode, fixture in (("head", "tiny"), ("sample", "tiny_sample"), ("fit", "tiny_fit"), ("codes", "tiny_codes")):
        if name in MODE_STAGES[mode]:
            return request.getfixturevalue(fixture)
    tiny = request.getfixturevalue("tiny")
    return tiny.model_copy(update={"stages": tiny.stages.model_copy(update={"extra": [name]})})


@pytest.mark.parametrize("name", REGISTRY.names())
def test_stage_runs_on_a_tiny_config(name: str, request: pytest.FixtureRequest, stage_out: Path, tmp_path: Path):
    cls = check_stage_class(REGISTRY.get(name), "sweep")
    config = _config_for(name, request)
    graph, settings = plan(config, REGISTRY, "tiny")
    assert name in graph.names
    upstream = _upstream(graph, name)
    model = model_files(config)
    spec = avatar_specs(config)[0]
    job = AvatarJob(spec, tuple(s for s in graph.stages if s.name in upstream), settings, stage_out, model)
    before = run_avatar(job)
    assert before["status"] == "ok", before["error"]

    cache = ArtifactCache(stage_out / ".cache")
    artifacts = {AVATAR: avatar_artifact(spec)}
    for stage in graph.stages:
        if stage.name in upstream:
            entry = cache.lookup(stage.name, before["stages"][stage.name]["key"])
            artifacts.update(entry.outputs)
    work = tmp_path / "work"
    work.mkdir()
    ctx = StageContext(spec, work, model.hash, model.resources())
    outputs = cls().run({i: artifacts[i] for i in cls.inputs}, settings[name], ctx)
    assert set(outputs) == set(cls.outputs)
    json.dumps(outputs, allow_nan=False)  # facts are plain JSON
    for out in cls.outputs:
        assert (work / out).is_dir()
        assert any(p.is_file() for p in (work / out).rglob("*")), f"{name}: output {out!r} is empty"
    for out in cls.publish:
        assert any(p.is_file() for p in (work / out).rglob("*")), f"{name}: published output {out!r} is empty"
