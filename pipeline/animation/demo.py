"""A procedural demo sequence: speech-like jaw motion, a head turn, two blinks and a smile.

Built from ARKit weight curves (``jawOpen``, ``eyeBlinkLeft/Right``, ``mouthSmileLeft/Right``)
mapped through the asset's `RigMaps`, plus a neck rotation, so it plays on any rigged asset.
Deterministic: no randomness.
"""

from __future__ import annotations

import numpy as np

from pipeline.animation.arkit_csv import arkit_weights_to_flame
from pipeline.animation.sequence import FlameSequence
from pipeline.asset import RigMaps

DEMO_SECONDS = 4.0
DEMO_FPS = 30.0


def _pulse(t: np.ndarray, centre: float, width: float) -> np.ndarray:
    """Smooth bump in [0, 1] of full width ``width`` seconds around ``centre``."""
    x = np.clip(1.0 - np.abs(t - centre) / (width / 2), 0.0, 1.0)
    return x * x * (3 - 2 * x)


def demo_weights(names: tuple[str, ...], fps: float = DEMO_FPS, seconds: float = DEMO_SECONDS) -> np.ndarray:
    """ARKit weight curves of the demo.

    Args:
        names: the ARKit unit names, column order of the result.
        fps: frames per second.
        seconds: duration.

    Returns:
        (T, len(names)) float64 weights in [0, 1], T = round(seconds · fps) + 1.
    """
    t = np.arange(int(round(seconds * fps)) + 1) / fps
    w = np.zeros((t.shape[0], len(names)))

    def put(name: str, curve: np.ndarray) -> None:
        if name in names:
            w[:, names.index(name)] = np.clip(curve, 0.0, 1.0)

    # speech: syllables at ~4.5 Hz with a slower phrase envelope, quiet during the smile
    envelope = _pulse(t, 1.2, 2.2) + 0.6 * _pulse(t, 2.8, 1.0)
    syllables = 0.5 * (1 - np.cos(2 * np.pi * 4.5 * t)) * (0.7 + 0.3 * np.sin(2 * np.pi * 1.3 * t))
    put("jawOpen", 0.7 * envelope * syllables)
    blink = _pulse(t, 1.0, 0.25) + _pulse(t, 2.6, 0.25)
    put("eyeBlinkLeft", blink)
    put("eyeBlinkRight", blink)
    smile = _pulse(t, seconds - 0.5, 1.6)
    put("mouthSmileLeft", 0.8 * smile)
    put("mouthSmileRight", 0.8 * smile)
    return w


def demo_head_rotation(fps: float = DEMO_FPS, seconds: float = DEMO_SECONDS) -> np.ndarray:
    """(T, 3) float64 yaw, pitch, roll of the neck in radians: one slow turn left and back."""
    t = np.arange(int(round(seconds * fps)) + 1) / fps
    yaw = 0.35 * np.sin(np.pi * t / seconds) * np.sin(2 * np.pi * t / seconds)
    pitch = 0.05 * np.sin(2 * np.pi * 0.5 * t)
    return np.stack([yaw, pitch, np.zeros_like(t)], axis=1)


def demo_sequence(rig_maps: RigMaps, fps: float = DEMO_FPS, seconds: float = DEMO_SECONDS) -> FlameSequence:
    """The demo as a FLAME sequence for an asset with these rig maps.

    Args:
        rig_maps: the asset's ARKit → (ψ, θ) maps.
        fps: frames per second.
        seconds: duration.

    Returns:
        θ (T, 15) radians and ψ (T, 50) at ``fps``.
    """
    names = tuple(rig_maps.arkit_names)
    return arkit_weights_to_flame(demo_weights(names, fps, seconds), rig_maps, fps, demo_head_rotation(fps, seconds))
