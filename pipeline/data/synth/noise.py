"""Seeded, smooth 3D value noise in plain numpy (no noise library needed).

A random lattice table (periodic, ``size`` cells per axis) is interpolated with a quintic fade,
so the noise is C²-smooth, deterministic for a seed and cheap (8 gathers per point and octave).
"""

from __future__ import annotations

import numpy as np


class ValueNoise:
    """Smooth value noise in [-1, 1] over 3D points.

    Args:
        seed: anything `numpy.random.default_rng` accepts (an int or a `SeedSequence`).
        size: lattice cells per axis; the noise repeats every ``size`` cells.
    """

    def __init__(self, seed: int | np.random.SeedSequence, size: int = 32) -> None:
        rng = np.random.default_rng(seed)
        self.size = int(size)
        self.table = rng.uniform(-1.0, 1.0, (self.size,) * 3).astype(np.float32)

    def __call__(self, points: np.ndarray, frequency: float | np.ndarray = 1.0) -> np.ndarray:
        """Noise at ``points * frequency``.

        Args:
            points: (N, 3) float positions, any frame and unit.
            frequency: a scalar or (3,) per-axis frequency (cells per unit).

        Returns:
            (N,) float32 values in [-1, 1].
        """
        x = np.asarray(points, np.float32) * np.asarray(frequency, np.float32)
        base = np.floor(x)
        t = x - base
        fade = t * t * t * (t * (t * 6.0 - 15.0) + 10.0)
        i0 = base.astype(np.int64) % self.size
        i1 = (i0 + 1) % self.size
        out = np.zeros(len(x), np.float32)
        for cx in (0, 1):
            wx = fade[:, 0] if cx else 1.0 - fade[:, 0]
            ix = i1[:, 0] if cx else i0[:, 0]
            for cy in (0, 1):
                wy = fade[:, 1] if cy else 1.0 - fade[:, 1]
                iy = i1[:, 1] if cy else i0[:, 1]
                for cz in (0, 1):
                    wz = fade[:, 2] if cz else 1.0 - fade[:, 2]
                    iz = i1[:, 2] if cz else i0[:, 2]
                    out += wx * wy * wz * self.table[ix, iy, iz]
        return out

    def fbm(
        self, points: np.ndarray, frequency: float | np.ndarray = 1.0, octaves: int = 3, gain: float = 0.5
    ) -> np.ndarray:
        """Fractal sum of ``octaves`` octaves (doubling frequency), normalised to about [-1, 1].

        Args:
            points: (N, 3) float positions.
            frequency: base frequency, scalar or (3,).
            octaves: number of octaves, >= 1.
            gain: amplitude factor per octave.

        Returns:
            (N,) float32.
        """
        freq = np.asarray(frequency, np.float32)
        total = np.zeros(len(points), np.float32)
        amp, norm = 1.0, 0.0
        for k in range(octaves):
            # offset each octave so the lattices do not line up
            total += amp * self(np.asarray(points, np.float32) + np.float32(7.31 * k), freq * (2.0**k))
            norm += amp
            amp *= gain
        return total / np.float32(norm)
