"""Texture copies (`exporters.textures.copy_texture`): the asset's maps keep their pixels in every format."""

from __future__ import annotations

import numpy as np

from exporters.textures import copy_texture, is_flat_normal_map, read_image, write_image, write_texture_once


def _pixels(size: int = 16) -> np.ndarray:
    rng = np.random.default_rng(0)
    return rng.random((size, size, 3)).astype(np.float32)


def test_a_png_in_the_wanted_depth_is_copied_as_it_is(tmp_path):
    src = write_image(_pixels(), tmp_path / "a.png")
    dst = copy_texture(src, tmp_path / "out" / "b.png")
    assert dst.read_bytes() == src.read_bytes()
    assert not list((tmp_path / "out").glob(".*"))  # no temporary file left behind


def test_other_depths_and_formats_are_converted(tmp_path):
    pixels = _pixels()
    src16 = write_image(pixels, tmp_path / "a16.png", bit_depth=16)
    to8 = copy_texture(src16, tmp_path / "b8.png", bit_depth=8)
    np.testing.assert_allclose(read_image(to8), np.round(pixels * 255) / 255, atol=1e-6)
    src8 = write_image(pixels, tmp_path / "a8.png")
    to16 = copy_texture(src8, tmp_path / "b16.png", bit_depth=16)
    assert to16.read_bytes() != src8.read_bytes()
    np.testing.assert_allclose(read_image(to16), read_image(src8), atol=1e-6)
    exr = copy_texture(src8, tmp_path / "c.exr")
    np.testing.assert_allclose(read_image(exr), read_image(src8), atol=1e-3)


def test_uint8_codes_are_written_as_the_same_file_as_their_float_pixels(tmp_path):
    pixels = _pixels()
    codes = np.round(pixels * 255).astype(np.uint8)
    for name in ("a.png", "a.jpg"):
        from_float = write_image(pixels, tmp_path / "float" / name)
        from_codes = write_image(codes, tmp_path / "codes" / name)
        assert from_codes.read_bytes() == from_float.read_bytes()


def test_a_normal_map_is_flat_only_when_every_pixel_is_within_one_step(tmp_path):
    flat = np.full((64, 64, 3), [0.5, 0.5, 1.0], np.float32)
    assert is_flat_normal_map(write_image(flat, tmp_path / "flat.png", color_space="raw"))
    one_step = flat.copy()
    one_step[17, 40] += 1.0 / 255.0 * np.array([0.0, 1.0, 0.0], np.float32)
    assert is_flat_normal_map(write_image(one_step, tmp_path / "step.png", color_space="raw"))
    bump = flat.copy()
    bump[17, 41] = [0.5, 0.6, 0.9]  # a single texel off the sparse first look still counts
    assert not is_flat_normal_map(write_image(bump, tmp_path / "bump.png", color_space="raw"))
    # the answer follows the file's content, not its name
    write_image(bump, tmp_path / "flat.png", color_space="raw")
    assert not is_flat_normal_map(tmp_path / "flat.png")


def test_the_albedo_jpeg_is_encoded_once_and_follows_its_source(tmp_path):
    ramp = np.linspace(0.0, 1.0, 32, dtype=np.float32)
    smooth = np.stack(np.broadcast_arrays(ramp[:, None], ramp[None, :], 0.5 * ramp[:, None]), axis=-1)
    src = write_image(smooth, tmp_path / "albedo.png")
    first = write_texture_once(src, tmp_path / "usd" / "albedo.jpg", jpeg_quality=85)
    second = write_texture_once(src, tmp_path / "glb" / "albedo.jpg", jpeg_quality=85)
    assert first.read_bytes() == second.read_bytes()
    assert not list((tmp_path / "glb").glob(".*"))  # written atomically, nothing left behind
    write_image(smooth[::-1].copy(), src)  # the bake wrote new pixels under the same name
    third = write_texture_once(src, tmp_path / "usd" / "albedo.jpg", jpeg_quality=85)
    assert third.read_bytes() != second.read_bytes()
    np.testing.assert_allclose(read_image(third), read_image(src), atol=0.1)
