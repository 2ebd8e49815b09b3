"""Split an extracted surface into the avatar's parts: skin, eyeballs, hair, clothing.

The implicit surface is one shell (skin, hair and clothing are a union in the training scans).
With a model that has a part head (`pipeline.model.ganhead.GANHead.part_logits`):

1. every vertex of the head component is labelled by the part head at D(x, β) and every face
   takes the majority of its corners; islands smaller than ``min_island`` faces join the part
   around them, so the border between skin and hair is one clean line;
2. an explicit eyeball, a UV sphere with its pole on the gaze axis, is seated just behind the
   lids on its gaze axis (`seat_eyeball`, forward or back), the skin of the lid opening in front
   of it is cut away, and the skin that still dips inside the sphere is laid onto it
   (`lids_onto_eyeball`); it is skinned rigidly to its eye joint by its part and its iris is
   painted by the fields (`pipeline.build.fields.Eyeball`); the border of the lid opening is laid
   onto the eyeball (`close_lids`), so the lids rest on it with no dark crevice.

Everything is in the model frame (canonical-with-β space), like the `Surface` it works on.
"""

from __future__ import annotations

import dataclasses
from collections.abc import Callable

import numpy as np
from scipy import sparse

from pipeline.asset import AVATAR_PARTS
from pipeline.build.fields import AvatarFields, Eyeball
from pipeline.geometry.extract import Grid, Surface, compact, grid_around, is_watertight
from pipeline.geometry.topology import unique_rows

EYE_GAP_M = 0.0002  # the unit of `in_eye_opening`'s gap argument (the opening's depth scales with it), metres
EYE_RINGS, EYE_SEGMENTS = 48, 96  # eyeball sphere resolution (pole to pole, around)
MIN_ISLAND_FRACTION = 0.002  # part islands smaller than this share of the faces join their neighbours
SKIN, LEFT_EYE, RIGHT_EYE = 0, 1, 2


BUST_BOX_M = ((-0.22, -0.095, -0.14), (0.22, 0.0, 0.16))  # around the root joint: shoulders and upper chest
CUT_SLOPE_M = 0.001  # metres per logit unit of the flat cut (as sharp as the template prior)


def bust_extraction(fields: AvatarFields, resolution: int) -> tuple[Grid, Callable[[np.ndarray], np.ndarray]]:
    """The extraction cube of the whole bust and the occupancy cut flat at its bottom.

    The cube encloses the subject's canonical FLAME and the bust box around the root joint
    (`BUST_BOX_M`, above every training scan's own cut); the occupancy is clipped by the plane
    at the box's bottom, so the asset ends in a flat, closed cap with a clean planar border.

    Returns:
        (the `Grid`, the clipped occupancy callable), model frame.
    """
    scale = fields.frame.scale
    root = np.asarray(fields.frame.to_model(np.asarray(fields.joints[0], np.float64)), np.float64)
    lo, hi = root + np.asarray(BUST_BOX_M[0]) * scale, root + np.asarray(BUST_BOX_M[1]) * scale
    grid = grid_around(np.vstack([fields.flame_vertices, lo, hi]), resolution, 1.04)
    cut_y = float(lo[1])
    slope = 1.0 / (CUT_SLOPE_M * scale)
    occupancy = fields.occupancy

    def clipped(points: np.ndarray) -> np.ndarray:
        plane = ((np.asarray(points)[:, 1] - cut_y) * slope).astype(np.float32)
        return np.minimum(occupancy(points), plane)

    return grid, clipped


def eyeball_mesh(eye: Eyeball, rings: int = EYE_RINGS, segments: int = EYE_SEGMENTS) -> tuple[np.ndarray, np.ndarray]:
    """A closed UV sphere around ``eye.centre`` with a pole on +Z (the gaze), outward-facing.

    Returns:
        (V, 3) float64 points (model frame) and (F, 3) int64 faces, counter-clockwise from outside.
    """
    theta = np.linspace(0.0, np.pi, rings + 1)[1:-1]  # from the front pole back
    phi = np.linspace(0.0, 2.0 * np.pi, segments, endpoint=False)
    ring = np.stack(
        [
            np.sin(theta)[:, None] * np.cos(phi)[None],
            np.sin(theta)[:, None] * np.sin(phi)[None],
            np.cos(theta)[:, None] * np.ones_like(phi)[None],
        ],
        axis=-1,
    ).reshape(-1, 3)
    unit = np.concatenate([[[0.0, 0.0, 1.0]], ring, [[0.0, 0.0, -1.0]]])
    points = eye.centre + eye.radius * unit
    faces = []
    nxt = np.roll(np.arange(segments), -1)
    first = 1 + np.arange(segments)
    faces.append(np.stack([np.zeros(segments, np.int64), first, 1 + nxt], axis=1))
    for r in range(rings - 2):
        a = 1 + r * segments + np.arange(segments)
        b = 1 + r * segments + nxt
        c, d = a + segments, b + segments
        faces.append(np.stack([a, c, d], axis=1))
        faces.append(np.stack([a, d, b], axis=1))
    last = 1 + (rings - 2) * segments
    back = len(unit) - 1
    faces.append(np.stack([last + np.arange(segments), np.full(segments, back), last + nxt], axis=1))
    return points, np.concatenate(faces).astype(np.int64)


EYE_BEHIND_LID_M = 0.0005  # an eyeball's front sits this far behind the lid surface on its gaze axis
EYE_AXIS_M = 0.002  # skin within this distance of the gaze axis tells where the lids are
EYE_MAX_BACK = 0.8  # an eyeball moves back by at most this × its radius


def seat_eyeball(eye: Eyeball, skin_points: np.ndarray, scale: float) -> Eyeball:
    """The eyeball moved along its gaze axis until its front lies just behind the lids.

    The training scans paint the eyes on closed lids. Where those lie in front of the head model's
    eyeball (most avatars) the eyeball moves forward; where the learned face lies behind it (deep-set
    eyes: J(β) puts the eye joints up to 10 mm ahead of the surface G makes) it moves back, by at most
    `EYE_MAX_BACK` × its radius, so it never bulges out of the face. Seated, it fills the lid opening
    cut in front of it. It stays rigid on its joint (an offset centre still turns with the joint).
    """
    d = np.asarray(skin_points, np.float64) - eye.centre
    on_axis = (np.hypot(d[:, 0], d[:, 1]) < EYE_AXIS_M * scale) & (d[:, 2] > -eye.radius)
    if not on_axis.any():
        return eye
    lid = float(d[on_axis, 2].max())  # the lids: the outermost skin on the axis (the socket lies inside)
    shift = max(lid - EYE_BEHIND_LID_M * scale - eye.radius, -EYE_MAX_BACK * eye.radius)
    if shift == 0.0:
        return eye
    return dataclasses.replace(eye, centre=eye.centre + np.array([0.0, 0.0, shift]))


EYE_OPENING = (0.72, 0.36)  # the lid opening's half width and half height, in eyeball radii
EYE_OPENING_DEPTH_M = 0.003  # skin in front of the eyeball up to this far from its sphere is the opening


def in_eye_opening(points: np.ndarray, eye: Eyeball, gap: float) -> np.ndarray:
    """(N,) bool: points the eyeball replaces — in front of it within the lid opening (an ellipse
    around the gaze axis), inside its sphere or up to `EYE_OPENING_DEPTH_M` outside it, where the
    scans' closed lids cover the eye. Skin inside the sphere elsewhere is not cut but laid onto it
    (`lids_onto_eyeball`): cutting it left ragged holes beside the opening (``gap``: model units
    per `EYE_GAP_M`, the depth scales with it)."""
    d = np.asarray(points, np.float64) - eye.centre
    dist = np.linalg.norm(d, axis=1)
    a, b = EYE_OPENING[0] * eye.radius, EYE_OPENING[1] * eye.radius
    depth = EYE_OPENING_DEPTH_M * (gap / EYE_GAP_M if EYE_GAP_M > 0 else 1.0)
    return (d[:, 2] > 0) & ((d[:, 0] / a) ** 2 + (d[:, 1] / b) ** 2 < 1.0) & (dist < eye.radius + depth)


def lids_onto_eyeball(points: np.ndarray, used: np.ndarray, eye: Eyeball) -> np.ndarray:
    """Points with the skin inside an eyeball's sphere moved radially out onto it (× `LID_CLEARANCE`).

    Around the lid opening the learned lids and brows may dip into the template-sized eyeball; laid
    onto it they drape over the eyeball as real lids do, instead of the eyeball showing through
    them (the dark crevices and white patches at the eye corners of cut skin).

    Args:
        points: (V, 3) float64 vertices, model frame (not modified).
        used: (K,) int vertices of the skin's faces.
        eye: the seated eyeball.

    Returns:
        (V, 3) float64 the moved vertices.
    """
    v = np.asarray(points, np.float64)[used] - eye.centre
    dist = np.linalg.norm(v, axis=1)
    inside = dist < eye.radius * LID_CLEARANCE
    if not inside.any():
        return points
    out = np.array(points, dtype=np.float64, copy=True)
    ids = used[inside]
    out[ids] = eye.centre + v[inside] / np.maximum(dist[inside], 1e-12)[:, None] * eye.radius * LID_CLEARANCE
    return out


LID_REACH_M = 0.006  # border vertices this far outside an eyeball's sphere are lid margins, metres
LID_CLEARANCE = 1.01  # lid margins rest on the sphere at this × its radius (no z-fighting)


def close_lids(points: np.ndarray, faces: np.ndarray, eye: Eyeball, scale: float) -> np.ndarray:
    """Points with the lid opening's border laid onto the eyeball, so no crevice shows around it.

    The opening cut in front of an eyeball leaves a border a few millimetres in front of the sphere
    (the scans' closed lids); seen from the front that gap reads as a dark ring. Border vertices
    within `LID_REACH_M` of the sphere move radially onto it (× `LID_CLEARANCE`), the ring of
    vertices next to them half way, as real lids rest on the eyeball.

    Args:
        points: (V, 3) float64 vertices, model frame (not modified).
        faces: (F, 3) int the skin's faces after the cut.
        eye: the seated eyeball.
        scale: model units per metre.

    Returns:
        (V, 3) float64 the moved vertices.
    """
    f = np.asarray(faces, np.int64)
    if f.size == 0:
        return points
    edges = np.sort(np.concatenate([f[:, [0, 1]], f[:, [1, 2]], f[:, [2, 0]]]), axis=1)
    unique, counts = unique_rows(edges, return_counts=True)
    border = np.unique(unique[counts == 1])
    d = points[border] - eye.centre
    dist = np.linalg.norm(d, axis=1)
    near = (dist < eye.radius + LID_REACH_M * scale) & (d[:, 2] > -0.5 * eye.radius)
    margin = border[near]
    if margin.size == 0:
        return points
    out = np.array(points, dtype=np.float64, copy=True)

    def onto_sphere(ids: np.ndarray, share: float) -> None:
        v = out[ids] - eye.centre
        length = np.maximum(np.linalg.norm(v, axis=1, keepdims=True), 1e-12)
        target = eye.centre + v / length * eye.radius * LID_CLEARANCE
        out[ids] = out[ids] + share * (target - out[ids])

    on_margin = np.zeros(len(points), bool)
    on_margin[margin] = True
    touching = on_margin[f].any(axis=1)
    ring = np.setdiff1d(np.unique(f[touching]), margin)
    ring = ring[np.linalg.norm(out[ring] - eye.centre, axis=1) < eye.radius + 2 * LID_REACH_M * scale]
    onto_sphere(margin, 1.0)
    onto_sphere(ring, 0.5)
    return out


def smooth_face_labels(faces: np.ndarray, labels: np.ndarray, n_points: int, min_island: int) -> np.ndarray:
    """Face labels with islands (connected faces of one label) under ``min_island`` faces relabelled.

    Faces are connected when they share a vertex. An island takes the most common label among the
    faces that share a vertex with it (each such face counted once).
    """
    from scipy.sparse.csgraph import connected_components

    f = np.asarray(faces, np.int64)
    n_f = len(f)
    if n_f == 0:
        return labels
    corner_face = np.repeat(np.arange(n_f), 3)
    incidence = sparse.csr_matrix((np.ones(3 * n_f), (corner_face, f.reshape(-1))), (n_f, n_points))
    out = labels.copy()
    for _ in range(3):
        n_labels = int(out.max()) + 1
        # faces of one label sharing a vertex meet at the node (vertex, label): 3F edges, not F²
        node = n_f + f.reshape(-1) * n_labels + out[corner_face]
        graph = sparse.coo_matrix((np.ones(3 * n_f), (corner_face, node)), (n_f + n_points * n_labels,) * 2)
        _, comp = connected_components(graph, directed=False)
        comp = comp[:n_f]
        sizes = np.bincount(comp)
        small = np.nonzero(sizes[comp] < min_island)[0]
        if small.size == 0:
            break
        adjacency = (incidence[small] @ incidence.T).tocoo()  # the small faces' vertex neighbours
        votes = sparse.csr_matrix(
            (np.ones(len(adjacency.row)), (adjacency.row, out[adjacency.col])), (len(small), n_labels)
        ).toarray()
        votes[np.arange(len(small)), out[small]] = 0.0  # a small island looks at the labels around it
        has = votes.max(axis=1) > 0
        out[small[has]] = np.argmax(votes, axis=1)[has]
    return out


def compose_parts(surface: Surface, fields: AvatarFields) -> Surface:
    """The surface as the avatar's parts (see the module docstring); unchanged without a part head.

    Returns:
        A `Surface` whose ``part_names`` are the parts present, in `AVATAR_PARTS` order (skin first).
    """
    if fields.parts is None or surface.faces.shape[0] == 0:
        return surface
    head = np.nonzero(surface.part_ids == 0)[0]  # implicit eye components give way to explicit eyeballs
    points = np.asarray(surface.points, np.float64)
    faces = np.asarray(surface.faces, np.int64)[head]
    centroids = points[faces].mean(axis=1)
    keep = np.ones(len(faces), bool)
    gap = EYE_GAP_M * fields.frame.scale
    fields.eyeballs[:] = [seat_eyeball(eye, points[np.unique(faces)], fields.frame.scale) for eye in fields.eyeballs]
    for eye in fields.eyeballs:
        keep &= ~in_eye_opening(centroids, eye, gap)
    faces = faces[keep]
    used = np.unique(faces)
    for eye in fields.eyeballs:
        points = close_lids(lids_onto_eyeball(points, used, eye), faces, eye, fields.frame.scale)
    vertex_labels = np.zeros(len(points), np.int64)
    vertex_labels[used] = fields.parts(points[used].astype(np.float32))
    vertex_labels[(vertex_labels == LEFT_EYE) | (vertex_labels == RIGHT_EYE)] = SKIN
    corner = vertex_labels[faces]
    votes = np.stack([(corner == k).sum(axis=1) for k in range(len(AVATAR_PARTS))], axis=1)
    labels = np.argmax(votes, axis=1)
    labels = smooth_face_labels(faces, labels, len(points), max(1, int(MIN_ISLAND_FRACTION * len(faces))))
    all_points, all_faces, all_labels = [points], [faces], [labels]
    offset = len(points)
    for eye in fields.eyeballs:
        p, f = eyeball_mesh(eye)
        all_points.append(p)
        all_faces.append(f + offset)
        all_labels.append(np.full(len(f), AVATAR_PARTS.index(eye.part)))
        offset += len(p)
    merged_faces = np.concatenate(all_faces)
    merged_labels = np.concatenate(all_labels)
    pts, fcs = compact(np.concatenate(all_points), merged_faces)
    present = [k for k in range(len(AVATAR_PARTS)) if (merged_labels == k).any() or k == SKIN]
    index = {k: i for i, k in enumerate(present)}
    return Surface(
        points=pts.astype(np.float32),
        faces=fcs,
        part_ids=np.array([index[int(k)] for k in merged_labels], np.int32),
        part_names=tuple(AVATAR_PARTS[k] for k in present),
        watertight=is_watertight(fcs),
        n_evaluations=surface.n_evaluations,
        n_dense=surface.n_dense,
        grid=surface.grid,
    )
