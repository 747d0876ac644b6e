"""When the camera finds nobody, the loop localises the person with the LiDAR's legs (and the map)
before it fits: the initial estimate lands near the person instead of at a default depth in front of
the camera."""
from __future__ import annotations

import dataclasses

import numpy as np
import pytest

from pipeline.body import skeleton
from pipeline.loop.episode import EpisodeOptions, episode_spec, set_up_episode
from pipeline.loop.localise import Localisation, localise_person, placed_body
from pipeline.scene.resolve import resolve_scene
from pipeline.scene.robot_views import attach_robot
from pipeline.scene.sim_world import SimWorld
from pipeline.scene.spec import load_scene
from pipeline.sensing.detections import Detection2D


class NobodyDetector:
    """A detector that never finds anyone (BlazePose at 0.7 m, most of the time)."""

    name = "nobody"

    def detect(self, observation):
        w, h = observation.camera.intrinsics.width, observation.camera.intrinsics.height
        return Detection2D.empty(self.name, (w, h), "no person found")


@pytest.fixture(scope="module")
def scene(body_model):
    return attach_robot(resolve_scene(episode_spec(load_scene("standing"), start=0), body_model))


def _pelvis(joints):
    return joints[skeleton.EVAL_JOINT_NAMES.index("Pelvis")]


def test_legs_localise_a_standing_person(scene, body_model):
    world = SimWorld(scene, body_model)
    loc = localise_person(world, scene.robot_states[scene.spec.views[0].name], np.random.default_rng(0))
    assert loc is not None and loc.source == "legs"
    gt = _pelvis(scene.body.joints[0].double().numpy())
    assert np.linalg.norm(loc.xy - gt[:2]) < 0.12, (loc.xy, gt)


def test_the_placed_body_faces_the_robot(body_model):
    import torch

    p = placed_body(Localisation(np.array([1.0, 2.0]), "legs", {}), robot_xy=np.array([1.0, 1.0]))
    out = body_model(p.to(body_model.dtype))
    j = out.joints[0].double().numpy()
    names = skeleton.EVAL_JOINT_NAMES
    lr = j[names.index("L Hip")] - j[names.index("R Hip")]
    front = np.cross(lr, [0, 0, 1.0])  # a person facing -Y has the left hip at +X: front = (left - right) x up
    assert front[1] < -0.9 * np.linalg.norm(front)  # the robot is at -Y of the person
    assert np.allclose(_pelvis(j)[:2], [1.0, 2.0], atol=1e-4) and isinstance(p.transl, torch.Tensor)


@pytest.mark.parametrize("localise", [True, False])
def test_an_episode_that_sees_nobody_starts_near_the_person_when_it_localises(scene, body_model, localise):
    setup = set_up_episode(scene, body_model, EpisodeOptions(num_samples=8, touches=0))
    setup = dataclasses.replace(setup, detector=NobodyDetector())
    setup.loop.config = dataclasses.replace(setup.loop.config, localise=localise, active_camera=False, use_lidar=False)
    ep = setup.run(SimWorld(scene, body_model))
    gt = _pelvis(scene.body.joints[0].double().numpy())
    err = float(np.linalg.norm(_pelvis(ep.stage("initial").joints)[:2] - gt[:2]))
    if localise:
        assert ep.stage("initial").info["localised"]["source"] == "legs"
        assert err < 0.15, err
    else:
        assert "localised" not in ep.stage("initial").info
        assert err > 0.3, err


def test_a_touch_that_misses_becomes_free_space(scene, body_model):
    """Without localisation the estimate is a metre off, so the touches meet nothing: each miss's
    swept palm path (from the standoff point along the approach, for the distance moved) is kept as
    a FreeSpaceCapsule and fused; with the option off there is none."""
    runs = {}
    for on in (True, False):
        setup = set_up_episode(scene, body_model, EpisodeOptions(num_samples=8, touches=2))
        setup = dataclasses.replace(setup, detector=NobodyDetector())
        setup.loop.config = dataclasses.replace(setup.loop.config, localise=False, active_camera=False,
                                                use_lidar=False, miss_free_space=on)
        runs[on] = setup.run(SimWorld(scene, body_model))
    ep = runs[True]
    misses = [c for c in ep.contacts if not c["contact"].success and not str(c["contact"].reason).startswith("IK")]
    assert len(ep.free_space) == len(misses) and not runs[False].free_space
    default = SimWorld(scene, body_model).touch_standoff_m
    for c, cap in zip(misses, ep.free_space):
        t = c["contact"]
        assert c["standoff_m"] >= default  # the guarded move's start: never nearer than the scene's standoff
        np.testing.assert_allclose(cap.start, np.asarray(c["target"]) - c["standoff_m"] * t.approach, atol=1e-9)
        np.testing.assert_allclose(np.linalg.norm(cap.end - cap.start), t.travel_m, atol=1e-9)
        assert cap.radius == 0.04
    assert misses  # a metre off: the palm meets nothing
    # the fused estimate lies no deeper in the swept volumes than without the term
    final = ep.stage("touch").vertices
    assert min(cap.distance(final).min() for cap in ep.free_space) >= min(
            cap.distance(runs[False].stage("touch").vertices).min() for cap in ep.free_space) - 1e-6


@pytest.fixture(scope="module")
def sitting(body_model):
    return attach_robot(resolve_scene(episode_spec(load_scene("sitting"), start=0), body_model))


def _front(joints):
    names = skeleton.EVAL_JOINT_NAMES
    lr = joints[names.index("L Hip")] - joints[names.index("R Hip")]
    f = np.cross(lr, [0, 0, 1.0])[:2]  # (left - right) x up: the way the person faces
    return f / np.linalg.norm(f)


def test_on_a_chair_the_seat_localises_the_person_facing_away_from_the_backrest(sitting, body_model):
    """Told by the map that the person sits on a chair, the loop takes the chair's seat (not the legs:
    a seated person's shins stand in front of the seat) and the person faces away from the backrest;
    without that support the legs are used, as for a standing person."""
    from pipeline.sensing.detections import Support

    world = SimWorld(sitting, body_model)
    state = sitting.robot_states[sitting.spec.views[0].name]
    gt = sitting.body.joints[0].double().numpy()
    on_chair = localise_person(world, state, np.random.default_rng(0), support=Support("chair", 0.45))
    assert on_chair is not None and on_chair.source == "seat" and on_chair.detail["mesh"] == "chair_seat"
    assert np.linalg.norm(on_chair.xy - _pelvis(gt)[:2]) < 0.15, (on_chair.xy, _pelvis(gt))
    assert float(on_chair.facing @ _front(gt)) > 0.95, (on_chair.facing, _front(gt))
    legs = localise_person(world, state, np.random.default_rng(0))
    assert legs is not None and legs.source == "legs" and legs.facing is None
    # the shins: farther from the pelvis than the seat is
    assert np.linalg.norm(legs.xy - _pelvis(gt)[:2]) > np.linalg.norm(on_chair.xy - _pelvis(gt)[:2])
    # the placed body faces the chair's front, not the robot
    p = placed_body(on_chair, robot_xy=np.asarray(state.base[:2]))
    j = body_model(p.to(body_model.dtype)).joints[0].double().numpy()
    assert float(_front(j) @ on_chair.facing) > 0.999


def test_a_seated_person_nobody_sees_starts_as_the_priors_body_on_the_seat(sitting, body_model):
    """Nobody found at the start, the map's chair localises the person and the estimator settles its
    priors' body there (the sitting prior's mean pose on the seat, the feet on the floor): the start
    estimate is within a body part of the person, far nearer than without localising."""
    errs = {}
    for on in (True, False):
        setup = set_up_episode(sitting, body_model, EpisodeOptions(num_samples=8, touches=0))
        setup = dataclasses.replace(setup, detector=NobodyDetector())
        setup.loop.config = dataclasses.replace(setup.loop.config, localise=on, active_camera=False, use_lidar=False)
        ep = setup.run(SimWorld(sitting, body_model))
        st = ep.stage("initial")
        gt = sitting.body.joints[0].double().numpy()
        errs[on] = float(1000 * np.linalg.norm(st.joints - gt, axis=1).mean())
        if on:
            assert st.info["localised"]["source"] == "seat"
            assert np.linalg.norm(_pelvis(st.joints) - _pelvis(gt)) < 0.15
            feet = [skeleton.EVAL_JOINT_NAMES.index(n) for n in ("L Ankle", "R Ankle")]
            assert st.joints[feet, 2].max() < 0.2  # the feet on the floor, not hanging at a standing root's height
    assert errs[True] < 200 and errs[True] < 0.5 * errs[False], errs
