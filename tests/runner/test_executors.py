"""Executors agree: the local process pool and Ray give the same content hashes as one in-process worker."""

from __future__ import annotations

import importlib.util
import json
from pathlib import Path

import jsonschema
import pytest

from pipeline.errors import UserError
from pipeline.runner import LocalExecutor, run_batch
from pipeline.runner.manifest import manifest_schema
from pipeline.testing.tools import missing_tool

from .conftest import tiny_config


def hashes(manifest: dict) -> dict[str, tuple]:
    return {a["id"]: (a["content_hash"], a["hashes"], a["artifacts"]["files"]["hash"]) for a in manifest["avatars"]}


def local_manifest(finished_run: Path) -> dict:
    return json.loads((finished_run / "manifest.json").read_text())


def test_manifest_validates_against_its_schema(finished_run: Path):
    schema = manifest_schema()
    jsonschema.Draft202012Validator.check_schema(schema)
    jsonschema.Draft202012Validator(schema).validate(local_manifest(finished_run))


def test_process_pool_gives_the_same_hashes(finished_run: Path, tmp_path: Path):
    result = run_batch(tiny_config(), tmp_path / "out", executor=LocalExecutor(2))
    assert not result.failed and result.manifest["executor"]["workers"] == 2
    assert hashes(result.manifest) == hashes(local_manifest(finished_run))


def _ray_or_fail():
    if importlib.util.find_spec("ray") is None:
        missing_tool("ray is not installed (pip install -e '.[ray]')")


def test_ray_gives_the_same_hashes_as_local(finished_run: Path, tmp_path: Path):
    _ray_or_fail()
    from pipeline.runner import RayExecutor

    result = run_batch(tiny_config(executor={"kind": "ray", "workers": 2}), tmp_path / "out", executor=RayExecutor(2))
    assert not result.failed and result.manifest["executor"] == {"kind": "ray", "workers": 2}
    assert hashes(result.manifest) == hashes(local_manifest(finished_run))
    jsonschema.Draft202012Validator(manifest_schema()).validate(result.manifest)


def test_ray_missing_is_one_line(monkeypatch):
    import builtins

    from pipeline.runner.executors import make_executor

    real_import = builtins.__import__

    def no_ray(name, *args, **kwargs):
        if name == "ray" or name.startswith("ray."):
            raise ImportError("No module named 'ray'")
        return real_import(name, *args, **kwargs)

    monkeypatch.setattr(builtins, "__import__", no_ray)
    with pytest.raises(UserError) as err:
        make_executor("ray", 2)
    assert "ganhead-pipeline[ray]" in err.value.message and "\n" not in err.value.message
