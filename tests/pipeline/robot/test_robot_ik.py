"""Camera and touch IK (pipeline.robot.ik): round trips, explicit failures, batched agreement."""
from __future__ import annotations

import math

import numpy as np
import pytest

from pipeline.scene.placement import Box
from pipeline.robot import Obstacles, Robot, RobotError, camera_ik, check, touch_ik, touch_reachability
from pipeline.robot.ik import APPROACH_CONE_RAD

ARM = ("arm_lift_joint", "arm_flex_joint", "arm_roll_joint", "wrist_flex_joint", "wrist_roll_joint")


@pytest.fixture(scope="module")
def robot() -> Robot:
    return Robot.load("hsr")


def _angle(u, v):
    u, v = u / np.linalg.norm(u), v / np.linalg.norm(v)
    return math.atan2(np.linalg.norm(np.cross(u, v)), float(np.dot(u, v)))


def _camera_errors(robot, state, eye, target):
    T = robot.world_from_camera(state)
    return np.linalg.norm(T[:3, 3] - eye), _angle(T[:3, 2], target - T[:3, 3])


def _floor():
    return ("floor", *Box("floor", (0, 0, -0.05), (8, 8, 0.1)).triangles())


# ------------------------------------------------------------------ camera
def test_camera_ik_round_trip_grid(robot):
    target = np.array([0.3, -0.2, 0.9])
    obs = Obstacles.from_meshes([_floor()])
    for az in np.linspace(0, 2 * math.pi, 8, endpoint=False):
        for h in (1.0, 1.1, 1.2, 1.3):
            eye = target + np.array([0.7 * math.cos(az), 0.7 * math.sin(az), h - target[2]])
            res = camera_ik(robot, eye, target, obs)
            assert res.success, (az, h, res.reason)
            perr, aerr = _camera_errors(robot, res.state, eye, target)
            assert perr < 0.005 and aerr < math.radians(0.5)
            assert res.position_error_m == pytest.approx(perr, abs=1e-9)
            assert robot.within_limits(res.state)
            assert res.state.joints["head_pan_joint"] == pytest.approx(0.0)  # the base faces the target
            # the arm stays at stow except the lift; no roll: camera x horizontal
            for j in ("arm_flex_joint", "arm_roll_joint", "wrist_flex_joint", "wrist_roll_joint"):
                assert res.state.joints[j] == robot.stow[j]
            assert abs(robot.world_from_camera(res.state)[2, 0]) < 1e-9


def test_camera_ik_seed_yaw_and_custom_arm(robot):
    target = np.array([0.0, 0.0, 0.8])
    eye = np.array([0.7, 0.0, 1.1])
    res = camera_ik(robot, eye, target, seed_yaw=math.pi - 0.6)  # psi = pi: ask for pan = 0.6
    assert res.success
    assert res.state.base[2] == pytest.approx(math.pi - 0.6)
    assert res.state.joints["head_pan_joint"] == pytest.approx(0.6)
    assert _camera_errors(robot, res.state, eye, target)[1] < 1e-6
    res2 = camera_ik(robot, eye, target, arm={"arm_roll": 0.0})
    assert res2.success and res2.state.joints["arm_roll_joint"] == 0.0


@pytest.mark.parametrize("h, what", [(2.0, "out of reach"), (0.6, "out of reach")])
def test_camera_ik_out_of_reach(robot, h, what):
    target = np.array([0.0, 0.0, 0.9])
    res = camera_ik(robot, np.array([0.7, 0.0, h]), target)
    assert not res.success and res.reason.startswith(what)
    assert "arm_lift_joint" in res.reason or "head_tilt_joint" in res.reason
    # looking nearly straight up is beyond the tilt
    res = camera_ik(robot, np.array([0.1, 0.0, 1.1]), np.array([0.0, 0.0, 2.5]))
    assert not res.success and "head_tilt_joint" in res.reason


def test_camera_ik_obstacles(robot):
    target = np.array([0.0, 0.0, 0.8])
    eye = np.array([0.7, 0.0, 1.1])
    # a box where the base would stand: every base yaw collides -> explicit failure naming it
    crate = Box("crate", (0.78, 0.0, 0.2), (0.3, 0.3, 0.4))
    res = camera_ik(robot, eye, target, Obstacles.from_meshes([_floor(), ("crate", *crate.triangles())]))
    assert not res.success and res.reason.startswith("collision: base_link with crate")
    # a post that only the stowed hand (in front of the column) hits at pan 0: another base yaw works
    free = camera_ik(robot, eye, target)
    palm = robot.world_from_palm(free.state)[:3, 3]
    post = Box("post", tuple(palm), (0.04, 0.04, 0.04))
    obs = Obstacles.from_meshes([_floor(), ("post", *post.triangles())])
    assert check(robot, free.state, obs)
    res = camera_ik(robot, eye, target, obs)
    assert res.success and abs(res.state.joints["head_pan_joint"]) > 0.1
    assert check(robot, res.state, obs) == []
    assert _camera_errors(robot, res.state, eye, target)[0] < 0.005
    # the eye inside a wall
    wall = Box("wall_0", (0.7, 0.0, 1.25), (0.1, 3.0, 2.5))
    res = camera_ik(robot, eye, target, Obstacles.from_meshes([_floor(), ("wall_0", *wall.triangles())]))
    assert not res.success and "wall_0" in res.reason


# ------------------------------------------------------------------ touch
def _feasible_targets(robot, start, n, seed=0, standoff=0.10):
    """Palm poses from FK of random moderate arm configurations (collision-free)."""
    rng = np.random.default_rng(seed)
    ranges = {"arm_lift_joint": (0.05, 0.6), "arm_flex_joint": (-2.0, -0.6), "arm_roll_joint": (-1.0, 1.0),
              "wrist_flex_joint": (-1.2, 0.2), "wrist_roll_joint": (-1.0, 1.0)}
    pts, apps, states = [], [], []
    while len(pts) < n:
        s = start.with_(**{j: rng.uniform(*r) for j, r in ranges.items()})
        if check(robot, s):
            continue
        T = robot.world_from_palm(s)
        a = T[:3, :3] @ robot.approach_axis_local
        pts.append(T[:3, 3] + standoff * a)
        apps.append(a)
        states.append(s)
    return np.array(pts), np.array(apps), states


def _start(robot):
    return robot.stow_state(base=(0.5, -0.3, 0.7)).with_(arm_lift_joint=0.3, head_tilt_joint=-0.4)


def test_touch_ik_round_trip(robot):
    start = _start(robot)
    P, A, _ = _feasible_targets(robot, start, 12)
    ok = 0
    for p, a in zip(P, A):
        res = touch_ik(robot, p, a, standoff_m=0.10, start=start, approach_cone_rad=0.0)
        if not res.success:
            continue
        ok += 1
        T = robot.world_from_palm(res.state)
        assert np.linalg.norm(T[:3, 3] - (p - 0.10 * a)) < 0.005
        assert _angle(robot.palm_approach(res.state), a) < math.radians(0.5)
        assert robot.within_limits(res.state)
        assert res.state.base == start.base  # base fixed
        for j in ("head_pan_joint", "head_tilt_joint"):
            assert res.state.joints[j] == start.joints[j]
    assert ok >= 10


def test_touch_ik_out_of_reach_and_limits(robot):
    start = _start(robot)
    T = robot.world_from_link(start, "base_link")
    fwd = T[:3, 0]
    p = T[:3, 3] + 1.5 * fwd + np.array([0, 0, 0.7])
    res = touch_ik(robot, p, fwd, start=start)
    assert not res.success and res.reason.startswith("out of reach"), res.reason
    assert res.position_error_m > 0.005
    # the same target with a free base is reachable
    res = touch_ik(robot, p, fwd, start=start, free_joints=ARM + ("base_x", "base_y", "base_yaw"))
    assert res.success, res.reason
    assert np.linalg.norm(robot.world_from_palm(res.state)[:3, 3] - (p - 0.1 * fwd)) < 0.005


def test_touch_ik_obstacles(robot):
    start = _start(robot)
    P, A, _ = _feasible_targets(robot, start, 6, seed=4)
    i = next(k for k in range(len(P)) if touch_ik(robot, P[k], A[k], start=start).success)
    p, a = P[i], A[i]
    palm = p - 0.10 * a
    # the target inside a wall: the palm's standoff position is in the wall
    wall = Box("wall_1", tuple(palm), (0.3, 0.3, 0.3))
    res = touch_ik(robot, p, a, start=start, obstacles=Obstacles.from_meshes([_floor(), ("wall_1", *wall.triangles())]))
    assert not res.success and res.reason.startswith("collision:") and "wall_1" in res.reason
    # a thin "human" surface at the target (10 cm beyond the palm) is fine
    u = np.cross(a, [0.0, 0.0, 1.0]) if abs(a[2]) < 0.9 else np.cross(a, [1.0, 0.0, 0.0])
    u /= np.linalg.norm(u)
    w = np.cross(a, u)
    g = np.linspace(-0.15, 0.15, 16)
    pts = np.array([p + x * u + y * w for x in g for y in g])
    obs = Obstacles.from_points([("human", pts)])
    res = touch_ik(robot, p, a, start=start, obstacles=obs)
    assert res.success, res.reason
    # ... unless the margin reaches it
    res = touch_ik(robot, p, a, start=start, obstacles=obs, standoff_m=0.005)
    assert not res.success and "human" in res.reason


def _tilted(a, deg, k):
    """``a`` turned by ``deg`` about the k-th of 4 directions perpendicular to it."""
    u = np.cross(a, [0.0, 0.0, 1.0]) if abs(a[2]) < 0.9 else np.cross(a, [1.0, 0.0, 0.0])
    u /= np.linalg.norm(u)
    w = np.cross(a, u)
    phi = k * math.pi / 2
    axis = math.cos(phi) * u + math.sin(phi) * w
    t = math.radians(deg)
    return math.cos(t) * a + math.sin(t) * np.cross(axis, a)


def _cone_targets(robot, start, n=3, deg=20.0):
    """(point, requested approach) pairs whose exact approach the arm cannot take from ``start``
    while a palm pose with the ray through the point, ``deg`` off that approach, exists (FK)."""
    P, A, _ = _feasible_targets(robot, start, 8, seed=11)
    out = []
    for p, a in zip(P, A):
        for k in range(4):
            req = _tilted(a, deg, k)
            if not touch_ik(robot, p, req, start=start, approach_cone_rad=0.0).success:
                out.append((p, req))
                break
        if len(out) == n:
            break
    assert len(out) == n
    return out


def test_touch_ik_approach_cone(robot):
    start = _start(robot)
    targets = _cone_targets(robot, start)
    obs = Obstacles.from_meshes([_floor()])
    P, A = np.array([t[0] for t in targets]), np.array([t[1] for t in targets])
    for cone in (0.0, APPROACH_CONE_RAD):  # batched agrees with single, in and beyond the cone
        succ, states = touch_reachability(robot, start, P, A, obs, 0.10, None, approach_cone_rad=cone)
        assert succ.all() == (cone > 0) and succ.any() == (cone > 0)
        for k in range(len(P)):
            res = touch_ik(robot, P[k], A[k], 0.10, obs, start, approach_cone_rad=cone)
            assert res.success == bool(succ[k])
            if res.success:
                np.testing.assert_allclose(robot.q_vector(res.state), robot.q_vector(states[k]), atol=1e-9)
    for p, req in targets:
        exact = touch_ik(robot, p, req, start=start, approach_cone_rad=0.0)
        assert not exact.success and exact.reason.startswith("out of reach"), exact.reason
        res = touch_ik(robot, p, req, start=start)  # the default cone
        assert res.success, res.reason
        assert res.state.base == start.base  # the base stays fixed
        assert robot.within_limits(res.state)
        a = robot.palm_approach(res.state)
        np.testing.assert_allclose(res.approach, a, atol=1e-12)
        assert res.angle_error_rad == pytest.approx(_angle(a, req), abs=1e-9)
        assert math.radians(0.5) < res.angle_error_rad <= APPROACH_CONE_RAD
        # the FK palm ray goes through the point: palm centre at point - standoff * a
        palm = robot.world_from_palm(res.state)[:3, 3]
        assert np.linalg.norm(palm + 0.10 * a - p) < 0.005
        assert res.position_error_m == pytest.approx(np.linalg.norm(palm + 0.10 * a - p), abs=1e-9)
        d = p - palm
        assert np.linalg.norm(d - (d @ a) * a) < 0.005  # distance from the point to the ray
        # a cone narrower than the achieved angle fails, naming the cone
        narrow = touch_ik(robot, p, req, start=start, approach_cone_rad=0.5 * res.angle_error_rad)
        assert not narrow.success and "deg of the approach" in narrow.reason
    with pytest.raises(RobotError, match="approach_cone_rad"):
        touch_ik(robot, p, req, start=start, approach_cone_rad=-0.1)


@pytest.mark.parametrize("cone", [0.0, APPROACH_CONE_RAD])
def test_touch_reachability_agrees_with_touch_ik(robot, cone):
    start = _start(robot)
    P, A, _ = _feasible_targets(robot, start, 10, seed=7)
    rng = np.random.default_rng(1)
    # mix in infeasible ones: random points / directions near the robot
    Pr = robot.world_from_link(start, "base_link")[:3, 3] + rng.uniform([-1, -1, 0.2], [1, 1, 1.3], (10, 3))
    Ar = rng.normal(size=(10, 3))
    Ar /= np.linalg.norm(Ar, axis=1, keepdims=True)
    P, A = np.concatenate([P, Pr]), np.concatenate([A, Ar])
    crate = Box("crate", (0.9, -0.1, 0.45), (0.2, 0.2, 0.9))
    obs = Obstacles.from_meshes([_floor(), ("crate", *crate.triangles())])
    # and targets only the cone reaches
    C = _cone_targets(robot, start)
    P, A = np.concatenate([P, [c[0] for c in C]]), np.concatenate([A, [c[1] for c in C]])
    n = len(P)
    succ, states = touch_reachability(robot, start, P, A, obs, 0.10, None, approach_cone_rad=cone)
    assert succ.shape == (n,) and len(states) == n
    assert 2 <= succ[:10].sum() <= 8  # the crate blocks some of the feasible ones
    assert not succ[10:20].any()  # random points with random approach directions are not reachable
    assert not succ[20:].any()  # the cone targets: beyond the exact approach; the crate blocks them in the cone
    for k in range(n):
        res = touch_ik(robot, P[k], A[k], 0.10, obs, start, approach_cone_rad=cone)
        assert res.success == bool(succ[k]), (k, res.reason)
        if res.success:
            np.testing.assert_allclose(robot.q_vector(res.state), robot.q_vector(states[k]), atol=1e-9)
            np.testing.assert_allclose(res.approach, robot.palm_approach(states[k]), atol=1e-9)
        else:
            assert states[k] is None


def test_the_ik_cross_product_is_numpys_bit_for_bit():
    from pipeline.robot.ik import _cross

    rng = np.random.default_rng(3)
    for a_shape, b_shape in [((5, 3), (5, 3)), ((3,), (7, 3)), ((4, 2, 3), (4, 2, 3)), ((1, 3), (6, 3))]:
        a, b = rng.normal(size=a_shape) * 10.0 ** rng.integers(-3, 3), rng.normal(size=b_shape)
        assert np.array_equal(_cross(a, b), np.cross(a, b))


def test_first_of_each_row_is_numpys_unique_first_indices():
    from pipeline.robot.collision import first_of_each_row

    rng = np.random.default_rng(4)
    for n, c, hi in [(1, 3, 5), (7, 1, 2), (1000, 3, 4), (20000, 3, 40), (5000, 2, 3)]:
        k = rng.integers(-hi, hi, (n, c))
        assert np.array_equal(first_of_each_row(k), np.sort(np.unique(k, axis=0, return_index=True)[1]))
    assert first_of_each_row(np.zeros((0, 3), np.int64)).shape == (0,)


def test_fk_batch_caches_its_plan_per_link_set_without_changing_a_frame(robot):
    rng = np.random.default_rng(5)
    Q = np.c_[rng.uniform(-1, 1, (4, 3)), np.clip(rng.uniform(-1, 1, (4, len(robot.joint_names))),
                                                  robot.lower[3:], robot.upper[3:])]
    palm = robot.config.palm_link
    every = robot.fk_batch(Q)  # all links
    for links in ([palm], (palm,), (ln for ln in [palm])):  # a list, a tuple and a one-shot iterator
        out, frames = robot.fk_batch(Q, links, joint_frames=True)
        assert list(out) == [palm] and np.array_equal(out[palm], every[palm])
    with pytest.raises(RobotError, match="unknown link"):
        robot.fk_batch(Q, ["no_such_link"])
