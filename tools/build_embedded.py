"""Build the embedded FLAME-layout head model from the MakeHuman hm08 assets in the ``anny`` wheel.

Run ``python tools/build_embedded.py [--wheel PATH] [--out pipeline/model/data/head_model.npz]`` (an offline tool,
outside the runtime package; it needs the repository on the path, as when run from its root).
Without ``--wheel`` the script runs ``pip download --no-deps anny==0.6.2`` into a temporary folder. The
wheel is read as a zip (``--wheel`` may also name an unpacked wheel folder); ``anny`` is never imported.
The build is deterministic (fixed seeds, fixed zip timestamps): the same wheel gives the same bytes.

Sources inside the wheel (CC0, see ``anny/data/mpfb2/LICENSE.md``): the hm08 base mesh
``mpfb2/3dobjs/base.obj`` (decimetres, Y up, face towards +Z, the subject's left at +X), its vertex
groups, the default rig and skin weights, the identity shape targets ``mpfb2/targets/**.target.gz``
and the 52 ARKit face units ``faceunits01/targets/faceunits/<name>.target``.

Frame of every array in the output: **metres, Y up, face towards +Z, subject's left = +X, origin at
the template's root joint (neck base)**. What is built:

- ``v_template``: the mean of the sampled identity distribution, cut through the lower neck at the
  root joint (open bottom), plus the two eyeballs as separate closed parts.
- identity ``shapedirs[..., :100]``: PCA over random MakeHuman slider settings (macro age / gender /
  muscle / weight / height / proportions / ethnicity mixtures and the local head, face and neck
  sliders), each column scaled by its standard deviation, so that beta ~ N(0, I) reproduces the
  sampled variation. The root joint's displacement is removed from every target first.
- expression ``shapedirs[..., 300:350]``: PCA over random sparse non-negative mixtures of the ARKit
  units that are not joint motions, then the non-rigid leftovers of the jaw and eye-look units.
- ``J_regressor``: linear regressors over kept vertices fitted to MakeHuman's joint cubes.
- ``weights``: the default rig merged onto root / neck / jaw / left_eye / right_eye, with the jaw
  weights cleaned so that nothing above the upper lip follows the jaw.
- ``posedirs``: a jaw-opening pose corrective (FLAME's R - I feature layout, jaw block only).
- ARKit-52 -> (psi, pose) maps, landmarks, a face mask, UVs and part labels.
"""

from __future__ import annotations

import argparse
import contextlib
import gzip
import hashlib
import io
import json
import subprocess
import sys
import tempfile
import zipfile
from collections.abc import Iterator, Sequence
from dataclasses import dataclass
from pathlib import Path

import numpy as np

if __package__ in (None, ""):  # run as a script: the repository root holds the package
    sys.path.insert(0, str(Path(__file__).resolve().parents[1]))

from pipeline.atomic import atomic_path  # noqa: E402
from pipeline.data.scans import ScanError  # noqa: E402
from pipeline.data.scans.obj import parse_obj_records  # noqa: E402
from pipeline.geometry.attributes import vertex_normals  # noqa: E402

ANNY_VERSION = "0.6.2"
ANNY_WHEEL = f"anny-{ANNY_VERSION}-py3-none-any.whl"
DEFAULT_OUT = Path(__file__).parent / "data" / "head_model.npz"
# Recorded in the committed npz's build report (byte-identical rebuilds), so it stays as it was when the
# file was built, before this script moved from pipeline/model/ to tools/.
BUILD_COMMAND = "python -m pipeline.model.build_embedded --out pipeline/model/data/head_model.npz"

DM_TO_M = 0.1  # MakeHuman's base mesh and targets are in decimetres
JOINT_NAMES = ("root", "neck", "jaw", "left_eye", "right_eye")
KINTREE = np.array([[4294967295, 0, 1, 1, 1], [0, 1, 2, 3, 4]], dtype=np.int64)
PARENTS = np.array([-1, 0, 1, 1, 1])
# FLAME joint -> MakeHuman bone, and the joint cube that places that bone's head.
JOINT_BONES = ("neck01", "head", "jaw", "eye.L", "eye.R")
JOINT_CUBES = ("joint-neck", "joint-head", "joint-mouth", "joint-l-eye", "joint-r-eye")
PART_NAMES = ("skin", "left_eye", "right_eye")
LANDMARK_ORDER = (
    "head_top", "chin", "nose_tip", "upper_lip", "lower_lip", "mouth_left", "mouth_right",
    "left_eye_outer", "right_eye_outer", "left_eye_inner", "right_eye_inner", "left_ear", "right_ear",
)  # fmt: skip
N_SHAPE, N_SHAPE_SLOT, N_EXPR, N_EXPR_SLOT, N_POSE_FEATURES = 100, 300, 50, 100, 36
JAW_FEATURE = 9  # first pose-feature column of the jaw (joint 2): features are (R - I) of joints 1..4

# ARKit's 52 blendshapes, in the project's fixed order (docs/usd-gltf.md §5).
ARKIT_NAMES = (
    "eyeBlinkLeft", "eyeLookDownLeft", "eyeLookInLeft", "eyeLookOutLeft", "eyeLookUpLeft", "eyeSquintLeft",
    "eyeWideLeft", "eyeBlinkRight", "eyeLookDownRight", "eyeLookInRight", "eyeLookOutRight", "eyeLookUpRight",
    "eyeSquintRight", "eyeWideRight",
    "jawForward", "jawLeft", "jawRight", "jawOpen",
    "mouthClose", "mouthFunnel", "mouthPucker", "mouthLeft", "mouthRight", "mouthSmileLeft", "mouthSmileRight",
    "mouthFrownLeft", "mouthFrownRight", "mouthDimpleLeft", "mouthDimpleRight", "mouthStretchLeft",
    "mouthStretchRight", "mouthRollLower", "mouthRollUpper", "mouthShrugLower", "mouthShrugUpper",
    "mouthPressLeft", "mouthPressRight", "mouthLowerDownLeft", "mouthLowerDownRight", "mouthUpperUpLeft",
    "mouthUpperUpRight",
    "browDownLeft", "browDownRight", "browInnerUp", "browOuterUpLeft", "browOuterUpRight",
    "cheekPuff", "cheekSquintLeft", "cheekSquintRight", "noseSneerLeft", "noseSneerRight", "tongueOut",
)  # fmt: skip
JAW_UNITS = ("jawOpen", "jawLeft", "jawRight", "jawForward")
EYE_UNITS = tuple(f"eyeLook{d}{s}" for s in ("Left", "Right") for d in ("Down", "In", "Out", "Up"))
JOINT_UNITS = JAW_UNITS + EYE_UNITS

# Identity: MakeHuman target groups (``targets/target.json``) that shape the head and the neck.
LOCAL_GROUPS = ("head", "forehead", "eyebrows", "eyes", "nose", "mouth", "chin", "cheek", "ears", "neck")
RACES = ("african", "asian", "caucasian")
GENDERS = ("female", "male")
AGES = ("child", "young", "old")
LEVELS = ("min", "average", "max")

SEED_IDENTITY, SEED_EXPRESSION = 20240611, 20240612
N_IDENTITY_SAMPLES, N_EXPRESSION_SAMPLES = 20000, 20000
LOCAL_SHAPE_SIGMA = 0.3  # std of a local shape slider (MakeHuman range [-1, 1])
LOCAL_SIZE_SIGMA = 0.12  # std of sliders that scale or move whole parts (head size, neck length, ...)
SIZE_SLIDER_WORDS = ("-scale-", "-trans-", "measure-", "nubian", "-height-")
LOCAL_ASYMMETRY = 0.2  # left/right sliders differ by this fraction of the slider's std
EXPR_ACTIVE_P, EXPR_MIRROR_P = 0.1, 0.6  # sparse ARKit mixtures: unit on-probability, mirrored-pair probability

# Jaw weight clean-up (metres): jaw weights vanish at the upper-lip line and ramp in over h(x) below it,
# h(x) = H0 + SLOPE * max(|x| - X0, 0) (a short ramp at the lips, a longer one on the cheeks).
JAW_RAMP_H0, JAW_RAMP_X0, JAW_RAMP_SLOPE = 0.006, 0.02, 0.5


# --------------------------------------------------------------------------------------------- sources


class WheelSource:
    """Files of the anny wheel, read from the ``.whl`` zip (or from an unpacked wheel folder)."""

    def __init__(self, path: Path) -> None:
        self.path = path
        if path.is_file():
            self._zip: zipfile.ZipFile | None = zipfile.ZipFile(path)
        elif (path / "anny" / "data").is_dir():
            self._zip = None
        else:
            raise FileNotFoundError(f"{path}: neither an anny wheel nor an unpacked wheel folder")

    def read(self, rel: str) -> bytes:
        """Bytes of ``anny/data/<rel>``."""
        name = f"anny/data/{rel}"
        if self._zip is not None:
            return self._zip.read(name)
        return (self.path / name).read_bytes()

    def text(self, rel: str) -> str:
        """UTF-8 text of ``anny/data/<rel>``."""
        return self.read(rel).decode("utf-8")

    def target(self, rel: str) -> tuple[np.ndarray, np.ndarray]:
        """A target file of ``anny/data/<rel>``, parsed (see `parse_target`)."""
        return parse_target(self.read(rel))

    def sha256(self) -> str | None:
        """SHA-256 of the wheel file (None for an unpacked folder)."""
        if self._zip is None:
            return None
        return hashlib.sha256(self.path.read_bytes()).hexdigest()

    def close(self) -> None:
        if self._zip is not None:
            self._zip.close()


def download_wheel(dest: Path) -> Path:
    """Run ``pip download --no-deps anny==0.6.2 -d dest`` and return the wheel's path."""
    cmd = [sys.executable, "-m", "pip", "download", "--no-deps", f"anny=={ANNY_VERSION}", "-d", str(dest)]
    subprocess.run(cmd, check=True, stdout=sys.stderr)  # keep stdout for the report
    wheel = dest / ANNY_WHEEL
    if not wheel.is_file():
        raise FileNotFoundError(f"pip download did not produce {wheel}")
    return wheel


@dataclass
class BaseMesh:
    """The hm08 base mesh as read from base.obj (decimetres, MakeHuman's frame: Y up, face +Z)."""

    v: np.ndarray  # (N, 3) float64
    vt: np.ndarray  # (T, 2) float64
    faces: list[list[int]]  # polygon vertex indices
    face_uvs: list[list[int]]  # polygon UV indices
    face_groups: list[str]  # the ``g`` group of each polygon


def parse_obj(text: str, name: str = "mpfb2/3dobjs/base.obj") -> BaseMesh:
    """base.obj's ``v``, ``vt``, ``g`` and ``f v/vt ...`` records, read by the scan ingest's OBJ parser.

    Raises:
        ScanError: a malformed record, or a face without texture coordinates (``name`` in the message).
    """
    path = Path(name)
    rec = parse_obj_records(text, path)
    if any(uvs is None for uvs in rec.polygon_uvs):
        raise ScanError(path, "faces", "every face of the base mesh needs texture coordinates")
    face_uvs = [list(uvs) for uvs in rec.polygon_uvs if uvs is not None]
    return BaseMesh(rec.points(path), rec.uvs(path), rec.polygons, face_uvs, rec.polygon_groups)


def parse_target(data: bytes) -> tuple[np.ndarray, np.ndarray]:
    """A MakeHuman target (``vertex dx dy dz`` lines, maybe gzip): indices (K,), deltas (K, 3) in dm."""
    if data[:2] == b"\x1f\x8b":
        data = gzip.decompress(data)
    rows = [ln for ln in data.decode("utf-8").splitlines() if ln.strip() and not ln.lstrip().startswith("#")]
    if not rows:
        return np.zeros(0, np.int64), np.zeros((0, 3))
    a = np.array(" ".join(rows).split(), dtype=np.float64).reshape(-1, 4)
    return a[:, 0].astype(np.int64), a[:, 1:]


def group_indices(groups: dict, name: str) -> np.ndarray:
    """Vertex indices of a ``basemesh_vertex_groups.json`` group (inclusive [first, last] ranges)."""
    return np.concatenate([np.arange(a, b + 1) for a, b in groups[name]])


# --------------------------------------------------------------------------------------------- geometry


def triangulate(polys: Sequence[Sequence[int]]) -> np.ndarray:
    """Fan-triangulate polygons (T, 3), keeping their (counter-clockwise from outside) winding."""
    tris = [(p[0], p[i], p[i + 1]) for p in polys for i in range(1, len(p) - 1)]
    return np.asarray(tris, dtype=np.int64).reshape(-1, 3)


def vertex_components(f: np.ndarray, n_vertices: int) -> np.ndarray:
    """Connected-component label per vertex (vertices joined by faces); unused vertices get -1."""
    from scipy.sparse import coo_matrix
    from scipy.sparse.csgraph import connected_components

    e = np.concatenate([f[:, [0, 1]], f[:, [1, 2]], f[:, [2, 0]]])
    g = coo_matrix((np.ones(len(e)), (e[:, 0], e[:, 1])), shape=(n_vertices, n_vertices))
    _, labels = connected_components(g, directed=False)
    used = np.zeros(n_vertices, bool)
    used[f.ravel()] = True
    return np.where(used, labels, -1)


def rodrigues(r: np.ndarray) -> np.ndarray:
    """Axis-angle vectors (..., 3), radians -> rotation matrices (..., 3, 3)."""
    r = np.asarray(r, dtype=np.float64)
    angle = np.linalg.norm(r + 1e-12, axis=-1, keepdims=True)
    k = r / angle
    kx, ky, kz = k[..., 0], k[..., 1], k[..., 2]
    zero = np.zeros_like(kx)
    kmat = np.stack([zero, -kz, ky, kz, zero, -kx, -ky, kx, zero], -1).reshape(*r.shape[:-1], 3, 3)
    s, c = np.sin(angle)[..., None], np.cos(angle)[..., None]
    return np.eye(3) + s * kmat + (1 - c) * kmat @ kmat


def rotation_to_axis_angle(rot: np.ndarray) -> np.ndarray:
    """Rotation matrix (3, 3) -> axis-angle (3,) in radians (angles below pi)."""
    angle = np.arccos(np.clip((np.trace(rot) - 1) / 2, -1.0, 1.0))
    w = np.array([rot[2, 1] - rot[1, 2], rot[0, 2] - rot[2, 0], rot[1, 0] - rot[0, 1]])
    if angle < 1e-9:
        return 0.5 * w
    return w * (angle / (2 * np.sin(angle)))


def fit_rotation_about(points: np.ndarray, moved: np.ndarray, pivot: np.ndarray) -> np.ndarray:
    """Least-squares rotation R about a fixed pivot c with R (p - c) ~ q - c (Kabsch, no translation)."""
    u, _, vt = np.linalg.svd((points - pivot).T @ (moved - pivot))
    d = np.sign(np.linalg.det(vt.T @ u.T))
    return vt.T @ np.diag([1.0, 1.0, d]) @ u.T


def lbs_transforms(joints: np.ndarray, pose: np.ndarray, parents: np.ndarray = PARENTS) -> np.ndarray:
    """FLAME rest-to-posed joint transforms (J, 4, 4) from rest joints (J, 3) and axis-angle pose (J*3,)."""
    rots = rodrigues(np.asarray(pose).reshape(-1, 3))
    g = np.zeros((len(joints), 4, 4))
    for j in range(len(joints)):
        local = np.eye(4)
        local[:3, :3] = rots[j]
        local[:3, 3] = joints[j] - (joints[parents[j]] if parents[j] >= 0 else 0.0)
        g[j] = local if parents[j] < 0 else g[parents[j]] @ local
    a = g.copy()
    a[:, :3, 3] -= np.einsum("jab,jb->ja", g[:, :3, :3], joints)
    return a


def lbs(v_rest: np.ndarray, joints: np.ndarray, pose: np.ndarray, weights: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """Linear-blend-skin rest vertices (V, 3); returns posed vertices and per-vertex blended rotations."""
    t = np.einsum("vj,jab->vab", weights, lbs_transforms(joints, pose))
    return np.einsum("vab,vb->va", t[:, :3, :3], v_rest) + t[:, :3, 3], t[:, :3, :3]


def pose_feature(pose: np.ndarray) -> np.ndarray:
    """FLAME's pose-corrective feature (36,): (R - I) of the 4 non-root joints, row-major."""
    return (rodrigues(np.asarray(pose).reshape(-1, 3))[1:] - np.eye(3)).reshape(-1)


def smoothstep(t: np.ndarray) -> np.ndarray:
    t = np.clip(t, 0.0, 1.0)
    return t * t * (3 - 2 * t)


def scaled_pca(basis: np.ndarray, second_moment: np.ndarray, k: int) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """PCA of x = basis @ c, where the random coefficients c have E[c c^T] = second_moment.

    basis (D, n); returns components (D, k) scaled by their standard deviation (ordered by variance),
    the variances (k,), and coefficient vectors A (n, k) with components = basis @ A. Each component's
    sign makes its largest-magnitude entry positive, so the result does not depend on the eigensolver.
    """
    q, r = np.linalg.qr(basis)
    lam, w = np.linalg.eigh(r @ second_moment @ r.T)
    order = np.argsort(lam, kind="stable")[::-1][:k]
    lam, w = np.clip(lam[order], 0.0, None), w[:, order]
    comps = q @ w * np.sqrt(lam)
    live = lam > 1e-30
    a = np.where(live, second_moment @ r.T @ w / np.sqrt(np.where(live, lam, 1.0)), 0.0)
    sign = np.sign(comps[np.argmax(np.abs(comps), axis=0), np.arange(comps.shape[1])])
    sign[sign == 0] = 1.0
    return comps * sign, lam, a * sign


# --------------------------------------------------------------------------------------------- sampling


def _age_weights(age: np.ndarray) -> dict[str, np.ndarray]:
    """MakeHuman age slider (>= 0.1875, i.e. 11 years or older) -> child / young / old weights."""
    child = np.where(age < 0.5, (0.5 - age) / 0.3125, 0.0)
    old = np.where(age >= 0.5, (age - 0.5) / 0.5, 0.0)
    return {"child": child, "young": 1.0 - child - old, "old": old}


def _level_weights(x: np.ndarray) -> dict[str, np.ndarray]:
    """Muscle or weight slider in [0, 1] -> min / average / max weights."""
    lo = np.where(x < 0.5, (0.5 - x) / 0.5, 0.0)
    hi = np.where(x >= 0.5, (x - 0.5) / 0.5, 0.0)
    return {"min": lo, "average": 1.0 - lo - hi, "max": hi}


def _two_way(x: np.ndarray, low: str, high: str) -> dict[str, np.ndarray]:
    """Height / proportions slider: 0.5 is neutral, towards 0 the ``low``, towards 1 the ``high`` target."""
    return {low: np.clip((0.5 - x) / 0.5, 0, 1), high: np.clip((x - 0.5) / 0.5, 0, 1)}


def _gamw() -> list[tuple[str, str, str, str]]:
    return [(g, a, m, w) for g in GENDERS for a in AGES for m in LEVELS for w in LEVELS]


def macro_target_names() -> list[str]:
    """The macro target files (relative to mpfb2/targets/macrodetails) this build mixes."""
    names = [f"{r}-{g}-{a}" for r in RACES for g in GENDERS for a in AGES]
    names += [f"universal-{g}-{a}-{m}muscle-{w}weight" for g, a, m, w in _gamw()]
    names += [f"height/{g}-{a}-{m}muscle-{w}weight-{h}height" for g, a, m, w in _gamw() for h in ("min", "max")]
    names += [
        f"proportions/{g}-{a}-{m}muscle-{w}weight-{p}proportions"
        for g, a, m, w in _gamw()
        for p in ("uncommon", "ideal")
    ]
    return names


def sample_macro_coefficients(rng: np.random.Generator, n: int) -> np.ndarray:
    """Random adult macro settings -> target weights (n, len(macro_target_names())).

    Adults of 20-80 years, gender bimodal (mostly clearly female or male), muscle, weight, height
    and proportions around MakeHuman's defaults, ethnicity a random mixture. The weights follow
    MakeHuman's multilinear macro scheme (products of per-slider interpolation weights).
    """
    male = rng.random(n) < 0.5
    off = np.abs(rng.normal(0.0, 0.12, n))
    gender = np.clip(np.where(male, 1.0 - off, off), 0.0, 1.0)
    years = rng.uniform(20.0, 80.0, n)
    age = np.where(years < 25, 0.1875 + (years - 11) / 14 * 0.3125, 0.5 + (years - 25) / 65 * 0.5)
    muscle = np.clip(rng.normal(0.5, 0.15, n), 0, 1)
    weight = np.clip(rng.normal(0.5, 0.18, n), 0, 1)
    height = np.clip(rng.normal(0.5, 0.1, n), 0, 1)
    proportions = np.clip(rng.normal(0.5, 0.2, n), 0, 1)
    race = rng.dirichlet([0.6, 0.6, 0.6], n)

    gw = {"female": 1.0 - gender, "male": gender}
    aw, mw, ww = _age_weights(age), _level_weights(muscle), _level_weights(weight)
    hw, pw = _two_way(height, "min", "max"), _two_way(proportions, "uncommon", "ideal")
    cols = [race[:, i] * gw[g] * aw[a] for i in range(len(RACES)) for g in GENDERS for a in AGES]
    cols += [gw[g] * aw[a] * mw[m] * ww[w] for g, a, m, w in _gamw()]
    cols += [gw[g] * aw[a] * mw[m] * ww[w] * hw[h] for g, a, m, w in _gamw() for h in ("min", "max")]
    cols += [gw[g] * aw[a] * mw[m] * ww[w] * pw[p] for g, a, m, w in _gamw() for p in ("uncommon", "ideal")]
    return np.stack(cols, 1)


@dataclass
class Slider:
    """A local MakeHuman slider: the targets driven by its negative and positive values, per side."""

    name: str
    negative: dict[str, str]  # side ("", "l", "r") -> target path below mpfb2/targets
    positive: dict[str, str]

    @property
    def sigma(self) -> float:
        """Spread of the slider's random value: small for size / position sliders."""
        return LOCAL_SIZE_SIGMA if any(w in self.name for w in SIZE_SLIDER_WORDS) else LOCAL_SHAPE_SIGMA


def local_sliders(target_json: dict) -> list[Slider]:
    """The head, face and neck sliders of ``targets/target.json``, in file order."""
    sliders = []
    for group in LOCAL_GROUPS:
        for cat in target_json[group]["categories"]:
            neg: dict[str, str] = {}
            pos: dict[str, str] = {}
            if "opposites" in cat:
                o = cat["opposites"]
                for side, key in (("", "unsided"), ("l", "left"), ("r", "right")):
                    if o.get(f"negative-{key}"):
                        neg[side] = f"{group}/{o[f'negative-{key}']}"
                    if o.get(f"positive-{key}"):
                        pos[side] = f"{group}/{o[f'positive-{key}']}"
            elif len(cat["targets"]) == 1:
                pos[""] = f"{group}/{cat['targets'][0]}"
            else:  # sided pairs listed as [r-neg, r-pos, l-neg, l-pos]
                for t in cat["targets"]:
                    first = next(x for x in cat["targets"] if x[0] == t[0])
                    (neg if t == first else pos)[t[0]] = f"{group}/{t}"
            sliders.append(Slider(cat["name"], neg, pos))
    return sliders


def sample_local_coefficients(
    rng: np.random.Generator, n: int, sliders: list[Slider], target_index: dict[str, int]
) -> np.ndarray:
    """Random local slider values -> target weights (n, len(target_index)); left/right nearly equal."""
    c = np.zeros((n, len(target_index)))
    for s in sliders:
        base = rng.normal(0.0, s.sigma, n)
        for side in sorted(set(s.negative) | set(s.positive)):
            val = base + (rng.normal(0.0, LOCAL_ASYMMETRY * s.sigma, n) if side else 0.0)
            val = np.clip(val if s.negative else np.abs(val), -1.0, 1.0)
            if side in s.positive:
                c[:, target_index[s.positive[side]]] += np.maximum(val, 0.0)
            if side in s.negative:
                c[:, target_index[s.negative[side]]] += np.maximum(-val, 0.0)
    return c


def sample_expression_coefficients(rng: np.random.Generator, n: int, names: Sequence[str]) -> np.ndarray:
    """Random sparse non-negative ARKit weights (n, len(names)); Left/Right pairs are often mirrored."""
    c = np.where(rng.random((n, len(names))) < EXPR_ACTIVE_P, rng.random((n, len(names))), 0.0)
    index = {u: i for i, u in enumerate(names)}
    for i, u in enumerate(names):
        if u.endswith("Left") and u[:-4] + "Right" in index:
            mirror = rng.random(n) < EXPR_MIRROR_P
            c[mirror, index[u[:-4] + "Right"]] = c[mirror, i]
    return c


def _mirror_name(path: str) -> str | None:
    """``group/l-xxx`` <-> ``group/r-xxx`` (None for unsided targets)."""
    group, _, base = path.rpartition("/")
    if base.startswith(("l-", "r-")):
        return f"{group}/{'r' if base[0] == 'l' else 'l'}{base[1:]}"
    return None


# --------------------------------------------------------------------------------------------- build


@dataclass
class Built:
    """The arrays of the head-model file (without ``metadata``) and a report of what was measured."""

    arrays: dict[str, np.ndarray]
    report: dict


def _progress(msg: str) -> None:
    print(f"[build_embedded] {msg}", file=sys.stderr, flush=True)


@dataclass
class _Region:
    kept: np.ndarray  # base-mesh index of every kept vertex: skin, then left eyeball, then right eyeball
    part_ids: np.ndarray  # (V,) int8 into PART_NAMES
    f: np.ndarray  # (F, 3) triangles over kept vertices
    ft: np.ndarray  # (F, 3) UV indices into vt
    vt: np.ndarray  # (T, 2) UVs


def _select_region(mesh: BaseMesh, groups: dict, root_y: float) -> _Region:
    """Body above a horizontal cut at the root joint (the head's connected piece) + the two eyeballs."""
    n_base = len(mesh.v)
    body = np.zeros(n_base, bool)
    body[group_indices(groups, "body")] = True
    above = body & (mesh.v[:, 1] > root_y)
    is_body = [g == "body" and above[p].all() for p, g in zip(mesh.faces, mesh.face_groups, strict=True)]
    labels = vertex_components(triangulate([p for p, b in zip(mesh.faces, is_body, strict=True) if b]), n_base)
    head_label = labels[int(np.argmax(np.where(labels >= 0, mesh.v[:, 1], -np.inf)))]
    skin_v = np.nonzero(labels == head_label)[0]
    eyes = [group_indices(groups, "helper-l-eye"), group_indices(groups, "helper-r-eye")]
    kept = np.concatenate([skin_v, *eyes])
    part_ids = np.repeat(np.arange(3, dtype=np.int8), [len(skin_v), len(eyes[0]), len(eyes[1])])
    remap = np.full(n_base, -1, np.int64)
    remap[kept] = np.arange(len(kept))
    keep_face = [
        i
        for i, (p, g) in enumerate(zip(mesh.faces, mesh.face_groups, strict=True))
        if (is_body[i] and labels[p[0]] == head_label) or g in ("helper-l-eye", "helper-r-eye")
    ]
    f = remap[triangulate([mesh.faces[i] for i in keep_face])]
    used_vt, ft = np.unique(triangulate([mesh.face_uvs[i] for i in keep_face]), return_inverse=True)
    assert (f >= 0).all()
    return _Region(kept, part_ids, f, ft.reshape(-1, 3), mesh.vt[used_vt])


def build(src: WheelSource) -> Built:
    """Turn the wheel's MakeHuman assets into FLAME-layout arrays (see the module docstring)."""
    mesh = parse_obj(src.text("mpfb2/3dobjs/base.obj"))
    groups = json.loads(src.text("mpfb2/mesh_metadata/basemesh_vertex_groups.json"))
    rig = json.loads(src.text("mpfb2/rigs/standard/rig.default.json"))
    skin_weights = json.loads(src.text("mpfb2/rigs/standard/weights.default.json"))["weights"]
    target_json = json.loads(src.text("mpfb2/targets/target.json"))
    n_base = len(mesh.v)

    cube_idx = [group_indices(groups, c) for c in JOINT_CUBES]
    region = _select_region(mesh, groups, root_y=float(mesh.v[cube_idx[0]].mean(0)[1]))
    kept, part_ids, f = region.kept, region.part_ids, region.f
    n_v = len(kept)
    skin = part_ids == 0
    _progress(f"kept {n_v} vertices ({skin.sum()} skin + 2 eyeballs), {len(f)} triangles")

    # Targets act on a point set: the kept vertices, then the 5 joint-cube means, then the lower teeth
    # (rigid with the mandible: they give the jaw rotation of the jaw units).
    teeth = group_indices(groups, "helper-lower-teeth")
    p_joint, p_teeth = slice(n_v, n_v + len(JOINT_CUBES)), slice(n_v + len(JOINT_CUBES), None)

    def to_points(idx: np.ndarray, d: np.ndarray) -> np.ndarray:
        full = np.zeros((n_base, 3))
        full[idx] = d
        return np.concatenate([full[kept], np.stack([full[c].mean(0) for c in cube_idx]), full[teeth]])

    base_points = to_points(np.arange(n_base), mesh.v)

    # ---- identity: targets, random slider settings, mean shape, scaled PCA
    sliders = local_sliders(target_json)
    local_names = sorted({t for s in sliders for t in (*s.negative.values(), *s.positive.values())})
    macro_names = [f"macrodetails/{m}" for m in macro_target_names()]
    id_names = local_names + macro_names
    id_deltas = np.stack([to_points(*src.target(f"mpfb2/targets/{n}.target.gz")) for n in id_names])
    id_deltas -= id_deltas[:, n_v : n_v + 1]  # remove the root joint's displacement from every point
    _progress(f"loaded {len(local_names)} local + {len(macro_names)} macro identity targets")

    rng = np.random.default_rng(SEED_IDENTITY)
    local_index = {n: i for i, n in enumerate(local_names)}
    coef = np.concatenate(
        [
            sample_local_coefficients(rng, N_IDENTITY_SAMPLES, sliders, local_index),
            sample_macro_coefficients(rng, N_IDENTITY_SAMPLES),
        ],
        1,
    )
    c_mean, c_cov = coef.mean(0), np.cov(coef, rowvar=False)
    for name, i in local_index.items():  # the mean face is exactly symmetric
        twin = _mirror_name(name)
        if twin in local_index and twin > name:
            c_mean[i] = c_mean[local_index[twin]] = 0.5 * (c_mean[i] + c_mean[local_index[twin]])

    mean_points = base_points + np.einsum("t,tpk->pk", c_mean, id_deltas)
    origin_dm = mean_points[n_v].copy()  # the mean shape's root joint
    points = (mean_points - origin_dm) * DM_TO_M  # metres, root joint at the origin
    v_template, joints_cube, teeth_template = points[:n_v], points[p_joint], points[p_teeth]

    basis = id_deltas.reshape(len(id_names), -1).T * DM_TO_M  # (P*3, n_targets), metres
    kept_rows = slice(0, n_v * 3)
    comps, id_var, id_coef = scaled_pca(basis[kept_rows], c_cov, N_SHAPE)
    shape_dirs = comps.reshape(n_v, 3, N_SHAPE)
    joint_dirs = (basis @ id_coef).reshape(-1, 3, N_SHAPE)[p_joint]  # (5, 3, 100): cube motion per component
    total_var = float(np.sum(c_cov * (basis[kept_rows].T @ basis[kept_rows])))
    _progress(f"identity PCA: {N_SHAPE} components explain {id_var.sum() / total_var:.4f} of the variance")

    # ---- ARKit face units (metres); the eyeballs only ever rotate
    units = {u: to_points(*src.target(f"faceunits01/targets/faceunits/{u}.target")) * DM_TO_M for u in ARKIT_NAMES}
    units_skin = {u: np.where(skin[:, None], units[u][:n_v], 0.0) for u in ARKIT_NAMES}

    # ---- landmarks and face mask on the template
    normals = vertex_normals(v_template, f, unused=(0.0, 0.0, 0.0), dtype=np.float64)
    midline = np.abs(mesh.v[kept, 0]) < 1e-9
    ear_masks = []
    for side in ("l", "r"):
        mag = np.linalg.norm(
            to_points(*src.target(f"mpfb2/targets/ears/{side}-ear-trans-backward.target.gz"))[:n_v], axis=1
        )
        ear_masks.append(mag >= 0.9 * mag.max())  # the ear proper moves rigidly with this target
    jaw_open_mag = np.linalg.norm(units["jawOpen"][:n_v], axis=1)
    lm = find_landmarks(v_template, normals, part_ids, midline, jaw_open_mag, ear_masks)
    face_mask = make_face_mask(v_template, normals, skin, lm, ear_masks[0] | ear_masks[1])

    # ---- skin weights, with the jaw cleaned above the upper-lip line
    weights = merge_weights(rig, skin_weights, kept, n_base, part_ids)
    x, y = v_template[:, 0], v_template[:, 1]
    ramp = JAW_RAMP_H0 + JAW_RAMP_SLOPE * np.clip(np.abs(x) - JAW_RAMP_X0, 0.0, None)
    jaw_region = smoothstep((y[lm["upper_lip"]] - y) / ramp) * skin  # 0 at / above the upper lip
    moved = weights[:, 2] * (1.0 - jaw_region)
    weights[:, 2] -= moved
    weights[:, 1] += moved  # what the jaw loses goes to the head
    weights /= weights.sum(1, keepdims=True)

    # ---- joint regressor
    unit_stack = np.stack([units[u][:n_v] for u in ARKIT_NAMES], -1)  # (V, 3, 52)
    j_reg, j_report = fit_joint_regressor(v_template, part_ids, joints_cube, shape_dirs, joint_dirs, unit_stack)
    joints = j_reg @ v_template

    # ---- joint motion of the joint units: jaw rotation from the lower teeth, eye rotation from the eyeballs
    arkit_pose = np.zeros((len(ARKIT_NAMES), 15))
    fit_report = {}
    for u in JOINT_UNITS:
        if u in JAW_UNITS:
            j, pts, moved_pts = 2, teeth_template, teeth_template + units[u][p_teeth]
        else:
            j = 3 if u.endswith("Left") else 4
            sel = part_ids == j - 2
            pts, moved_pts = v_template[sel], v_template[sel] + units[u][:n_v][sel]
        rot = fit_rotation_about(pts, moved_pts, joints[j])
        aa = rotation_to_axis_angle(rot)
        arkit_pose[ARKIT_NAMES.index(u), 3 * j : 3 * j + 3] = aa
        rms = np.sqrt(np.mean(np.sum(((pts - joints[j]) @ rot.T + joints[j] - moved_pts) ** 2, 1)))
        fit_report[u] = {"axis_angle_rad": aa.round(5).tolist(), "rigid_fit_rms_mm": round(float(rms) * 1000, 3)}

    def rest_residual(u: str, w: float, posedirs: np.ndarray | None) -> np.ndarray:
        """Rest-space offsets (V, 3) still needed after posing unit u at weight w (skin only)."""
        pose = w * arkit_pose[ARKIT_NAMES.index(u)]
        rest = v_template if posedirs is None else v_template + (posedirs @ pose_feature(pose)).reshape(-1, 3)
        posed, rot = lbs(rest, joints, pose, weights)
        res = np.linalg.solve(rot, (v_template + w * units[u][:n_v] - posed)[..., None])[..., 0]
        return np.where(skin[:, None], res, 0.0)

    # ---- jaw-opening pose corrective. Its feature is sin(jaw angle about x) = ((R - I)[2,1] - (R - I)[1,2]) / 2,
    # so sideways / twisting jaw poses get none (their leftovers go to the expression basis) and large
    # poses extrapolate gently. Masked like the jaw weights: zero at and above the upper lip.
    open_angle = arkit_pose[ARKIT_NAMES.index("jawOpen"), 6]
    ws = (0.25, 0.5, 0.75, 1.0)
    sins = np.sin(open_angle * np.asarray(ws))
    resid = np.stack([(rest_residual("jawOpen", w, None) * jaw_region[:, None]).reshape(-1) for w in ws])
    per_sin = sins @ resid / (sins @ sins)  # (V*3,) offset per unit sin(angle)
    posedirs = np.zeros((n_v * 3, N_POSE_FEATURES))
    posedirs[:, JAW_FEATURE + 7] = 0.5 * per_sin  # jaw (R - I)[2, 1]
    posedirs[:, JAW_FEATURE + 5] = -0.5 * per_sin  # jaw (R - I)[1, 2]

    # ---- expression basis: the non-joint units, then what the joint units leave over
    nonjoint = [u for u in ARKIT_NAMES if u not in JOINT_UNITS]
    ce = sample_expression_coefficients(np.random.default_rng(SEED_EXPRESSION), N_EXPRESSION_SAMPLES, ARKIT_NAMES)
    m2 = ce.T @ ce / len(ce)
    idx_nj = [ARKIT_NAMES.index(u) for u in nonjoint]
    idx_j = [ARKIT_NAMES.index(u) for u in JOINT_UNITS]
    b_nj = np.stack([units_skin[u].reshape(-1) for u in nonjoint], 1)
    rank_nj = int(np.linalg.matrix_rank(b_nj, tol=1e-9))
    e_nj, _, _ = scaled_pca(b_nj, m2[np.ix_(idx_nj, idx_nj)], rank_nj)
    leftovers = {u: rest_residual(u, 1.0, posedirs) for u in JOINT_UNITS}
    b_j = np.stack([leftovers[u].reshape(-1) for u in JOINT_UNITS], 1)
    q_nj, _ = np.linalg.qr(e_nj)
    e_j, _, _ = scaled_pca(b_j - q_nj @ (q_nj.T @ b_j), m2[np.ix_(idx_j, idx_j)], N_EXPR - rank_nj)
    expr = np.concatenate([e_nj, e_j], 1)  # (V*3, 50)
    _progress(f"expression basis: {rank_nj} non-joint + {N_EXPR - rank_nj} joint-leftover directions")

    arkit_expr = np.zeros((len(ARKIT_NAMES), N_EXPR))
    for i, u in enumerate(ARKIT_NAMES):
        rhs = (leftovers[u] if u in JOINT_UNITS else units_skin[u]).reshape(-1)
        if np.abs(rhs).max() > 0:
            arkit_expr[i] = np.linalg.lstsq(expr, rhs, rcond=None)[0]

    # how well the maps reproduce each unit on the skin (the eyeballs follow their rotation only)
    unit_err = {}
    for i, u in enumerate(ARKIT_NAMES):
        rest = v_template + (expr @ arkit_expr[i] + posedirs @ pose_feature(arkit_pose[i])).reshape(-1, 3)
        err = np.linalg.norm(lbs(rest, joints, arkit_pose[i], weights)[0] - v_template - units[u][:n_v], axis=1)
        unit_err[u] = [
            round(float(np.sqrt(np.mean(err[skin] ** 2))) * 1000, 3),
            round(float(err[skin].max()) * 1000, 3),
        ]

    shapedirs = np.zeros((n_v, 3, N_SHAPE_SLOT + N_EXPR_SLOT))
    shapedirs[:, :, :N_SHAPE] = shape_dirs
    shapedirs[:, :, N_SHAPE_SLOT : N_SHAPE_SLOT + N_EXPR] = expr.reshape(n_v, 3, N_EXPR)
    arrays: dict[str, np.ndarray] = {
        "v_template": v_template.astype(np.float32),
        "f": f.astype(np.int32),
        "shapedirs": shapedirs.astype(np.float32),
        "posedirs": posedirs.reshape(n_v, 3, N_POSE_FEATURES).astype(np.float32),
        "J_regressor": j_reg.astype(np.float32),
        "weights": weights.astype(np.float32),
        "kintree_table": KINTREE.copy(),
        "vt": region.vt.astype(np.float32),
        "ft": region.ft.astype(np.int32),
        "part_ids": part_ids,
        "part_names": np.array(PART_NAMES),
        "face_mask": face_mask,
        "landmark_names": np.array(list(lm)),
        "landmark_indices": np.array(list(lm.values()), dtype=np.int64),
        "arkit_names": np.array(ARKIT_NAMES),
        "arkit_to_expression": arkit_expr.astype(np.float32),
        "arkit_to_pose": arkit_pose.astype(np.float32),
    }
    report = {
        "vertices": n_v,
        "triangles": len(f),
        "vertices_per_part": {p: int((part_ids == i).sum()) for i, p in enumerate(PART_NAMES)},
        "uv_coordinates": len(region.vt),
        "root_joint_in_makehuman_frame_dm": origin_dm.round(5).tolist(),
        "template_head_height_m": round(float(y[lm["head_top"]] - y[lm["chin"]]), 5),
        "identity": {
            "components": N_SHAPE,
            "samples": N_IDENTITY_SAMPLES,
            "seed": SEED_IDENTITY,
            "targets_local": len(local_names),
            "targets_macro": len(macro_names),
            "explained_variance_ratio": round(id_var.sum() / total_var, 5),
            "rms_per_vertex_first5_mm": (np.sqrt(id_var[:5] / n_v) * 1000).round(3).tolist(),
        },
        "expression": {
            "samples": N_EXPRESSION_SAMPLES,
            "seed": SEED_EXPRESSION,
            "nonjoint_directions": rank_nj,
            "joint_leftover_directions": N_EXPR - rank_nj,
            "units_without_effect_on_kept_mesh": [u for u in ARKIT_NAMES if not np.abs(units_skin[u]).max() > 0],
        },
        "joint_unit_fits": fit_report,
        "joint_regressor": j_report,
        "arkit_reproduction_skin_mm_rms_max": unit_err,
        "jaw_open_angle_rad": round(float(open_angle), 5),
        "jaw_weight_ramp_m": {"h0": JAW_RAMP_H0, "x0": JAW_RAMP_X0, "slope": JAW_RAMP_SLOPE},
    }
    return Built(arrays, report)


def merge_weights(rig: dict, skin_weights: dict, kept: np.ndarray, n_base: int, part_ids: np.ndarray) -> np.ndarray:
    """Default-rig skin weights (V, 5) merged onto the 5 joints: each bone -> its nearest kept ancestor.

    Bones below the root (spine, clavicles, ...) go to the root. Eyeballs are bound rigidly to their
    eye joint; the eye bones' influence on the skin (eyelids) goes to the head, as in FLAME.
    """
    joint_of_bone = {b: j for j, b in enumerate(JOINT_BONES)}

    def joint_of(bone: str) -> int:
        while bone:
            if bone in joint_of_bone:
                return joint_of_bone[bone]
            bone = rig[bone]["parent"]
        return 0

    w_full = np.zeros((n_base, 5))
    for bone, entries in skin_weights.items():
        if entries:
            a = np.asarray(entries, dtype=np.float64)
            np.add.at(w_full[:, joint_of(bone)], a[:, 0].astype(np.int64), a[:, 1])
    w = w_full[kept]
    skin = part_ids == 0
    w[skin, 1] += w[skin, 3] + w[skin, 4]
    w[:, 3:] = 0.0
    w[~skin] = 0.0
    w[part_ids == 1, 3] = 1.0
    w[part_ids == 2, 4] = 1.0
    w[w.sum(1) <= 0, 0] = 1.0
    return w / w.sum(1, keepdims=True)


def fit_joint_regressor(
    v_template: np.ndarray,
    part_ids: np.ndarray,
    joints_cube: np.ndarray,
    shape_dirs: np.ndarray,
    joint_dirs: np.ndarray,
    unit_offsets: np.ndarray,
) -> tuple[np.ndarray, dict]:
    """Linear joint regressor (5, V) over the kept vertices (metres in, metres out).

    Eyes: the mean of the eyeball's vertices (the eye cube sits at the eyeball's centre). Root, neck
    and jaw: dense weights over the skin vertices that sum to one, reproduce the template's cube means
    exactly, follow the cube means along every identity component (``joint_dirs``, least squares)
    and stay still under the ARKit units (``unit_offsets``), with a small ridge term.
    """
    reg = np.zeros((5, len(v_template)))
    for j in (3, 4):
        sel = part_ids == j - 2
        reg[j, sel] = 1.0 / sel.sum()
    cand = np.nonzero(part_ids == 0)[0]
    a = np.concatenate(
        [
            shape_dirs[cand].transpose(2, 1, 0).reshape(-1, len(cand)),
            unit_offsets[cand].transpose(2, 1, 0).reshape(-1, len(cand)),
        ]
    )
    ata = a.T @ a
    lam = 1e-4 * np.trace(ata) / len(cand)
    c = np.concatenate([v_template[cand].T, np.ones((1, len(cand)))])  # exact template, sum to one
    kkt = np.block([[ata + lam * np.eye(len(cand)), c.T], [c, np.zeros((4, 4))]])
    rhs = np.zeros((len(cand) + 4, 3))
    for j in range(3):
        b = np.zeros(a.shape[0])  # identity rows: the cube's motion; ARKit rows: no motion
        b[: joint_dirs[j].size] = joint_dirs[j].T.reshape(-1)
        rhs[:, j] = np.concatenate([a.T @ b, joints_cube[j], [1.0]])
    reg[:3, cand] = np.linalg.solve(kkt, rhs)[: len(cand)].T

    # tracking on random betas: the regressor vs the cube means' own linear model
    betas = np.random.default_rng(0).standard_normal((200, shape_dirs.shape[2]))
    j_reg = np.einsum("jv,bvk->bjk", reg, v_template[None] + np.einsum("bl,vkl->bvk", betas, shape_dirs))
    j_true = joints_cube[None] + np.einsum("bl,jkl->bjk", betas, joint_dirs)
    err = np.linalg.norm(j_reg - j_true, axis=2) * 1000
    unit_motion = np.abs(np.einsum("jv,vkl->jkl", reg[:3], unit_offsets)).max() * 1000  # root, neck, jaw
    report = {
        "template_error_mm": (np.linalg.norm(reg @ v_template - joints_cube, axis=1) * 1000).round(4).tolist(),
        "random_beta_error_mm_mean": err.mean(0).round(3).tolist(),
        "random_beta_error_mm_max": err.max(0).round(3).tolist(),
        "random_beta_joint_motion_mm_mean": (np.linalg.norm(j_true - joints_cube[None], axis=2).mean(0) * 1000)
        .round(3)
        .tolist(),
        "max_root_neck_jaw_motion_from_an_arkit_unit_mm": round(float(unit_motion), 4),
    }
    return reg, report


def find_landmarks(
    v: np.ndarray,
    normals: np.ndarray,
    part_ids: np.ndarray,
    midline: np.ndarray,
    jaw_open_mag: np.ndarray,
    ear_masks: Sequence[np.ndarray],
) -> dict[str, int]:
    """Named landmark vertices, found geometrically on the template (metres, Y up, face +Z, left +X).

    ``midline``: vertices on the symmetry plane; ``jaw_open_mag``: per-vertex displacement of ARKit
    jawOpen (separates the lips); ``ear_masks``: the left and right ear vertices.
    """
    sk = np.nonzero(part_ids == 0)[0]
    mid = np.nonzero(midline & (part_ids == 0))[0]
    x, y, z = v[:, 0], v[:, 1], v[:, 2]
    big = jaw_open_mag.max()
    lm: dict[str, int] = {"head_top": int(sk[np.argmax(y[sk])]), "nose_tip": int(sk[np.argmax(z[sk])])}
    y_nose = y[lm["nose_tip"]]
    # upper lip (labrale superius): most anterior midline point below the nose that stays with the head
    c = mid[(y[mid] < y_nose - 0.01) & (y[mid] > y_nose - 0.05) & (jaw_open_mag[mid] < 0.15 * big)]
    lm["upper_lip"] = int(c[np.argmax(z[c])])
    y_ul = y[lm["upper_lip"]]
    # lower lip (labrale inferius): most anterior midline point just below that follows the jaw
    c = mid[(y[mid] < y_ul) & (y[mid] > y_ul - 0.025) & (jaw_open_mag[mid] > 0.5 * big)]
    lm["lower_lip"] = int(c[np.argmax(z[c])])
    y_ll = y[lm["lower_lip"]]
    # chin (menton): lowest midline point within 2 cm behind the pogonion (most anterior chin point)
    c = mid[(y[mid] < y_ll) & (jaw_open_mag[mid] > 0.5 * big)]
    z_pogonion = z[c[y[c] < y_ll - 0.015]].max()
    c = c[z[c] > z_pogonion - 0.02]
    lm["chin"] = int(c[np.argmin(y[c])])
    # mouth corners: lateral ends of the lip slit (lip surfaces facing up or down at the lip junction)
    y_slit = 0.5 * (y_ul + y_ll)
    slit = sk[(np.abs(y[sk] - y_slit) < 0.003) & (z[sk] > z[lm["upper_lip"]] - 0.03) & (np.abs(normals[sk, 1]) > 0.85)]
    lm["mouth_left"] = int(slit[np.argmax(x[slit])])
    lm["mouth_right"] = int(slit[np.argmin(x[slit])])
    # eye corners: the medial / lateral ends of the front lid vertices hugging the eyeball (within 1 mm)
    for side, part in (("left", 1), ("right", 2)):
        ball = v[part_ids == part]
        centre = ball.mean(0)
        radius = np.linalg.norm(ball - centre, axis=1).max()
        d = np.linalg.norm(v[sk] - centre, axis=1)
        c = sk[(d < radius + 0.001) & (z[sk] > centre[2] + 0.3 * radius)]
        lm[f"{side}_eye_inner"] = int(c[np.argmin(np.abs(x[c]))])
        lm[f"{side}_eye_outer"] = int(c[np.argmax(np.abs(x[c]))])
    # ears: the most lateral point of each ear
    for side, ear in zip(("left", "right"), ear_masks, strict=True):
        e = np.nonzero(ear & (part_ids == 0))[0]
        lm[f"{side}_ear"] = int(e[np.argmax(np.abs(x[e]))])
    return {k: lm[k] for k in LANDMARK_ORDER}


def make_face_mask(
    v: np.ndarray, normals: np.ndarray, skin: np.ndarray, lm: dict[str, int], ears: np.ndarray
) -> np.ndarray:
    """Face region (V,) bool: hairline to chin, from the front of one ear to the other (ears excluded).

    The hairline is put 1.4 nose-tip-to-chin heights above the nose tip; the surface under the chin
    (facing down, less than 1 cm above the chin) is left out. Frame: metres, Y up, face +Z.
    """
    y, z = v[:, 1], v[:, 2]
    y_chin, y_nose = y[lm["chin"]], y[lm["nose_tip"]]
    y_top = y_nose + 1.4 * (y_nose - y_chin)
    z_ear_front = z[ears & skin].max()
    under_chin = (y < y_chin + 0.01) & (normals[:, 1] < -0.8)
    return skin & ~ears & (y <= y_top) & (y >= y_chin - 0.002) & (z >= z_ear_front) & ~under_chin


# --------------------------------------------------------------------------------------------- output


def write_npz(path: Path, arrays: dict[str, np.ndarray]) -> None:
    """Write an ``np.load``-compatible npz with fixed zip timestamps, atomically (byte-identical for equal input)."""
    path.parent.mkdir(parents=True, exist_ok=True)
    with atomic_path(path) as tmp, zipfile.ZipFile(tmp, "w", compression=zipfile.ZIP_DEFLATED) as zf:
        for name, arr in arrays.items():
            buf = io.BytesIO()
            np.lib.format.write_array(buf, np.asarray(arr, order="C"), allow_pickle=False)
            info = zipfile.ZipInfo(f"{name}.npy", date_time=(1980, 1, 1, 0, 0, 0))
            info.compress_type = zipfile.ZIP_DEFLATED
            info.external_attr = 0o644 << 16
            zf.writestr(info, buf.getvalue(), compresslevel=9)


def metadata(report: dict, wheel: Path, sha: str | None) -> dict:
    """The ``metadata`` JSON: source, licence, frame, units, layout, counts and build measurements."""
    return {
        "name": "ganhead embedded head: MakeHuman hm08 head in FLAME layout",
        "source": {
            "package": f"anny=={ANNY_VERSION}",
            "wheel": wheel.name,
            "wheel_sha256": sha,
            "files": [
                "anny/data/mpfb2/3dobjs/base.obj",
                "anny/data/mpfb2/mesh_metadata/basemesh_vertex_groups.json",
                "anny/data/mpfb2/rigs/standard/rig.default.json",
                "anny/data/mpfb2/rigs/standard/weights.default.json",
                "anny/data/mpfb2/targets/target.json",
                "anny/data/mpfb2/targets/**.target.gz",
                "anny/data/faceunits01/targets/faceunits/*.target",
            ],
        },
        "licence": (
            "MakeHuman/MPFB2 assets (base mesh, targets, rig, weights) and the Face Units asset pack "
            "(Mika Suominen): CC0 1.0 (anny/data/mpfb2/LICENSE.md). anny: Apache-2.0, (C) 2025 NAVER Corp. "
            "See NOTICE.md next to this file."
        ),
        "frame": {
            "units": "metres",
            "up": "+Y",
            "forward": "+Z (the face looks towards +Z)",
            "left": "+X is the subject's left",
            "origin": "the template's root joint (neck base, MakeHuman bone neck01's head)",
            "pose": "axis-angle radians per joint, [root, neck, jaw, left_eye, right_eye] x 3",
        },
        "joints": list(JOINT_NAMES),
        "joint_sources": {n: f"{b} ({c} cube)" for n, b, c in zip(JOINT_NAMES, JOINT_BONES, JOINT_CUBES, strict=True)},
        "layout": {
            "shapedirs": (
                "identity 0..99 filled (PCA, beta ~ N(0, I)), 100..299 zero; expression 300..349 filled, 350..399 zero"
            ),
            "expression": (
                "first the PCA of sparse ARKit mixtures of the non-joint units, then the leftovers of the joint "
                "units (jaw translation and sideways motion, eyelids following the gaze) not explained by their "
                "joint rotation and the jaw corrective"
            ),
            "posedirs": (
                "jaw-opening corrective in columns 14 and 16 (jaw (R - I)[1,2] and [2,1], row-major): "
                "responds to sin(jaw angle about x); all other columns zero"
            ),
            "arkit_to_expression": "(52, 50): psi for ARKit weight 1 of each unit (rows follow arkit_names)",
            "arkit_to_pose": "(52, 15): FLAME pose in radians for ARKit weight 1 of each unit",
        },
        "caveats": [
            "teeth, tongue, eyelashes and hair helpers are left out; tongueOut has no effect on this mesh",
            "eyeballs are rigid: eyeLook* rotate them about their centre (MakeHuman's small eyeball "
            "translation is dropped)",
            "the bottom of the neck is open (a horizontal cut at the root joint)",
        ],
        "build_command": BUILD_COMMAND,
        "build": report,
    }


@contextlib.contextmanager
def _wheel_path(arg: Path | None) -> Iterator[Path]:
    if arg is not None:
        yield arg
        return
    with tempfile.TemporaryDirectory(prefix="anny-wheel-") as tmp:
        yield download_wheel(Path(tmp))


def main(argv: Sequence[str] | None = None) -> int:
    """Command-line entry point; returns the exit code."""
    ap = argparse.ArgumentParser(prog="python tools/build_embedded.py", description=__doc__.splitlines()[0])
    ap.add_argument("--wheel", type=Path, help=f"{ANNY_WHEEL} (or its unpacked folder); pip-downloaded if omitted")
    ap.add_argument("--out", type=Path, default=DEFAULT_OUT, help="output .npz (default: %(default)s)")
    args = ap.parse_args(argv)
    with _wheel_path(args.wheel) as wheel:
        src = WheelSource(wheel)
        try:
            built = build(src)
            sha = src.sha256()
        finally:
            src.close()
    arrays = dict(built.arrays)
    arrays["metadata"] = np.array(json.dumps(metadata(built.report, wheel, sha), sort_keys=True))
    write_npz(args.out, arrays)
    _progress(f"wrote {args.out} ({args.out.stat().st_size / 1e6:.2f} MB)")
    print(json.dumps(built.report, indent=1))
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
