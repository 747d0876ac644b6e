"""The touch's choice and guarded move (issue 12, item 2): no attempt is an unreached IK, the
guarded move covers the samples' depth interval (capped), the miss's free space starts where the
palm did."""
from __future__ import annotations

import numpy as np
import pytest

from pipeline.loop import active_measurement as am
from pipeline.loop.closed_loop import BASE_DOFS, ClosedLoop, Stage
from pipeline.loop.episode import episode_spec
from pipeline.robot.ik import touch_reachability
from pipeline.scene.placement import Box
from pipeline.scene.resolve import resolve_scene
from pipeline.scene.robot_views import assist_trajectory, attach_robot
from pipeline.scene.sensors import simulate_touch
from pipeline.scene.sim_world import SimWorld
from pipeline.scene.spec import TouchSpec, load_scene
from pipeline.visibility.ground_truth import INSTANCE_IDS
from pipeline.visibility.raycast import RayCaster


def test_the_guarded_move_finds_a_surface_15_cm_behind_the_estimate():
    """The estimate puts the target at z = 0.70 (a palm coming down); the samples say the surface
    is 15 cm lower (0.15 +- 0.01 m beyond). The default move (0.10 m standoff, 0.20 m travel)
    ends 0.10 m beyond the target and misses; the guarded move over the samples' interval
    (plus the 5 cm margin) reaches the body."""
    body = Box("body", (0.0, 0.0, 0.45), (0.4, 0.4, 0.2)).triangles()  # top at z = 0.55
    caster = RayCaster([body])
    point, down = np.array([0.0, 0.0, 0.70]), np.array([0.0, 0.0, -1.0])
    rng = np.random.default_rng(3)
    samples = point + np.c_[rng.normal(0, 0.01, (64, 2)), -0.15 + rng.normal(0, 0.01, 64)]
    spec = TouchSpec(noise_sigma_m=0.0)
    start = point - spec.standoff_m * down
    assert not simulate_touch(caster, [INSTANCE_IDS["human"]], start, down, spec, np.random.default_rng(0)).success
    standoff, travel = am.guarded_move(samples, point, down, spec.standoff_m, spec.max_travel_m)
    assert standoff == spec.standoff_m  # no sample in front of the target: the default standoff
    assert 0.10 + 0.15 + 0.05 < travel < 0.10 + 0.15 + 0.05 + 0.03
    c = simulate_touch(caster, [INSTANCE_IDS["human"]], point - standoff * down, down, spec,
                       np.random.default_rng(0), max_travel_m=travel)
    assert c.success and abs(c.point_true[2] - 0.55) < 1e-6


def test_the_guarded_move_is_capped_and_never_shorter_than_the_default():
    point, a = np.zeros(3), np.array([1.0, 0.0, 0.0])
    near = np.c_[np.linspace(-0.01, 0.01, 40), np.zeros((40, 2))]
    assert am.guarded_move(near, point, a, 0.10, 0.20) == (0.10, 0.20)
    # samples 0.3 m in front and 0.5 m behind the target: both caps hold
    wide = np.c_[np.linspace(-0.3, 0.5, 40), np.zeros((40, 2))]
    s, t = am.guarded_move(wide, point, a, 0.10, 0.20)
    assert s == am.GUARD_MAX_STANDOFF_M == 0.25 and t == am.GUARD_MAX_TRAVEL_M == 0.35
    # in front by 0.12 m: the palm starts farther out, the travel covers the rest
    front = np.c_[np.linspace(-0.12, 0.0, 40), np.zeros((40, 2))]
    s, t = am.guarded_move(front, point, a, 0.10, 0.20)
    lo, hi = -0.12 * 0.975, -0.12 * 0.025  # the 2.5 and 97.5 % points of the depths
    assert s == pytest.approx(-lo + 0.05) and t == pytest.approx(0.20 + (s - 0.10))  # the reach past the point kept
    assert t > s + hi + 0.05


def test_the_travel_cap_is_a_loop_setting():
    """``LoopConfig.touch_max_travel_m``: the guarded move's cap (default the module's 0.35 m,
    docs/robot.md), validated; a longer cap lets the same wide samples' move reach farther."""
    from pipeline.loop.closed_loop import LoopConfig

    assert LoopConfig().touch_max_travel_m == am.GUARD_MAX_TRAVEL_M == 0.35
    for bad in (0.0, -0.1, float("nan"), "0.4"):
        with pytest.raises(ValueError, match="touch_max_travel_m"):
            LoopConfig(touch_max_travel_m=bad)
    point, a = np.zeros(3), np.array([1.0, 0.0, 0.0])
    wide = np.c_[np.linspace(-0.3, 0.5, 40), np.zeros((40, 2))]
    assert am.guarded_move(wide, point, a, 0.10, 0.20, max_travel_m=0.45) == (0.25, 0.45)
    assert LoopConfig().touch_ik_retries == 0
    for bad in (-1, 1.5, True, "2"):
        with pytest.raises(ValueError, match="touch_ik_retries"):
            LoopConfig(touch_ik_retries=bad)


def test_the_touch_plans_with_the_samples_spread_scaled():
    """``touch_spread_scale`` k: the touch reads each sample's offset from the ML times k (1: the
    samples as they are, the same array); the guarded move then covers the k-times wider depth
    interval, and P(contact) of a target the narrow samples all agree on drops."""
    from pipeline.body.model import BodyParams
    from pipeline.loop import am_rules
    from pipeline.loop.closed_loop import LoopConfig

    rng = np.random.default_rng(5)
    ml = np.zeros((4, 3))
    samples = ml[None] + np.c_[rng.normal(0, 0.01, (64, 4, 2)).reshape(-1, 2), rng.normal(0.06, 0.02, 256)].reshape(64, 4, 3)
    empty = BodyParams(*(np.zeros((1, n)) for n in (1, 1, 1, 1)))
    cur = Stage("camera", empty, np.zeros((17, 3)), ml, np.zeros(4), sample_vertices=samples.astype(np.float32))
    loop1 = ClosedLoop.__new__(ClosedLoop)
    loop1.config = LoopConfig(touch_spread_scale=1.0)
    assert loop1._touch_samples(cur, samples) is samples
    assert LoopConfig().touch_spread_scale == 6.0  # the default (docs/robot.md: the calibration it comes from)
    with pytest.raises(ValueError, match="touch_spread_scale"):
        LoopConfig(touch_spread_scale=0.0)
    loop3 = ClosedLoop.__new__(ClosedLoop)
    loop3.config = LoopConfig(touch_spread_scale=3.0)
    wide = loop3._touch_samples(cur, samples)
    assert np.allclose(wide - ml[None], 3.0 * (samples - ml[None]))
    down = np.array([0.0, 0.0, 1.0])  # "beyond the target" is +z here
    _, t1 = am.guarded_move(samples[:, 0], ml[0], down, 0.10, 0.20)
    _, t3 = am.guarded_move(wide[:, 0], ml[0], down, 0.10, 0.20)
    # the samples put the surface 6 +- 2 cm beyond: the move reaches ~10 cm past the target (+ 5 cm
    # margin); scaled by 3 (18 +- 6 cm) it would reach 45 cm past: the cap holds it at 0.35 m
    assert 0.22 < t1 < 0.28 and t3 == am.GUARD_MAX_TRAVEL_M
    normals = np.tile(-down, (4, 1))  # outward: the palm moves along +z
    p1 = am_rules.contact_probability(samples, ml, normals, 0.10, 0.20)
    p3 = am_rules.contact_probability(wide, ml, normals, 0.10, 0.20)
    assert (p1 > 0.9).all() and (p3 < p1).all()


@pytest.fixture(scope="module")
def aid(body_model):
    spec = episode_spec(load_scene("standing-aid"), start=0)
    return attach_robot(resolve_scene(spec, body_model))


def test_a_waypoint_is_only_chosen_where_the_touch_ik_reaches(aid, body_model):
    """Standing aid: the task path's waypoints ranked by sigma, the first the touch IK reaches from
    the camera step's pose (free base + arm, against the map and the estimated person) is chosen,
    with its IK state; every waypoint ranked above it is out of reach, and the world's touch from
    the choice's state is not an IK failure."""
    world = SimWorld(aid, body_model)
    loop = ClosedLoop(body_model, estimator=None)
    verts = aid.human_vertices
    rng = np.random.default_rng(0)
    sigma = rng.random(len(verts))
    cur = Stage("tmp", None, np.zeros((17, 3)), verts, sigma)
    path = assist_trajectory(aid)
    start = aid.robot_states[aid.spec.views[0].name]
    free = BASE_DOFS + tuple(world.robot.config.touch_free_joints)
    choice = loop._choose_on_path(world, cur, path, np.zeros((0, 3)), start, free)
    assert choice is not None and choice.state is not None
    waypoints, a = path
    targets = np.asarray(waypoints) + world.touch_standoff_m * a
    k = int(np.argmin(np.linalg.norm(targets - choice.point, axis=1)))
    # the scores of the waypoints (as the choice computes them), those ranked above the choice
    from pipeline.loop.closed_loop import _ray_hits

    scores = []
    for w in np.asarray(waypoints):
        i = _ray_hits(verts, w, a, world.touch_standoff_m + world.touch_travel_m)
        scores.append(sigma[i] if i >= 0 else -1.0)
    above = [j for j in range(len(targets)) if scores[j] > scores[k]]
    if above:
        ok, _ = touch_reachability(world.robot, start, targets[above], np.repeat(a[None], len(above), 0),
                                   loop._touch_obstacles(world, cur), world.touch_standoff_m, free)
        assert not ok.any()
    contact, ik = world.touch(choice.point, choice.approach, np.random.default_rng(0), state=choice.state,
                              free_joints=free)
    assert ik.success and not contact.reason.startswith("IK")
