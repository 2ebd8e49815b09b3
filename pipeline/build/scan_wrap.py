"""Fit mode keeps the scan's shape: the extracted surface laid onto the scan where it is near.

The fitted codes give a surface that is close to the scan but smoother (the model's capacity:
on held-out scans its face Chamfer was 1.3–1.4× a FLAME-layout fit's). Studios fitting a scan
want the scan's own face, so after extraction the canonical skin, hair and clothing vertices are
moved onto the scan, the way a registration tool finishes a template fit:

1. the canonical vertices are posed into the scan's pose by the model's own learned skinning (D, C
   and the FLAME bones at the fitted β, ψ, θ), with the Jacobian J = ∂x_d/∂x_c of that map;
2. each posed vertex finds the scan's surface around it (`WRAP_NEIGHBOURS` nearest of the dense
   samples the fit stage keeps; their inverse-distance-weighted centroid and normal give a local
   plane) and its offset tᵢ along the plane's normal, so vertices move across the surface, never
   along it;
3. the offset's weight wᵢ is full where the scan is near (within `WRAP_FULL_M`, none beyond
   `WRAP_REACH_M`: what the scan does not show, such as the inside of the mouth, stays the
   model's) and where the scan faces the same way as the vertex (`WRAP_COS`: no snapping across
   the lips or onto the other side of an ear);
4. the offsets d of all vertices solve one sparse least-squares problem,
   Σ wᵢ|dᵢ − tᵢ|² + Σ aᵢ|dᵢ|² + λ Σ_edges |dᵢ − dⱼ|² (λ = `WRAP_STIFFNESS`): a vertex with no
   weight follows its neighbours instead of staying behind as a dent, the gentle anchor
   `WRAP_ANCHOR` fades the offsets out over a centimetre where the scan shows nothing, and
   `WRAP_PIN` holds the explicit eyeballs and the lids the parts composer laid onto them (no
   weight within `EYE_KEEP_M` of a sphere, full beyond `EYE_FREE_M`) and the bust's flat cut (no
   weight within `CUT_KEEP_M` above the lowest skin, full beyond `CUT_FREE_M`: the scan ends
   elsewhere, and its border would make the cut jagged);
5. the offsets are turned back into the canonical space by J⁻¹ and applied; skin the scan pulled
   inside an eyeball's sphere goes back onto it (at the lids' clearance), so no eyeball shows
   through the skin around the lids.

`WRAP_PASSES` passes, each from the last one's surface, take care of the skinning's non-linearity.
Skeleton, skin weights and blendshapes still come from the learned bases, evaluated at the moved
vertices.
"""

from __future__ import annotations

import dataclasses
from dataclasses import dataclass

import numpy as np
import torch

from pipeline.build.parts import LID_CLEARANCE
from pipeline.build.scan_albedo import ScanSamples
from pipeline.geometry.attributes import vertex_normals
from pipeline.geometry.extract import Surface

WRAP_REACH_M = 0.008
WRAP_FULL_M = 0.004
WRAP_COS = (0.3, 0.6)  # the scan's normal against the vertex's: no weight below, full above
WRAP_NEIGHBOURS = 8
WRAP_STIFFNESS = 1.0  # λ: weight of the offsets' differences along each edge against the data term
WRAP_ANCHOR = 0.02  # ε: pull of every vertex towards no offset (unseen regions fade out over ~7 rings)
WRAP_PIN = 1.0e4  # the pull on the eyeballs and on the lids resting on them
WRAP_PASSES = 3
EYE_KEEP_M = 0.002
EYE_FREE_M = 0.006
CUT_KEEP_M = 0.005  # skin this close above the bust's flat cut (the lowest skin) is pinned, fading out by
CUT_FREE_M = 0.025
CHUNK = 65_536


@dataclass
class WrapReport:
    """What the wrap did (the extract stage's facts).

    Attributes:
        moved_fraction: share of the surface's vertices that moved by more than 0.1 mm.
        mean_mm, p95_mm, max_mm: displacement of the moved vertices (canonical space), millimetres.
        turned_faces: faces whose normal the last pass turned by more than 90° (slivers of the
            marching-cubes surface, about 2 per mille on a held-out scan; they are left as they
            are: holding their corners back dented the surface).
    """

    moved_fraction: float
    mean_mm: float
    p95_mm: float
    max_mm: float
    turned_faces: int

    def facts(self) -> dict[str, float | int]:
        """The JSON form."""
        return {k: (round(v, 4) if isinstance(v, float) else v) for k, v in dataclasses.asdict(self).items()}


def _posed(model: object, x_c: torch.Tensor, subject: object) -> tuple[np.ndarray, np.ndarray]:
    """(V, 3) canonical model-frame points → posed points (metres) and (V, 3, 3) ∂x_d/∂x_c."""
    gm = model
    posed, jac = [], []
    for s in range(0, len(x_c), CHUNK):
        chunk = x_c[s : s + CHUNK][None]
        x_d, j = gm.deformer.deform_with_jacobian(chunk, subject)  # type: ignore[attr-defined]
        posed.append(x_d[0])
        jac.append(j[0])
    posed_m = np.asarray(gm.frame.to_metres(torch.cat(posed).double().numpy()))  # type: ignore[attr-defined]
    return posed_m, torch.cat(jac).double().numpy()


def _laplacian(faces: np.ndarray):  # noqa: ANN202 - a scipy sparse matrix
    """The uniform graph Laplacian D − A of a triangle mesh's edges (libigl's adjacency, each edge once)."""
    import igl
    from scipy import sparse

    adj = igl.adjacency_matrix(np.asarray(faces, np.int64)).astype(np.float64)
    return sparse.diags(np.asarray(adj.sum(axis=1)).ravel()) - adj


def eyeball_vertices(surface: Surface) -> np.ndarray:
    """(V,) bool: the vertices of the explicit eyeballs' faces (parts named ``*_eye``)."""
    eye_ids = [i for i, name in enumerate(surface.part_names) if name.endswith("_eye")]
    out = np.zeros(len(surface.points), bool)
    out[np.asarray(surface.faces)[np.isin(surface.part_ids, eye_ids)].ravel()] = True
    return out


def _smooth_offsets(laplacian, weight: np.ndarray, target: np.ndarray, anchor: np.ndarray) -> np.ndarray:  # noqa: ANN001
    """argmin over d of Σ wᵢ|dᵢ − tᵢ|² + Σ aᵢ|dᵢ|² + λ Σ_edges |dᵢ − dⱼ|²: (V, 3) offsets, by conjugate gradients."""
    from scipy import sparse
    from scipy.sparse.linalg import cg

    system = (sparse.diags(weight + anchor) + WRAP_STIFFNESS * laplacian).tocsr()
    jacobi = sparse.diags(1.0 / system.diagonal())
    rhs = weight[:, None] * target
    out = np.zeros_like(target)
    for c in range(3):
        out[:, c], _ = cg(system, rhs[:, c], x0=rhs[:, c] / system.diagonal(), rtol=1e-4, maxiter=3000, M=jacobi)
    return out


def _ramp(x: np.ndarray, zero_at: float, one_at: float) -> np.ndarray:
    return np.clip((x - zero_at) / (one_at - zero_at), 0.0, 1.0)


def _face_normals(points: np.ndarray, faces: np.ndarray) -> np.ndarray:
    tri = points[faces]
    n = np.cross(tri[:, 1] - tri[:, 0], tri[:, 2] - tri[:, 0])
    return n / np.maximum(np.linalg.norm(n, axis=1, keepdims=True), 1e-30)


@torch.no_grad()
def wrap_to_scan(
    model: object,
    betas: np.ndarray,
    expression: np.ndarray,
    pose: np.ndarray,
    surface: Surface,
    samples: ScanSamples,
    eyeballs: list | None = None,
) -> tuple[Surface, WrapReport]:
    """The canonical surface with its skin, hair and clothing laid onto the scan (module docstring).

    Args:
        model: the `GANHead`.
        betas, expression, pose: the fitted (100,), (50,), (15,) FLAME parameters.
        surface: the composed canonical surface (model frame, canonical-with-β space).
        samples: the scan's surface samples in its own pose (metres, `scan_albedo.scan_samples`).
        eyeballs: the explicit `pipeline.build.fields.Eyeball` s (model frame); their faces' vertices
            stay put and the lids on them are pinned.

    Returns:
        (the surface with moved points, same faces and parts; what moved).
    """
    gm = model
    scale = float(gm.frame.scale)  # type: ignore[attr-defined]
    points = np.asarray(surface.points, np.float64).copy()
    faces = np.asarray(surface.faces, np.int64)
    eyes = eyeball_vertices(surface)
    movable = np.zeros(len(points), bool)
    movable[faces.ravel()] = True
    movable &= ~eyes  # skin, hair and clothing
    eye_weight = np.ones(len(points))
    for eye in eyeballs or []:
        gap_m = (np.linalg.norm(points - eye.centre, axis=1) - eye.radius) / scale
        eye_weight = np.minimum(eye_weight, _ramp(gap_m, EYE_KEEP_M, EYE_FREE_M))
    height_m = (points[:, 1] - points[movable, 1].min()) / scale if movable.any() else np.zeros(len(points))
    base = movable * eye_weight * _ramp(height_m, CUT_KEEP_M, CUT_FREE_M)  # the bust's flat cut stays flat
    anchor = WRAP_ANCHOR + WRAP_PIN * (1.0 - base)  # eyeballs and lids pinned, the rest gently held
    laplacian = _laplacian(faces)
    scan_normals = np.asarray(samples.normals, np.float64)
    subject = gm.subject(  # type: ignore[attr-defined]
        torch.as_tensor(betas, dtype=torch.float32)[None],
        torch.as_tensor(expression, dtype=torch.float32)[None],
        torch.as_tensor(pose, dtype=torch.float32)[None],
    )
    start = points.copy()
    idx = np.nonzero(movable)[0]
    turned = 0
    for _ in range(WRAP_PASSES if len(idx) else 0):
        x_c = torch.as_tensor(points[idx].astype(np.float32))
        posed_m, jac = _posed(gm, x_c, subject)
        n_c = vertex_normals(points, faces, dtype=np.float64)[idx]
        n_d = np.linalg.solve(np.transpose(jac, (0, 2, 1)), n_c[:, :, None])[:, :, 0]  # J⁻ᵀ n
        n_d /= np.maximum(np.linalg.norm(n_d, axis=1, keepdims=True), 1e-12)
        dist, nb = samples.tree.query(posed_m, k=WRAP_NEIGHBOURS, workers=-1)
        w = 1.0 / np.maximum(dist, 1e-5)
        w /= w.sum(axis=1, keepdims=True)
        centre = np.einsum("nk,nkc->nc", w, np.asarray(samples.points, np.float64)[nb])
        normal = np.einsum("nk,nkc->nc", w, scan_normals[nb])
        normal /= np.maximum(np.linalg.norm(normal, axis=1, keepdims=True), 1e-12)
        offset_m = np.einsum("nc,nc->n", centre - posed_m, normal)[:, None] * normal
        weight = np.zeros(len(points))
        weight[idx] = (
            base[idx]
            * (1.0 - _ramp(dist[:, 0], WRAP_FULL_M, WRAP_REACH_M))
            * _ramp(np.einsum("nc,nc->n", normal, n_d), *WRAP_COS)
        )
        target = np.zeros((len(points), 3))
        target[idx] = offset_m * scale  # model units, posed space
        delta_d = _smooth_offsets(laplacian, weight, target, anchor)
        delta_c = np.zeros_like(delta_d)
        delta_c[idx] = np.linalg.solve(jac, delta_d[idx][:, :, None])[:, :, 0]
        before = _face_normals(points, faces)
        turned = int((np.einsum("fc,fc->f", _face_normals(points + delta_c, faces), before) < 0.0).sum())
        points += delta_c
        for eye in eyeballs or []:  # skin this pass pulled into an eyeball's sphere goes back onto it
            clear = eye.radius * LID_CLEARANCE
            was_outside = np.linalg.norm(points[idx] - delta_c[idx] - eye.centre, axis=1) >= clear * (1 - 1e-6)
            d = points[idx] - eye.centre
            r = np.linalg.norm(d, axis=1)
            back = np.nonzero(was_outside & (r < clear))[0]
            points[idx[back]] = eye.centre + d[back] / np.maximum(r[back, None], 1e-12) * clear
    moved = np.linalg.norm(points - start, axis=1) / scale * 1000.0
    hit = moved > 0.1
    report = WrapReport(
        moved_fraction=float(hit.mean()) if len(points) else 0.0,
        mean_mm=float(moved[hit].mean()) if hit.any() else 0.0,
        p95_mm=float(np.percentile(moved[hit], 95)) if hit.any() else 0.0,
        max_mm=float(moved.max()) if len(points) else 0.0,
        turned_faces=turned,
    )
    return dataclasses.replace(surface, points=points.astype(np.float32)), report
