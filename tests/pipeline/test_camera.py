"""Pinhole camera: HSR intrinsics, projection, look-at and pixel rays agree."""
from __future__ import annotations

import numpy as np
import pytest

from pipeline.camera import Camera, Intrinsics, invert_rigid, look_at


def test_hsr_intrinsics():
    K = Intrinsics.from_hfov(640, 480, 1.047)
    assert K.fx == pytest.approx(554.3, abs=0.2) and K.fx == K.fy
    assert (K.cx, K.cy) == (319.5, 239.5)
    assert K.hfov_rad == pytest.approx(1.047)


def test_look_at_is_opencv_and_projects_target_to_centre():
    T = look_at(np.array([0.0, -0.7, 1.1]), np.array([0.0, 0.0, 0.9]))
    R = T[:3, :3]
    assert np.allclose(R.T @ R, np.eye(3)) and np.linalg.det(R) == pytest.approx(1.0)
    assert R[2, 1] < 0  # camera y (down) has a negative world-z component
    cam = Camera(Intrinsics.from_hfov(640, 480, 1.047), T)
    uv, z = cam.project(np.array([[0.0, 0.0, 0.9], [0.1, 0.0, 0.9]]))
    assert uv[0] == pytest.approx([319.5, 239.5])
    assert uv[1, 0] > 319.5  # world +X is image right when looking along +Y
    assert z[0] == pytest.approx(np.hypot(0.7, 0.2))


def test_pixel_rays_hit_their_pixels():
    cam = Camera(Intrinsics.from_hfov(64, 48, 1.0), look_at(np.array([1.0, 2.0, 1.5]), np.array([0.0, 0.0, 1.0])))
    o, d = cam.pixel_rays()
    pts = o + 2.5 * d  # t = depth
    uv, z = cam.project(pts)
    vv, uu = np.meshgrid(np.arange(48), np.arange(64), indexing="ij")
    assert np.allclose(uv[:, 0], uu.ravel()) and np.allclose(uv[:, 1], vv.ravel())
    assert np.allclose(z, 2.5)
    assert np.allclose(invert_rigid(cam.world_from_camera) @ cam.world_from_camera, np.eye(4))


def test_in_frame_edges():
    cam = Camera(Intrinsics.from_hfov(640, 480, 1.047), np.eye(4))
    uv = np.array([[-0.5, 0], [-0.51, 0], [639.49, 479.49], [639.5, 0]])
    assert cam.in_frame(uv, np.ones(4)).tolist() == [True, False, True, False]
    assert not cam.in_frame(np.zeros((1, 2)), -np.ones(1)).any()
