"""Avatar parts: the learned part field, the split into meshes, explicit eyeballs, the flat bust cut."""

from __future__ import annotations

import dataclasses

import numpy as np
import pytest
import torch

from pipeline.asset import AVATAR_PARTS
from pipeline.build.fields import AvatarFields, Eyeball, ganhead_fields
from pipeline.build.parts import bust_extraction, compose_parts, eyeball_mesh
from pipeline.geometry.extract import extract_surface, is_watertight
from pipeline.geometry.lod import LodLevel
from pipeline.model.deformer import ModelFrame
from pipeline.model.ganhead import GANHead
from pipeline.model.head_model import load_head_model
from pipeline.stages._rigging import lod_bases, rigid_joints


@pytest.fixture(scope="module")
def head():
    return load_head_model()


def _volume(points: np.ndarray, faces: np.ndarray) -> float:
    tri = points[faces]
    return float(np.einsum("ij,ij->i", tri[:, 0], np.cross(tri[:, 1], tri[:, 2])).sum() / 6.0)


def test_eyeball_mesh_is_a_closed_outward_sphere_with_its_pole_on_the_gaze():
    eye = Eyeball("left_eye", np.array([0.1, 0.2, 0.3]), 0.05, 3, np.array([0.2, 0.3, 0.4]))
    points, faces = eyeball_mesh(eye, rings=16, segments=24)
    assert is_watertight(faces)
    assert _volume(points, faces) == pytest.approx(4 / 3 * np.pi * 0.05**3, rel=0.05)
    np.testing.assert_allclose(np.linalg.norm(points - eye.centre, axis=1), 0.05, atol=1e-12)
    assert np.argmax(points[:, 2]) == 0  # the front pole is vertex 0


def _analytic_fields(labels_by_height: bool = True) -> AvatarFields:
    """A sphere head of radius 1 with two eyeballs poking out of its front; hair above y = 0.5."""
    frame = ModelFrame(scale=6.0)
    eyes = [
        Eyeball("left_eye", np.array([0.35, 0.2, 0.85]), 0.2, 3, np.array([0.2, 0.3, 0.5])),
        Eyeball("right_eye", np.array([-0.35, 0.2, 0.85]), 0.2, 4, np.array([0.2, 0.3, 0.5])),
    ]

    def occupancy(p: np.ndarray) -> np.ndarray:
        d = 1.0 - np.linalg.norm(p, axis=1)
        for e in eyes:
            d = np.maximum(d, e.radius - np.linalg.norm(p - e.centre, axis=1))
        return (d * 40.0).astype(np.float32)

    def parts(p: np.ndarray) -> np.ndarray:
        return np.where(p[:, 1] > 0.5, AVATAR_PARTS.index("hair"), 0).astype(np.int32)

    return AvatarFields(
        occupancy=occupancy,
        color=lambda p: np.full((len(p), 3), 0.5, np.float32),
        normal=lambda p: p / np.linalg.norm(p, axis=1, keepdims=True),
        bases=lambda p: (np.tile([1.0, 0, 0, 0, 0], (len(p), 1)), np.zeros((len(p), 3, 50)), np.zeros((len(p), 36, 3))),
        surface=lambda p: (np.full((len(p), 3), 0.5, np.float32), p / np.linalg.norm(p, axis=1, keepdims=True)),
        frame=frame,
        flame_vertices=np.array([[-1.0, -1.0, -1.0], [1.0, 1.0, 1.0]]),
        joints=np.zeros((5, 3)),
        betas=np.zeros(100),
        parts=parts if labels_by_height else None,
        eyeballs=eyes,
    )


def test_compose_parts_splits_the_shell_cuts_the_eye_caps_and_adds_eyeballs():
    from pipeline.geometry.extract import Grid

    fields = _analytic_fields()
    surface = extract_surface(fields.occupancy, Grid((-1.3, -1.3, -1.3), 2.6, 64), start=16)
    parts = compose_parts(surface, fields)
    assert parts.part_names == ("skin", "left_eye", "right_eye", "hair")
    faces = parts.part_faces()
    points = parts.points.astype(np.float64)
    hair_centroids = points[parts.faces[faces["hair"]]].mean(axis=1)
    skin_centroids = points[parts.faces[faces["skin"]]].mean(axis=1)
    assert hair_centroids[:, 1].min() > 0.4 and skin_centroids[:, 1].max() < 0.6  # one clean border
    for eye in fields.eyeballs:
        f = parts.faces[faces[eye.part]]
        assert is_watertight(f - f.min())  # each eyeball is its own closed sphere
        skin_points = points[np.unique(parts.faces[faces["skin"]])]
        assert np.linalg.norm(skin_points - eye.centre, axis=1).min() > eye.radius  # no skin inside the eyeball
        d = skin_points - eye.centre
        assert not ((np.hypot(d[:, 0], d[:, 1]) < 0.15 * eye.radius) & (d[:, 2] > 0)).any()  # its front is open
    assert len(faces["left_eye"]) == len(faces["right_eye"])
    assert compose_parts(surface, _analytic_fields(labels_by_height=False)) is surface  # no part head: unchanged


def test_bust_cut_is_a_flat_closed_cap_with_a_planar_border():
    """The clipped extraction ends in a cap lying exactly on the cut plane (no jagged neck)."""
    fields = _analytic_fields()
    fields = dataclasses.replace(fields, joints=np.tile([0.0, 0.05, 0.0], (5, 1)), flame_vertices=np.eye(3) * 0.9)
    grid, clipped = bust_extraction(fields, 64)
    cut_y = float(np.asarray(fields.frame.to_model(fields.joints[0]))[1] - 0.095 * fields.frame.scale)
    surface = extract_surface(clipped, grid, start=16)
    points = surface.points.astype(np.float64)
    assert points[:, 1].min() == pytest.approx(cut_y, abs=0.25 * grid.spacing)
    normals = np.cross(
        points[surface.faces[:, 1]] - points[surface.faces[:, 0]],
        points[surface.faces[:, 2]] - points[surface.faces[:, 0]],
    )
    normals /= np.maximum(np.linalg.norm(normals, axis=1, keepdims=True), 1e-30)
    cap = np.abs(points[surface.faces][:, :, 1] - cut_y).max(axis=1) < 1e-3 * grid.spacing
    assert cap.sum() > 50 and np.all(normals[cap, 1] < -0.999)  # a flat cap facing down
    border = np.unique(surface.faces[cap])
    assert np.abs(points[border, 1] - cut_y).max() < 1e-3 * grid.spacing  # its border lies on the plane
    assert is_watertight(surface.faces)


def test_eyeball_points_are_rigid_on_their_eye_joint_and_painted(head):
    """In the anchored model's fields an eyeball's points follow only its eye joint and show an iris."""
    model = GANHead.from_preset("anchored", 1, head_model=head)
    torch.nn.init.normal_(model.bases_net.head.weight, std=0.05)  # non-zero E and P elsewhere
    k = model.preset
    fields = ganhead_fields(model, np.zeros(k.dim_shape), np.zeros(k.dim_detail), np.zeros(k.dim_color))
    assert [e.part for e in fields.eyeballs] == ["left_eye", "right_eye"]
    eye = fields.eyeballs[0]
    points, faces = eyeball_mesh(eye, rings=12, segments=16)
    level = LodLevel(
        "lod0", points.astype(np.float32), faces.astype(np.int32), np.full(len(faces), 1, np.int32),
        ("skin", "left_eye"), len(faces), np.arange(len(points)), np.arange(len(points)),
    )  # fmt: skip
    rigid = rigid_joints(level)
    assert (rigid == 3).all()
    _, bases = lod_bases(fields, points, 4096, rigid)
    np.testing.assert_array_equal(bases.weights, np.tile(np.eye(5)[3], (len(points), 1)))
    assert np.abs(bases.expression).max() == 0.0 and np.abs(bases.pose).max() == 0.0
    colour, normal = fields.surface(points.astype(np.float32))
    assert colour[0].max() < 0.1  # the pupil at the front pole
    assert colour[-1].min() > 0.5  # white of the eye at the back
    np.testing.assert_allclose(normal, (points - eye.centre) / eye.radius, atol=1e-5)


def test_part_field_learns_a_tiny_scans_parts(head, tmp_path):
    """The part head, trained on one synthetic scan's labelled points, splits that scan's surface."""
    from pipeline.data.synth.params import sample_scan_params
    from pipeline.data.synth.scan import build_scan
    from pipeline.model.flame import canonical_pose

    params = sample_scan_params(head, 3, 0, 0, families=("bob",))
    params = dataclasses.replace(
        params, betas=np.zeros(100), expression=np.zeros(50), pose=canonical_pose(1, torch.float64)[0].numpy()
    )
    scan = build_scan(head, params, resolution=40)
    labels = scan.part_labels.astype(np.int64)
    assert {0, 3, 4} <= set(labels.tolist())  # skin, hair, clothing
    model = GANHead.from_preset("anchored", 1, head_model=head)
    x = torch.from_numpy(np.asarray(model.frame.to_model(scan.vertices.astype(np.float64)), np.float32))[None]
    target = torch.from_numpy(labels)[None]
    rng = np.random.default_rng(0)
    train = rng.random(len(labels)) < 0.7
    params_ = [*model.part_net.parameters(), *model.occupancy_net.parameters(), *model.generator.parameters()]
    opt = torch.optim.Adam(params_, lr=3e-3)
    volume_code = torch.zeros(1, model.preset.dim_shape)
    tr = torch.from_numpy(train)
    for _ in range(150):
        feature = model.occupancy(x[:, tr], model.feature_volume(volume_code)).feature
        loss = torch.nn.functional.cross_entropy(model.part_logits(feature)[0], target[0, tr])
        opt.zero_grad()
        loss.backward()
        opt.step()
    with torch.no_grad():
        feature = model.occupancy(x[:, ~tr], model.feature_volume(volume_code)).feature
        predicted = model.part_logits(feature)[0].argmax(dim=-1).numpy()
    held_out = labels[~train]
    assert (predicted == held_out).mean() > 0.9
    for part in (0, 3, 4):
        assert (predicted[held_out == part] == part).mean() > 0.8, AVATAR_PARTS[part]


def test_lid_border_is_laid_onto_the_eyeball_and_the_face_stays():
    """A sheet 3 mm in front of an eyeball with an opening cut in it: its border moves onto the sphere."""
    from pipeline.build.parts import LID_CLEARANCE, close_lids

    scale = 6.0  # model units per metre
    radius = 0.012 * scale
    eye = Eyeball("left_eye", np.zeros(3), radius, 3, np.array([0.2, 0.3, 0.5]))
    n = 41
    xs = np.linspace(-3 * radius, 3 * radius, n)
    gx, gy = np.meshgrid(xs, xs)
    sheet = np.stack([gx.ravel(), gy.ravel(), np.full(gx.size, radius + 0.003 * scale)], axis=1)
    quads = [
        (i * n + j, i * n + j + 1, (i + 1) * n + j + 1, (i + 1) * n + j) for i in range(n - 1) for j in range(n - 1)
    ]
    faces = np.array([f for a, b, c, d in quads for f in ((a, b, c), (a, c, d))])
    centroid = sheet[faces].mean(axis=1)
    faces = faces[(centroid[:, 0] / (0.7 * radius)) ** 2 + (centroid[:, 1] / (0.35 * radius)) ** 2 > 1.0]
    moved = close_lids(sheet, faces, eye, scale)
    dist = np.linalg.norm(moved, axis=1)
    edges = np.sort(np.concatenate([faces[:, [0, 1]], faces[:, [1, 2]], faces[:, [2, 0]]]), axis=1)
    uniq, count = np.unique(edges, axis=0, return_counts=True)
    border = np.unique(uniq[count == 1])
    hole = border[np.abs(sheet[border, :2]).max(axis=1) < radius]  # the opening, not the sheet's outer edge
    assert len(hole) > 10
    np.testing.assert_allclose(dist[hole], radius * LID_CLEARANCE, rtol=1e-9)
    far = np.linalg.norm(sheet[:, :2], axis=1) > 2.5 * radius
    np.testing.assert_array_equal(moved[far], sheet[far])  # the rest of the face does not move
    assert not np.shares_memory(moved, sheet)


def test_an_eyeball_ahead_of_a_deep_set_face_moves_back_behind_the_lids():
    """J(β) may put the eye ahead of the face: seated, its front lies just behind the lids, not out of them."""
    from pipeline.build.parts import EYE_BEHIND_LID_M, EYE_MAX_BACK, seat_eyeball

    scale = 6.0
    radius = 0.0155 * scale
    eye = Eyeball("left_eye", np.zeros(3), radius, 3, np.array([0.2, 0.3, 0.5]))
    xs = np.linspace(-2 * radius, 2 * radius, 21)
    gx, gy = np.meshgrid(xs, xs)

    def sheet(z_m: float) -> np.ndarray:
        return np.stack([gx.ravel(), gy.ravel(), np.full(gx.size, z_m * scale)], axis=1)

    for lid_m in (0.008, 0.020):  # a face 8 mm in front of the eye centre (deep-set) and 20 mm (proud)
        seated = seat_eyeball(eye, sheet(lid_m), scale)
        front = seated.centre[2] + radius
        assert front == pytest.approx((lid_m - EYE_BEHIND_LID_M) * scale)
        np.testing.assert_array_equal(seated.centre[:2], eye.centre[:2])  # along the gaze axis only
    far_back = seat_eyeball(eye, sheet(-0.010), scale)  # at most EYE_MAX_BACK radii back
    assert far_back.centre[2] == pytest.approx(-EYE_MAX_BACK * radius)


def test_skin_inside_an_eyeball_is_laid_onto_it_not_cut():
    """Lids dipping into the eyeball drape over it: their vertices move onto the sphere; the rest stays."""
    from pipeline.build.parts import LID_CLEARANCE, lids_onto_eyeball

    radius = 0.09
    eye = Eyeball("left_eye", np.array([0.1, 0.2, 0.3]), radius, 3, np.array([0.2, 0.3, 0.5]))
    rng = np.random.default_rng(0)
    points = eye.centre + rng.normal(size=(400, 3)) * radius
    used = np.arange(0, 400, 2)  # every other vertex is on the skin
    moved = lids_onto_eyeball(points, used, eye)
    dist, before = np.linalg.norm(moved - eye.centre, axis=1), np.linalg.norm(points - eye.centre, axis=1)
    inside_used = used[before[used] < radius * LID_CLEARANCE]
    assert len(inside_used) > 20
    np.testing.assert_allclose(dist[inside_used], radius * LID_CLEARANCE, rtol=1e-9)
    direction = (moved[inside_used] - eye.centre) / dist[inside_used, None]
    np.testing.assert_allclose(direction, (points[inside_used] - eye.centre) / before[inside_used, None], atol=1e-9)
    rest = np.setdiff1d(np.arange(400), inside_used)
    np.testing.assert_array_equal(moved[rest], points[rest])  # outside the sphere, or not skin
