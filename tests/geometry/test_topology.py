"""`unique_rows` gives exactly numpy's row-wise unique (order, inverse, counts), also on its fallback path."""

from __future__ import annotations

import numpy as np
import pytest

from pipeline.geometry.topology import unique_rows


@pytest.mark.parametrize("k, high", [(2, 50), (3, 20), (1, 7), (2, 2**40)])
def test_unique_rows_matches_numpy(k: int, high: int) -> None:
    rows = np.random.default_rng(k).integers(0, high, size=(500, k))
    expected = np.unique(rows, axis=0, return_inverse=True, return_counts=True)
    got = unique_rows(rows, return_inverse=True, return_counts=True)
    np.testing.assert_array_equal(got[0], expected[0])
    np.testing.assert_array_equal(got[1], expected[1].reshape(-1))
    np.testing.assert_array_equal(got[2], expected[2])
    np.testing.assert_array_equal(unique_rows(rows), expected[0])


def test_unique_rows_negative_and_empty() -> None:
    rows = np.array([[3, -1], [0, 2], [3, -1]])
    unique, counts = unique_rows(rows, return_counts=True)
    np.testing.assert_array_equal(unique, [[0, 2], [3, -1]])
    np.testing.assert_array_equal(counts, [1, 2])
    unique, inverse = unique_rows(np.zeros((0, 2), np.int64), return_inverse=True)
    assert unique.shape == (0, 2) and inverse.shape == (0,)
