"""``LoopConfig.view_map_occlusion``: the candidate views' visible vertices past the robot's map,
on hand-made geometry with a known answer (no episode: the loop's own helper)."""
from __future__ import annotations

import numpy as np

from pipeline.camera import Camera, Intrinsics, look_at
from pipeline.loop.closed_loop import ClosedLoop, LoopConfig
from pipeline.scene.placement import Box


class _World:
    """A map of a floor and one cabinet at x = 1 between the camera at the origin and the points."""

    def map_meshes(self):
        cabinet = Box("cabinet", (1.0, 0.0, 1.0), (0.1, 0.6, 0.6)).triangles()
        floor = Box("floor", (0.0, 0.0, -0.05), (10.0, 10.0, 0.1)).triangles()
        return [("cabinet", *cabinet), ("floor", *floor)]


def test_the_map_hides_the_vertices_behind_furniture_not_those_beside_or_on_the_floor(body_model):
    cam = Camera(Intrinsics(500.0, 500.0, 320.0, 240.0, 640, 480),
                 look_at(np.array([0.0, 0.0, 1.0]), np.array([2.0, 0.0, 1.0])))
    vertices = np.array([[2.0, 0.0, 1.0],    # behind the cabinet
                         [2.0, 1.0, 1.0],    # beside it
                         [0.5, 0.0, 1.0],    # in front of it
                         [2.0, 1.0, 0.0]])   # on the floor (the floor is not an occluder)
    loop = ClosedLoop(body_model, estimator=None, config=LoopConfig(view_map_occlusion="always"))
    ask = np.ones((1, 4), bool)
    hidden = loop._map_hides(_World(), [cam], vertices, ask)
    assert hidden.tolist() == [[True, False, False, False]]
    ask[0, 0] = False  # only the asked pairs are cast
    assert not loop._map_hides(_World(), [cam], vertices, ask).any()
