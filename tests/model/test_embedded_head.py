"""User-visible facts about the embedded head model (pipeline/model/data/head_model.npz).

Numpy only (plus trimesh for watertightness), with a small FLAME LBS written here, so the file is
checked independently of the torch layer. Frame: metres, Y up, face towards +Z, subject's left +X.
"""

from __future__ import annotations

import json
import os
import sys
from pathlib import Path

import numpy as np
import pytest

import pipeline
from pipeline.testing.tools import missing_tool

NPZ = Path(pipeline.__file__).parent / "model" / "data" / "head_model.npz"
ROOT = Path(__file__).resolve().parents[2]
ARKIT_52 = (
    "eyeBlinkLeft eyeLookDownLeft eyeLookInLeft eyeLookOutLeft eyeLookUpLeft eyeSquintLeft eyeWideLeft "
    "eyeBlinkRight eyeLookDownRight eyeLookInRight eyeLookOutRight eyeLookUpRight eyeSquintRight eyeWideRight "
    "jawForward jawLeft jawRight jawOpen "
    "mouthClose mouthFunnel mouthPucker mouthLeft mouthRight mouthSmileLeft mouthSmileRight mouthFrownLeft "
    "mouthFrownRight mouthDimpleLeft mouthDimpleRight mouthStretchLeft mouthStretchRight mouthRollLower "
    "mouthRollUpper mouthShrugLower mouthShrugUpper mouthPressLeft mouthPressRight mouthLowerDownLeft "
    "mouthLowerDownRight mouthUpperUpLeft mouthUpperUpRight "
    "browDownLeft browDownRight browInnerUp browOuterUpLeft browOuterUpRight "
    "cheekPuff cheekSquintLeft cheekSquintRight noseSneerLeft noseSneerRight tongueOut"
).split()
LANDMARKS = (
    "head_top chin nose_tip upper_lip lower_lip mouth_left mouth_right left_eye_outer right_eye_outer "
    "left_eye_inner right_eye_inner left_ear right_ear"
).split()
PARENTS = (-1, 0, 1, 1, 1)


@pytest.fixture(scope="module")
def m() -> dict[str, np.ndarray]:
    with np.load(NPZ, allow_pickle=False) as z:
        return {k: z[k] for k in z.files}


@pytest.fixture(scope="module")
def lm(m: dict[str, np.ndarray]) -> dict[str, int]:
    return {str(n): int(i) for n, i in zip(m["landmark_names"], m["landmark_indices"], strict=True)}


# ------------------------------------------------------------------ a small numpy FLAME (metres)


def rodrigues(r: np.ndarray) -> np.ndarray:
    r = r.reshape(-1, 3)
    out = np.tile(np.eye(3), (len(r), 1, 1))
    for i, v in enumerate(r):
        a = np.linalg.norm(v)
        if a < 1e-12:
            continue
        k = v / a
        kx = np.array([[0, -k[2], k[1]], [k[2], 0, -k[0]], [-k[1], k[0], 0]])
        out[i] = np.eye(3) + np.sin(a) * kx + (1 - np.cos(a)) * kx @ kx
    return out


def flame(
    m: dict[str, np.ndarray],
    betas: np.ndarray | None = None,
    psi: np.ndarray | None = None,
    pose: np.ndarray | None = None,
) -> np.ndarray:
    """Posed vertices (V, 3): FLAME's blend shapes, joint regression, pose correctives and LBS."""
    coeffs = np.zeros(m["shapedirs"].shape[2])
    if betas is not None:
        coeffs[: len(betas)] = betas
    if psi is not None:
        coeffs[300 : 300 + len(psi)] = psi
    v = m["v_template"].astype(np.float64) + m["shapedirs"].astype(np.float64) @ coeffs
    joints = m["J_regressor"].astype(np.float64) @ v
    pose = np.zeros(15) if pose is None else np.asarray(pose, dtype=np.float64)
    rots = rodrigues(pose)
    feature = (rots[1:] - np.eye(3)).reshape(-1)
    v = v + (m["posedirs"].reshape(-1, 36).astype(np.float64) @ feature).reshape(-1, 3)
    g = np.zeros((5, 4, 4))
    for j in range(5):
        local = np.eye(4)
        local[:3, :3] = rots[j]
        local[:3, 3] = joints[j] - (joints[PARENTS[j]] if PARENTS[j] >= 0 else 0)
        g[j] = local if PARENTS[j] < 0 else g[PARENTS[j]] @ local
    g[:, :3, 3] -= np.einsum("jab,jb->ja", g[:, :3, :3], joints)
    t = np.einsum("vj,jab->vab", m["weights"].astype(np.float64), g)
    return np.einsum("vab,vb->va", t[:, :3, :3], v) + t[:, :3, 3]


def arkit(m: dict[str, np.ndarray], **weights: float) -> np.ndarray:
    w = np.zeros(len(m["arkit_names"]))
    names = [str(n) for n in m["arkit_names"]]
    for name, value in weights.items():
        w[names.index(name)] = value
    return flame(m, psi=w @ m["arkit_to_expression"], pose=w @ m["arkit_to_pose"])


def head_height(v: np.ndarray, lm: dict[str, int]) -> float:
    return float(v[lm["head_top"], 1] - v[lm["chin"], 1])


# ------------------------------------------------------------------ layout


def test_file_is_small_and_loads_without_pickle() -> None:
    assert NPZ.stat().st_size <= 15 * 1024 * 1024
    with np.load(NPZ, allow_pickle=False) as z:
        assert "metadata" in z.files


def test_flame_keys_and_shapes(m: dict[str, np.ndarray]) -> None:
    n_v, n_f = len(m["v_template"]), len(m["f"])
    assert 3000 < n_v < 8000 and n_f > n_v
    expected = {
        "v_template": (n_v, 3),
        "f": (n_f, 3),
        "shapedirs": (n_v, 3, 400),
        "posedirs": (n_v, 3, 36),
        "J_regressor": (5, n_v),
        "weights": (n_v, 5),
        "kintree_table": (2, 5),
        "ft": (n_f, 3),
        "part_ids": (n_v,),
        "face_mask": (n_v,),
        "arkit_names": (52,),
        "arkit_to_expression": (52, 50),
        "arkit_to_pose": (52, 15),
    }
    for key, shape in expected.items():
        assert m[key].shape == shape, key
    assert m["f"].dtype == np.int32 and m["ft"].dtype == np.int32
    assert m["f"].min() == 0 and m["f"].max() == n_v - 1
    assert m["ft"].max() < len(m["vt"]) and m["vt"].shape[1] == 2
    assert np.all((m["vt"] >= 0) & (m["vt"] <= 1))
    assert m["kintree_table"].tolist() == [[4294967295, 0, 1, 1, 1], [0, 1, 2, 3, 4]]
    for key in ("v_template", "shapedirs", "posedirs", "J_regressor", "weights"):
        assert np.isfinite(m[key].astype(np.float64)).all(), key


def test_unused_columns_are_zero_and_used_ones_are_not(m: dict[str, np.ndarray]) -> None:
    s = m["shapedirs"]
    assert not s[:, :, 100:300].any()
    assert not s[:, :, 350:400].any()
    assert (np.abs(s[:, :, :100]).max(axis=(0, 1)) > 0).all()
    assert (np.abs(s[:, :, 300:350]).max(axis=(0, 1)) > 0).all()
    # identity components are ordered by variance
    var = (s[:, :, :100].astype(np.float64) ** 2).sum(axis=(0, 1))
    assert np.all(np.diff(var) <= 1e-12 + 1e-6 * var[:-1])
    assert np.abs(m["posedirs"]).max() > 0  # at least the jaw corrective


def test_weights_and_regressor(m: dict[str, np.ndarray]) -> None:
    w = m["weights"].astype(np.float64)
    assert (w >= 0).all()
    np.testing.assert_allclose(w.sum(1), 1.0, atol=1e-5)
    np.testing.assert_allclose(m["J_regressor"].astype(np.float64).sum(1), 1.0, atol=1e-4)


def test_metadata_and_names(m: dict[str, np.ndarray], lm: dict[str, int]) -> None:
    meta = json.loads(str(m["metadata"]))
    assert meta["frame"]["units"] == "metres"
    assert "CC0" in meta["licence"] and meta["source"]["package"] == "anny==0.6.2"
    assert [str(n) for n in m["arkit_names"]] == ARKIT_52
    assert set(LANDMARKS) <= set(lm)
    assert [str(p) for p in m["part_names"]] == ["skin", "left_eye", "right_eye"]


# ------------------------------------------------------------------ frame and geometry


def test_frame_metres_y_up_face_plus_z_left_plus_x(m: dict[str, np.ndarray], lm: dict[str, int]) -> None:
    v = m["v_template"].astype(np.float64)
    assert 0.18 <= head_height(v, lm) <= 0.30
    joints = m["J_regressor"].astype(np.float64) @ v
    np.testing.assert_allclose(joints[0], 0.0, atol=1e-4)  # origin at the root joint (neck base)
    assert v[lm["head_top"], 1] > joints[1, 1] > joints[0, 1]  # Y up
    assert v[lm["nose_tip"], 2] == pytest.approx(v[:, 2].max())  # the face looks towards +Z
    assert v[lm["left_eye_outer"], 0] > 0 > v[lm["right_eye_outer"], 0]  # subject's left at +X
    assert joints[3, 0] > 0 > joints[4, 0]
    for i, name in ((1, "left_eye"), (2, "right_eye")):
        ball = v[m["part_ids"] == i]
        np.testing.assert_allclose(joints[i + 2], ball.mean(0), atol=1e-6, err_msg=name)


def test_eyeballs_are_closed_and_faces_point_outwards(m: dict[str, np.ndarray], lm: dict[str, int]) -> None:
    trimesh = pytest.importorskip("trimesh")
    v, f, part = m["v_template"].astype(np.float64), m["f"], m["part_ids"]
    for i in (1, 2):
        sub = f[(part[f] == i).all(1)]
        assert len(sub) > 0 and not ((part[f] == i).any(1) & ~(part[f] == i).all(1)).any()
        ball = trimesh.Trimesh(v, sub, process=False)
        ball.remove_unreferenced_vertices()
        assert ball.is_watertight and ball.is_winding_consistent
        assert ball.volume > 0  # counter-clockwise from outside
    normals = trimesh.Trimesh(v, f, process=False).vertex_normals
    assert normals[lm["nose_tip"], 2] > 0.8


def test_random_betas_give_varied_plausible_heads(m: dict[str, np.ndarray], lm: dict[str, int]) -> None:
    rng = np.random.default_rng(0)
    heads = [flame(m, betas=rng.standard_normal(100)) for _ in range(20)]
    for v in heads:
        assert np.isfinite(v).all()
        assert 0.18 <= head_height(v, lm) <= 0.30
    diffs = [np.abs(a - b).max() for i, a in enumerate(heads) for b in heads[i + 1 :]]
    assert min(diffs) > 0.002  # every pair differs by more than 2 mm somewhere
    assert np.std([head_height(v, lm) for v in heads]) > 0.003


def test_regressor_tracks_joints_under_identity(m: dict[str, np.ndarray]) -> None:
    v0 = m["v_template"].astype(np.float64)
    j_reg = m["J_regressor"].astype(np.float64)
    for beta in np.random.default_rng(1).standard_normal((5, 100)):
        v = v0 + m["shapedirs"][:, :, :100].astype(np.float64) @ beta
        joints = j_reg @ v
        lo, hi = v.min(0), v.max(0)
        assert ((joints[1:] > lo) & (joints[1:] < hi)).all()  # neck, jaw and eyes stay inside the head
        assert np.linalg.norm(joints[0]) < 0.002  # the root stays at the neck base


# ------------------------------------------------------------------ jaw, ARKit


def test_jaw_rotation_moves_only_below_the_upper_lip(m: dict[str, np.ndarray], lm: dict[str, int]) -> None:
    v0 = flame(m)
    pose = np.zeros(15)
    pose[6] = 0.3  # jaw, about +X: opens the mouth
    moved = np.linalg.norm(flame(m, pose=pose) - v0, axis=1)
    above = v0[:, 1] > v0[lm["upper_lip"], 1]
    assert moved[above].max() < 1e-4  # < 0.1 mm, pose corrective included
    assert moved[lm["chin"]] > 0.01 and moved[lm["lower_lip"]] > 0.01
    assert moved[lm["mouth_left"]] > 0.001 and moved[lm["mouth_right"]] > 0.001


def test_arkit_jaw_open_lowers_the_chin(m: dict[str, np.ndarray], lm: dict[str, int]) -> None:
    v0 = flame(m)
    v = arkit(m, jawOpen=1.0)
    assert v[lm["chin"], 1] < v0[lm["chin"], 1] - 0.01
    assert np.linalg.norm(v[lm["head_top"]] - v0[lm["head_top"]]) < 1e-4
    jaw_angle = np.asarray(m["arkit_to_pose"])[[str(n) for n in m["arkit_names"]].index("jawOpen"), 6]
    assert 0.1 < jaw_angle < 0.6


def test_arkit_smile_left_moves_the_left_mouth_corner(m: dict[str, np.ndarray], lm: dict[str, int]) -> None:
    v0 = flame(m)
    d = np.linalg.norm(arkit(m, mouthSmileLeft=1.0) - v0, axis=1)
    assert d[lm["mouth_left"]] > 0.003
    assert d[lm["mouth_left"]] > 5 * d[lm["mouth_right"]]
    assert v0[lm["mouth_left"], 0] > 0


def test_arkit_eye_look_rotates_only_its_eyeball(m: dict[str, np.ndarray]) -> None:
    v0 = flame(m)
    v = arkit(m, eyeLookUpLeft=1.0)
    left, right = m["part_ids"] == 1, m["part_ids"] == 2
    front = left & (v0[:, 2] > v0[left, 2].mean())
    assert (v[front, 1] - v0[front, 1]).mean() > 0.001  # the left pupil goes up
    assert np.abs(v[right] - v0[right]).max() < 1e-6


def test_face_mask_covers_the_face_only(m: dict[str, np.ndarray], lm: dict[str, int]) -> None:
    mask = m["face_mask"]
    assert mask.dtype == bool
    for name in ("nose_tip", "upper_lip", "lower_lip", "left_eye_inner", "right_eye_outer"):
        assert mask[lm[name]], name
    assert not mask[lm["head_top"]] and not mask[lm["left_ear"]]
    assert not mask[m["part_ids"] > 0].any()


def test_rebuild_is_byte_identical(tmp_path: Path) -> None:
    """The committed npz is what the build script makes from the anny wheel, up to float round-off.

    CI downloads the wheel (.ci/run sets ANNY_WHEEL) and fails without it; elsewhere it skips.
    """
    import importlib.util

    spec = importlib.util.spec_from_file_location("build_embedded", ROOT / "tools" / "build_embedded.py")
    assert spec is not None and spec.loader is not None
    tool = importlib.util.module_from_spec(spec)
    sys.modules["build_embedded"] = tool  # its dataclasses look their module up
    spec.loader.exec_module(tool)
    main = tool.main

    if not os.environ.get("ANNY_WHEEL"):
        missing_tool("ANNY_WHEEL is not set: point it at `pip download --no-deps anny==0.6.2` (.ci/run does)")
    out = tmp_path / "head_model.npz"
    assert main(["--wheel", os.environ["ANNY_WHEEL"], "--out", str(out)]) == 0
    rebuilt, committed = np.load(out, allow_pickle=False), np.load(NPZ, allow_pickle=False)
    assert sorted(rebuilt.files) == sorted(committed.files)
    for key in committed.files:
        new, old = rebuilt[key], committed[key]
        assert (new.dtype, new.shape) == (old.dtype, old.shape), key
        if new.dtype.kind == "f":
            # BLAS kernels differ between CPUs in the last bits of a sum (7e-12 m in the float64
            # shapedirs, one float32 ulp in J_regressor on one dev VM); more is a real change.
            scale = max(1.0, float(np.abs(old).max(initial=0.0)))
            atol = scale * max(1e-9, 4 * float(np.finfo(old.dtype).eps))
            np.testing.assert_allclose(new, old, rtol=0, atol=atol, err_msg=key)
        else:
            assert np.array_equal(new, old), key
