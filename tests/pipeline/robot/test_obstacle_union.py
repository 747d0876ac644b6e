"""Obstacle sets as unions of per-mesh sets (each with its own k-d tree, cached by content): the same
points, labels and query answers as one set built over all of them."""
import numpy as np
import pytest

from pipeline.robot import Robot
from pipeline.robot.collision import Obstacles, check, check_batch
from pipeline.scene.placement import Box


def _meshes(rng):
    out = [("floor", *Box("floor", (0, 0, -0.05), (6, 6, 0.1)).triangles())]
    for k in range(6):
        c = rng.uniform([-1.0, -1.0, 0.1], [1.0, 1.0, 1.2])
        out.append((f"box{k % 4}", *Box("b", tuple(c), tuple(rng.uniform(0.05, 0.5, 3))).triangles()))
    return out


@pytest.mark.parametrize("seed", range(3))
def test_cached_union_equals_one_set(seed):
    rng = np.random.default_rng(seed)
    meshes = _meshes(rng)
    one = Obstacles.from_meshes(meshes)
    union = Obstacles.from_meshes(meshes, cached=True)
    assert union.names == one.names and union.floor_z == one.floor_z
    assert np.array_equal(union.points, one.points) and np.array_equal(union.labels, one.labels)
    assert Obstacles.from_meshes(meshes, cached=True).points.tobytes() == one.points.tobytes()  # from the cache
    centres = rng.uniform(-1.2, 1.2, (30, 3))
    for r in (0.05, 0.2, 0.6):
        i, j = union.pairs_within(centres, r)
        ref = one.tree.query_ball_point(centres, r)
        assert sorted(zip(i.tolist(), j.tolist())) == sorted((a, b) for a, idx in enumerate(ref) for b in idx)
        assert np.all(np.diff(i * (len(one) + 1) + j) > 0)  # sorted by (i, j)
        assert union.indices_within(centres[0], r).tolist() == sorted(one.tree.query_ball_point(centres[0], r))
        assert np.array_equal(union.nearest_distance(centres, r), one.tree.query(centres, k=1, distance_upper_bound=r)[0])
    # a union with another set: names and labels follow, the map's tree is kept
    person = Obstacles.from_meshes([("person", *Box("p", (0.3, 0.3, 0.8), (0.3, 0.2, 1.6)).triangles())], floor_name=None)
    both = Obstacles.union([union, person], floor_z=union.floor_z)
    assert both.names == union.names + ("person",)
    assert np.array_equal(both.labels[len(union):], np.full(len(person), len(union.names)))
    assert all(o.tree is not None for _, o in both._leaves())


def test_collisions_agree_with_one_set():
    robot = Robot.load("hsr")
    rng = np.random.default_rng(4)
    meshes = _meshes(rng)
    one, union = Obstacles.from_meshes(meshes), Obstacles.from_meshes(meshes, cached=True)
    names = robot.dof_names
    lo = np.array([robot.limits[n][0] if n in robot.limits else -1.0 for n in names])
    hi = np.array([robot.limits[n][1] if n in robot.limits else 1.0 for n in names])
    Q = rng.uniform(lo, hi, (60, len(names)))
    assert np.array_equal(check_batch(robot, Q, one), check_batch(robot, Q, union))
    assert check_batch(robot, Q, union).any() and not check_batch(robot, Q, union).all()
    for q in Q[:15]:
        st = robot.state_from_q(q)
        assert sorted(check(robot, st, one)) == sorted(check(robot, st, union))
