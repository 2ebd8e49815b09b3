"""Texture copies (`exporters.textures.copy_texture`): the asset's maps keep their pixels in every format."""

from __future__ import annotations

import numpy as np

from exporters.textures import copy_texture, read_image, write_image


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
