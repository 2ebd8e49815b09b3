"""Shared fixtures: one clean export of the toy asset (USD crate with animation, usdz, GLB)."""

from __future__ import annotations

import shutil
from pathlib import Path

import pytest


@pytest.fixture(scope="session")
def clean_exports(tmp_path_factory: pytest.TempPathFactory) -> dict[str, Path]:
    """The toy asset exported by the real exporters: ``usdc`` (split weights, demo animation),
    ``usda`` (signed weights, no animation), ``usdz``, ``glb`` and ``glb_anim`` (split, animated),
    each in its own folder."""
    from exporters.gltf import export_glb
    from exporters.usd import export_usd
    from pipeline.animation.demo import demo_sequence
    from pipeline.testing.toy_asset import toy_asset

    root = tmp_path_factory.mktemp("clean")
    asset = toy_asset(root / "src", lod_subdivisions=(2, 1))
    sequence = demo_sequence(asset.rig_maps, fps=10, seconds=1.0)
    out = {
        "usdc": export_usd(asset, root / "usdc" / "toy.usdc", animation=sequence),
        "usda": export_usd(asset, root / "usda" / "toy.usda", blendshape_weights="signed"),
        "usdz": export_usd(asset, root / "usdz" / "toy.usdz"),
        "glb": export_glb(asset, root / "glb" / "toy.glb"),
        "glb_anim": export_glb(asset, root / "glb_anim" / "toy.glb", animation=sequence),
    }
    shutil.rmtree(root / "src")
    return out


@pytest.fixture
def copy_export(clean_exports: dict[str, Path], tmp_path: Path):
    """``copy_export(kind)`` → a private copy of that clean export (with its textures) to break."""

    def copy(kind: str) -> Path:
        src = clean_exports[kind]
        dest = tmp_path / kind
        shutil.copytree(src.parent, dest)
        return dest / src.name

    return copy


@pytest.fixture(scope="session")
def cli_main():
    """``pipeline.cli.main`` with the ``validate`` command available.

    ``pipeline/cli/__init__.py`` registers ``pipeline.cli.validate`` (``app.add_typer(validate.app)``);
    until it does, this fixture adds it, so the tests exercise the real entry point either way.
    """
    from pipeline import cli
    from pipeline.cli import validate

    def commands(app) -> set[str]:
        names = {c.name for c in app.registered_commands}
        for group in app.registered_groups:
            if group.name is None:
                names |= commands(group.typer_instance)
        return names

    if "validate" not in commands(cli.app):
        cli.app.add_typer(validate.app)
    return cli.main
