"""``ganhead data prepare``: per-scan training samples for GANHead, cached by content hash.

For every scan of a dataset (`pipeline.data.scans.list_dataset`) that has FLAME parameters, in
the model frame (metres, Y up, face +Z; the scan's own posed space, like GANHead's
``occupancy.npz`` / ``surface.npz`` after its scan normalisation, docs/data.md §2):

- **occupancy samples**: N near-surface points (area-uniform on the scan + N(0, σ²) noise with
  σ = 1 % of the fitted head's size, the longest bbox side of v(β, ψ, θ)) followed by N uniform
  points in the scan's bbox padded by 10 % of its longest side: the paper's 100k + 100k at the
  default N = 100,000 (training draws 2000 of the first half and 250 of the second). Labelled
  inside where the generalized winding number > 0.5 (`pipeline.data.occupancy`).
- **surface samples**: N area-uniform points with outward face normals and colours
  (bilinear from the UV texture at the interpolated UV, else interpolated vertex colours; raw
  file values in [0, 1], not GANHead's per-scan min-max normalisation).
- **pseudo ground truth for the LBS loss**: for each near-surface and surface point, the nearest
  vertex of the scan's fitted head model. The search runs against the fit in the scan's own
  pose v(β, ψ, θ), where the stored points live, so the correspondence survives neck/jaw poses;
  the vertex's skinning weights W (5), pose correctives P (36×3) and expression bases E (3×50)
  are pose-independent, and its position in the canonical pose (jaw 0.2 rad, ψ = 0, own β) is
  stored with them. Per point: a row into a per-scan table of the vertices used, plus the
  distance (GANHead keeps correspondences closer than 0.316 of its ×6 units, i.e. 5.3 cm).

Stored per scan as ``CACHE/<id>.npz`` (deflate, plain arrays, fixed zip timestamps so equal
inputs give equal bytes; ``np.load(allow_pickle=False)`` reads it). Keys:

==========================  ===================  ==========================================
``occ_points``              (2N, 3) float32      first N near-surface, then N uniform
``occ_labels``              (2N,) uint8          1 inside (winding number > 0.5)
``surface_points``          (N, 3) float32
``surface_normals``         (N, 3) float32       unit, outward
``surface_colors``          (N, 3) float32       RGB in [0, 1]
``near_lbs`` / ``surface_lbs``  (N,) int32       row into the ``lbs_*`` tables per point
``near_lbs_distance`` / ``surface_lbs_distance``  (N,) float32  metres to that vertex (posed fit)
``lbs_vertex``              (U,) int32           head-model vertex index of each table row
``lbs_weights``             (U, 5) float32       W, rows sum to 1
``lbs_posedirs``            (U, 36, 3) float32   P
``lbs_expressions``         (U, 3, 50) float32   E
``lbs_canonical``           (U, 3) float32       the vertex in the canonical pose
``canonical_vertices``      (V, 3) float32       the whole fitted head in the canonical pose
``flame_params``            (169,) float32       GANHead layout [1, 0, 0, 0, pose, β, ψ]
``betas`` ``expression`` ``pose``                the scan's FLAME parameters
``box_min`` ``box_max``     (3,) float32         the uniform-sample box
``sigma`` ``head_size``     () float32           metres
``scan_rotation`` ``scan_scale`` ``scan_translation``  float64: ``v = scale · R · p + t`` (file → model)
``scan_id`` ``key`` ``head_model_sha256``        () str
==========================  ===================  ==========================================

``CACHE/index.json`` maps each id to its content key (sha256 over the scan's files, its FLAME
parameters, the settings, `PREPARE_VERSION` and the head model's sha256), output file and its
sha256; a scan whose key and output are unchanged is reused, never recomputed.
``CACHE/report.json`` lists the prepared, reused and skipped scans with one-line reasons.
Random draws use one generator per scan, seeded by ``SeedSequence([seed, <64 bits of
sha256(id)>])``: a scan's samples depend only on the seed and its own id, not on the worker
count or on which other scans the dataset holds (adding a scan never invalidates the others).
"""

from __future__ import annotations

import contextlib
import hashlib
import json
import os
import time
from collections.abc import Callable, Iterator
from concurrent.futures import Future, ProcessPoolExecutor, as_completed
from concurrent.futures.process import BrokenProcessPool
from dataclasses import asdict, dataclass, field
from pathlib import Path
from typing import Any

import numpy as np

from pipeline.atomic import atomic_write_text
from pipeline.data.scans import Scan, ScanEntry, ScanError, SkippedScan, is_safe_id, list_dataset, write_npz
from pipeline.errors import UserError
from pipeline.model.head_model import HeadModel, file_sha256, model_digest

PREPARE_VERSION = 2
UV_SIZE = 256  # texels of the per-scan unwrap into the head model's UV atlas
UV_MAX_DISTANCE_M = 0.002  # a texel shows the scan where its surface is this close to the fitted head
UNKNOWN_PART = 255
INDEX_NAME = "index.json"
REPORT_NAME = "report.json"
NO_FLAME_REASON = "no FLAME parameters; run `ganhead data fit-flame` first"
GANHEAD_LBS_DISTANCE_M = 0.316 / 6.0  # GANHead's FlameLoss threshold (sqrt 0.1 in its ×6 frame)
INDEX_WRITE_INTERVAL_S = 5.0  # index.json is rewritten at most this often during a run, and at the end


@dataclass(frozen=True)
class PrepareSettings:
    """What the samples depend on (all of it enters the content key).

    Attributes:
        points: N, points per set: N near-surface + N uniform occupancy points and N surface points.
        seed: base seed; each scan derives its own generator from (seed, id).
        sigma_fraction: near-surface noise σ as a fraction of the fitted head's size.
        box_padding: padding of the uniform-sample box, fraction of the scan's longest bbox side.
    """

    points: int = 100_000
    seed: int = 0
    sigma_fraction: float = 0.01
    box_padding: float = 0.1

    def __post_init__(self) -> None:
        if self.points < 1:
            raise ValueError(f"points: expected ≥ 1, got {self.points}")
        if not self.sigma_fraction > 0 or self.box_padding < 0:
            raise ValueError("sigma_fraction must be > 0 and box_padding ≥ 0")


@dataclass
class PrepareResult:
    """What `prepare_dataset` did.

    Attributes:
        out: the cache folder.
        prepared: ids computed in this run.
        reused: ids whose cached samples were unchanged and kept.
        skipped: scans left out, with reasons.
        removed: ids whose stale cache files were deleted (no longer in the dataset, or now failing).
        seconds: wall time.
    """

    out: Path
    prepared: list[str] = field(default_factory=list)
    reused: list[str] = field(default_factory=list)
    skipped: list[SkippedScan] = field(default_factory=list)
    removed: list[str] = field(default_factory=list)
    seconds: float = 0.0


# ----------------------------------------------------------------------------------------------
# Hashes and files


def content_key(entry: ScanEntry, settings: PrepareSettings, head_model_sha256: str) -> str:
    """sha256 over the scan's files (names relative to the dataset, bytes), settings, version and model.

    Raises:
        OSError: a file of the scan cannot be read.
    """
    digest = hashlib.sha256()
    header = {
        "prepare_version": PREPARE_VERSION,
        "id": entry.id,
        "layout": entry.layout,
        "settings": asdict(settings),
        "head_model_sha256": head_model_sha256,
    }
    digest.update(json.dumps(header, sort_keys=True).encode())
    for path in entry.files():
        try:
            name = path.resolve().relative_to(entry.root.resolve()).as_posix()
        except ValueError:
            name = path.name
        digest.update(f"\n{name}\n{file_sha256(path)}".encode())
    return digest.hexdigest()


def _write_json(path: Path, data: dict[str, Any]) -> None:
    atomic_write_text(path, json.dumps(data, indent=2, sort_keys=True) + "\n")


def _read_index(path: Path) -> dict[str, dict[str, Any]]:
    """The ``scans`` map of an existing index.json; empty when missing or unreadable (then all recompute)."""
    try:
        data = json.loads(path.read_text(encoding="utf-8"))
    except (OSError, UnicodeDecodeError, json.JSONDecodeError):
        return {}
    scans = data.get("scans") if isinstance(data, dict) else None
    if not isinstance(scans, dict):
        return {}
    return {k: v for k, v in scans.items() if isinstance(v, dict) and is_safe_id(str(k))}


# ----------------------------------------------------------------------------------------------
# Per-scan computation


def scan_rng(seed: int, scan_id: str) -> np.random.Generator:
    """The generator of one scan: ``SeedSequence([seed, first 64 bits of sha256(id)])``."""
    id_key = int.from_bytes(hashlib.sha256(scan_id.encode()).digest()[:8], "little")
    return np.random.default_rng(np.random.SeedSequence([int(seed) & (2**64 - 1), id_key]))


def sample_texture(texture: np.ndarray, uv: np.ndarray) -> np.ndarray:
    """Bilinear texture lookup.

    Args:
        texture: (H, W, 3) float32, row 0 at the top (v = 1).
        uv: (N, 2) texture coordinates, origin bottom-left; clamped to [0, 1].

    Returns:
        (N, 3) float32 colours.
    """
    h, w = texture.shape[:2]
    u = np.clip(uv[:, 0], 0.0, 1.0) * w - 0.5
    v = (1.0 - np.clip(uv[:, 1], 0.0, 1.0)) * h - 0.5
    x0 = np.floor(u)
    y0 = np.floor(v)
    fx = (u - x0)[:, None]
    fy = (v - y0)[:, None]
    x0i = np.clip(x0.astype(np.int64), 0, w - 1)
    x1i = np.clip(x0i + 1, 0, w - 1)
    y0i = np.clip(y0.astype(np.int64), 0, h - 1)
    y1i = np.clip(y0i + 1, 0, h - 1)
    x0i = np.where(x0 < 0, 0, x0i)
    y0i = np.where(y0 < 0, 0, y0i)
    top = texture[y0i, x0i] * (1 - fx) + texture[y0i, x1i] * fx
    bottom = texture[y1i, x0i] * (1 - fx) + texture[y1i, x1i] * fx
    return (top * (1 - fy) + bottom * fy).astype(np.float32)


def sample_colors(scan: Scan, face_index: np.ndarray, bary: np.ndarray) -> np.ndarray | None:
    """Colours at surface samples: the UV texture if there is one, else vertex colours, else None.

    Args:
        scan: the scan.
        face_index: (N,) int face of each sample.
        bary: (N, 3) barycentric weights of the face's corners.

    Returns:
        (N, 3) float32 RGB in [0, 1], or None when the scan has no colour.
    """
    if scan.texture is not None and scan.uvs is not None and scan.uv_faces is not None:
        uv = np.einsum("nk,nkc->nc", bary, scan.uvs[scan.uv_faces[face_index]].astype(np.float64))
        return np.clip(sample_texture(scan.texture, uv), 0, 1)
    if scan.vertex_colors is not None:
        corners = scan.vertex_colors[scan.faces[face_index]].astype(np.float64)
        return np.clip(np.einsum("nk,nkc->nc", bary, corners), 0, 1).astype(np.float32)
    return None


@contextlib.contextmanager
def _torch_threads(n: int) -> Iterator[None]:
    import torch

    before = torch.get_num_threads()
    torch.set_num_threads(n)
    try:
        yield
    finally:
        torch.set_num_threads(before)


class HeadFit:
    """The head model's tables and FLAME layer, shared by all scans of a run (one per worker)."""

    def __init__(self, model: HeadModel) -> None:
        from pipeline.model.flame import FlameLayer

        self.model = model
        self.sha256 = model_digest(model)
        self.layer = FlameLayer(model).double()
        self.weights = np.asarray(model.weights, np.float32)
        self.posedirs = np.ascontiguousarray(np.transpose(model.posedirs, (0, 2, 1)), dtype=np.float32)
        self.expressions = np.ascontiguousarray(model.expression_dirs(50), dtype=np.float32)
        self._texels: tuple[Any, np.ndarray, str] | None = None

    def texels(self) -> tuple[Any, np.ndarray, str]:
        """The face atlas (`pipeline.model.template_prior.face_atlas`) rasterised at `UV_SIZE`.

        Returns:
            (`TexelHits` with ``face`` indexing the charted faces, head-model index of each charted
            face, the atlas digest).
        """
        if self._texels is None:
            from pipeline.geometry.bake import texel_samples
            from pipeline.model.template_prior import face_atlas

            atlas = face_atlas(self.model, UV_SIZE)
            charted = np.nonzero(atlas.uv_faces[:, 0] >= 0)[0]
            self._texels = (texel_samples(atlas.uvs, atlas.uv_faces[charted], UV_SIZE), charted, atlas.digest)
        return self._texels

    def posed_and_canonical(self, scan: Scan) -> tuple[np.ndarray, np.ndarray]:
        """(V, 3) float64 vertices of the fit in the scan's pose and in the canonical pose (model frame)."""
        import torch

        from pipeline.model.flame import canonical_pose

        assert scan.flame is not None
        p = scan.flame
        betas = torch.from_numpy(p.betas.astype(np.float64))[None]
        with torch.no_grad(), _torch_threads(1):
            posed = self.layer(
                betas,
                torch.from_numpy(p.expression.astype(np.float64))[None],
                torch.from_numpy(p.pose.astype(np.float64))[None],
            ).vertices[0]
            canonical = self.layer(betas, None, canonical_pose(1, torch.float64)).vertices[0]
        return posed.numpy(), canonical.numpy()


def read_part_labels(scan: Scan) -> np.ndarray | None:
    """(V,) uint8 part label per scan vertex from ``<id>_parts.npz`` beside the mesh, or None.

    Labels index `pipeline.asset.AVATAR_PARTS`; a file whose names or length do not match is ignored.
    """
    from pipeline.asset import AVATAR_PARTS

    path = scan.source.parent / f"{scan.id}_parts.npz"
    if not path.is_file():
        return None
    try:
        with np.load(path, allow_pickle=False) as data:
            labels, names = np.asarray(data["labels"]), tuple(str(x) for x in data["names"])
    except (OSError, KeyError, ValueError):
        return None
    if names != AVATAR_PARTS or labels.shape != (len(scan.vertices),) or labels.dtype != np.uint8:
        return None
    return labels


def unwrap_to_head_uv(scan: Scan, fit: HeadFit, posed: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """The scan's colour in the head model's UV atlas.

    Each texel of the atlas is a point on the fitted head in the scan's pose (``posed``, (V, 3)
    metres); where the scan's surface lies within `UV_MAX_DISTANCE_M` of it (skin and eyes, not
    hair or clothing over them), the texel takes the scan's colour at its closest point.

    Returns:
        (R, R, 3) uint8 sRGB texture (row 0 at v = 1) and (R, R) bool validity.
    """
    from pipeline.geometry.bake import locate, surface_locator

    texture = np.zeros((UV_SIZE, UV_SIZE, 3), np.uint8)
    valid = np.zeros((UV_SIZE, UV_SIZE), bool)
    texels, charted, _ = fit.texels()
    faces = fit.model.faces.astype(np.int64)[charted]
    points = np.einsum("nk,nkc->nc", texels.bary, posed[faces[texels.face]])
    hits = locate(surface_locator(scan.vertices, scan.faces), points)
    close = np.linalg.norm(hits.points - points, axis=1) < UV_MAX_DISTANCE_M
    colours = sample_colors(scan, hits.face[close], hits.bary[close])
    if colours is None:
        return texture, valid
    pixel = texels.pixel[close]
    texture.reshape(-1, 3)[pixel] = np.round(np.clip(colours, 0, 1) * 255).astype(np.uint8)
    valid.reshape(-1)[pixel] = True
    return texture, valid


def prepare_scan(scan: Scan, fit: HeadFit, settings: PrepareSettings) -> dict[str, np.ndarray]:
    """Compute the training samples of one scan (see the module docstring for the keys).

    Args:
        scan: a scan in the model frame, with FLAME parameters and colour.
        fit: the head model tables.
        settings: sample counts, seed and noise.

    Returns:
        The arrays of ``<id>.npz``.

    Raises:
        ScanError: the scan has no FLAME parameters or no colour.
    """
    from scipy.spatial import cKDTree

    from pipeline.data.occupancy import WindingNumber, face_areas_normals, sample_surface

    if scan.flame is None:
        raise ScanError(scan.source.parent, "flame", NO_FLAME_REASON)
    if not scan.has_color:
        raise ScanError(scan.source, "colors", "the scan has neither vertex colours nor a texture to sample")
    n = settings.points
    rng = scan_rng(settings.seed, scan.id)
    posed, canonical = fit.posed_and_canonical(scan)
    head_size = float((posed.max(axis=0) - posed.min(axis=0)).max())
    sigma = settings.sigma_fraction * head_size
    v, f = scan.vertices, scan.faces
    winding = WindingNumber(v, f)

    near, _, _ = sample_surface(v, f, n, rng)
    near = near + rng.normal(0.0, sigma, size=near.shape)
    lo, hi = v.min(axis=0), v.max(axis=0)
    pad = settings.box_padding * float((hi - lo).max())
    box_min, box_max = lo - pad, hi + pad
    uniform = rng.uniform(box_min, box_max, size=(n, 3))
    occ_points = np.concatenate([near, uniform]).astype(np.float32)
    occ_labels = winding.inside(occ_points.astype(np.float64)).astype(np.uint8)

    surface, face_index, bary = sample_surface(v, f, n, rng)
    _, face_normals = face_areas_normals(v, f)
    normals = face_normals[face_index].astype(np.float32)
    colors = sample_colors(scan, face_index, bary)
    assert colors is not None
    surface32 = surface.astype(np.float32)

    labels = read_part_labels(scan)
    if labels is not None:
        _, nearest_vertex = cKDTree(v).query(occ_points[:n].astype(np.float64))
        near_parts = labels[nearest_vertex]
        corner = np.argmax(bary, axis=1)
        surface_parts = labels[f[face_index, corner]]
    else:
        near_parts = np.full(n, UNKNOWN_PART, np.uint8)
        surface_parts = np.full(len(surface), UNKNOWN_PART, np.uint8)
    uv_texture, uv_valid = unwrap_to_head_uv(scan, fit, posed)

    tree = cKDTree(posed)
    near_d, near_i = tree.query(occ_points[:n].astype(np.float64))
    surf_d, surf_i = tree.query(surface32.astype(np.float64))
    used = np.unique(np.concatenate([near_i, surf_i]))
    norm = scan.normalization
    return {
        "occ_points": occ_points,
        "occ_labels": occ_labels,
        "surface_points": surface32,
        "surface_normals": normals,
        "surface_colors": colors.astype(np.float32),
        "near_lbs": np.searchsorted(used, near_i).astype(np.int32),
        "near_lbs_distance": near_d.astype(np.float32),
        "surface_lbs": np.searchsorted(used, surf_i).astype(np.int32),
        "surface_lbs_distance": surf_d.astype(np.float32),
        "near_parts": near_parts.astype(np.uint8),
        "surface_parts": surface_parts.astype(np.uint8),
        "uv_texture": uv_texture,
        "uv_valid": uv_valid,
        "uv_atlas_sha256": np.asarray(fit.texels()[2]),
        "lbs_vertex": used.astype(np.int32),
        "lbs_weights": fit.weights[used],
        "lbs_posedirs": fit.posedirs[used],
        "lbs_expressions": fit.expressions[used],
        "lbs_canonical": canonical[used].astype(np.float32),
        "canonical_vertices": canonical.astype(np.float32),
        "flame_params": scan.flame.ganhead_vector(),
        "betas": np.asarray(scan.flame.betas, np.float32),
        "expression": np.asarray(scan.flame.expression, np.float32),
        "pose": np.asarray(scan.flame.pose, np.float32),
        "box_min": box_min.astype(np.float32),
        "box_max": box_max.astype(np.float32),
        "sigma": np.asarray(sigma, np.float32),
        "head_size": np.asarray(head_size, np.float32),
        "scan_rotation": np.asarray(norm.rotation, np.float64),
        "scan_scale": np.asarray(norm.scale, np.float64),
        "scan_translation": np.asarray(norm.translation, np.float64),
        "scan_id": np.asarray(scan.id),
        "head_model_sha256": np.asarray(fit.sha256),
    }


# ----------------------------------------------------------------------------------------------
# Workers


_STATE: dict[str, Any] = {}


def _init_worker(model: HeadModel, out: str, settings: PrepareSettings) -> None:
    """Process-pool initializer: one `HeadFit` per worker; torch on one thread (the pool is the parallelism)."""
    import torch

    torch.set_num_threads(1)
    _STATE.update(fit=HeadFit(model), out=Path(out), settings=settings)


def _process(entry: ScanEntry, key: str) -> dict[str, Any]:
    """Load, sample and write one scan; returns its index record or its skip reason (never raises)."""
    fit: HeadFit = _STATE["fit"]
    out: Path = _STATE["out"]
    settings: PrepareSettings = _STATE["settings"]
    start = time.perf_counter()
    try:
        scan = entry.load()
        arrays = prepare_scan(scan, fit, settings)
        arrays["key"] = np.asarray(key)
        sha = write_npz(out / f"{entry.id}.npz", arrays)
    except ScanError as err:
        return {"id": entry.id, "skipped": SkippedScan.from_error(entry.id, err).to_dict()}
    except MemoryError:
        return {
            "id": entry.id,
            "skipped": SkippedScan(entry.id, str(entry.mesh_path), "prepare", "out of memory").to_dict(),
        }
    except Exception as err:  # a bug must not stop the batch; it is reported as a skipped scan
        what = f"internal error {type(err).__name__}: {err}"
        return {"id": entry.id, "skipped": SkippedScan(entry.id, str(entry.mesh_path), "prepare", what).to_dict()}
    try:
        source = entry.mesh_path.resolve().relative_to(entry.root.resolve()).as_posix()
    except ValueError:
        source = str(entry.mesh_path)
    return {
        "id": entry.id,
        "record": {
            "key": key,
            "file": f"{entry.id}.npz",
            "sha256": sha,
            "source": source,
            "points": int(settings.points),
            "inside_fraction": round(float(arrays["occ_labels"].mean()), 6),
            "warnings": list(scan.warnings),
            "seconds": round(time.perf_counter() - start, 3),
        },
    }


def _cached_ok(out: Path, record: dict[str, Any] | None, key: str) -> bool:
    if not record or record.get("key") != key:
        return False
    name = record.get("file", "")
    path = out / str(name)
    if not (isinstance(name, str) and name.endswith(".npz") and is_safe_id(name[:-4]) and path.is_file()):
        return False
    try:
        return file_sha256(path) == record.get("sha256")
    except OSError:
        return False


def _resolve_model(head_model: HeadModel | str | Path | None) -> HeadModel:
    from pipeline.model.head_model import load_head_model

    if isinstance(head_model, HeadModel):
        return head_model
    return load_head_model(head_model)


def prepare_dataset(
    root: str | Path,
    out: str | Path,
    settings: PrepareSettings | None = None,
    *,
    workers: int | None = None,
    head_model: HeadModel | str | Path | None = None,
    progress: bool = True,
    on_message: Callable[[str], None] | None = None,
) -> PrepareResult:
    """Prepare (or reuse) the training samples of every scan of a dataset folder.

    Args:
        root: the dataset folder (our layout or FaceVerse's).
        out: the cache folder (created).
        settings: sample counts, seed, noise (default `PrepareSettings()`).
        workers: processes (default: CPU count); 1 runs in this process. Results do not depend on it.
            Workers start with the ``forkserver`` method (no fork after torch/OpenMP threads exist), so a
            script calling this with workers > 1 needs the usual ``if __name__ == "__main__":`` guard.
        head_model: a `HeadModel`, a model file, or None (``$FLAME_MODEL_PATH``, then the embedded model).
        progress: show a rich progress bar on stderr.
        on_message: called with one-line notes (e.g. stale files removed).

    Returns:
        The `PrepareResult`; skipped scans are in it and in ``report.json`` (the caller decides the exit code).

    Raises:
        UserError: the dataset folder, its index.csv or the head model is unusable.
    """
    start = time.perf_counter()
    settings = settings or PrepareSettings()
    root = Path(root)
    out = Path(out)
    model = _resolve_model(head_model)
    digest = model_digest(model)
    listing = list_dataset(root)
    out_resolved = out.resolve()
    if out_resolved == root.resolve() or any(e.mesh_path.parent.resolve() == out_resolved for e in listing.entries):
        raise UserError(f"{out}: --out: the cache must not be the dataset folder or one of its scan folders")
    out.mkdir(parents=True, exist_ok=True)
    result = PrepareResult(out=out)
    result.skipped.extend(s for s in listing.skipped if Path(s.path).resolve() != out_resolved)
    old = _read_index(out / INDEX_NAME)
    records: dict[str, dict[str, Any]] = {}
    todo: list[tuple[ScanEntry, str]] = []
    for entry in listing.entries:
        if entry.params_path is None:
            result.skipped.append(SkippedScan(entry.id, str(entry.mesh_path.parent), "flame", NO_FLAME_REASON))
            continue
        try:
            key = content_key(entry, settings, digest)
        except OSError as err:
            result.skipped.append(SkippedScan(entry.id, str(entry.mesh_path), "file", f"not readable ({err})"))
            continue
        if _cached_ok(out, old.get(entry.id), key):
            records[entry.id] = old[entry.id]
            result.reused.append(entry.id)
        else:
            todo.append((entry, key))

    def write_index() -> None:
        _write_json(
            out / INDEX_NAME,
            {
                "prepare_version": PREPARE_VERSION,
                "dataset": str(root),
                "head_model": {"sha256": digest, "source": model.source},
                "settings": asdict(settings),
                "scans": dict(sorted(records.items())),
            },
        )

    last_write = [time.perf_counter()]

    def accept(outcome: dict[str, Any]) -> None:
        if "record" in outcome:
            records[outcome["id"]] = outcome["record"]
            result.prepared.append(outcome["id"])
            if time.perf_counter() - last_write[0] > INDEX_WRITE_INTERVAL_S:  # an interrupted run keeps its work
                write_index()
                last_write[0] = time.perf_counter()
        else:
            s = outcome["skipped"]
            result.skipped.append(SkippedScan(s["id"], s["path"], s["field"], s["reason"]))

    n_workers = max(1, min(int(workers or os.cpu_count() or 1), len(todo)))
    with _progress(progress, len(todo), len(result.reused)) as advance:
        if n_workers == 1:
            saved = dict(_STATE)
            try:
                _STATE.update(fit=HeadFit(model), out=out, settings=settings)
                for entry, key in todo:
                    accept(_process(entry, key))
                    advance(entry.id)
            finally:
                _STATE.clear()
                _STATE.update(saved)
        elif todo:
            import multiprocessing

            ctx = multiprocessing.get_context("forkserver")
            with ProcessPoolExecutor(n_workers, mp_context=ctx, initializer=_init_worker,
                                     initargs=(model, str(out), settings)) as pool:  # fmt: skip
                futures: dict[Future[dict[str, Any]], ScanEntry] = {
                    pool.submit(_process, entry, key): entry for entry, key in todo
                }
                for fut in as_completed(futures):
                    entry = futures[fut]
                    try:
                        outcome = fut.result()
                    except BrokenProcessPool:
                        outcome = {
                            "id": entry.id,
                            "skipped": SkippedScan(entry.id, str(entry.mesh_path), "prepare",
                                                   "a worker process died (out of memory?)").to_dict(),
                        }  # fmt: skip
                    accept(outcome)
                    advance(entry.id)

    order = {entry.id: i for i, (entry, _) in enumerate(todo)}
    result.prepared.sort(key=order.__getitem__)
    for stale in sorted(set(old) - set(records)):
        name = old[stale].get("file", "")
        path = out / str(name)
        if isinstance(name, str) and name == f"{stale}.npz" and path.is_file():
            path.unlink()
            result.removed.append(stale)
    if result.removed and on_message:
        on_message(f"removed {len(result.removed)} stale cache file(s): {', '.join(result.removed)}")
    write_index()
    result.seconds = time.perf_counter() - start
    _write_json(
        out / REPORT_NAME,
        {
            "dataset": str(root),
            "cache": str(out),
            "settings": asdict(settings),
            "head_model": {"sha256": digest, "source": model.source},
            "prepared": result.prepared,
            "reused": result.reused,
            "removed": result.removed,
            "skipped": [s.to_dict() for s in result.skipped],
            "seconds": round(result.seconds, 3),
        },
    )
    return result


@contextlib.contextmanager
def _progress(enabled: bool, total: int, reused: int) -> Iterator[Callable[[str], None]]:
    if not enabled or total == 0:
        yield lambda _id: None
        return
    from rich.console import Console
    from rich.progress import BarColumn, MofNCompleteColumn, Progress, TextColumn, TimeElapsedColumn

    columns = (TextColumn("prepare {task.description}"), BarColumn(), MofNCompleteColumn(), TimeElapsedColumn())
    with Progress(*columns, console=Console(stderr=True), transient=False) as bar:
        task = bar.add_task(f"({reused} reused)", total=total)

        def advance(scan_id: str) -> None:
            bar.update(task, advance=1, description=f"({reused} reused) {scan_id}")

        yield advance
