"""The pixel mask of triangles: casting only its pixels gives every hit of the full image."""
import numpy as np
import pytest

from pipeline.camera import Camera, Intrinsics
from pipeline.visibility.frustum import pixel_mask
from pipeline.visibility.raycast import RayCaster


def _camera(w=96, h=72):
    # OpenCV camera at (0, 0, 1) looking along +Y (world Z up): x right = +X, y down = -Z
    R = np.array([[1.0, 0, 0], [0, 0, 1.0], [0, -1.0, 0]])  # columns: the camera axes in the world
    T = np.eye(4)
    T[:3, :3] = R
    T[:3, 3] = (0.0, 0.0, 1.0)
    return Camera(Intrinsics.from_hfov(w, h, 1.047), T)


def _random_triangles(rng, n, around, spread):
    centres = around + rng.uniform(-spread, spread, (n, 1, 3))
    return centres + rng.normal(0.0, 0.05, (n, 3, 3))


@pytest.mark.parametrize("seed", range(6))
def test_masked_rays_give_every_hit(seed):
    rng = np.random.default_rng(seed)
    cam = _camera()
    # in front, straddling the camera plane beside the camera, behind: world y is the camera's depth
    tris = np.concatenate([_random_triangles(rng, 30, np.array([0.0, 0.8, 1.0]), 0.5),
                           _random_triangles(rng, 20, np.array([0.0, 0.0, 0.7]), 0.25),
                           _random_triangles(rng, 10, np.array([0.0, -0.5, 1.0]), 0.3)])
    tris = tris[np.linalg.norm(tris.mean(1) - cam.position, axis=1) > 0.15]  # none at the lens
    caster = RayCaster([(tris.reshape(-1, 3), np.arange(3 * len(tris)).reshape(-1, 3))])
    origin, dirs = cam.pixel_rays()
    full = caster.cast(origin, dirs)
    mask = pixel_mask(cam, tris)
    assert mask is not None and mask.shape == (72, 96)
    assert full.hit.any() and not mask.all()
    assert not full.hit[~mask.ravel()].any()  # no hit outside the mask
    sel = np.flatnonzero(mask.ravel())
    part = caster.cast(origin, dirs[sel])
    assert np.array_equal(part.t, full.t[sel]) and np.array_equal(part.triangle, full.triangle[sel])


def test_behind_and_unbounded():
    cam = _camera()
    behind = np.array([[[0.0, -0.5, 1.0], [0.1, -0.5, 1.0], [0.0, -0.5, 1.1]]])
    assert not pixel_mask(cam, behind).any()
    # a triangle through the lens itself: its near part is inside the field of view
    lens = np.array([[[-0.1, -0.1, 1.0], [0.1, -0.1, 1.0], [0.0, 0.2, 1.0]]])
    assert pixel_mask(cam, lens) is None
    assert not pixel_mask(cam, np.zeros((0, 3, 3))).any()
