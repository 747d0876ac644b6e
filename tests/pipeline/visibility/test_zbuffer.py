"""The z-buffer f_visible (pipeline.visibility.zbuffer) and the view score built on it (paper eq. 6,
``pipeline.loop.active_measurement.score_views``) on hand-made geometry whose answer is known:
which vertices a camera sees, the score as the sum of their sigma, the image-edge rules on all four
edges, and a far surface hidden right up to the last pixel row and column."""
from __future__ import annotations

import numpy as np
import pytest

from pipeline.camera import Camera, Intrinsics, look_at
from pipeline.loop import active_measurement as am
from pipeline.scene.placement import Box
from pipeline.visibility.ground_truth import vertex_visibility
from pipeline.visibility.raycast import RayCaster
from pipeline.visibility.zbuffer import visible_vertices

DOWN = np.array([0.0, -1.0, 0.0])


def _two_boxes():
    """A near box (centre z = 1, 0.2 m) and a far box straight behind it (z = 2, 0.2 m: from the
    origin it lies entirely behind the near one)."""
    nv, nf = Box("near", (0, 0, 1.0), (0.2, 0.2, 0.2)).triangles()
    fv, ff = Box("far", (0, 0, 2.0), (0.2, 0.2, 0.2)).triangles()
    return np.concatenate([nv, fv]), np.concatenate([nf, ff + len(nv)]), len(nv)


def _cameras():
    K = Intrinsics.from_hfov(640, 480, 1.0)
    front = Camera(K, look_at(np.zeros(3), np.array([0.0, 0.0, 1.0]), up=DOWN))  # along +z: the far box is hidden
    side = Camera(K, look_at(np.array([3.0, 0.0, 1.5]), np.array([0.0, 0.0, 1.5])))  # from +x, between the boxes' heights
    return [front, side]


@pytest.mark.parametrize("scale", [1, 4])
def test_view_score_is_the_sum_of_sigma_over_the_visible_vertices(scale):
    """Eq. 6 on two boxes: sigma of vertex i is 2**i, so every subset of visible vertices has its
    own sum and the score names exactly the vertices seen."""
    V, F, n_near = _two_boxes()
    cams = _cameras()
    sigma = 2.0 ** np.arange(len(V))
    near, far = np.arange(len(V)) < n_near, np.arange(len(V)) >= n_near
    seen_front = near & (V[:, 2] < 1.0)  # the near box's front face; the far box lies behind it
    # from the side: the +x faces of both boxes, the top of the near one (below the eye), the bottom
    # of the far one (above it); in that image the boxes do not overlap
    seen_side = (V[:, 0] > 0.0) | (near & (V[:, 2] > 1.0)) | (far & (V[:, 2] < 2.0))  # far: z in [1.9, 2.1]
    assert seen_front.sum() == 4 and seen_side.sum() == 12 and (seen_side & far).sum() == 6
    scores, vis = am.score_views(V, F, sigma, cams, scale=scale, return_visibility=True)
    assert vis.tolist() == [seen_front.tolist(), seen_side.tolist()]
    assert scores.tolist() == [sigma[seen_front].sum(), sigma[seen_side].sum()]
    # the exact ray test agrees
    exact = np.stack([vertex_visibility(c, RayCaster([(V, F)]), V) for c in cams])
    assert exact.tolist() == vis.tolist()
    # the score is linear in sigma; sigma on hidden vertices counts for nothing
    assert am.score_views(V, F, 3.0 * sigma, cams, scale=scale).tolist() == (3.0 * scores).tolist()
    hidden = sigma.copy()
    hidden[~seen_front & ~seen_side] *= 1000.0
    assert am.score_views(V, F, hidden, cams, scale=scale).tolist() == scores.tolist()
    # the far box uncertain: the side view wins; the near box's front uncertain: the front view
    assert am.choose_view(V, F, np.where(far, 1.0, 0.0), cams, scale=scale).index == 1
    assert am.choose_view(V, F, np.where(seen_front, 1.0, 0.0), cams, scale=scale).index == 0
    with pytest.raises(ValueError, match="sigma"):
        am.score_views(V, F, sigma[:-1], cams)


def _plane(z: float, half: float, n: int, toward_origin: bool = True):
    """An n x n grid (2 (n-1)^2 triangles) on the plane at depth z, |x|, |y| <= half, wound so that
    its front faces the camera at the origin (looking along +z)."""
    g = np.linspace(-half, half, n)
    x, y = np.meshgrid(g, g)
    V = np.c_[x.ravel(), y.ravel(), np.full(n * n, z)]
    F = []
    for r in range(n - 1):
        for c in range(n - 1):
            a, b, d, e = r * n + c, r * n + c + 1, (r + 1) * n + c, (r + 1) * n + c + 1
            F += [[a, d, b], [b, d, e]] if toward_origin else [[a, b, d], [b, e, d]]
    return V, np.asarray(F)


def _unproject(cam: Camera, uv: np.ndarray, z: float) -> np.ndarray:
    k = cam.intrinsics
    return np.c_[(uv[:, 0] - k.cx) / k.fx * z, (uv[:, 1] - k.cy) / k.fy * z, np.full(len(uv), z)]


def _edge_points(w: int, h: int, eps: float):
    """Pixel positions just inside and just outside each of the four edges, and the corners."""
    inside = [(-0.5 + eps, h / 3), (w - 0.5 - eps, h / 3), (w / 3, -0.5 + eps), (w / 3, h - 0.5 - eps),
              (-0.5 + eps, -0.5 + eps), (w - 0.5 - eps, h - 0.5 - eps), (w - 0.5 - eps, -0.5 + eps),
              (-0.5 + eps, h - 0.5 - eps), (w / 2, h / 2)]
    outside = [(-0.5 - eps, h / 3), (w - 0.5 + eps, h / 3), (w / 3, -0.5 - eps), (w / 3, h - 0.5 + eps),
               (w / 3, (h + w) / 2)]
    return np.array(inside + outside), np.array([True] * len(inside) + [False] * len(outside))


@pytest.mark.parametrize("scale", [1, 4])
def test_image_edges_in_frame_and_hidden_on_every_edge(scale):
    """A camera with non-square pixels and an off-centre principal point (W = 160, H = 96). Free
    vertices (each on a small triangle of its own, facing the camera) just inside / outside each
    edge: visible exactly when Camera.in_frame says so. Then a wall at 2 m covering the image,
    hidden by a larger wall at 1 m: every wall vertex, at the edges and corners too, is hidden,
    and the near wall's in-frame vertices are visible."""
    cam = Camera(Intrinsics(150.0, 110.0, 83.3, 41.7, 160, 96), np.eye(4))
    uv, expect = _edge_points(160, 96, 0.02)
    pts = _unproject(cam, uv, 1.5)
    V = np.concatenate([pts, pts + [0.0, 0.08, 0.0], pts + [0.08, 0.0, 0.0]])  # triangles of ~8 px
    n = len(pts)
    F = np.c_[np.arange(n), np.arange(n) + n, np.arange(n) + 2 * n]  # each (p, p + y, p + x): faces the camera
    vis = visible_vertices(V, F, [cam], scale=scale)[0]
    assert cam.in_frame(*cam.project(pts)).tolist() == expect.tolist()
    assert vis[:n].tolist() == expect.tolist()
    # the far wall's vertices at the edges, corners and centre of the image, behind a near wall
    far = _unproject(cam, uv[expect], 2.0)
    near_v, near_f = _plane(1.0, 2.0, 17)
    cover = _plane(2.0, 3.0, 2)  # a far surface of its own (two triangles beyond the image)
    tri = np.c_[np.arange(len(far)), np.arange(len(far)) + len(far), np.arange(len(far)) + 2 * len(far)]
    V2 = np.concatenate([far, far + [0.0, 0.003, 0.0], far + [0.003, 0.0, 0.0], near_v, cover[0]])
    F2 = np.concatenate([tri, near_f + 3 * len(far), cover[1] + 3 * len(far) + len(near_v)])
    vis2 = visible_vertices(V2, F2, [cam], scale=scale)[0]
    assert not vis2[: len(far)].any(), vis2[: len(far)]
    near_in = cam.in_frame(*cam.project(near_v))
    assert near_in.sum() >= 4 and vis2[3 * len(far): 3 * len(far) + len(near_v)].tolist() == near_in.tolist()
    exact = vertex_visibility(cam, RayCaster([(V2, F2)]), V2)
    assert exact[: len(far)].tolist() == vis2[: len(far)].tolist()


def test_back_faces_do_not_hide():
    """A wall wound away from the camera (its back towards it) does not hide what lies behind it
    (Anny is closed: the first surface on any ray is a front face)."""
    cam = Camera(Intrinsics.from_hfov(64, 48, 1.0), np.eye(4))
    back_v, back_f = _plane(1.0, 2.0, 3, toward_origin=False)
    pts = _unproject(cam, np.array([[32.0, 24.0], [5.0, 40.0]]), 2.0)
    V = np.concatenate([pts, pts + [0.0, 0.1, 0.0], pts + [0.1, 0.0, 0.0], back_v])
    F = np.concatenate([np.c_[np.arange(2), np.arange(2) + 2, np.arange(2) + 4], back_f + 6])
    assert visible_vertices(V, F, [cam])[0][:2].all()
    front_v, front_f = _plane(1.0, 2.0, 3)
    V = np.concatenate([V[:6], front_v])
    assert not visible_vertices(V, np.concatenate([F[:2], front_f + 6]), [cam])[0][:2].any()


def test_a_vertex_is_tested_at_its_nearest_low_res_pixel():
    """Scale 4: a near bar hides the image above low-res row 10.3 (full-res v < 42.7) and left of
    column 10.3; far-wall vertices 0.3 low-res pixels beyond those edges (rows / columns 10.6) are
    seen (the exact ray passes the bar), tested at their nearest pixel (11), not at the one the
    bar covers (10)."""
    cam = Camera(Intrinsics(100.0, 100.0, 79.5, 47.5, 160, 96), np.eye(4))

    def full(low):  # low-res pixel coordinate -> full-res, scale 4
        return 4.0 * (low + 0.5) - 0.5

    e = full(10.3)
    top = _unproject(cam, np.array([[-40.0, -40.0], [200.0, -40.0], [200.0, e], [-40.0, e]]), 1.0)
    left = _unproject(cam, np.array([[-40.0, -40.0], [e, -40.0], [e, 140.0], [-40.0, 140.0]]), 1.0)
    wall_v, wall_f = _plane(2.0, 5.0, 2)
    pts = _unproject(cam, np.array([[80.0, full(10.6)], [full(10.6), 60.0]]), 2.0)
    V = np.concatenate([pts, pts + [0.0, 0.15, 0.0], pts + [0.15, 0.0, 0.0], top, left, wall_v])
    quad = np.array([[0, 3, 1], [1, 3, 2]])  # (tl, bl, tr), (tr, bl, br): facing the camera at the origin
    F = np.concatenate([np.c_[np.arange(2), np.arange(2) + 2, np.arange(2) + 4], quad + 6, quad + 10, wall_f + 14])
    vis = visible_vertices(V, F, [cam], scale=4)[0]
    exact = vertex_visibility(cam, RayCaster([(V, F)]), V)
    assert exact[:2].all() and vis[:2].all()


def test_a_vertex_in_frame_with_no_triangle_drawn_is_visible():
    """A mesh smaller than a low-res pixel draws no pixel centre: its vertices are not hidden (and
    the raster with no triangle does not fail)."""
    cam = Camera(Intrinsics.from_hfov(64, 48, 1.0), look_at(np.array([0.0, -2.0, 1.0]), np.array([0.0, 0.0, 1.0])))
    tiny = np.array([[0.0, 0.0, 1.0], [1e-4, 0.0, 1.0], [0.0, 0.0, 1.0001]])
    vis = visible_vertices(tiny, np.array([[0, 1, 2]]), [cam], scale=4)
    assert vis.shape == (1, 3) and vis.all()
