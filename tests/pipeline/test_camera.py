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


def _skewed_camera():
    """Non-square pixels, an off-centre principal point, W != H, and a camera turned 90 deg about
    the world z axis and moved: every factor of the projection is told apart."""
    K = Intrinsics(fx=500.0, fy=400.0, cx=300.25, cy=200.75, width=64, height=48)
    T = np.eye(4)
    T[:3, :3] = [[0.0, -1.0, 0.0], [1.0, 0.0, 0.0], [0.0, 0.0, 1.0]]  # camera x = world y, camera y = -world x
    T[:3, 3] = [1.0, 2.0, 3.0]
    return Camera(K, T)


def test_projection_by_hand():
    cam = _skewed_camera()
    # world point = eye + 2 m along the optical axis (world z) + 0.1 m along camera x (world y)
    # + 0.05 m along camera y (world -x)
    p = np.array([[1.0 - 0.05, 2.0 + 0.1, 3.0 + 2.0]])
    uv, z = cam.project(p)
    assert z[0] == pytest.approx(2.0)
    assert uv[0, 0] == pytest.approx(500.0 * 0.1 / 2.0 + 300.25)  # 325.25
    assert uv[0, 1] == pytest.approx(400.0 * 0.05 / 2.0 + 200.75)  # 210.75
    assert cam.intrinsics.K.tolist() == [[500.0, 0.0, 300.25], [0.0, 400.0, 200.75], [0.0, 0.0, 1.0]]
    assert np.allclose(cam.camera_from_world @ np.r_[p[0], 1.0], [0.1, 0.05, 2.0, 1.0])
    assert np.allclose(cam.position, [1.0, 2.0, 3.0])


def test_pixel_rays_with_non_square_pixels_hit_their_pixels():
    cam = _skewed_camera()
    o, d = cam.pixel_rays()
    uv, z = cam.project(o + 1.7 * d)
    vv, uu = np.meshgrid(np.arange(48), np.arange(64), indexing="ij")
    assert np.allclose(uv[:, 0], uu.ravel()) and np.allclose(uv[:, 1], vv.ravel()) and np.allclose(z, 1.7)


def test_in_frame_on_every_edge():
    """Pixel centres at integers: the image spans [-0.5, W - 0.5) x [-0.5, H - 0.5), W = 64, H = 48;
    the four edges, the corners, rows between H and W (a width/height mix-up), behind the camera."""
    cam = Camera(Intrinsics(50.0, 40.0, 31.5, 23.5, 64, 48), np.eye(4))
    e = 1e-6
    cases = [
        ((-0.5, 10.0), True), ((-0.5 - e, 10.0), False),  # left
        ((63.5 - e, 10.0), True), ((63.5, 10.0), False),  # right
        ((10.0, -0.5), True), ((10.0, -0.5 - e), False),  # top
        ((10.0, 47.5 - e), True), ((10.0, 47.5), False),  # bottom
        ((-0.5, -0.5), True), ((63.5 - e, 47.5 - e), True), ((63.5, 47.5), False),  # corners
        ((10.0, 50.0), False), ((50.0, 40.0), True), ((60.0, 63.0), False),
    ]
    uv = np.array([c[0] for c in cases])
    assert cam.in_frame(uv, np.ones(len(cases))).tolist() == [c[1] for c in cases]
    assert not cam.in_frame(uv, -np.ones(len(cases))).any()  # behind the camera
    assert not cam.in_frame(uv, np.zeros(len(cases))).any()
