"""Embree ray caster and the ground-truth passes on hand-made geometry with known answers."""
from __future__ import annotations

import numpy as np

from pipeline.camera import Camera, Intrinsics, look_at
from pipeline.visibility.ground_truth import point_flags, render_passes, vertex_visibility
from pipeline.scene.placement import Box
from pipeline.visibility.raycast import RayCaster


def test_first_hit_and_miss():
    wall = Box("w", (0, 0, 1.0), (2, 2, 0.02)).triangles()
    caster = RayCaster([wall])
    hits = caster.cast(np.zeros(3), np.array([[0, 0, 1.0], [0, 0, -1.0], [0, 0, 2.0]]))
    assert np.allclose(hits.t[[0, 2]], [0.99, 0.495]) and np.isinf(hits.t[1])
    assert hits.mesh.tolist() == [0, -1, 0]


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
