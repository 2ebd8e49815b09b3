"""The one table of skin tones: the synthetic scans', head mode's and the head previews' skin albedo.

`SKIN_TONES` runs from light to dark (roughly the Fitzpatrick / Monk range of a studio scan), sRGB in
[0, 1]. `ganhead data synth` picks one per identity; head mode (`skin_tone`) takes a random point
along the ramp, so its avatars span the same range as the data the model is trained on.
"""

from __future__ import annotations

import numpy as np

SKIN_TONES = np.array(
    [[0.97, 0.84, 0.75], [0.94, 0.78, 0.67], [0.90, 0.72, 0.60], [0.85, 0.66, 0.53], [0.78, 0.58, 0.45],
     [0.70, 0.50, 0.37], [0.60, 0.42, 0.30], [0.50, 0.34, 0.24], [0.40, 0.27, 0.19], [0.31, 0.21, 0.15]],
    dtype=np.float32,
)  # fmt: skip


def skin_tone(seed: int) -> tuple[float, float, float]:
    """A skin albedo (sRGB in [0, 1]) from ``seed``: a point on `SKIN_TONES`, each channel varied by ±3 %."""
    rng = np.random.default_rng([seed, 1])
    t = rng.uniform(0.0, len(SKIN_TONES) - 1)
    i = min(int(t), len(SKIN_TONES) - 2)
    tone = SKIN_TONES[i].astype(np.float64) * (1 - (t - i)) + SKIN_TONES[i + 1].astype(np.float64) * (t - i)
    tone = tone * rng.uniform(0.97, 1.03, 3)
    return tuple(float(round(c, 4)) for c in np.clip(tone, 0.0, 1.0))
