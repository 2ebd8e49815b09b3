"""The prepared training cache, read for GANHead's two stages (docs/model.md §5.1).

Input: the folder written by ``ganhead data prepare`` (`pipeline.data.prepare`): ``index.json``
and one ``<id>.npz`` per scan, in the head model's metric frame. Points are mapped to the model
frame (``x = 6 · (x_m − origin)``, `pipeline.model.deformer.ModelFrame`) when a scan is loaded.

Per step, as the reference's data module does:

- the epoch holds ``items_per_scan`` (10) items per scan, shuffled once per epoch; a batch is
  the next ``batch_size`` items, item // 10 being the scan (its code row);
- stage 1, per scan: 2000 points drawn uniformly from the near-surface half of the stored
  occupancy points and 250 from the uniform half, with labels and, for near-surface points, the
  nearest head-model vertex whose W, P, E are the LBS pseudo-GT (kept within GANHead's radius,
  0.316 of its ×6 units); plus the 4 × 5 jittered bone positions of the first-epoch bone loss;
- stage 2, per scan: 2000 of the stored surface points with normals and colours (mapped from
  [0, 1] to T's [−1, 1]).

Every draw comes from a generator seeded by ``SeedSequence([seed, tag, stage, step])`` (and the
epoch order by ``[seed, tag, stage, epoch]``), so a batch depends only on (seed, stage, step):
that is what makes a resumed run continue exactly. Only the arrays a stage needs are kept in
memory; W, P and E are not copied per scan (they are the head model's, looked up by vertex).
"""

from __future__ import annotations

import json
import math
from collections import OrderedDict
from dataclasses import dataclass
from pathlib import Path
from typing import Any

import numpy as np
import torch

from pipeline.errors import UserError
from pipeline.model.deformer import ModelFrame

INDEX_NAME = "index.json"
LBS_MAX_DISTANCE_M = 0.316 / 6.0  # GANHead's FlameLoss radius (sqrt 0.1 in its ×6 frame), metres
TAG_ORDER = 1
TAG_POINTS = 2
STAGE1_KEYS = ("occ_points", "occ_labels", "near_lbs", "near_lbs_distance", "lbs_vertex", "betas", "expression", "pose")
OPTIONAL_KEYS = ("near_parts",)  # caches prepared before part labels (PREPARE_VERSION 1) lack them
UNKNOWN_PART = 255
STAGE2_KEYS = (
    "surface_points",
    "surface_normals",
    "surface_colors",
    "surface_lbs",
    "surface_lbs_distance",
    "lbs_vertex",
    "betas",
    "expression",
    "pose",
)
PARAM_KEYS = ("betas", "expression", "pose")


@dataclass(frozen=True)
class SamplingSpec:
    """How many points a step draws per scan (docs/model.md §5.1).

    Attributes:
        near: stage-1 points from the near-surface half.
        uniform: stage-1 points from the uniform half (2000 // 8).
        surface: stage-2 surface samples.
        items_per_scan: items of each scan per epoch.
        lbs_max_distance_m: pseudo-GT kept for points closer than this to their vertex, metres.
        bone_points: jittered points per bone for the first-epoch bone occupancy loss.
        bone_jitter: std of the jitter along the bone (fraction of its length).
        face_fraction: share of the near-surface (stage 1) and surface (stage 2) points drawn from
            the face: points whose nearest head-model vertex is in the face mask and within
            ``face_gate_m``. The face is about a tenth of a bust's surface but holds the detail
            (eyes, lips) a viewer judges; 0 draws uniformly, as the reference does.
        face_gate_m: distance to the nearest face vertex that counts as face, metres.
    """

    near: int = 2000
    uniform: int = 250
    surface: int = 2000
    items_per_scan: int = 10
    lbs_max_distance_m: float = LBS_MAX_DISTANCE_M
    bone_points: int = 5
    bone_jitter: float = 0.1
    face_fraction: float = 0.4
    face_gate_m: float = 0.01


@dataclass
class Stage1Batch:
    """Stage-1 samples of B scans (model frame).

    Attributes:
        index: (B,) int64 code rows.
        points: (B, N, 3) float32 occupancy points in the scans' posed space.
        labels: (B, N) float32 occupancy, 1 inside.
        lbs_vertex: (B, N) int64 head-model vertex giving the pseudo-GT W, P, E (0 where unused).
        lbs_mask: (B, N) bool, the pseudo-GT applies (near-surface point within the radius).
        betas: (B, 100) float32 β.
        expression: (B, 50) float32 ψ.
        pose: (B, 15) float32 θ, axis-angle radians.
        bone_t: (B, 4, K) float32 positions along the 4 non-root bones, in [0, 1].
        parts: (B, N) int64 part label of the nearest scan vertex (`pipeline.asset.AVATAR_PARTS`),
            `UNKNOWN_PART` where the scan has no labels and for uniform points.
    """

    index: torch.Tensor
    points: torch.Tensor
    labels: torch.Tensor
    lbs_vertex: torch.Tensor
    lbs_mask: torch.Tensor
    betas: torch.Tensor
    expression: torch.Tensor
    pose: torch.Tensor
    bone_t: torch.Tensor
    parts: torch.Tensor

    def to(self, device: torch.device | str) -> Stage1Batch:
        return Stage1Batch(**{k: v.to(device) for k, v in self.__dict__.items()})


@dataclass
class Stage2Batch:
    """Stage-2 samples of B scans (model frame).

    Attributes:
        index: (B,) int64 code rows.
        points: (B, M, 3) float32 surface points in the scans' posed space.
        normals: (B, M, 3) float32 unit outward normals.
        colors: (B, M, 3) float32 RGB in [−1, 1].
        betas: (B, 100) float32 β.
        expression: (B, 50) float32 ψ.
        pose: (B, 15) float32 θ.
    """

    index: torch.Tensor
    points: torch.Tensor
    normals: torch.Tensor
    colors: torch.Tensor
    betas: torch.Tensor
    expression: torch.Tensor
    pose: torch.Tensor

    def to(self, device: torch.device | str) -> Stage2Batch:
        return Stage2Batch(**{k: v.to(device) for k, v in self.__dict__.items()})


def step_rng(seed: int, tag: int, stage: int, counter: int) -> np.random.Generator:
    """The generator of one (seed, tag, stage, step-or-epoch)."""
    return np.random.default_rng(np.random.SeedSequence([int(seed), int(tag), int(stage), int(counter)]))


def read_index(root: Path) -> dict[str, Any]:
    """``CACHE/index.json``.

    Raises:
        UserError: missing or malformed, naming the file and what to run.
    """
    path = root / INDEX_NAME
    if not path.is_file():
        raise UserError(f"{path}: not found; make the cache with `ganhead data prepare DATA --out {root}`")
    try:
        data = json.loads(path.read_text(encoding="utf-8"))
    except (OSError, UnicodeDecodeError, json.JSONDecodeError) as err:
        raise UserError(f"{path}: not valid JSON ({err})") from err
    if not isinstance(data, dict) or not isinstance(data.get("scans"), dict):
        raise UserError(f"{path}: scans: expected an object mapping scan ids to records")
    return data


def load_prepared(path: Path, keys: tuple[str, ...], optional: bool = False) -> dict[str, np.ndarray]:
    """The named arrays of one ``<id>.npz`` (no pickles); with ``optional``, missing keys are left out.

    Raises:
        UserError: unreadable file or a missing key.
    """
    try:
        with np.load(path, allow_pickle=False) as npz:
            missing = [k for k in keys if k not in npz.files]
            if missing and not optional:
                raise UserError(f"{path}: missing key(s) {', '.join(missing)} (re-run `ganhead data prepare`)")
            return {k: np.asarray(npz[k]) for k in keys if k in npz.files}
    except UserError:
        raise
    except Exception as err:  # zipfile / ValueError from a truncated or pickled file
        raise UserError(f"{path}: not a readable prepared scan ({type(err).__name__}: {err})") from err


def data_bounds(root: str | Path) -> tuple[np.ndarray, np.ndarray]:
    """Union of the scans' bounding boxes in a cache, metres (the stored uniform boxes, unpadded).

    Raises:
        UserError: no usable index, or a scan file without its box.
    """
    root = Path(root)
    index = read_index(root)
    padding = float(index.get("settings", {}).get("box_padding", 0.0))
    lo, hi = np.full(3, np.inf), np.full(3, -np.inf)
    for scan_id in sorted(index["scans"]):
        name = str(index["scans"][scan_id].get("file", f"{scan_id}.npz"))
        if Path(name).name != name:
            raise UserError(f"{root / INDEX_NAME}: scans.{scan_id}.file: {name!r} is not a file name")
        box = load_prepared(root / name, ("box_min", "box_max"))
        b_lo, b_hi = box["box_min"].astype(np.float64), box["box_max"].astype(np.float64)
        pad = padding * float((b_hi - b_lo).max()) / (1.0 + 2.0 * padding)
        lo, hi = np.minimum(lo, b_lo + pad), np.maximum(hi, b_hi - pad)
    if not np.isfinite(lo).all():
        raise UserError(f"{root / INDEX_NAME}: holds no prepared scans")
    return lo, hi


def data_frame(root: str | Path, margin: float = 0.9) -> ModelFrame:
    """A model frame fitted to a cache: its scans' union box, centred, spans ±``margin`` on its longest side.

    The reference frame (FLAME ×6 about the template) suits head-only scans; busts with shoulders
    are wider than the generator's [−1, 1]³ there, and this frame keeps them inside.
    """
    lo, hi = data_bounds(root)
    centre = 0.5 * (lo + hi)
    scale = 2.0 * margin / float((hi - lo).max())
    return ModelFrame(scale=scale, origin=(float(centre[0]), float(centre[1]), float(centre[2])))


class TrainingCache:
    """A prepared cache, sampled per step.

    Args:
        root: the cache folder (``index.json`` + ``<id>.npz``).
        frame: the model frame (from the model being trained).
        sampling: points per step.
        max_resident: scans kept in memory at once (least recently used are dropped).
        face_vertices: (V,) bool face mask of the head model, for ``sampling.face_fraction``;
            None draws every point uniformly.

    Raises:
        UserError: no usable index or no scans.
    """

    def __init__(
        self,
        root: str | Path,
        frame: ModelFrame,
        sampling: SamplingSpec = SamplingSpec(),
        max_resident: int = 512,
        face_vertices: np.ndarray | None = None,
    ) -> None:
        self.root = Path(root)
        self.frame = frame
        self.sampling = sampling
        self.face_vertices = None if face_vertices is None else np.asarray(face_vertices, bool)
        self.max_resident = max(1, int(max_resident))
        index = read_index(self.root)
        self.head_model_sha256 = str(index.get("head_model", {}).get("sha256", ""))
        self.ids: list[str] = sorted(index["scans"])
        if not self.ids:
            raise UserError(f"{self.root / INDEX_NAME}: holds no prepared scans")
        self._files = {}
        for scan_id in self.ids:
            name = str(index["scans"][scan_id].get("file", f"{scan_id}.npz"))
            if Path(name).name != name or not name.endswith(".npz"):
                raise UserError(f"{self.root / INDEX_NAME}: scans.{scan_id}.file: {name!r} is not a file name")
            self._files[scan_id] = self.root / name
        self._resident: OrderedDict[tuple[int, int], dict[str, np.ndarray]] = OrderedDict()
        self._orders: dict[tuple[int, int, int], np.ndarray] = {}

    @property
    def n_scans(self) -> int:
        return len(self.ids)

    def steps_per_epoch(self, batch_size: int) -> int:
        """Optimiser steps per epoch (``items_per_scan`` items per scan)."""
        return math.ceil(self.sampling.items_per_scan * self.n_scans / batch_size)

    # ------------------------------------------------------------------------------ scans
    def _scan(self, row: int, stage: int) -> dict[str, np.ndarray]:
        key = (row, stage)
        if key in self._resident:
            self._resident.move_to_end(key)
            return self._resident[key]
        path = self._files[self.ids[row]]
        raw = load_prepared(path, STAGE1_KEYS if stage == 1 else STAGE2_KEYS)
        if stage == 1:
            raw.update(load_prepared(path, OPTIONAL_KEYS, optional=True))
        scan = self._convert(path, raw, stage)
        self._resident[key] = scan
        while len(self._resident) > self.max_resident:
            self._resident.popitem(last=False)
        return scan

    def _convert(self, path: Path, raw: dict[str, np.ndarray], stage: int) -> dict[str, np.ndarray]:
        for key, size in (("betas", 100), ("expression", 50), ("pose", 15)):
            if raw[key].shape != (size,):
                raise UserError(f"{path}: {key}: expected shape ({size},), got {raw[key].shape}")
        out = {k: raw[k].astype(np.float32) for k in PARAM_KEYS}
        if stage == 1:
            points, labels = raw["occ_points"], raw["occ_labels"]
            if points.ndim != 2 or points.shape[1] != 3 or len(points) < 2 or len(points) % 2:
                raise UserError(f"{path}: occ_points: expected (2N, 3), got {points.shape}")
            n = len(points) // 2
            if labels.shape != (2 * n,) or raw["near_lbs"].shape != (n,) or raw["near_lbs_distance"].shape != (n,):
                raise UserError(f"{path}: occ_labels / near_lbs: lengths do not match occ_points ({2 * n} points)")
            vertex = raw["lbs_vertex"].astype(np.int64)[raw["near_lbs"].astype(np.int64)]
            out["occ_points"] = np.asarray(self.frame.to_model(points.astype(np.float32)), np.float32)
            out["occ_labels"] = labels.astype(np.float32)
            out["near_vertex"] = vertex
            out["near_mask"] = raw["near_lbs_distance"] < self.sampling.lbs_max_distance_m
            out["near_face"] = self._face_points(path, vertex, raw["near_lbs_distance"])
            parts = raw.get("near_parts")
            known = parts is not None and parts.shape == (n,)
            out["near_parts"] = parts.astype(np.int64) if known else np.full(n, UNKNOWN_PART, np.int64)
        else:
            points = raw["surface_points"]
            if points.ndim != 2 or points.shape[1] != 3 or len(points) == 0:
                raise UserError(f"{path}: surface_points: expected (N, 3), got {points.shape}")
            for key in ("surface_normals", "surface_colors"):
                if raw[key].shape != points.shape:
                    raise UserError(f"{path}: {key}: expected shape {points.shape}, got {raw[key].shape}")
            out["surface_points"] = np.asarray(self.frame.to_model(points.astype(np.float32)), np.float32)
            out["surface_normals"] = raw["surface_normals"].astype(np.float32)
            out["surface_colors"] = (2.0 * raw["surface_colors"] - 1.0).astype(np.float32)
            if raw["surface_lbs"].shape != (len(points),) or raw["surface_lbs_distance"].shape != (len(points),):
                raise UserError(f"{path}: surface_lbs: lengths do not match surface_points ({len(points)} points)")
            vertex = raw["lbs_vertex"].astype(np.int64)[raw["surface_lbs"].astype(np.int64)]
            out["surface_face"] = self._face_points(path, vertex, raw["surface_lbs_distance"])
        return out

    def _face_points(self, path: Path, vertex: np.ndarray, distance: np.ndarray) -> np.ndarray:
        """(K,) int64 indices of the points that count as face (empty without a face mask)."""
        if self.face_vertices is None or self.sampling.face_fraction <= 0:
            return np.zeros(0, np.int64)
        if vertex.size and int(vertex.max()) >= len(self.face_vertices):
            raise UserError(f"{path}: lbs_vertex: vertex {int(vertex.max())} is outside the head model")
        return np.flatnonzero(self.face_vertices[vertex] & (distance < self.sampling.face_gate_m))

    def _draw(self, rng: np.random.Generator, n: int, face: np.ndarray, count: int) -> np.ndarray:
        """``count`` indices into ``n`` points, ``face_fraction`` of them from ``face`` when it is not empty."""
        n_face = round(self.sampling.face_fraction * count) if len(face) else 0
        rest = rng.integers(0, n, size=count - n_face)
        return np.concatenate([face[rng.integers(0, len(face), size=n_face)], rest]) if n_face else rest

    # ------------------------------------------------------------------------------ batches
    def rows(self, stage: int, step: int, batch_size: int, seed: int) -> np.ndarray:
        """(B,) int64 scan rows of step ``step``: the next items of the per-epoch shuffled order."""
        per_epoch = self.sampling.items_per_scan * self.n_scans
        rows = []
        for k in range(batch_size):
            position = step * batch_size + k
            epoch, offset = divmod(position, per_epoch)
            key = (stage, epoch, seed)
            if key not in self._orders:
                if len(self._orders) > 4:
                    self._orders.clear()
                self._orders[key] = step_rng(seed, TAG_ORDER, stage, epoch).permutation(per_epoch)
            rows.append(int(self._orders[key][offset]) // self.sampling.items_per_scan)
        return np.asarray(rows, np.int64)

    def stage1_batch(self, step: int, batch_size: int, seed: int) -> Stage1Batch:
        """The stage-1 batch of ``step`` (deterministic in seed and step)."""
        rows = self.rows(1, step, batch_size, seed)
        rng = step_rng(seed, TAG_POINTS, 1, step)
        s = self.sampling
        names = ("points", "labels", "vertex", "mask", "parts", *PARAM_KEYS)
        fields: dict[str, list[np.ndarray]] = {k: [] for k in names}
        for row in rows:
            scan = self._scan(int(row), 1)
            n = len(scan["occ_points"]) // 2
            near = self._draw(rng, n, scan["near_face"], s.near)
            uniform = n + rng.integers(0, n, size=s.uniform)
            pick = np.concatenate([near, uniform])
            fields["points"].append(scan["occ_points"][pick])
            fields["labels"].append(scan["occ_labels"][pick])
            fields["vertex"].append(np.concatenate([scan["near_vertex"][near], np.zeros(s.uniform, np.int64)]))
            fields["mask"].append(np.concatenate([scan["near_mask"][near], np.zeros(s.uniform, bool)]))
            fields["parts"].append(np.concatenate([scan["near_parts"][near], np.full(s.uniform, UNKNOWN_PART)]))
            for k in PARAM_KEYS:
                fields[k].append(scan[k])
        base = np.linspace(0.0, 1.0, s.bone_points)
        bone_t = np.clip(base + rng.normal(0.0, s.bone_jitter, size=(len(rows), 4, s.bone_points)), 0.0, 1.0)
        stack = {k: torch.from_numpy(np.stack(v)) for k, v in fields.items()}
        return Stage1Batch(
            index=torch.from_numpy(rows),
            points=stack["points"],
            labels=stack["labels"],
            lbs_vertex=stack["vertex"],
            lbs_mask=stack["mask"],
            betas=stack["betas"],
            expression=stack["expression"],
            pose=stack["pose"],
            bone_t=torch.from_numpy(bone_t.astype(np.float32)),
            parts=stack["parts"],
        )

    def stage2_batch(self, step: int, batch_size: int, seed: int) -> Stage2Batch:
        """The stage-2 batch of ``step`` (deterministic in seed and step)."""
        rows = self.rows(2, step, batch_size, seed)
        rng = step_rng(seed, TAG_POINTS, 2, step)
        fields: dict[str, list[np.ndarray]] = {k: [] for k in ("points", "normals", "colors", *PARAM_KEYS)}
        for row in rows:
            scan = self._scan(int(row), 2)
            pick = self._draw(rng, len(scan["surface_points"]), scan["surface_face"], self.sampling.surface)
            fields["points"].append(scan["surface_points"][pick])
            fields["normals"].append(scan["surface_normals"][pick])
            fields["colors"].append(scan["surface_colors"][pick])
            for k in PARAM_KEYS:
                fields[k].append(scan[k])
        stack = {k: torch.from_numpy(np.stack(v)) for k, v in fields.items()}
        return Stage2Batch(
            index=torch.from_numpy(rows),
            points=stack["points"],
            normals=stack["normals"],
            colors=stack["colors"],
            betas=stack["betas"],
            expression=stack["expression"],
            pose=stack["pose"],
        )


from pipeline.model.fitting import FIT_KEYS, fit_target_from_arrays  # noqa: E402,F401  (re-exported)
