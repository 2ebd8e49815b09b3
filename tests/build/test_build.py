"""``ganhead build``: codes files → the assets of ``ganhead run`` (the same stage graph, ``source.mode: codes``)."""

from __future__ import annotations

import json

import numpy as np
import pytest
from safetensors.numpy import load_file

from pipeline.build import read_codes
from pipeline.build.codes import write_codes
from pipeline.cli import build as build_cli
from pipeline.errors import UserError
from pipeline.runner.asset_io import load_asset
from pipeline.validation import validate_paths


@pytest.fixture(scope="module")
def checkpoint(tmp_path_factory: pytest.TempPathFactory):
    from pipeline.testing.tiny_ganhead import write_tiny_checkpoint

    return write_tiny_checkpoint(tmp_path_factory.mktemp("ckpt") / "tiny.safetensors")


def test_cli_builds_a_codes_folder_through_the_stage_graph(checkpoint, tmp_path):
    rng = np.random.default_rng(4)
    tables = {name: load_file(str(checkpoint))[f"model/{name}.weight"] for name in ("z_shape", "z_detail", "z_color")}
    folder = tmp_path / "codes" / "avatar_a"
    folder.mkdir(parents=True)
    betas = rng.normal(size=100) * 0.5
    np.savez(folder / "avatar_a_codes.npz", **{k: v[1] for k, v in tables.items()}, betas=betas, seed=np.int64(5))
    bad = tmp_path / "codes" / "avatar_b"
    bad.mkdir()
    np.savez(bad / "avatar_b_codes.npz", z_shape=np.ones(3), z_detail=np.ones(2), z_color=np.ones(2))
    out = tmp_path / "out"
    args = ["--from", str(tmp_path / "codes"), "--out", str(out), "--checkpoint", str(checkpoint), "--resolution", "32"]
    args += ["--lod-faces", "800,200", "--texture-sizes", "64,32", "--workers", "1"]
    with pytest.raises(Exception) as failed:  # one avatar fails: exit 1 after the other is delivered
        build_cli.app(args=args, standalone_mode=False)
    assert "1 of 2 avatars failed" in str(failed.value)
    manifest = json.loads((out / "manifest.json").read_text())
    good, broken = manifest["avatars"]
    assert good["id"] == "avatar_a" and good["status"] == "ok" and good["source"] == "codes"
    assert broken["id"] == "avatar_b" and broken["failed_stage"] == "read_codes"
    assert "z_shape: expected" in broken["error"] and "for this checkpoint" in broken["error"]
    usd, glb = out / "avatar_a" / "avatar_a.usdc", out / "avatar_a" / "avatar_a.glb"
    assert usd.is_file() and glb.is_file()
    assert (out / "avatar_a" / "textures" / "avatar_a_lod1_normal.png").is_file()
    assert good["validation"]["passed"] is True and validate_paths([usd, glb]).passed
    asset = load_asset(out / good["artifacts"]["asset"]["path"])
    assert asset.metadata["seed"] == 5 and asset.metadata["source"] == "codes"  # the file's provenance


def test_cli_without_a_checkpoint_fails_with_one_line_naming_it(tmp_path):
    missing = tmp_path / "nope.safetensors"
    write_codes(tmp_path / "c" / "a_codes.safetensors", _Codes(), {})
    with pytest.raises(UserError) as err:
        build_cli.app(
            args=["--from", str(tmp_path / "c"), "--out", str(tmp_path / "o"), "--checkpoint", str(missing)],
            standalone_mode=False,
        )
    assert str(missing) in err.value.message and "\n" not in err.value.message


class _Codes:
    z_shape = np.ones(4, np.float32)
    z_detail = np.ones(2, np.float32)
    z_color = np.ones(3, np.float32)


def test_codes_files_are_written_read_and_checked(tmp_path):
    path = write_codes(tmp_path / "s1_codes.safetensors", _Codes(), {"seed": 7, "index": 1}, {"betas": np.ones(10)})
    codes = read_codes(path)
    assert codes.avatar_id == "s1" and codes.info["seed"] == 7 and codes.betas.shape == (100,)
    assert codes.betas[:10].tolist() == [1.0] * 10 and not codes.betas[10:].any()
    np.testing.assert_array_equal(codes.z_color, _Codes.z_color)
    bad = tmp_path / "b_codes.npz"
    np.savez(bad, z_shape=np.ones(4), z_detail=np.ones(2))
    with pytest.raises(UserError, match="z_color: missing"):
        read_codes(bad)
    with pytest.raises(UserError, match=r"source.codes\[0\]: .*no such file"):
        from pipeline.stages.codes_file import find_codes_files

        find_codes_files([tmp_path / "nothing"])
