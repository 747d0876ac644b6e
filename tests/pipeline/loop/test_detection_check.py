"""A detection the map contradicts is not fitted: BlazePose at 0.7 m sometimes reports a whole,
confident skeleton of a person who is not where it is drawn (the body hallucinated small, as if
2-3 m away). The loop checks each detection's fit against where the LiDAR legs / the mapped seat
place the person and, when the pelvis lands more than ``LoopConfig.detection_gate_m`` away, refits
the start view from that place; still away, it drops the detection (the start view: the localised
prior's body; the chosen view: the start's estimate)."""
from __future__ import annotations

import dataclasses

import numpy as np
import pytest

from pipeline.body import skeleton
from pipeline.loop.closed_loop import LoopConfig
from pipeline.loop.episode import EpisodeOptions, episode_spec, set_up_episode
from pipeline.scene.resolve import resolve_scene
from pipeline.scene.robot_views import attach_robot
from pipeline.scene.sim_world import SimWorld
from pipeline.scene.spec import load_scene
from pipeline.sensing.detections import Detection2D, NUM_KEYPOINTS

GHOST_EXTRA_DEPTH_M = 2.0


class GhostDetector:
    """Finds the person, but draws all 17 keypoints where the body would project were it
    ``GHOST_EXTRA_DEPTH_M`` farther from the camera (the whole body, small, confident): the failure
    BlazePose shows on close-range views (results/robot-blazepose-seat, rob0038)."""

    name = "ghost"

    def detect(self, observation):
        cam = observation.camera
        w, h = cam.intrinsics.width, cam.intrinsics.height
        kp = observation.keypoints
        c = np.array([cam.intrinsics.cx, cam.intrinsics.cy])
        z = np.maximum(kp.depth, 0.05)[:, None]
        uv = c + (kp.uv - c) * z / (z + GHOST_EXTRA_DEPTH_M)
        inside = (uv[:, 0] >= 0) & (uv[:, 0] <= w - 1) & (uv[:, 1] >= 0) & (uv[:, 1] <= h - 1)
        conf = np.where(inside, 0.9, 0.0)
        assert conf.shape == (NUM_KEYPOINTS,)
        return Detection2D(self.name, uv, conf, bool(inside.any()), "ok", (w, h))


@pytest.fixture(scope="module")
def scene(body_model):
    return attach_robot(resolve_scene(episode_spec(load_scene("standing"), start=0), body_model))


def _pelvis(joints):
    return joints[skeleton.EVAL_JOINT_NAMES.index("Pelvis")]


def _start(scene, body_model, gate):
    setup = set_up_episode(scene, body_model, EpisodeOptions(num_samples=8, touches=0))
    setup = dataclasses.replace(setup, detector=GhostDetector())
    # the gate alone (the start view's second start, from the legs' place, is test_placed_start.py's)
    setup.loop.config = dataclasses.replace(setup.loop.config, detection_gate_m=gate, active_camera=False,
                                            use_lidar=False, placed_start=())
    return setup.run(SimWorld(scene, body_model))


def test_a_detection_the_legs_contradict_is_rejected_and_the_localised_prior_fitted(scene, body_model):
    gt = _pelvis(scene.body.joints[0].double().numpy())
    trusted = _start(scene, body_model, None)
    st = trusted.stage("initial")
    assert trusted.detections["initial"].person_found and "detection_check" not in st.info
    off = float(np.linalg.norm(_pelvis(st.joints)[:2] - gt[:2]))
    assert off > 0.6, off  # fitted as drawn, the ghost puts the person metres away

    gated = _start(scene, body_model, 0.4)
    st = gated.stage("initial")
    check = st.info["detection_check"]["initial"]
    assert check["rejected"] and check["source"] == "legs" and check["distance_m"] > 0.4
    assert check["distance_refit_m"] > 0.4  # refitted from the legs' place, the ghost pulls it away again
    assert check["keypoints"] == int((GhostDetector().detect(gated.observations["initial"]).confidence > 0).sum())
    det = gated.detections["initial"]
    assert not det.person_found and det.message.startswith("rejected:")
    err = float(np.linalg.norm(_pelvis(st.joints)[:2] - gt[:2]))
    assert err < 0.15, err
    assert len(gated.timings["fit_s"]) == 3  # the ghost's fit, from the legs' place, the localised prior's


def test_a_detection_the_map_agrees_with_is_kept(scene, body_model):
    """The simulated detector's keypoints of the real person pass the check unchanged."""
    setup = set_up_episode(scene, body_model, EpisodeOptions(num_samples=8, touches=0))
    setup.loop.config = dataclasses.replace(setup.loop.config, active_camera=False, use_lidar=False,
                                            place_sigma_m=0.1)
    ep = setup.run(SimWorld(scene, body_model))
    check = ep.stage("initial").info["detection_check"]["initial"]
    assert ep.detections["initial"].person_found and not check["rejected"]
    assert check["distance_m"] < 0.4 and len(ep.timings["fit_s"]) == 1  # (placed_start: the seat only)
    # with LoopConfig.place_sigma_m set, the legs' place went into the fit as the root's prior
    assert ep.stage("initial").info["localised"]["place_sigma_m"] == 0.1
    assert LoopConfig().place_sigma_m is None  # off by default (session 24: no gain measured)
    with pytest.raises(ValueError, match="place_sigma_m"):
        dataclasses.replace(setup.loop.config, place_sigma_m=-0.1)


@pytest.fixture(scope="module")
def sitting(body_model):
    return attach_robot(resolve_scene(episode_spec(load_scene("sitting"), start=0), body_model))


def test_a_seated_persons_detection_is_checked_against_the_seat_with_the_seats_gate(sitting, body_model):
    """On a chair the map's seat is the place, and the tighter seat gate applies (a seated pelvis
    lies within ~0.1 m of the seat's centre): the ghost's seated body is dropped for the seat's."""
    setup = set_up_episode(sitting, body_model, EpisodeOptions(num_samples=8, touches=0))
    setup = dataclasses.replace(setup, detector=GhostDetector())
    setup.loop.config = dataclasses.replace(setup.loop.config, active_camera=False, use_lidar=False)
    assert setup.loop.config.seat_gate_m < setup.loop.config.detection_gate_m
    ep = setup.run(SimWorld(sitting, body_model))
    st = ep.stage("initial")
    check = st.info["detection_check"]["initial"]
    assert check["source"] == "seat" and check["rejected"]
    assert check["distance_refit_m"] > setup.loop.config.seat_gate_m
    assert f"(gate {setup.loop.config.seat_gate_m:.2f} m)" in ep.detections["initial"].message
    gt = _pelvis(sitting.body.joints[0].double().numpy())
    assert float(np.linalg.norm(_pelvis(st.joints)[:2] - gt[:2])) < 0.15


def test_a_fit_at_the_place_but_at_a_height_no_person_has_there_is_contradicted(body_model):
    """The rule alone (no episode): the pelvis over the legs' place is kept at a standing height and
    crouched 0.5 m below it, and rejected 0.5 m above it (a BlazePose view's keypoints once lifted a
    standing fit to 1.42 m, 0.37 m from the legs: inside the horizontal gate); the record names the
    height offset."""
    from types import SimpleNamespace

    from pipeline.loop.closed_loop import ClosedLoop
    from pipeline.loop.localise import ROOT_HEIGHT_M, Localisation

    loop = ClosedLoop(body_model, estimator=None, config=LoopConfig())
    det = Detection2D("simulated", np.full((NUM_KEYPOINTS, 2), 300.0), np.full(NUM_KEYPOINTS, 0.9), True, "ok",
                      (640, 480))

    def check(pelvis_z):
        ep = SimpleNamespace(localisation=Localisation(np.array([1.0, 2.0]), "legs", {}),
                             detections={"camera": det}, evidence=[SimpleNamespace(detection=det)])
        joints = np.zeros((len(skeleton.EVAL_JOINT_NAMES), 3))
        joints[skeleton.EVAL_JOINT_NAMES.index("Pelvis")] = [1.1, 2.0, pelvis_z]
        info = {}
        off = loop._contradicted(ep, SimpleNamespace(joints=joints), info, "camera", reject=False)
        return off, info["detection_check"]["camera"]

    off, rec = check(ROOT_HEIGHT_M["legs"] - 0.1)
    assert not off and rec["distance_m"] == pytest.approx(0.1) and rec["height_offset_m"] == pytest.approx(-0.1)
    assert not check(ROOT_HEIGHT_M["legs"] - 0.5)[0]
    off, rec = check(ROOT_HEIGHT_M["legs"] + 0.5)
    assert off and rec["height_offset_m"] == pytest.approx(0.5) and not rec["rejected"]
    loop.config = dataclasses.replace(loop.config, height_gate_m=None)
    assert not check(ROOT_HEIGHT_M["legs"] + 0.5)[0]
    with pytest.raises(ValueError, match="height_gate_m"):
        LoopConfig(height_gate_m=0.0)
    with pytest.raises(ValueError, match="unseen_view_distances_m"):
        LoopConfig(unseen_view_distances_m=(1.4, 0.0))
    with pytest.raises(ValueError, match="view_map_occlusion"):
        LoopConfig(view_map_occlusion="sometimes")
    with pytest.raises(ValueError, match="step_back"):
        LoopConfig(step_back="never")
    with pytest.raises(ValueError, match="view_points"):
        LoopConfig(view_points="joints")
    with pytest.raises(ValueError, match="unseen_place_sigma_m"):
        LoopConfig(unseen_place_sigma_m=-0.1)


class NobodyDetector:
    """Finds no one (BlazePose's usual answer at 0.7 m)."""

    name = "nobody"

    def detect(self, observation):
        i = observation.camera.intrinsics
        return Detection2D.empty(self.name, (i.width, i.height), "no person found")


def test_a_body_settled_where_nobody_was_seen_spreads_over_the_localisation_not_the_room(sitting, body_model):
    """Nobody seen on a chair: the priors' body is settled on the mapped seat, facing away from the
    backrest, and its posterior knows where that came from (``LoopConfig.settled_place_sigma_m``,
    ``settled_facing_sigma_rad``): the samples' pelvis stays within ~0.1 m of the seat and their
    heading within ~20 deg, where the estimator's own priors (1 m, 180 deg) let them roam."""
    def start(**over):
        setup = set_up_episode(sitting, body_model, EpisodeOptions(num_samples=32, touches=0))
        setup = dataclasses.replace(setup, detector=NobodyDetector())
        setup.loop.config = dataclasses.replace(setup.loop.config, active_camera=False, use_lidar=False, **over)
        return setup.run(SimWorld(sitting, body_model)).stage("initial")

    held, free = start(), start(settled_place_sigma_m=None, settled_facing_sigma_rad=None)
    assert held.info["localised"]["source"] == "seat" and "facing" in held.info["localised"]
    np.testing.assert_allclose(held.joints, free.joints, atol=0.02)  # the same settled body
    i = skeleton.EVAL_JOINT_NAMES.index

    def spread(st):
        xy = st.sample_joints[:, i("Pelvis"), :2]
        lr = st.sample_joints[:, i("L Hip"), :2] - st.sample_joints[:, i("R Hip"), :2]
        yaw = np.unwrap(np.arctan2(lr[:, 1], lr[:, 0]))
        return float(np.linalg.norm(xy.std(0))), float(np.degrees(yaw.std()))

    (d_held, a_held), (d_free, a_free) = spread(held), spread(free)
    assert d_held < 0.15 < d_free and a_held < 25.0 < a_free, (d_held, a_held, d_free, a_free)
    with pytest.raises(ValueError, match="settled_facing_sigma_rad"):
        LoopConfig(settled_facing_sigma_rad=0.0)


def test_a_place_found_before_anyone_was_seen_stays_in_the_later_fits(body_model):
    """``LoopConfig.unseen_place_sigma_m``: nobody in the start view, the person localised on a seat;
    a later fit whose views hold a detection keeps the seat as the root's prior (without the facing:
    the keypoints tell that); with the option off it drops it. A person seen at the start: unchanged."""
    from pipeline.camera import Camera, Intrinsics
    from pipeline.loop.closed_loop import ClosedLoop, _EpisodeState
    from pipeline.loop.localise import Localisation
    from pipeline.sensing.detections import Evidence, Support

    cam = Camera(Intrinsics(500.0, 500.0, 320.0, 240.0, 640, 480), np.eye(4))
    nobody = Detection2D.empty("simulated", (640, 480))
    seen = dataclasses.replace(nobody, confidence=np.ones(NUM_KEYPOINTS), person_found=True, message="")
    chair = Support("chair", height_m=0.45)
    loc = Localisation(np.array([1.0, 2.0]), "seat", {}, facing=np.array([0.0, -1.0]))

    def support(start, fit_views, **over):
        loop = ClosedLoop(body_model, estimator=None, config=LoopConfig(support_hint=chair, **over))
        ep = _EpisodeState(None, None, None, np.random.default_rng(0), localisation=loc, support=chair,
                           detections={"initial": start})
        return loop._fit_support(ep, [Evidence(d, cam) for d in fit_views])

    settled = support(nobody, [nobody])  # the settled body's fit: place and facing
    assert settled.place_xy == (1.0, 2.0) and settled.facing_xy is not None
    assert support(nobody, [nobody, seen], unseen_place_sigma_m=None) is chair  # off: a detection drops it
    kept = support(nobody, [nobody, seen], unseen_place_sigma_m=0.1)
    assert kept.place_xy == (1.0, 2.0) and kept.place_sigma_m == 0.1 and kept.facing_xy is None
    assert support(seen, [seen, seen], unseen_place_sigma_m=0.1) is chair
