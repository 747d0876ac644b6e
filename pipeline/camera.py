"""Pinhole cameras in the OpenCV convention (x right, y down, z forward), numpy.

Pixel convention: pixel (col u, row v) has its centre at continuous coordinates (u, v); the
image spans [-0.5, W - 0.5) x [-0.5, H - 0.5). A centred camera therefore has
``cx = (W - 1) / 2``, ``cy = (H - 1) / 2``. See docs/conventions.md.
"""
from __future__ import annotations

import dataclasses
import functools
import math

import numpy as np

# HSR head RGB-D sensor (Xtion-class): 640 x 480, horizontal field of view 1.047 rad.
HSR_IMAGE_SIZE = (640, 480)
HSR_HFOV_RAD = 1.047


@dataclasses.dataclass(frozen=True)
class Intrinsics:
    """Pinhole intrinsics: focal lengths and principal point in pixels, image size (W, H)."""

    fx: float
    fy: float
    cx: float
    cy: float
    width: int
    height: int

    @staticmethod
    def from_hfov(width: int, height: int, hfov_rad: float) -> "Intrinsics":
        """Square pixels, centred principal point, given horizontal field of view."""
        f = (width / 2.0) / math.tan(hfov_rad / 2.0)
        return Intrinsics(f, f, (width - 1) / 2.0, (height - 1) / 2.0, width, height)

    @property
    def K(self) -> np.ndarray:
        """(3, 3) calibration matrix."""
        return np.array([[self.fx, 0.0, self.cx], [0.0, self.fy, self.cy], [0.0, 0.0, 1.0]])

    @property
    def hfov_rad(self) -> float:
        return 2.0 * math.atan(self.width / 2.0 / self.fx)

    @property
    def vfov_rad(self) -> float:
        return 2.0 * math.atan(self.height / 2.0 / self.fy)


@functools.lru_cache(maxsize=8)
def _pixel_directions(i: Intrinsics) -> np.ndarray:
    """(H*W, 3) camera-frame directions ``((u - cx) / fx, (v - cy) / fy, 1)`` through every pixel
    centre, row-major; read-only (one array per intrinsics, shared by every view)."""
    u, v = np.meshgrid(np.arange(i.width, dtype=np.float64), np.arange(i.height, dtype=np.float64))
    d = np.stack([(u - i.cx) / i.fx, (v - i.cy) / i.fy, np.ones_like(u)], -1).reshape(-1, 3)
    d.flags.writeable = False
    return d


@dataclasses.dataclass(frozen=True)
class Camera:
    """Intrinsics plus ``world_from_camera`` (4, 4), the OpenCV camera frame expressed in the world."""

    intrinsics: Intrinsics
    world_from_camera: np.ndarray

    @property
    def camera_from_world(self) -> np.ndarray:
        return invert_rigid(self.world_from_camera)

    @property
    def position(self) -> np.ndarray:
        return self.world_from_camera[:3, 3].copy()

    def project(self, points_world: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        """Project (N, 3) world points: returns uv (N, 2) pixels and z (N,) depth along the optical axis [m]."""
        p = transform_points(self.camera_from_world, points_world)
        z = p[:, 2]
        with np.errstate(divide="ignore", invalid="ignore"):
            u = self.intrinsics.fx * p[:, 0] / z + self.intrinsics.cx
            v = self.intrinsics.fy * p[:, 1] / z + self.intrinsics.cy
        return np.stack([u, v], 1), z

    def in_frame(self, uv: np.ndarray, z: np.ndarray) -> np.ndarray:
        """(N,) bool: in front of the camera and inside the image (pixel-centre convention)."""
        w, h = self.intrinsics.width, self.intrinsics.height
        return (z > 0) & (uv[:, 0] >= -0.5) & (uv[:, 0] < w - 0.5) & (uv[:, 1] >= -0.5) & (uv[:, 1] < h - 0.5)

    def pixel_rays(self) -> tuple[np.ndarray, np.ndarray]:
        """Rays through every pixel centre: origin (3,) and directions (H*W, 3) in the world, row-major.

        Directions are NOT unit length: each has camera-frame z = 1, so a hit at parameter t lies at
        depth t along the optical axis.
        """
        return self.position, _pixel_directions(self.intrinsics) @ self.world_from_camera[:3, :3].T

    def to_dict(self) -> dict:
        i = self.intrinsics
        return {
            "K": i.K.tolist(),
            "image_size": [i.width, i.height],
            "world_from_camera": self.world_from_camera.tolist(),
        }


def invert_rigid(T: np.ndarray) -> np.ndarray:
    out = np.eye(4)
    out[:3, :3] = T[:3, :3].T
    out[:3, 3] = -T[:3, :3].T @ T[:3, 3]
    return out


def transform_points(T: np.ndarray, points: np.ndarray) -> np.ndarray:
    return np.asarray(points, dtype=np.float64) @ T[:3, :3].T + T[:3, 3]


def look_at(eye: np.ndarray, target: np.ndarray, up: np.ndarray = np.array([0.0, 0.0, 1.0])) -> np.ndarray:
    """``world_from_camera`` (4, 4) of an OpenCV camera at ``eye`` looking at ``target`` (no roll)."""
    eye = np.asarray(eye, dtype=np.float64)
    z = np.asarray(target, dtype=np.float64) - eye
    n = np.linalg.norm(z)
    if n < 1e-9:
        raise ValueError("look_at: eye and target coincide")
    z /= n
    x = np.cross(z, up)
    if np.linalg.norm(x) < 1e-6:  # looking straight up or down: pick any horizontal x
        x = np.cross(z, np.array([0.0, 1.0, 0.0]))
    x /= np.linalg.norm(x)
    y = np.cross(z, x)
    T = np.eye(4)
    T[:3, 0], T[:3, 1], T[:3, 2], T[:3, 3] = x, y, z, eye
    return T
