"""The CPU renderer: coverage, visibility, colour, textures, back faces, framing, sheets, PNGs."""

from __future__ import annotations

import math
import os
from dataclasses import replace

import numpy as np
import pytest
from PIL import Image

from pipeline.benchmarks.render import bench_render, make_icosphere
from pipeline.render import (
    STUDIO_LIGHTING,
    Camera,
    Lighting,
    contact_sheet,
    frame_head,
    linear_to_srgb,
    rasterize,
    render_mesh,
    save_png,
    srgb_to_linear,
)

# A camera at z = 1 looking down -Z with tan(fov/2) = 0.5: on a 64 x 48 image the focal length is
# 48 px, so the world point (X, Y, 0) lands on pixel (32 + 48 X, 24 - 48 Y).
W, H = 64, 48
CAM = Camera(eye=(0.0, 0.0, 1.0), target=(0.0, 0.0, 0.0), fov_y_deg=math.degrees(2 * math.atan(0.5)))
UNLIT = Lighting(lights=(), sky=(1.0, 1.0, 1.0), ground=(1.0, 1.0, 1.0), specular=0.0)
BG = (0.5, 0.5, 0.5)


def _px_to_world(x: float, y: float, z: float = 0.0) -> tuple[float, float]:
    """World (X, Y) at depth plane ``z`` that projects to pixel (x, y) through CAM."""
    return (x - 32.0) / 48.0 * (1.0 - z), (24.0 - y) / 48.0 * (1.0 - z)


def _quad(x0: float, y0: float, x1: float, y1: float, z: float = 0.0) -> tuple[np.ndarray, np.ndarray]:
    """A counter-clockwise (camera-facing) quad covering pixel rectangle [x0, x1) x [y0, y1)."""
    (ax, ay), (bx, by) = _px_to_world(x0, y1, z), _px_to_world(x1, y0, z)  # bottom-left, top-right
    points = np.array([[ax, ay, z], [bx, ay, z], [bx, by, z], [ax, by, z]], dtype=np.float64)
    faces = np.array([[0, 1, 2], [0, 2, 3]], dtype=np.int32)
    return points, faces


QUAD_UVS = np.array([[0.0, 0.0], [1.0, 0.0], [1.0, 1.0], [0.0, 1.0]])


def _bg_value() -> int:
    return int(np.round(linear_to_srgb(srgb_to_linear(np.array(BG)))[0] * 255))


@pytest.mark.parametrize("rect", [(16, 12, 48, 36), (32, 12, 48, 24), (3, 30, 10, 47)])
def test_quad_facing_camera_fills_its_pixel_rectangle(rect: tuple[int, int, int, int]) -> None:
    x0, y0, x1, y1 = rect
    points, faces = _quad(x0, y0, x1, y1)
    expected = np.zeros((H, W), dtype=bool)
    expected[y0:y1, x0:x1] = True

    raster = rasterize(points, faces, CAM, (W, H))
    assert raster.face_ids.shape == (H, W)
    np.testing.assert_array_equal(raster.face_ids >= 0, expected)
    np.testing.assert_allclose(raster.depth[expected], 1.0, atol=1e-9)

    image = render_mesh(points, faces, camera=CAM, size=(W, H), ssaa=1, background=BG)
    assert image.shape == (H, W, 3) and image.dtype == np.uint8
    np.testing.assert_array_equal(np.any(image != _bg_value(), axis=2), expected)


def test_tessellated_plane_covers_every_pixel_without_cracks() -> None:
    # A grid of quads that overshoots the image, with every vertex on a sample centre (half-
    # integer pixel coordinates), so edges, diagonals included, run exactly through samples:
    # the case where inconsistent edge tests leave cracks. Vertices are split per quad (as along
    # UV seams), diagonals alternate and corners are rotated.
    xs = np.arange(-2.5, W + 3.0, 3.0)
    ys = np.arange(-2.5, H + 3.0, 3.0)
    points, faces = [], []
    for j in range(len(ys) - 1):
        for i in range(len(xs) - 1):
            corners = [_px_to_world(xs[i], ys[j + 1]), _px_to_world(xs[i + 1], ys[j + 1])]
            corners += [_px_to_world(xs[i + 1], ys[j]), _px_to_world(xs[i], ys[j])]
            base = len(points)
            points += [(x, y, 0.0) for x, y in corners]
            tris = [[0, 1, 2], [0, 2, 3]] if (i + j) % 2 else [[1, 2, 3], [1, 3, 0]]
            faces += [[base + a for a in np.roll(t, i % 3)] for t in tris]
    raster = rasterize(np.array(points), np.array(faces), CAM, (W, H))
    assert np.all(raster.face_ids >= 0)


def test_zbuffer_keeps_the_nearer_triangle_in_either_order() -> None:
    near_p, _ = _quad(10, 10, 40, 40, z=0.2)
    far_p, _ = _quad(20, 5, 60, 45, z=-0.3)
    points = np.concatenate([near_p[:3], far_p[:3]])
    red, blue = [1.0, 0.0, 0.0], [0.0, 0.0, 1.0]
    colors = np.array([red] * 3 + [blue] * 3)
    for faces in (np.array([[0, 1, 2], [3, 4, 5]]), np.array([[3, 4, 5], [0, 1, 2]])):
        raster = rasterize(points, faces, CAM, (W, H))
        overlap = (raster.face_ids >= 0) & (raster.depth < 0.9)
        assert overlap.sum() > 50
        near_face = int(np.flatnonzero(faces[:, 0] == 0)[0])
        # Pixel (38, 35) is inside both triangles: the near one (depth 0.8) must win.
        assert raster.face_ids[35, 38] == near_face
        assert raster.depth[35, 38] == pytest.approx(0.8)
        image = render_mesh(points, faces, vertex_colors=colors, camera=CAM, size=(W, H), ssaa=1, lighting=UNLIT)
        np.testing.assert_array_equal(image[35, 38], [255, 0, 0])
        np.testing.assert_array_equal(image[40, 55], [0, 0, 255])  # only the far one there


def test_constant_vertex_colour_over_covered_pixels_background_elsewhere() -> None:
    points, faces = _quad(16, 12, 48, 36)
    color = np.array([0.2, 0.6, 0.3])
    colors = np.tile(color, (4, 1))
    covered = np.zeros((H, W), dtype=bool)
    covered[12:36, 16:48] = True

    unlit = render_mesh(
        points, faces, vertex_colors=colors, camera=CAM, size=(W, H), ssaa=2, background=BG, lighting=UNLIT
    )
    np.testing.assert_allclose(unlit[covered], np.tile(np.round(color * 255), (covered.sum(), 1)), atol=1)
    assert np.all(unlit[~covered] == _bg_value())

    lit = render_mesh(points, faces, vertex_colors=colors, camera=CAM, size=(W, H), ssaa=2, background=BG)
    px = lit[covered].astype(int)
    assert np.all(px[:, 1] > px[:, 0] + 40) and np.all(px[:, 1] > px[:, 2] + 40)  # still green
    assert np.all(lit[~covered] == _bg_value())
    # Without the (view-dependent) specular, directional lights shade a flat quad evenly.
    matte = replace(STUDIO_LIGHTING, specular=0.0)
    flat = render_mesh(points, faces, vertex_colors=colors, camera=CAM, size=(W, H), ssaa=2, lighting=matte)
    assert np.ptp(flat[covered].astype(int), axis=0).max() <= 1


def test_ssaa_blends_edge_pixels_in_linear_light() -> None:
    points, faces = _quad(10.5, 0, 30, 48)  # left edge through the middle of pixel column 10
    white = np.ones((4, 3))
    image = render_mesh(
        points, faces, vertex_colors=white, camera=CAM, size=(W, H), ssaa=4, background=(0, 0, 0), lighting=UNLIT
    )
    expected = np.round(linear_to_srgb(np.array(0.5)) * 255)
    np.testing.assert_allclose(image[5:40, 10, 0], expected, atol=1)
    assert np.all(image[5:40, 9] == 0) and np.all(image[5:40, 11] == 255)


CHECKER = np.array(
    [[[255, 0, 0], [0, 255, 0]], [[0, 0, 255], [255, 255, 255]]], dtype=np.uint8
)  # row 0 (top): red, green; row 1: blue, white


@pytest.mark.parametrize("per_corner", [False, True])
def test_texture_reproduces_checker_quadrants(per_corner: bool) -> None:
    points, faces = _quad(16, 8, 48, 40)  # 32 x 32 pixels
    if per_corner:  # faceVarying UVs: one entry per corner, indexed by uv_faces
        uvs, uv_faces = QUAD_UVS[faces.reshape(-1)][::-1], np.arange(6)[::-1].reshape(2, 3)
    else:
        uvs, uv_faces = QUAD_UVS, None
    image = render_mesh(
        points, faces, uvs=uvs, uv_faces=uv_faces, texture=CHECKER, camera=CAM, size=(W, H), ssaa=1,
        lighting=UNLIT,
    )  # fmt: skip
    # Texel centres (u, v = 0.25 or 0.75) fall between the 2 x 2 pixels checked here, half a
    # pixel (1/64 of the quad) away: bilinear filtering mixes in at most 1/32 per axis.
    linear = srgb_to_linear(image / 255.0)
    for rows, cols, texel in [(15, 23, (0, 0)), (15, 39, (0, 1)), (31, 23, (1, 0)), (31, 39, (1, 1))]:
        got = linear[rows : rows + 2, cols : cols + 2].reshape(-1, 3)
        want = srgb_to_linear(CHECKER[texel] / 255.0)
        np.testing.assert_allclose(got, np.tile(want, (4, 1)), atol=2 / 32 + 0.005)
    # And the quadrants' boundary sits at the middle of the quad: pixel 31 is left, 32 right.
    assert image[20, 31, 0] > image[20, 31, 1] and image[20, 32, 1] > image[20, 32, 0]


def test_texture_interpolation_is_perspective_correct() -> None:
    # A quad turned 60 degrees about Y: its world centre line x = 0 projects to column 32, but
    # affine (screen-space) interpolation would put the u = 0.5 boundary elsewhere.
    c, s = math.cos(math.radians(60)), math.sin(math.radians(60))
    half = 0.3
    points = np.array([[-half * c, -half, half * s], [half * c, -half, -half * s],
                       [half * c, half, -half * s], [-half * c, half, half * s]])  # fmt: skip
    faces = np.array([[0, 1, 2], [0, 2, 3]])
    left_right = np.kron(np.array([[[255, 0, 0], [0, 0, 255]]], dtype=np.uint8), np.ones((64, 64, 1), np.uint8))
    image = render_mesh(
        points, faces, uvs=QUAD_UVS, texture=left_right, camera=CAM, size=(W, H), ssaa=1, lighting=UNLIT
    )
    row = image[24]
    assert row[30, 0] > 200 and row[30, 2] < 50  # red just left of the projected centre
    assert row[34, 2] > 200 and row[34, 0] < 50  # blue just right of it


def test_back_faces_are_culled_or_shaded_consistently() -> None:
    points, faces = _quad(16, 12, 48, 36)
    flipped = faces[:, ::-1].copy()  # clockwise on screen: seen from behind
    kwargs = dict(camera=CAM, size=(W, H), ssaa=1, background=BG)
    front_cull = render_mesh(points, faces, backfaces="cull", **kwargs)
    front_shade = render_mesh(points, faces, backfaces="shade", **kwargs)
    back_cull = render_mesh(points, flipped, backfaces="cull", **kwargs)
    back_shade = render_mesh(points, flipped, backfaces="shade", **kwargs)
    assert np.all(back_cull == _bg_value())
    assert np.any(front_cull != _bg_value())
    np.testing.assert_array_equal(front_cull, front_shade)
    np.testing.assert_array_equal(back_shade, front_shade)  # lit as if it faced the viewer

    raster = rasterize(points, flipped, CAM, (W, H), cull_backfaces=False)
    covered = raster.face_ids >= 0
    assert covered.sum() == 32 * 24 and not raster.front[covered].any()
    assert np.all(rasterize(points, flipped, CAM, (W, H)).face_ids == -1)


def test_closed_mesh_renders_the_same_with_or_without_culling() -> None:
    points, faces = make_icosphere(6, radius=0.2)
    cam = frame_head(points, yaw_deg=20.0)
    culled = render_mesh(points, faces, camera=cam, size=(48, 48), backfaces="cull")
    shaded = render_mesh(points, faces, camera=cam, size=(48, 48), backfaces="shade")
    np.testing.assert_array_equal(culled, shaded)


@pytest.mark.parametrize("yaw, pitch", [(0.0, 0.0), (35.0, 10.0), (-90.0, 25.0), (180.0, -15.0)])
def test_frame_head_centres_a_sphere_and_fills_the_image(yaw: float, pitch: float) -> None:
    points, _ = make_icosphere(8, radius=0.11)
    points = points + np.array([0.3, 1.6, -0.2])
    cam = frame_head(points, yaw_deg=yaw, pitch_deg=pitch, fill=0.8)
    size = (200, 200)
    xy, depth = cam.project(points, size)
    assert np.all(depth > cam.near)
    assert np.all((xy >= 0) & (xy <= 200))
    centre = 0.5 * (xy.min(axis=0) + xy.max(axis=0))
    np.testing.assert_allclose(centre, [100.0, 100.0], atol=2.0)
    extent = (xy.max(axis=0) - xy.min(axis=0)).max() / 200.0
    assert 0.77 <= extent <= 0.81
    # The view direction is the one asked for.
    expected = np.array(
        [math.sin(math.radians(yaw)) * math.cos(math.radians(pitch)), math.sin(math.radians(pitch)),
         math.cos(math.radians(yaw)) * math.cos(math.radians(pitch))]
    )  # fmt: skip
    direction = np.subtract(cam.eye, cam.target)
    np.testing.assert_allclose(direction / np.linalg.norm(direction), expected, atol=1e-9)


def test_frame_head_front_view_looks_at_the_face() -> None:
    # A cone pointing +Z (the "nose"): from the front its tip projects to the middle, and an
    # object at +X (the subject's left) appears on the image's right for a front view.
    points = np.array([[0.0, 0.0, 0.1], [0.05, 0.0, 0.0], [-0.05, 0.0, 0.0], [0.0, 0.05, 0.0], [0.0, -0.05, 0.0]])
    cam = frame_head(points, yaw_deg=0.0, pitch_deg=0.0)
    xy, _ = cam.project(points, (100, 100))
    assert xy[1, 0] > 60 > 40 > xy[2, 0]  # +X right, -X left
    assert xy[3, 1] < 40 and xy[4, 1] > 60  # +Y up
    assert cam.eye[2] > cam.target[2]


def test_render_is_deterministic_and_sphere_is_centred() -> None:
    points, faces = make_icosphere(5, radius=0.1)
    colors = 0.5 + 0.5 * points / 0.1
    a = render_mesh(points, faces, vertex_colors=colors, size=(40, 30))
    b = render_mesh(points, faces, vertex_colors=colors, size=(40, 30))
    assert a.shape == (30, 40, 3)
    np.testing.assert_array_equal(a, b)
    fg = rasterize(points, faces, frame_head(points, aspect=40 / 30), (40, 30)).face_ids >= 0
    rows, cols = np.nonzero(fg)
    assert abs(rows.mean() - 14.5) < 1.5 and abs(cols.mean() - 19.5) < 1.5


def test_bad_input_is_rejected_up_front() -> None:
    points, faces = _quad(16, 12, 48, 36)
    with pytest.raises(ValueError, match="faces"):
        render_mesh(points, faces + 10, camera=CAM, size=(W, H))
    with pytest.raises(ValueError, match="NaN"):
        render_mesh(np.where(points == points[0], np.nan, points), faces, camera=CAM, size=(W, H))
    with pytest.raises(ValueError, match="mutually exclusive"):
        render_mesh(points, faces, vertex_colors=np.ones((4, 3)), texture=CHECKER, uvs=QUAD_UVS, camera=CAM)
    with pytest.raises(ValueError, match="uvs"):
        render_mesh(points, faces, texture=CHECKER, camera=CAM)
    with pytest.raises(ValueError, match="ssaa"):
        render_mesh(points, faces, camera=CAM, ssaa=0)


@pytest.mark.parametrize("n, columns, title", [(5, 3, None), (1, 4, "batch"), (8, 4, "eight")])
def test_contact_sheet_size_and_layout(n: int, columns: int, title: str | None) -> None:
    tiles = [np.full((30, 40, 3), 20 * i + 40, dtype=np.uint8) for i in range(n)]
    sheet = contact_sheet(tiles, [f"avatar_{i:03d}" for i in range(n)], columns, title=title,
                          padding=4, label_height=14, title_height=20)  # fmt: skip
    cols = min(columns, n)
    rows = math.ceil(n / cols)
    expected_h = (20 if title else 0) + rows * (30 + 14) + (rows + 1) * 4
    expected_w = cols * 40 + (cols + 1) * 4
    assert sheet.shape == (expected_h, expected_w, 3) and sheet.dtype == np.uint8
    top = 20 if title else 0
    for i in range(n):  # every tile sits in its cell
        r, c = divmod(i, cols)
        y, x = top + 4 + r * (30 + 14 + 4), 4 + c * (40 + 4)
        assert np.all(sheet[y : y + 30, x : x + 40] == 20 * i + 40)
    unlabeled = contact_sheet(tiles, None, columns, title=title, padding=4, label_height=14, title_height=20)
    label_strip = (slice(top + 4 + 30, top + 4 + 30 + 14), slice(4, 44))
    assert np.any(sheet[label_strip] != unlabeled[label_strip])  # text was drawn under tile 0


def test_contact_sheet_rejects_bad_input() -> None:
    with pytest.raises(ValueError):
        contact_sheet([], None, 2)
    with pytest.raises(ValueError, match="labels"):
        contact_sheet([np.zeros((4, 4, 3), np.uint8)], ["a", "b"], 2)
    with pytest.raises(ValueError, match="uint8"):
        contact_sheet([np.zeros((4, 4, 3), np.float32)], None, 2)


@pytest.mark.parametrize("channels", [None, 3, 4])
def test_save_png_round_trips_atomically(tmp_path, channels: int | None) -> None:
    rng = np.random.default_rng(3)
    shape = (17, 23) if channels is None else (17, 23, channels)
    image = rng.integers(0, 256, shape, dtype=np.uint8)
    path = tmp_path / "thumb.png"
    path.write_bytes(b"old")  # replaced as a whole
    assert save_png(path, image) == path
    np.testing.assert_array_equal(np.asarray(Image.open(path)), image)
    assert os.listdir(tmp_path) == ["thumb.png"]  # no temporary left behind
    with pytest.raises(ValueError):
        save_png(tmp_path / "bad.png", image.astype(np.float32))
    assert os.listdir(tmp_path) == ["thumb.png"]
    first = path.read_bytes()
    save_png(path, image)
    assert path.read_bytes() == first  # same pixels, same bytes


def test_bench_render_reports_times() -> None:
    result = bench_render(repeats=1, frequency=3, sizes=(16, 24))
    assert result["faces"] == 180
    assert result["render_16_s"] > 0 and result["render_24_s"] > 0


def test_save_png_writes_a_sibling_temporary_then_renames(tmp_path, monkeypatch) -> None:
    import pipeline.render.sheet as sheet

    path = tmp_path / "sheet.png"
    path.write_bytes(b"old")
    calls = []
    real_replace = os.replace

    def spy(src, dst):
        calls.append((src, dst))
        assert path.read_bytes() == b"old"  # nothing written to the destination before the rename
        real_replace(src, dst)

    monkeypatch.setattr(sheet.os, "replace", spy)
    save_png(path, np.zeros((4, 5, 3), np.uint8))
    assert len(calls) == 1 and os.path.dirname(calls[0][0]) == str(tmp_path) and calls[0][1] == path

    def broken_save(self, *args, **kwargs):
        raise OSError("disk full")

    monkeypatch.setattr(sheet.Image.Image, "save", broken_save)
    with pytest.raises(OSError, match="disk full"):
        save_png(path, np.ones((4, 5, 3), np.uint8))
    assert os.listdir(tmp_path) == ["sheet.png"]  # the old file stays, no temporary is left
    np.testing.assert_array_equal(np.asarray(Image.open(path)), np.zeros((4, 5, 3), np.uint8))


def test_contact_sheet_spells_out_characters_the_builtin_font_lacks() -> None:
    tiles = [np.zeros((20, 90, 3), np.uint8)]
    greek = contact_sheet(tiles, ["β#12 ψ"], 1, title="Θ — é")
    ascii_ = contact_sheet(tiles, ["beta#12 psi"], 1, title="Theta - e")
    np.testing.assert_array_equal(greek, ascii_)  # no .notdef boxes drawn
