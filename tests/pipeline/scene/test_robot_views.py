"""The caches of ``pipeline.scene.robot_views`` change no number: the collision set equals
``Obstacles.from_meshes`` of the scene's meshes and follows a mesh added to the scene; the robot's
share of its own view equals the first hits of the combined Embree scene."""
from __future__ import annotations

import numpy as np
import pytest

from pipeline.body.model import BodyModel
from pipeline.robot.collision import Obstacles
from pipeline.scene import robot_views as rv
from pipeline.scene.resolve import SceneMesh, resolve_scene
from pipeline.scene.spec import load_scene
from pipeline.visibility.ground_truth import INSTANCE_IDS


@pytest.fixture(scope="module")
def sitting():
    return rv.attach_robot(resolve_scene(load_scene("sitting"), BodyModel()))


def _same(a: Obstacles, b: Obstacles) -> None:
    assert a.names == b.names and a.floor_z == b.floor_z
    assert np.array_equal(a.points, b.points) and np.array_equal(a.labels, b.labels)


def test_obstacles_equal_the_uncached_set_and_follow_the_meshes(sitting):
    ref = Obstacles.from_meshes([(m.name, m.vertices, m.faces) for m in sitting.meshes])
    first = rv.obstacles_for(sitting)
    _same(first, ref)
    assert rv.obstacles_for(sitting) is first  # the same scene again: the same object
    box_v = np.array([[0, 0, 0], [0.3, 0, 0], [0, 0.3, 0], [0, 0, 0.3]], float) + [1.0, 1.0, 0.2]
    box_f = np.array([[0, 2, 1], [0, 1, 3], [0, 3, 2], [1, 2, 3]])
    sitting.meshes.append(SceneMesh("side_table", box_v, box_f, "furniture", (0.5, 0.5, 0.5)))
    try:
        grown = rv.obstacles_for(sitting)
        assert "side_table" in grown.names
        _same(grown, Obstacles.from_meshes([(m.name, m.vertices, m.faces) for m in sitting.meshes]))
        sitting.meshes[-1] = SceneMesh("side_table", box_v + [0.1, 0, 0], box_f, "furniture", (0.5, 0.5, 0.5))
        moved = rv.obstacles_for(sitting)  # same name, other vertices: sampled again
        assert not np.array_equal(moved.points, grown.points)
    finally:
        sitting.meshes.pop()


def test_robot_view_fraction_equals_the_combined_scene(sitting):
    robot = sitting.robot
    intr = next(iter(sitting.cameras.values())).intrinsics
    state = next(iter(sitting.robot_states.values()))
    seen = []
    for flex in (0.0, -0.5, -1.0):  # the arm lowered into the head camera's view
        s = state.with_(arm_flex_joint=flex, wrist_flex_joint=-1.0)
        geo = rv.scene_with_robot(sitting, s)
        origin, dirs = robot.camera(s, intr).pixel_rays()
        dirs = dirs.reshape(intr.height, intr.width, 3)[::8, ::8].reshape(-1, 3)
        ids = np.asarray(geo.instance_ids + [0])
        want = float(np.mean(ids[geo.caster.cast(origin, dirs).mesh] == INSTANCE_IDS["robot"]))
        assert rv.robot_view_fraction(sitting, robot, s, intr) == want
        seen.append(want)
    assert max(seen) > 0.0  # the check covered an arm in view


def test_robot_pixel_fraction_equals_the_full_ground_truth(sitting):
    """The occlusion suite's arm tries: the robot's share of a fixed camera's pixels from its links
    cast against the static first hits equals the share of "robot" in the whole scene's cast,
    for arm poses in and out of view."""
    name = next(iter(sitting.robot_states))
    state, camera = sitting.robot_states[name], sitting.cameras[name]
    static_t = rv.static_first_hits(sitting, camera)
    origin, dirs = camera.pixel_rays()
    rng = np.random.default_rng(3)
    seen = []
    for k in range(6):
        q = {j: float(rng.uniform(*sitting.robot.limits[j]))
             for j in ("arm_flex_joint", "arm_roll_joint", "wrist_flex_joint", "wrist_roll_joint")}
        s = state.with_(**q) if k else state
        geo = rv.scene_with_robot(sitting, s)
        ids = np.asarray(geo.instance_ids + [0])
        want = float(np.mean(ids[geo.caster.cast(origin, dirs).mesh] == INSTANCE_IDS["robot"]))
        assert rv.robot_pixel_fraction(sitting, s, camera, static_t) == want
        seen.append(want)
    assert max(seen) > 0.0 and min(seen) < max(seen)
