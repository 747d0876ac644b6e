"""Embree ray caster and the ground-truth passes on hand-made geometry with known answers."""
from __future__ import annotations

import numpy as np

from pipeline.camera import Camera, Intrinsics, look_at
from pipeline.visibility.ground_truth import point_flags, render_passes, vertex_visibility
from pipeline.scene.placement import Box
from pipeline.visibility.raycast import RayCaster, blocked_sight_lines


def test_first_hit_and_miss():
    wall = Box("w", (0, 0, 1.0), (2, 2, 0.02)).triangles()
    caster = RayCaster([wall])
    hits = caster.cast(np.zeros(3), np.array([[0, 0, 1.0], [0, 0, -1.0], [0, 0, 2.0]]))
    assert np.allclose(hits.t[[0, 2]], [0.99, 0.495]) and np.isinf(hits.t[1])
    assert hits.mesh.tolist() == [0, -1, 0]


def test_sight_lines_past_a_plate():
    """A plate (its faces at z = 0.99 and 1.01) seen from the origin: a target behind it is hidden;
    one beside it, one in front, one touching its near face (5 mm: within the margin) are not; one
    just beyond its far face is."""
    caster = RayCaster([Box("w", (0, 0, 1.0), (1, 1, 0.02)).triangles()])
    targets = np.array([[0, 0, 2.0], [2.0, 0, 2.0], [0, 0, 0.5], [0.1, 0, 0.985], [0.1, 0, 1.05]])
    assert blocked_sight_lines(caster, np.zeros(3), targets, margin_m=0.02).tolist() == [True, False, False, False, True]
    assert blocked_sight_lines(caster, np.zeros(3), np.zeros((0, 3))).shape == (0,)


def test_passes_of_a_box_in_front_of_a_wall():
    near = Box("near", (0, 0, 1.0), (0.2, 0.2, 0.2))  # front face at z = 0.9
    far = Box("far", (0, 0, 3.0), (10, 10, 0.1))  # front face at z = 2.95
    caster = RayCaster([near.triangles(), far.triangles()])
    cam = Camera(Intrinsics.from_hfov(64, 48, 1.0), look_at(np.zeros(3), np.array([0, 0, 1.0]), up=np.array([0, -1.0, 0])))
    images = render_passes(cam, caster, [1, 4], 0, np.full(12, 3, np.uint8))
    c = images.depth[24, 32]
    assert abs(c - 0.9) < 1e-5
    assert images.instance[24, 32] == 1 and images.parts[24, 32] == 3
    assert abs(images.depth[0, 0] - 2.95) < 1e-4 and images.instance[0, 0] == 4 and images.parts[0, 0] == 0
    # exact, no anti-aliasing: only the two depths occur
    assert sorted(np.round(np.unique(images.depth).astype(float), 4).tolist()) == [0.9, 2.95]
    # visibility: the near box's front corners are visible, its back corners hidden
    v, _ = near.triangles()
    vis = vertex_visibility(cam, caster, v)
    assert vis.tolist() == [bool(z < 1.0) for z in v[:, 2]]
    flags = point_flags(cam, caster, np.array([[0, 0, 1.0], [0, 0, 3.2]]), 0, v)
    assert flags.in_frame.tolist() == [True, True]
    assert flags.occluded.tolist() == [False, True]  # the centre is under the near box's skin; behind the wall is hidden


def _sphere(center, radius):
    import trimesh

    s = trimesh.creation.icosphere(subdivisions=4, radius=radius)  # 2562 vertices: nearest vertex ~ nearest skin
    return np.asarray(s.vertices) + center, np.asarray(s.faces)


def _flag_scene():
    """A 'human' of three spheres (one mesh), a table in front of the third one, a wall behind,
    a camera at the origin looking along +z (64 x 48, 1 rad)."""
    parts = [_sphere((0.0, 0.0, 1.5), 0.15), _sphere((-0.35, 0.0, 1.5), 0.1), _sphere((0.35, 0.1, 1.5), 0.1)]
    off = np.cumsum([0] + [len(v) for v, _ in parts[:-1]])
    human_v = np.concatenate([v for v, _ in parts])
    human_f = np.concatenate([f + o for (_, f), o in zip(parts, off)])
    table = Box("table", (-0.35, 0.0, 1.0), (0.5, 0.5, 0.05)).triangles()  # hides the left sphere
    wall = Box("wall", (0.0, 0.0, 3.0), (10.0, 10.0, 0.1)).triangles()
    caster = RayCaster([(human_v, human_f), table, wall])
    cam = Camera(Intrinsics.from_hfov(64, 48, 1.0), look_at(np.zeros(3), np.array([0, 0, 1.0]), up=np.array([0, -1.0, 0])))
    return cam, caster, human_v


def test_joint_flags_by_construction():
    """Each rule of point_flags on a point whose answer is known: under the skin facing the camera
    (visible), deep behind the skin in front of it (occluded: too deep), behind the table (occluded
    by another object), in front of the wall with nothing between (visible: an object behind a point
    does not hide it), out of the image (not in frame, not occluded), behind the camera."""
    cam, caster, human_v = _flag_scene()
    points = np.array([
        [0.0, 0.0, 1.5 - 0.08],   # 7 cm under the front skin of the big sphere: visible
        [0.0, 0.0, 1.5 + 0.12],   # 3 cm under its back skin, 27 cm behind the front skin: too deep
        [-0.35, 0.0, 1.5 - 0.07], # under the left sphere's front skin, but the table is in front
        [0.0, -0.3, 1.5],         # in the air in front of the wall, nothing between
        [0.35, 0.1, 1.5 - 0.07],  # under the right sphere's skin: visible (the wall behind it does not matter)
        [0.0, 3.0, 1.5],          # far above the image
        [0.0, 0.0, -1.0],         # behind the camera
    ])
    f = point_flags(cam, caster, points, 0, human_v)
    assert f.in_frame.tolist() == [True, True, True, True, True, False, False]
    assert f.occluded.tolist() == [False, True, True, False, False, False, False]
    assert f.visible.tolist() == [True, False, False, True, True, False, False]
    np.testing.assert_allclose(f.depth, points[:, 2])
    np.testing.assert_allclose(f.uv, np.c_[cam.intrinsics.fx * points[:, 0] / points[:, 2] + cam.intrinsics.cx,
                                          cam.intrinsics.fy * points[:, 1] / points[:, 2] + cam.intrinsics.cy])
    # the margin: 3 cm under the side skin of the big sphere, 10 cm behind the skin its ray crosses
    side = np.array([[0.12, 0.0, 1.5]])
    assert point_flags(cam, caster, side, 0, human_v).occluded.tolist() == [True]  # 0.10 > 0.03 + 0.03
    assert point_flags(cam, caster, side, 0, human_v, margin_m=0.08).occluded.tolist() == [False]  # 0.10 < 0.11
    assert point_flags(cam, caster, points[1:2], 0, human_v, margin_m=0.3).occluded.tolist() == [False]


def test_vertex_visibility_by_construction():
    """A vertex is visible when the first surface on its ray is within 1 mm in front of it: the
    big sphere's front vertices are, its back ones and the left sphere's (behind the table) are not."""
    cam, caster, human_v = _flag_scene()
    vis = vertex_visibility(cam, caster, human_v)
    big = np.arange(len(human_v)) < 2562
    left = (np.arange(len(human_v)) >= 2562) & (np.arange(len(human_v)) < 2 * 2562)
    front = human_v[:, 2] < 1.5 - 0.05
    assert vis[big & front].mean() > 0.9 and not vis[big & (human_v[:, 2] > 1.5)].any()
    assert not vis[left].any()
