"""One synthetic scan: pose the head model, build the bust SDF, marching cubes, colours, files.

`build_scan` turns `ScanParams` into a watertight, coloured triangle mesh in the head model's
frame (metres, Y up, face towards +Z, subject's left +X, origin at the root joint), whose FLAME
parameters are known exactly: the scan's points relate to ``FlameLayer(β, ψ, θ)`` vertices with
scale 1 and translation 0. `write_scan` stores it per the dataset contract:
``<dir>/<id>/<id>.ply`` (binary, vertex colours) or ``<id>.obj`` + ``<id>.mtl`` + ``<id>.png``
(xatlas UVs, baked texture), and ``<id>/<id>_flame.npz`` (betas (100,), expression (50,),
pose (15,), scale (), transl (3,), float32) and ``<dir>/<id>/<id>_parts.npz`` (``labels`` (V,)
uint8 per vertex, ``names`` the part names: skin, left_eye, right_eye, hair, clothing). Every file is
written to a temporary name and renamed, with fixed bytes for equal input (no timestamps), so a
dataset is byte-reproducible.
"""

from __future__ import annotations

import io
import time
import zipfile
from contextlib import contextmanager
from dataclasses import dataclass, field
from pathlib import Path

import numpy as np
import torch
from skimage import measure

from pipeline.atomic import atomic_write_bytes
from pipeline.data.synth.hair import HairSDF, hair_bounds, head_anchors
from pipeline.data.synth.params import ScanParams
from pipeline.data.synth.sdf import (
    BodySDF,
    BustSDF,
    Eyes,
    MeshSDF,
    close_boundary_loops,
    evaluate_narrow_band,
    lattice_for_bounds,
    transform_points,
)
from pipeline.data.synth.texture import PART_NAMES, EyeFrames, ScanColours, SkinPattern, bake_texture
from pipeline.model.flame import FlameLayer
from pipeline.model.head_model import HeadModel

DEFAULT_RESOLUTION = 128
MIN_COMPONENT_FACES = 200  # smaller pieces (noise floaters) are dropped; whole components keep it closed
FORMATS = ("ply", "obj")
RELAX_ITERATIONS = 3  # tangential smoothing of the marching-cubes mesh (better triangles, same surface)


@dataclass
class SynthScan:
    """A generated scan, in memory.

    Attributes:
        params: what it was made from.
        vertices: (V, 3) float32 positions, model frame, metres.
        faces: (F, 3) int32 triangles, counter-clockwise seen from outside.
        colors: (V, 3) uint8 sRGB vertex colours.
        posed_vertices: (V_model, 3) float32 the head model's posed vertices (the ground truth).
        watertight: whether every edge is shared by exactly two faces.
        timings: seconds per step.
        evaluated: how many points the SDF was evaluated at.
        voxel: marching-cubes voxel size, metres.
        colour_fn: the scan's colour function (surface points → sRGB), for texture baking.
        part_labels: (V,) uint8 part of each vertex, an index into `PART_NAMES`.
    """

    params: ScanParams
    vertices: np.ndarray
    faces: np.ndarray
    colors: np.ndarray
    posed_vertices: np.ndarray
    watertight: bool
    timings: dict[str, float] = field(default_factory=dict)
    evaluated: int = 0
    voxel: float = 0.0
    colour_fn: object | None = field(default=None, repr=False)
    part_labels: np.ndarray | None = None


_LAYER: list[tuple[HeadModel, FlameLayer]] = []  # the last model and its layer (kept alive together)


def _layer(model: HeadModel) -> FlameLayer:
    if not _LAYER or _LAYER[0][0] is not model:
        _LAYER[:] = [(model, FlameLayer(model))]
    return _LAYER[0][1]


@contextmanager
def _single_thread_torch() -> object:
    """Run torch on one thread (bit-identical results whatever the process's thread count)."""
    before = torch.get_num_threads()
    torch.set_num_threads(1)
    try:
        yield
    finally:
        torch.set_num_threads(before)


def pose_head(model: HeadModel, params: ScanParams) -> dict[str, np.ndarray]:
    """Pose the head model with the scan's β, ψ, θ (the `FlameLayer` forward model).

    Returns:
        ``vertices`` (V, 3) posed, ``joints`` (5, 3) posed, ``transforms`` (5, 4, 4) rest-to-posed,
        ``shaped`` (V, 3) rest vertices with β and ψ, ``rest_joints`` (5, 3); all float64 metres.
    """
    layer = _layer(model)
    with _single_thread_torch(), torch.no_grad():
        out = layer(
            torch.from_numpy(params.betas[None].astype(np.float32)),
            torch.from_numpy(params.expression[None].astype(np.float32)),
            torch.from_numpy(params.pose[None].astype(np.float32)),
        )
    return {
        "vertices": out.vertices[0].numpy().astype(np.float64),
        "joints": out.joints[0].numpy().astype(np.float64),
        "transforms": out.transforms[0].numpy().astype(np.float64),
        "shaped": out.shaped[0].numpy().astype(np.float64),
        "rest_joints": out.rest_joints[0].numpy().astype(np.float64),
    }


def _skin_faces(model: HeadModel) -> np.ndarray:
    if model.part_ids is None:
        return model.faces.astype(np.int64)
    skin = model.part_ids[model.faces].max(axis=1) == 0
    return model.faces[skin].astype(np.int64)


def _eye_vertices(model: HeadModel, side: int) -> np.ndarray | None:
    name = ("left_eye", "right_eye")[side]
    if model.part_ids is None or name not in model.part_names:
        return None
    return np.nonzero(model.part_ids == model.part_names.index(name))[0]


def _box_corners(lo: np.ndarray, hi: np.ndarray) -> np.ndarray:
    return np.array([[x, y, z] for x in (lo[0], hi[0]) for y in (lo[1], hi[1]) for z in (lo[2], hi[2])])


def build_bust(model: HeadModel, params: ScanParams) -> tuple[BustSDF, ScanColours, np.ndarray, np.ndarray, dict]:
    """The scan's SDF, colour function and bounding box, from its parameters.

    Returns:
        (bust SDF, colour function, lo (3,), hi (3,), the posed head from `pose_head`).
    """
    posed = pose_head(model, params)
    a = posed["transforms"]
    skin_f = _skin_faces(model)
    head_v, head_f = close_boundary_loops(posed["vertices"], skin_f)
    head = MeshSDF(head_v, head_f, margin=0.07)
    template_v, _ = close_boundary_loops(model.v_template.astype(np.float64), skin_f)
    # eyes: spheres at the posed eye joints, radius from the shaped eyeballs (or 1.5 cm)
    radii = []
    for side in (0, 1):
        idx = _eye_vertices(model, side)
        centre = posed["rest_joints"][3 + side]
        radii.append(float(np.linalg.norm(posed["shaped"][idx] - centre, axis=1).mean()) if idx is not None else 0.0)
    eyes = Eyes(centres=posed["joints"][3:5].copy(), radii=np.array(radii))
    # identity-only rest shape: hair and neck fit the person, not the expression
    shaped_id = model.v_template.astype(np.float64) + model.shapedirs[:, :, :100].astype(np.float64) @ params.betas
    joints_id = model.j_regressor.astype(np.float64) @ shaped_id
    ring = _neck_ring(shaped_id, skin_f)
    if len(ring) >= 3:
        neck_centre = ring.mean(axis=0)
        normal = np.linalg.svd(ring - neck_centre)[2][2]
        normal = normal if normal[1] > 0 else -normal
        lo_r, hi_r = ring.min(axis=0), ring.max(axis=0)
        neck_radii = np.maximum(np.array([0.5 * (hi_r[0] - lo_r[0]), 0.5 * (hi_r[2] - lo_r[2])]) - 0.001, 0.02)
    else:  # a closed head mesh (e.g. a test model): a nominal neck under the head
        c = shaped_id.mean(axis=0)
        neck_centre = np.array([c[0], float(shaped_id[:, 1].min()) + 0.02, c[2]])
        normal, neck_radii = np.array([0.0, 1.0, 0.0]), np.array([0.05, 0.05])
    root_inv = np.linalg.inv(a[0])
    body = BodySDF(params.body, neck_centre, normal, neck_radii, root_inv)
    anchors = head_anchors(model, shaped_id, joints_id)
    hair = None if params.hair.family == "bald" else HairSDF(params.hair, anchors, np.linalg.inv(a[1]))
    bust = BustSDF(head, eyes, body, hair)
    colours = ScanColours(
        bust,
        head,
        template_v,
        SkinPattern(model, params.look),
        params.look,
        EyeFrames(centres=eyes.centres, rotations=a[3:5, :3, :3].copy()),
        hair,
    )
    # bounds: posed head, the body box (root frame), the hair box (rest frame), cut at the bust
    b = params.body
    body_lo = np.array([-(b.shoulder_x + b.shoulder_radius), b.cut_y, neck_centre[2] - 0.13])
    body_hi = np.array(
        [b.shoulder_x + b.shoulder_radius, neck_centre[1] + 0.04, neck_centre[2] + b.chest_z + b.chest_depth + 0.03]
    )
    corners = [head_v, transform_points(a[0], _box_corners(body_lo, body_hi))]
    if params.hair.family != "bald":
        corners.append(transform_points(a[1], _box_corners(*hair_bounds(params.hair, anchors))))
    allpts = np.concatenate(corners)
    lo, hi = allpts.min(axis=0), allpts.max(axis=0)
    lo[1] = max(lo[1], float(transform_points(a[0], np.array([[0.0, b.cut_y, 0.0]]))[0, 1]) - 0.03)
    return bust, colours, lo, hi, posed


def _neck_ring(vertices: np.ndarray, faces: np.ndarray) -> np.ndarray:
    """(K, 3) vertices on the mesh's lowest boundary loop (the open neck), or empty."""
    edges = np.sort(np.concatenate([faces[:, [0, 1]], faces[:, [1, 2]], faces[:, [2, 0]]]), axis=1)
    uniq, counts = np.unique(edges, axis=0, return_counts=True)
    ring = np.unique(uniq[counts == 1])
    return vertices[ring] if len(ring) else np.zeros((0, 3))


def _keep_large_components(vertices: np.ndarray, faces: np.ndarray, min_faces: int) -> tuple[np.ndarray, np.ndarray]:
    from scipy.sparse import coo_matrix
    from scipy.sparse.csgraph import connected_components

    n = len(vertices)
    e = np.concatenate([faces[:, [0, 1]], faces[:, [1, 2]]])
    graph = coo_matrix((np.ones(len(e)), (e[:, 0], e[:, 1])), shape=(n, n))
    _, label = connected_components(graph, directed=False)
    face_label = label[faces[:, 0]]
    sizes = np.bincount(face_label)
    keep_f = sizes[face_label] >= min(min_faces, int(sizes.max()))
    faces = faces[keep_f]
    used = np.unique(faces)
    remap = np.full(n, -1, np.int64)
    remap[used] = np.arange(len(used))
    return vertices[used], remap[faces]


def relax_tangentially(vertices: np.ndarray, faces: np.ndarray, iterations: int, step: float = 0.5) -> np.ndarray:
    """Move vertices towards their neighbours' mean *within the tangent plane* (uniform Laplacian).

    Marching cubes puts vertices on lattice edges, which makes slivers whose normals show the
    lattice as terraces under shading. Tangential relaxation evens the triangles while leaving the
    vertices on the surface to second order (measured: mean distance to the true head surface
    0.03 mm → 0.07 mm at 128³). Topology is unchanged, so a closed mesh stays closed.

    Args:
        vertices: (V, 3) float positions.
        faces: (F, 3) int triangles.
        iterations: smoothing steps.
        step: fraction of the tangential Laplacian applied per step.

    Returns:
        (V, 3) float64 relaxed positions.
    """
    from scipy import sparse

    n = len(vertices)
    v = np.asarray(vertices, np.float64).copy()
    if iterations <= 0 or n == 0:
        return v
    e = np.concatenate([faces[:, [0, 1]], faces[:, [1, 2]], faces[:, [2, 0]]])
    adj = sparse.coo_matrix((np.ones(len(e)), (e[:, 0], e[:, 1])), shape=(n, n)).tocsr()
    adj = ((adj + adj.T) > 0).astype(np.float64)
    deg = np.maximum(np.asarray(adj.sum(axis=1)).ravel(), 1.0)
    for _ in range(iterations):
        tri = v[faces]
        fn = np.cross(tri[:, 1] - tri[:, 0], tri[:, 2] - tri[:, 0])
        nrm = np.zeros_like(v)
        for k in range(3):
            np.add.at(nrm, faces[:, k], fn)
        nrm /= np.maximum(np.linalg.norm(nrm, axis=1, keepdims=True), 1e-20)
        lap = adj @ v / deg[:, None] - v
        lap -= np.sum(lap * nrm, axis=1, keepdims=True) * nrm
        v += step * lap
    return v


def is_watertight(faces: np.ndarray) -> bool:
    """Whether every undirected edge of (F, 3) faces is shared by exactly two faces, consistently oriented."""
    directed = np.concatenate([faces[:, [0, 1]], faces[:, [1, 2]], faces[:, [2, 0]]])
    und = np.sort(directed, axis=1)
    _, counts = np.unique(und, axis=0, return_counts=True)
    if len(counts) == 0 or not np.all(counts == 2):
        return False
    _, dcounts = np.unique(directed, axis=0, return_counts=True)
    return bool(np.all(dcounts == 1))


def build_scan(model: HeadModel, params: ScanParams, resolution: int = DEFAULT_RESOLUTION) -> SynthScan:
    """Generate one scan.

    Args:
        model: the head model.
        params: the scan's parameters (see `pipeline.data.synth.params.sample_scan_params`).
        resolution: marching-cubes voxels along the longest side of the bust's bounding box.

    Returns:
        The scan (a closed, consistently oriented mesh with vertex colours).
    """
    if resolution < 16:
        raise ValueError(f"resolution: expected >= 16, got {resolution}")
    times: dict[str, float] = {}
    t0 = time.perf_counter()
    bust, colours, lo, hi, posed = build_bust(model, params)
    times["setup"] = time.perf_counter() - t0
    t0 = time.perf_counter()
    lattice = lattice_for_bounds(lo, hi, resolution, coarse=4, pad=2)
    values, evaluated = evaluate_narrow_band(bust, lattice)
    border = np.ones(values.shape, bool)
    border[1:-1, 1:-1, 1:-1] = False
    values[border] = np.maximum(values[border], lattice.voxel)  # nothing may touch the border
    times["sdf"] = time.perf_counter() - t0
    t0 = time.perf_counter()
    verts, faces, _, _ = measure.marching_cubes(
        values, level=0.0, spacing=(lattice.voxel,) * 3, gradient_direction="descent", allow_degenerate=False
    )
    verts = verts.astype(np.float64) + lattice.origin
    verts, faces = _keep_large_components(verts, faces.astype(np.int64), MIN_COMPONENT_FACES)
    verts = relax_tangentially(verts, faces, RELAX_ITERATIONS)
    times["mesh"] = time.perf_counter() - t0
    t0 = time.perf_counter()
    rgb = colours(verts)
    labels = colours.part_labels(verts)
    times["colour"] = time.perf_counter() - t0
    return SynthScan(
        params=params,
        vertices=verts.astype(np.float32),
        faces=faces.astype(np.int32),
        colors=np.round(rgb * 255.0).astype(np.uint8),
        posed_vertices=posed["vertices"].astype(np.float32),
        watertight=is_watertight(faces),
        timings=times,
        evaluated=evaluated,
        voxel=lattice.voxel,
        colour_fn=colours,
        part_labels=labels,
    )


# ------------------------------------------------------------------------------------------ files


def ply_bytes(vertices: np.ndarray, faces: np.ndarray, colors: np.ndarray | None) -> bytes:
    """A binary little-endian PLY: float32 x y z (+ uchar red green blue), uchar-counted int32 faces."""
    n_v, n_f = len(vertices), len(faces)
    header = ["ply", "format binary_little_endian 1.0", "comment ganhead synthetic scan (metres, Y up, face +Z)"]
    header += [f"element vertex {n_v}", "property float x", "property float y", "property float z"]
    vdt = [("x", "<f4"), ("y", "<f4"), ("z", "<f4")]
    if colors is not None:
        header += ["property uchar red", "property uchar green", "property uchar blue"]
        vdt += [("r", "u1"), ("g", "u1"), ("b", "u1")]
    header += [f"element face {n_f}", "property list uchar int vertex_indices", "end_header"]
    vrec = np.zeros(n_v, dtype=vdt)
    vrec["x"], vrec["y"], vrec["z"] = vertices[:, 0], vertices[:, 1], vertices[:, 2]
    if colors is not None:
        vrec["r"], vrec["g"], vrec["b"] = colors[:, 0], colors[:, 1], colors[:, 2]
    frec = np.zeros(n_f, dtype=[("n", "u1"), ("i", "<i4", (3,))])
    frec["n"] = 3
    frec["i"] = faces
    return ("\n".join(header) + "\n").encode("ascii") + vrec.tobytes() + frec.tobytes()


def npz_bytes(arrays: dict[str, np.ndarray]) -> bytes:
    """An ``np.load``-compatible ``.npz`` with fixed zip timestamps (equal arrays → equal bytes)."""
    buf = io.BytesIO()
    with zipfile.ZipFile(buf, "w", compression=zipfile.ZIP_DEFLATED) as zf:
        for name, arr in arrays.items():
            member = io.BytesIO()
            np.lib.format.write_array(member, np.asarray(arr), allow_pickle=False)
            info = zipfile.ZipInfo(f"{name}.npy", date_time=(1980, 1, 1, 0, 0, 0))
            info.compress_type = zipfile.ZIP_DEFLATED
            info.external_attr = 0o644 << 16
            zf.writestr(info, member.getvalue())
    return buf.getvalue()


def flame_arrays(params: ScanParams) -> dict[str, np.ndarray]:
    """The contract's FLAME parameter arrays of a synthetic scan (scale 1, translation 0)."""
    return {
        "betas": params.betas.astype(np.float32),
        "expression": params.expression.astype(np.float32),
        "pose": params.pose.astype(np.float32),
        "scale": np.array(1.0, np.float32),
        "transl": np.zeros(3, np.float32),
    }


def png_bytes(image: np.ndarray) -> bytes:
    """PNG bytes of an (H, W, 3) uint8 image (no timestamps)."""
    from PIL import Image

    buf = io.BytesIO()
    Image.fromarray(np.ascontiguousarray(image)).save(buf, format="PNG")
    return buf.getvalue()


def obj_text(vertices: np.ndarray, faces: np.ndarray, uvs: np.ndarray, uv_faces: np.ndarray, mtl_name: str) -> str:
    """A Wavefront OBJ with shared positions (the mesh stays closed) and per-corner UVs."""
    lines = [f"mtllib {mtl_name}", "o scan"]
    lines += [f"v {x:.6f} {y:.6f} {z:.6f}" for x, y, z in vertices.tolist()]
    lines += [f"vt {u:.6f} {v:.6f}" for u, v in uvs.tolist()]
    lines.append("usemtl skin")
    f1, t1 = faces + 1, uv_faces + 1
    lines += [f"f {a}/{d} {b}/{e} {c}/{g}" for (a, b, c), (d, e, g) in zip(f1.tolist(), t1.tolist(), strict=True)]
    return "\n".join(lines) + "\n"


def write_scan(
    scan: SynthScan,
    out_dir: Path,
    fmt: str = "ply",
    colour_fn: object | None = None,
    texture_size: int = 1024,
) -> list[Path]:
    """Write a scan into ``out_dir/<id>/`` per the dataset contract.

    Args:
        scan: the scan.
        out_dir: the dataset folder.
        fmt: ``"ply"`` (vertex colours) or ``"obj"`` (+ ``.mtl`` + ``.png`` texture).
        colour_fn: for ``obj``, the colour function baked into the texture; without it the
            vertex colours are interpolated.
        texture_size: texture width and height in pixels, for ``obj``.

    Returns:
        The files written.
    """
    if fmt not in FORMATS:
        raise ValueError(f"fmt: expected one of {', '.join(FORMATS)}, got {fmt!r}")
    sid = scan.params.scan_id
    folder = Path(out_dir) / sid
    folder.mkdir(parents=True, exist_ok=True)
    written = []
    if fmt == "ply":
        path = folder / f"{sid}.ply"
        atomic_write_bytes(path, ply_bytes(scan.vertices, scan.faces, scan.colors))
        written.append(path)
    else:
        if colour_fn is None:
            verts = scan.vertices.astype(np.float64)
            vcol = scan.colors.astype(np.float64) / 255.0
            faces = scan.faces

            def colour_fn(points: np.ndarray) -> np.ndarray:  # barycentric vertex colours
                from pipeline.data.synth.texture import barycentric

                mesh = MeshSDF(verts, faces, margin=1.0)
                _, face, closest = mesh.closest(points)
                tri = faces[face]
                w = barycentric(closest, verts[tri[:, 0]], verts[tri[:, 1]], verts[tri[:, 2]])
                return np.einsum("nk,nkc->nc", w, vcol[tri])

        uvs, uv_faces, image = bake_texture(scan.vertices, scan.faces, colour_fn, size=texture_size)
        png, mtl, obj = folder / f"{sid}.png", folder / f"{sid}.mtl", folder / f"{sid}.obj"
        atomic_write_bytes(png, png_bytes(image))
        mtl_text = f"newmtl skin\nKa 1 1 1\nKd 1 1 1\nKs 0 0 0\nillum 1\nmap_Kd {png.name}\n"
        atomic_write_bytes(mtl, mtl_text.encode("ascii"))
        atomic_write_bytes(obj, obj_text(scan.vertices, scan.faces, uvs, uv_faces, mtl.name).encode("ascii"))
        written += [obj, mtl, png]
    npz = folder / f"{sid}_flame.npz"
    atomic_write_bytes(npz, npz_bytes(flame_arrays(scan.params)))
    written.append(npz)
    if scan.part_labels is not None:
        parts = folder / f"{sid}_parts.npz"
        names = np.array(PART_NAMES)
        atomic_write_bytes(parts, npz_bytes({"labels": scan.part_labels.astype(np.uint8), "names": names}))
        written.append(parts)
    return written
