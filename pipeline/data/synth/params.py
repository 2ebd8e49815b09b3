"""Per-scan parameters of the synthetic dataset: identity β, expression ψ and pose θ, hair, look, body.

Everything is drawn from seeds so a dataset is a pure function of ``(seed, identity, expression)``:
the identity part (β, hair, skin, body) from ``SeedSequence([seed, identity, 0])``, the expression
part (ARKit mixture, gaze, neck and root pose) from ``SeedSequence([seed, identity, 1 + expression])``,
and the hair-family order from ``SeedSequence([seed, FAMILY_KEY, cycle])``. Worker count and order
of evaluation therefore never change a scan.

Expressions are combinations of the 52 ARKit units, mapped through the head model's
``arkit_to_expression`` (52, 50) and ``arkit_to_pose`` (52, 15) tables, so jaw opening and gaze
become joint rotations and the rest becomes ψ. Frames: all lengths in metres in the head model's
rest frame (Y up, face towards +Z, subject's left +X, origin at the root joint).
"""

from __future__ import annotations

from dataclasses import dataclass, field

import numpy as np

from pipeline.model.head_model import HeadModel
from pipeline.model.skin_tones import SKIN_TONES

N_SHAPE, N_EXPRESSION, POSE_DIM = 100, 50, 15
FAMILY_KEY = 0x4A1F  # salt of the hair-family permutation stream
HAIR_FAMILIES = ("buzz", "short", "side_part", "bob", "long", "bun", "ponytail", "curly", "bald")

# sRGB hair colours: black, dark brown, brown, chestnut, auburn, copper red, dark blond, blond, platinum, grey.
HAIR_COLOURS = np.array(
    [[0.05, 0.04, 0.04], [0.14, 0.09, 0.06], [0.27, 0.17, 0.10], [0.36, 0.20, 0.10], [0.45, 0.18, 0.09],
     [0.62, 0.28, 0.12], [0.56, 0.43, 0.28], [0.78, 0.65, 0.44], [0.90, 0.86, 0.76], [0.62, 0.61, 0.60]],
    dtype=np.float32,
)  # fmt: skip
EYE_COLOURS = np.array(
    [[0.18, 0.10, 0.05], [0.30, 0.18, 0.08], [0.42, 0.30, 0.15], [0.30, 0.42, 0.30], [0.30, 0.45, 0.62],
     [0.45, 0.55, 0.65]],
    dtype=np.float32,
)  # fmt: skip
CLOTH_COLOURS = np.array(
    [[0.12, 0.13, 0.16], [0.85, 0.85, 0.83], [0.20, 0.28, 0.48], [0.55, 0.12, 0.14], [0.30, 0.40, 0.28],
     [0.55, 0.52, 0.48], [0.70, 0.55, 0.30], [0.35, 0.22, 0.40]],
    dtype=np.float32,
)  # fmt: skip
NECKLINES = ("crew", "v", "scoop", "bare")

# Expression presets: ARKit unit -> weight at intensity 1 (asymmetric ones included on purpose).
EXPRESSION_PRESETS: dict[str, dict[str, float]] = {
    "jaw_open": {"jawOpen": 0.85},
    "smile": {"mouthSmileLeft": 0.85, "mouthSmileRight": 0.85, "cheekSquintLeft": 0.45, "cheekSquintRight": 0.45,
              "eyeSquintLeft": 0.2, "eyeSquintRight": 0.2},
    "blink": {"eyeBlinkLeft": 1.0, "eyeBlinkRight": 1.0},
    "surprise": {"browInnerUp": 0.8, "browOuterUpLeft": 0.8, "browOuterUpRight": 0.8, "eyeWideLeft": 0.7,
                 "eyeWideRight": 0.7, "jawOpen": 0.45},
    "wink_left": {"eyeBlinkLeft": 1.0, "cheekSquintLeft": 0.5, "mouthSmileLeft": 0.35},
    "smirk_right": {"mouthSmileRight": 0.8, "mouthRight": 0.3, "cheekSquintRight": 0.3},
    "angry": {"browDownLeft": 0.85, "browDownRight": 0.85, "noseSneerLeft": 0.4, "noseSneerRight": 0.4,
              "mouthPressLeft": 0.5, "mouthPressRight": 0.5, "eyeSquintLeft": 0.3, "eyeSquintRight": 0.3},
    "big_smile": {"mouthSmileLeft": 1.0, "mouthSmileRight": 1.0, "jawOpen": 0.3, "mouthUpperUpLeft": 0.3,
                  "mouthUpperUpRight": 0.3, "cheekSquintLeft": 0.6, "cheekSquintRight": 0.6},
    "sad": {"browInnerUp": 0.65, "mouthFrownLeft": 0.75, "mouthFrownRight": 0.75, "mouthShrugLower": 0.3},
    "pucker": {"mouthPucker": 0.9, "mouthFunnel": 0.25},
    "wink_right": {"eyeBlinkRight": 1.0, "cheekSquintRight": 0.5, "mouthSmileRight": 0.35},
    "disgust": {"noseSneerLeft": 0.8, "noseSneerRight": 0.8, "mouthUpperUpLeft": 0.55, "mouthUpperUpRight": 0.55,
                "browDownLeft": 0.3, "browDownRight": 0.3},
    "oh": {"mouthFunnel": 0.75, "jawOpen": 0.35},
    "smirk_left": {"mouthSmileLeft": 0.8, "mouthLeft": 0.3, "cheekSquintLeft": 0.3},
    "cheek_puff": {"cheekPuff": 0.9, "mouthClose": 0.15},
    "mouth_left": {"mouthLeft": 0.8, "jawLeft": 0.35},
    "brow_raise_left": {"browOuterUpLeft": 0.9, "browInnerUp": 0.3},
    "stretch": {"mouthStretchLeft": 0.7, "mouthStretchRight": 0.7, "jawOpen": 0.15},
    "mouth_right": {"mouthRight": 0.8, "jawRight": 0.35},
    "frown_squint": {"browDownLeft": 0.5, "browDownRight": 0.5, "eyeSquintLeft": 0.6, "eyeSquintRight": 0.6,
                     "mouthFrownLeft": 0.4, "mouthFrownRight": 0.4},
}  # fmt: skip


@dataclass(frozen=True)
class HairParams:
    """One hairstyle (see `pipeline.data.synth.hair`); lengths in metres, in the head's rest frame.

    Attributes:
        family: one of `HAIR_FAMILIES`.
        thickness: hair thickness on the crown (over the scalp).
        side_thickness: thickness over the temples and the back.
        recede: how far the front hairline sits above its default height.
        part: signed position of the parting as a fraction of the cranium half-width (+ = left).
        sweep: how much volume is pushed away from the parting, 0..1.
        length: bottom of bob / long hair, as a fraction: 0 = ear level, 1 = chin level, 2 = shoulders.
        volume: extra outward size of bob / long / curly hair.
        bangs: whether a fringe covers the upper forehead.
        curl_amplitude: surface displacement of curls.
        curl_frequency: curl noise frequency, 1/metres.
        bun_elevation: angle of the bun above the horizontal at the back of the head, radians.
        bun_radius: radius of the bun.
        tail_elevation: angle of the ponytail root above the horizontal, radians.
        tail_length: ponytail length.
        tail_radius: ponytail radius at the root.
        colour: (3,) float32 sRGB base hair colour.
        streak_colour: (3,) float32 sRGB colour of the streaks.
        streaks: strength of the streaks, 0..1.
        grey: fraction of grey hairs, 0..1.
        seed: seed of the hair's noise.
    """

    family: str
    thickness: float = 0.01
    side_thickness: float = 0.006
    recede: float = 0.0
    part: float = 0.4
    sweep: float = 0.3
    length: float = 1.0
    volume: float = 0.01
    bangs: bool = False
    curl_amplitude: float = 0.0
    curl_frequency: float = 50.0
    bun_elevation: float = 0.6
    bun_radius: float = 0.032
    tail_elevation: float = 0.3
    tail_length: float = 0.16
    tail_radius: float = 0.02
    colour: np.ndarray = field(default_factory=lambda: HAIR_COLOURS[2].copy())
    streak_colour: np.ndarray = field(default_factory=lambda: HAIR_COLOURS[3].copy())
    streaks: float = 0.3
    grey: float = 0.0
    seed: int = 0


@dataclass(frozen=True)
class LookParams:
    """Skin, eyes, lips, brows and clothing colours (sRGB floats in [0, 1]).

    Attributes:
        skin: (3,) base skin tone.
        skin_noise: amplitude of the low-frequency skin mottling.
        redness: strength of the redder cheeks, nose, ears and lips.
        lip_colour: (3,) lip colour.
        lip_strength: how strongly the lips differ from the skin, 0..1.
        lip_fullness: scale of the lip region, about 0.8..1.2.
        brow_colour: (3,) brow colour.
        brow_thickness: brow height, metres.
        brow_density: brow opacity, 0..1.
        brow_arch: brow arch height, metres.
        stubble: beard-stubble darkening, 0..1 (0 = none).
        freckles: freckle density, 0..1 (0 = none).
        eye_colour: (3,) iris colour.
        cloth_colour: (3,) colour of the top.
        neckline: one of `NECKLINES` ("bare" = no top).
        seed: seed of the texture noise.
    """

    skin: np.ndarray
    skin_noise: float
    redness: float
    lip_colour: np.ndarray
    lip_strength: float
    lip_fullness: float
    brow_colour: np.ndarray
    brow_thickness: float
    brow_density: float
    brow_arch: float
    stubble: float
    freckles: float
    eye_colour: np.ndarray
    cloth_colour: np.ndarray
    neckline: str
    seed: int


@dataclass(frozen=True)
class BodyParams:
    """The procedural neck stem, shoulders and upper chest, in the root joint's frame (metres).

    Attributes:
        shoulder_x: half-width at the shoulder tips (acromion).
        shoulder_y: height of the shoulder tips (negative: below the neck base).
        shoulder_radius: radius of the shoulder capsules.
        chest_width: half-width of the chest ellipsoid.
        chest_depth: half-depth (front to back) of the chest ellipsoid.
        chest_z: forward offset of the chest centre.
        cut_y: height of the flat bust cut.
    """

    shoulder_x: float = 0.18
    shoulder_y: float = -0.07
    shoulder_radius: float = 0.05
    chest_width: float = 0.15
    chest_depth: float = 0.1
    chest_z: float = 0.01
    cut_y: float = -0.11


@dataclass(frozen=True)
class ScanParams:
    """Everything that defines one synthetic scan.

    Attributes:
        scan_id: file-name-safe id, ``"<identity:03d>_<expression:02d>"`` (1-based, like FaceVerse).
        identity: 0-based identity index.
        expression_index: 0-based expression index (0 is always neutral).
        expression_name: preset name (``neutral``, ``smile``, ...) or ``mixNN``.
        arkit: (52,) float32 ARKit unit weights in [0, 1] (order of the model's ``arkit_names``).
        betas: (100,) float32 identity coefficients.
        expression: (50,) float32 expression coefficients ψ.
        pose: (15,) float32 axis-angle radians, [root, neck, jaw, left_eye, right_eye].
        hair: the hairstyle.
        look: the colours.
        body: the bust.
    """

    scan_id: str
    identity: int
    expression_index: int
    expression_name: str
    arkit: np.ndarray
    betas: np.ndarray
    expression: np.ndarray
    pose: np.ndarray
    hair: HairParams
    look: LookParams
    body: BodyParams


def _u(rng: np.random.Generator, lo: float, hi: float) -> float:
    return float(rng.uniform(lo, hi))


def family_for_identity(seed: int, identity: int, families: tuple[str, ...] = HAIR_FAMILIES) -> str:
    """The hair family of an identity: a fresh random permutation of ``families`` per cycle.

    Consecutive identities therefore cover all families before any repeats.
    """
    if not families:
        raise ValueError("families: expected at least one hair family")
    cycle, slot = divmod(identity, len(families))
    perm = np.random.default_rng(np.random.SeedSequence([seed, FAMILY_KEY, cycle])).permutation(len(families))
    return families[int(perm[slot])]


def sample_hair(rng: np.random.Generator, family: str, skin_index: int, age: float) -> HairParams:
    """Random parameters of a hairstyle of ``family``.

    Args:
        rng: random generator (the identity stream).
        family: one of `HAIR_FAMILIES`.
        skin_index: index into `SKIN_TONES` (darker skin makes dark hair more likely).
        age: 0 (young) .. 1 (old): more grey and more receding.
    """
    if family not in HAIR_FAMILIES:
        raise ValueError(f"family: expected one of {', '.join(HAIR_FAMILIES)}, got {family!r}")
    dark = skin_index / (len(SKIN_TONES) - 1)
    p = np.array([3, 3, 3, 2, 1.2, 1.0, 1.0, 1.2, 0.4, 0.2]) * np.array(
        [1 + 3 * dark, 1 + 2 * dark, 1, 1, 1 - 0.8 * dark, 1 - 0.9 * dark, 1 - 0.8 * dark, 1 - 0.9 * dark,
         1 - 0.95 * dark, 0.5]
    )  # fmt: skip
    colour_index = int(rng.choice(len(HAIR_COLOURS), p=p / p.sum()))
    colour = HAIR_COLOURS[colour_index] * np.float32(_u(rng, 0.85, 1.12))
    streak = np.clip(colour * np.float32(_u(rng, 1.15, 1.6)) + np.float32(_u(rng, 0.0, 0.06)), 0, 1)
    grey = float(np.clip(age - 0.55, 0.0, 1.0) * _u(rng, 0.8, 2.0))
    common = {
        "recede": float(max(0.0, rng.normal(0.004, 0.006)) + 0.012 * max(0.0, age - 0.5)),
        "part": _u(rng, 0.15, 0.6) * (1.0 if rng.random() < 0.5 else -1.0),
        "sweep": _u(rng, 0.1, 0.5),
        "colour": np.clip(colour, 0, 1).astype(np.float32),
        "streak_colour": streak.astype(np.float32),
        "streaks": _u(rng, 0.15, 0.6),
        "grey": min(grey, 0.9),
        "seed": int(rng.integers(0, 2**31 - 1)),
        "curl_frequency": _u(rng, 35.0, 70.0),
    }
    if family == "buzz":
        return HairParams(family, thickness=_u(rng, 0.0025, 0.004), side_thickness=_u(rng, 0.0015, 0.0025), **common)
    if family == "short":
        return HairParams(family, thickness=_u(rng, 0.008, 0.016), side_thickness=_u(rng, 0.004, 0.007),
                          curl_amplitude=_u(rng, 0.0, 0.0015), **common)  # fmt: skip
    if family == "side_part":
        common["sweep"] = _u(rng, 0.4, 0.8)
        return HairParams(family, thickness=_u(rng, 0.012, 0.02), side_thickness=_u(rng, 0.006, 0.01),
                          bangs=bool(rng.random() < 0.3), **common)  # fmt: skip
    if family == "bob":
        return HairParams(family, thickness=_u(rng, 0.01, 0.016), side_thickness=_u(rng, 0.01, 0.015),
                          length=_u(rng, 0.6, 1.2), volume=_u(rng, 0.006, 0.016), bangs=bool(rng.random() < 0.5),
                          **common)  # fmt: skip
    if family == "long":
        return HairParams(family, thickness=_u(rng, 0.01, 0.016), side_thickness=_u(rng, 0.008, 0.013),
                          length=_u(rng, 1.6, 2.3), volume=_u(rng, 0.004, 0.012), bangs=bool(rng.random() < 0.35),
                          curl_amplitude=_u(rng, 0.0, 0.003), **common)  # fmt: skip
    if family == "bun":
        return HairParams(family, thickness=_u(rng, 0.005, 0.008), side_thickness=_u(rng, 0.004, 0.006),
                          bun_elevation=_u(rng, 0.1, 1.2), bun_radius=_u(rng, 0.025, 0.038), **common)  # fmt: skip
    if family == "ponytail":
        return HairParams(family, thickness=_u(rng, 0.005, 0.008), side_thickness=_u(rng, 0.004, 0.006),
                          tail_elevation=_u(rng, -0.1, 0.7), tail_length=_u(rng, 0.1, 0.2),
                          tail_radius=_u(rng, 0.016, 0.024), **common)  # fmt: skip
    if family == "curly":
        return HairParams(family, thickness=_u(rng, 0.025, 0.045), side_thickness=_u(rng, 0.02, 0.035),
                          volume=_u(rng, 0.0, 0.015), length=_u(rng, 0.2, 0.8), curl_amplitude=_u(rng, 0.004, 0.007),
                          **common)  # fmt: skip
    return HairParams("bald", thickness=0.0, side_thickness=0.0, **common)


def sample_look(rng: np.random.Generator, skin_index: int, hair: HairParams, age: float, male: float) -> LookParams:
    """Random skin, lips, brows, eyes and clothing for an identity."""
    dark = skin_index / (len(SKIN_TONES) - 1)
    skin = np.clip(SKIN_TONES[skin_index] * _u(rng, 0.95, 1.04) * (1.0 + rng.normal(0, 0.02, 3)), 0, 1)
    lip = np.clip(
        skin * np.array([0.82, 0.55, 0.58]) + np.array([0.08, 0.0, 0.02]) * (1 - dark) + rng.normal(0, 0.02, 3), 0, 1
    )
    brow = (
        np.clip(hair.colour * np.float32(_u(rng, 0.55, 0.85)), 0, 1)
        if hair.family != "bald"
        else np.clip(HAIR_COLOURS[int(rng.integers(0, 4))] * 1.0, 0, 1)
    )
    light = np.clip(1.5 - 2.0 * dark, 0.0, 1.0)
    eye_p = np.array([4, 3, 2, 1 * light + 0.05, 1.5 * light + 0.05, light + 0.05])
    eye = EYE_COLOURS[int(rng.choice(len(EYE_COLOURS), p=eye_p / eye_p.sum()))] * np.float32(_u(rng, 0.85, 1.15))
    neckline = NECKLINES[int(rng.choice(len(NECKLINES), p=[0.35, 0.2, 0.2, 0.25]))]
    return LookParams(
        skin=skin.astype(np.float32),
        skin_noise=_u(rng, 0.02, 0.06),
        redness=_u(rng, 0.1, 0.5) * (1.0 - 0.6 * dark),
        lip_colour=lip.astype(np.float32),
        lip_strength=_u(rng, 0.4, 0.85),
        lip_fullness=_u(rng, 0.85, 1.15),
        brow_colour=np.asarray(brow, np.float32),
        brow_thickness=_u(rng, 0.007, 0.011) * (1.0 + 0.2 * male),
        brow_density=_u(rng, 0.65, 0.95),
        brow_arch=_u(rng, 0.001, 0.006),
        stubble=_u(rng, 0.3, 0.9) if rng.random() < 0.5 * male else 0.0,
        freckles=_u(rng, 0.3, 0.8) if rng.random() < 0.3 * light else 0.0,
        eye_colour=np.clip(eye, 0, 1).astype(np.float32),
        cloth_colour=CLOTH_COLOURS[int(rng.integers(0, len(CLOTH_COLOURS)))] * np.float32(_u(rng, 0.85, 1.1)),
        neckline=neckline,
        seed=int(rng.integers(0, 2**31 - 1)),
    )


def sample_body(rng: np.random.Generator, male: float) -> BodyParams:
    """Random bust proportions (a broader, squarer bust for a larger ``male`` in 0..1)."""
    return BodyParams(
        shoulder_x=_u(rng, 0.16, 0.18) + 0.02 * male,
        shoulder_y=_u(rng, -0.085, -0.06),
        shoulder_radius=_u(rng, 0.042, 0.052) + 0.004 * male,
        chest_width=_u(rng, 0.13, 0.15) + 0.015 * male,
        chest_depth=_u(rng, 0.085, 0.105),
        chest_z=_u(rng, 0.0, 0.02),
        cut_y=_u(rng, -0.12, -0.1),
    )


def arkit_vector(model: HeadModel, weights: dict[str, float]) -> np.ndarray:
    """(52,) float32 ARKit weights in the model's unit order from a name → weight dict (clipped to [0, 1])."""
    out = np.zeros(len(model.arkit_names), np.float32)
    for name, w in weights.items():
        if name in model.arkit_names:
            out[model.arkit_names.index(name)] = np.clip(w, 0.0, 1.0)
    return out


def arkit_to_flame(model: HeadModel, arkit: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """ARKit weights → (ψ (50,), pose (15,)) through the model's linear maps (zeros without maps)."""
    if model.arkit_to_expression is None or model.arkit_to_pose is None or not model.arkit_names:
        return np.zeros(N_EXPRESSION, np.float32), np.zeros(POSE_DIM, np.float32)
    psi = (arkit @ model.arkit_to_expression).astype(np.float32)
    pose = (arkit @ model.arkit_to_pose).astype(np.float32)
    return psi, pose


def _gaze_units(h: float, v: float) -> dict[str, float]:
    """Eye-look units for a gaze: ``h`` > 0 looks to the subject's left, ``v`` > 0 up (both in [-1, 1])."""
    units: dict[str, float] = {}
    if h > 0:
        units.update(eyeLookOutLeft=h, eyeLookInRight=h)
    elif h < 0:
        units.update(eyeLookInLeft=-h, eyeLookOutRight=-h)
    if v > 0:
        units.update(eyeLookUpLeft=v, eyeLookUpRight=v)
    elif v < 0:
        units.update(eyeLookDownLeft=-v, eyeLookDownRight=-v)
    return units


def sample_expression(
    rng: np.random.Generator, model: HeadModel, index: int, offset: int
) -> tuple[str, np.ndarray, np.ndarray, np.ndarray]:
    """One expression of an identity: an ARKit mixture, a gaze, a small neck and root pose.

    Args:
        rng: the expression's random stream.
        model: the head model (its ARKit maps turn units into ψ and joint rotations).
        index: 0-based expression index; 0 is the neutral face, then the presets in a rotating
            order (``offset`` differs per identity), then random mixtures of two presets.
        offset: the identity's starting preset.

    Returns:
        (name, arkit (52,), ψ (50,), pose (15,)), float32, pose in axis-angle radians.
    """
    names = list(EXPRESSION_PRESETS)
    units: dict[str, float] = {}
    if index == 0:
        name = "neutral"
    elif index - 1 < len(names):
        name = names[(offset + index - 1) % len(names)]
        scale = _u(rng, 0.7, 1.1)
        units = {k: w * scale for k, w in EXPRESSION_PRESETS[name].items()}
    else:
        name = f"mix{index:02d}"
        a, b = rng.choice(len(names), size=2, replace=False)
        wa, wb = _u(rng, 0.4, 0.9), _u(rng, 0.3, 0.7)
        for key, w in EXPRESSION_PRESETS[names[int(a)]].items():
            units[key] = units.get(key, 0.0) + w * wa
        for key, w in EXPRESSION_PRESETS[names[int(b)]].items():
            units[key] = units.get(key, 0.0) + w * wb
    if index > 0:  # a little of a few other units, so no two scans share an exact expression
        for k in rng.choice(len(model.arkit_names) or 1, size=3, replace=False) if model.arkit_names else []:
            unit = model.arkit_names[int(k)]
            if unit != "tongueOut" and not unit.startswith("eyeLook"):
                units[unit] = units.get(unit, 0.0) + _u(rng, 0.0, 0.15)
    for key, w in _gaze_units(_u(rng, -0.5, 0.5), _u(rng, -0.35, 0.35)).items():
        units[key] = units.get(key, 0.0) + w
    arkit = arkit_vector(model, units)
    psi, pose = arkit_to_flame(model, arkit)
    pose[0:3] += rng.uniform(-0.05, 0.05, 3).astype(np.float32)  # root: the whole bust turns a little
    pose[3:6] += np.array(
        [_u(rng, -0.2, 0.2), _u(rng, -0.35, 0.35), _u(rng, -0.12, 0.12)], np.float32
    )  # neck: pitch ±11°, yaw ±20°, roll ±7°
    return name, arkit, psi, pose


def sample_scan_params(
    model: HeadModel, seed: int, identity: int, expression_index: int, families: tuple[str, ...] = HAIR_FAMILIES
) -> ScanParams:
    """The parameters of scan (identity, expression) of a dataset with ``seed``.

    Args:
        model: the head model.
        seed: dataset seed.
        identity: 0-based identity index.
        expression_index: 0-based expression index.
        families: hair families to draw from (see `family_for_identity`).
    """
    rng_id = np.random.default_rng(np.random.SeedSequence([seed, identity, 0]))
    betas = np.clip(rng_id.standard_normal(N_SHAPE), -2.5, 2.5).astype(np.float32)
    age, male = float(rng_id.random()), float(rng_id.random())
    skin_index = int(rng_id.integers(0, len(SKIN_TONES)))
    family = family_for_identity(seed, identity, families)
    hair = sample_hair(rng_id, family, skin_index, age)
    look = sample_look(rng_id, skin_index, hair, age, male)
    body = sample_body(rng_id, male)
    offset = int(rng_id.integers(0, len(EXPRESSION_PRESETS)))
    rng_ex = np.random.default_rng(np.random.SeedSequence([seed, identity, 1 + expression_index]))
    name, arkit, psi, pose = sample_expression(rng_ex, model, expression_index, offset)
    return ScanParams(
        scan_id=f"{identity + 1:03d}_{expression_index + 1:02d}",
        identity=identity,
        expression_index=expression_index,
        expression_name=name,
        arkit=arkit,
        betas=betas,
        expression=psi,
        pose=pose,
        hair=hair,
        look=look,
        body=body,
    )
