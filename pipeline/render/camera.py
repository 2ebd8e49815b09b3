"""A pinhole camera and automatic head framing for the CPU renderer.

Frames: points are given in the **world frame**, which for assets is the asset frame (metres, Y up,
the face looking towards +Z, the subject's left towards +X). The **camera frame** is OpenGL's: the
camera sits at the origin looking down -Z with +X to the right of the image and +Y up. **Pixel
coordinates** have their origin at the top-left corner of the image, x to the right, y down, and
pixel ``(i, j)`` (column, row) covers ``[i, i + 1) x [j, j + 1)``, so its centre is at
``(i + 0.5, j + 0.5)``.
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np

Vec3 = tuple[float, float, float]


def _vec3(value: object, name: str) -> Vec3:
    arr = np.asarray(value, dtype=np.float64)
    if arr.shape != (3,) or not np.all(np.isfinite(arr)):
        raise ValueError(f"Camera.{name}: expected 3 finite numbers, got {value!r}")
    return (float(arr[0]), float(arr[1]), float(arr[2]))


@dataclass(frozen=True)
class Camera:
    """A perspective look-at camera.

    Attributes:
        eye: (3,) camera position, world frame (metres for assets).
        target: (3,) the point the camera looks at, world frame.
        up: (3,) approximate up direction, world frame; must not be parallel to ``target - eye``.
        fov_y_deg: vertical field of view in degrees, in (0, 180).
        near: distance in front of the eye below which geometry is not drawn (triangles with a
            vertex nearer than this are dropped whole, not clipped).
    """

    eye: Vec3 = (0.0, 0.0, 1.0)
    target: Vec3 = (0.0, 0.0, 0.0)
    up: Vec3 = (0.0, 1.0, 0.0)
    fov_y_deg: float = 30.0
    near: float = 1e-3

    def __post_init__(self) -> None:
        for name in ("eye", "target", "up"):
            object.__setattr__(self, name, _vec3(getattr(self, name), name))
        if not 0.0 < float(self.fov_y_deg) < 180.0:
            raise ValueError(f"Camera.fov_y_deg: expected a value in (0, 180), got {self.fov_y_deg}")
        if not float(self.near) > 0.0:
            raise ValueError(f"Camera.near: expected a positive distance, got {self.near}")
        forward = np.subtract(self.target, self.eye)
        if np.linalg.norm(forward) < 1e-12:
            raise ValueError("Camera: eye and target coincide")
        if np.linalg.norm(np.cross(forward, self.up)) < 1e-9 * np.linalg.norm(forward):
            raise ValueError("Camera.up: parallel to the viewing direction")

    def rotation(self) -> np.ndarray:
        """World-to-camera rotation.

        Returns:
            (3, 3) float64 matrix ``R`` whose rows are the camera's right, up and backward axes in
            the world frame, so ``p_cam = R @ (p_world - eye)``.
        """
        forward = np.subtract(self.target, self.eye)
        forward /= np.linalg.norm(forward)
        right = np.cross(forward, self.up)
        right /= np.linalg.norm(right)
        true_up = np.cross(right, forward)
        return np.stack([right, true_up, -forward])

    def view_matrix(self) -> np.ndarray:
        """World-to-camera transform.

        Returns:
            (4, 4) float64 matrix in the column-vector convention (``p_cam = M @ p_world``).
        """
        rot = self.rotation()
        mat = np.eye(4)
        mat[:3, :3] = rot
        mat[:3, 3] = -rot @ np.asarray(self.eye)
        return mat

    def focal(self, size: tuple[int, int]) -> float:
        """Focal length in pixels.

        Args:
            size: image ``(width, height)`` in pixels (square pixels; the fov is vertical).

        Returns:
            The focal length, pixels.
        """
        return 0.5 * size[1] / math.tan(math.radians(self.fov_y_deg) * 0.5)

    def project(self, points: np.ndarray, size: tuple[int, int]) -> tuple[np.ndarray, np.ndarray]:
        """Project world points to pixel coordinates.

        Args:
            points: (N, 3) float array, world frame.
            size: image ``(width, height)`` in pixels.

        Returns:
            ``(xy, depth)``: (N, 2) float64 pixel coordinates (origin top-left, y down) and (N,)
            float64 distance along the viewing axis (positive in front of the camera). Points at
            or behind the eye get non-finite or meaningless ``xy``; check ``depth > near``.
        """
        pts = np.asarray(points, dtype=np.float64).reshape(-1, 3)
        cam = (pts - np.asarray(self.eye)) @ self.rotation().T
        depth = -cam[:, 2]
        f = self.focal(size)
        with np.errstate(divide="ignore", invalid="ignore"):
            inv = 1.0 / depth
        xy = np.empty((len(pts), 2))
        xy[:, 0] = 0.5 * size[0] + f * cam[:, 0] * inv
        xy[:, 1] = 0.5 * size[1] - f * cam[:, 1] * inv
        return xy, depth


def view_direction(yaw_deg: float, pitch_deg: float) -> np.ndarray:
    """Unit vector from the subject towards the camera, asset frame.

    Args:
        yaw_deg: rotation about +Y; 0 looks at the face from the front (+Z), positive moves the
            camera towards +X (the subject's left).
        pitch_deg: elevation; positive puts the camera above the subject, looking down.

    Returns:
        (3,) float64 unit vector.
    """
    yaw, pitch = math.radians(yaw_deg), math.radians(pitch_deg)
    return np.array([math.sin(yaw) * math.cos(pitch), math.sin(pitch), math.cos(yaw) * math.cos(pitch)])


def frame_head(
    points: np.ndarray,
    yaw_deg: float = 30.0,
    pitch_deg: float = 8.0,
    *,
    fov_y_deg: float = 25.0,
    fill: float = 0.86,
    aspect: float = 1.0,
) -> Camera:
    """A camera that looks at a mesh from a yaw/pitch direction and makes it fill the image.

    The viewing direction is fixed by ``yaw_deg``/``pitch_deg``; the target and distance are solved
    so that the projection of ``points`` is centred and its larger extent covers ``fill`` of the
    image (in normalised device coordinates, so ``fill=1`` touches the borders).

    Args:
        points: (N, 3) float array, asset frame (metres, Y up, face towards +Z). Any scale works;
            only the orientation matters for what yaw/pitch mean.
        yaw_deg: rotation about +Y; 0 = front view, about 30-40 = three-quarter view, positive
            shows the subject's left cheek (+X).
        pitch_deg: elevation of the camera; positive looks down on the head.
        fov_y_deg: vertical field of view of the returned camera, degrees.
        fill: fraction of the image the mesh's larger extent should cover, in (0, 1].
        aspect: image width / height the camera will be used with.

    Returns:
        The camera (up = +Y).

    Raises:
        ValueError: empty or non-finite points, or parameters out of range.
    """
    pts = np.asarray(points, dtype=np.float64).reshape(-1, 3)
    if len(pts) == 0 or not np.all(np.isfinite(pts)):
        raise ValueError("frame_head: points must be a non-empty (N, 3) array of finite values")
    if not 0.0 < fill <= 1.0:
        raise ValueError(f"frame_head: fill must be in (0, 1], got {fill}")
    if not aspect > 0.0:
        raise ValueError(f"frame_head: aspect must be positive, got {aspect}")
    if abs(pitch_deg) >= 89.0:
        raise ValueError(f"frame_head: |pitch_deg| must be below 89, got {pitch_deg}")
    direction = view_direction(yaw_deg, pitch_deg)
    target = 0.5 * (pts.min(axis=0) + pts.max(axis=0))
    radius = float(np.linalg.norm(pts - target, axis=1).max())
    radius = max(radius, 1e-9)
    tan_y = math.tan(math.radians(fov_y_deg) * 0.5)
    tan_x = tan_y * aspect
    # Start from the distance at which the bounding sphere fits, then refine on the real points.
    dist = radius / math.sin(math.atan(min(tan_x, tan_y))) + radius * 1e-3
    min_dist = 1.05 * radius
    size = (aspect * 2.0, 2.0)  # any size with the right aspect; pixel units cancel out below
    for _ in range(6):
        cam = Camera(eye=tuple(target + direction * dist), target=tuple(target), fov_y_deg=fov_y_deg)
        xy, depth = cam.project(pts, size)
        if np.any(depth <= 0.0):
            dist *= 1.5
            continue
        ndc_x = xy[:, 0] / size[0] * 2.0 - 1.0
        ndc_y = 1.0 - xy[:, 1] / size[1] * 2.0
        cx, cy = 0.5 * (ndc_x.max() + ndc_x.min()), 0.5 * (ndc_y.max() + ndc_y.min())
        extent = max(0.5 * (ndc_x.max() - ndc_x.min()), 0.5 * (ndc_y.max() - ndc_y.min()))
        rot = cam.rotation()
        target = target + rot[0] * cx * dist * tan_x + rot[1] * cy * dist * tan_y
        dist = max(dist * extent / fill, min_dist)
    near = max(1e-6, min(0.01 * radius, 0.5 * (dist - radius)))
    return Camera(eye=tuple(target + direction * dist), target=tuple(target), fov_y_deg=fov_y_deg, near=near)
