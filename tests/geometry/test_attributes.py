"""Vertex attributes: detail normals held near the surface's own normals."""

from __future__ import annotations

import numpy as np

from pipeline.geometry.attributes import limit_deviation


def _tilted(deg: float) -> np.ndarray:
    """A unit normal ``deg`` degrees from +Z toward +X."""
    r = np.radians(deg)
    return np.array([[np.sin(r), 0.0, np.cos(r)]])


def angle(a: np.ndarray, b: np.ndarray) -> float:
    return float(np.degrees(np.arccos(np.clip((a * b).sum(), -1.0, 1.0))))


def test_small_detail_is_kept_and_wild_normals_turn_back_to_the_surface():
    up = np.array([[0.0, 0.0, 1.0]])
    for deg, expected in ((10.0, 10.0), (25.0, 25.0), (57.5, 12.5), (90.0, 0.0), (170.0, 0.0)):
        out = limit_deviation(_tilted(deg) * 3.0, up, max_deg=25.0)
        assert np.isclose(np.linalg.norm(out), 1.0)
        assert abs(angle(out, up) - expected) < 1e-6, deg
        if 0 < expected:  # it stays in the plane it strayed in
            assert out[0, 0] > 0 and abs(out[0, 1]) < 1e-12
    # continuous: no jump at the knee
    below, above = limit_deviation(_tilted(24.999), up, 25.0), limit_deviation(_tilted(25.001), up, 25.0)
    assert angle(below, above) < 0.01
    # a normal pointing straight into the surface, or a missing reference
    assert np.allclose(limit_deviation(-up, up, 25.0), up)
    assert np.allclose(limit_deviation(_tilted(40.0), np.zeros((1, 3)), 25.0), _tilted(40.0))
