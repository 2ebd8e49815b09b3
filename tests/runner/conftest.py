"""Shared fixtures: a tiny batch job, the ``ganhead`` entry point with ``run``, one finished run."""

from __future__ import annotations

import copy
import shutil
from pathlib import Path
from typing import Any

import pytest
import yaml

from pipeline.config import Config, config_from_dict

# small LODs, textures and thumbnails: about 2 s per avatar on one core
TINY: dict[str, Any] = {
    "batch": {"count": 2, "seed": 0},
    "source": {"mode": "head"},
    "lod": {"faces": [2000, 500]},
    "bake": {"texture_sizes": [128, 64]},
    "preview": {"size": 64},
    "executor": {"workers": 1},
}


def tiny_dict(**sections: dict[str, Any]) -> dict[str, Any]:
    """`TINY` with some sections' keys overridden, e.g. ``tiny_dict(batch={"count": 3})``."""
    data = copy.deepcopy(TINY)
    for name, values in sections.items():
        data[name] = {**data.get(name, {}), **values}
    return data


def tiny_config(**sections: dict[str, Any]) -> Config:
    """The tiny job as a validated `Config`."""
    return config_from_dict(tiny_dict(**sections), "tiny")


def write_config(path: Path, **sections: dict[str, Any]) -> Path:
    """The tiny job written as YAML to ``path``."""
    path.write_text(yaml.safe_dump(tiny_dict(**sections)), encoding="utf-8")
    return path


def register_commands(cli_module) -> None:
    """Add ``run`` and ``stages`` to ``pipeline.cli.app`` unless ``pipeline/cli/__init__.py`` already does."""
    from pipeline.cli import run, stages

    app = cli_module.app
    names = {c.name for c in app.registered_commands}
    for group in app.registered_groups:
        if group.name is None:
            names |= {c.name for c in group.typer_instance.registered_commands}
        else:
            names.add(group.name)
    if "run" not in names:
        app.add_typer(run.app)
    if "stages" not in names:
        app.add_typer(stages.app, name="stages")


@pytest.fixture(scope="session")
def cli_main():
    """``pipeline.cli.main`` with ``run`` and ``stages`` available (the real entry point either way)."""
    from pipeline import cli

    register_commands(cli)
    return cli.main


@pytest.fixture(scope="session")
def finished_run(tmp_path_factory: pytest.TempPathFactory, cli_main) -> Path:
    """A 2-avatar tiny run made through the CLI (read-only: copy it with `copy_run` to change it)."""
    root = tmp_path_factory.mktemp("run")
    config = write_config(root / "tiny.yaml")
    assert cli_main(["run", str(config), "--out", str(root / "out")]) == 0
    return root / "out"


@pytest.fixture
def copy_run(finished_run: Path, tmp_path: Path):
    """``copy_run()`` → a private copy of the finished run's OUT (with its cache) and a config path."""

    def make() -> tuple[Path, Path]:
        out = tmp_path / "out"
        shutil.copytree(finished_run, out)
        return out, write_config(tmp_path / "tiny.yaml")

    return make
