"""The closed loop against the simulated world (exact ray casts, no RGB: the simulated detector
reads the ground truth), end to end: every stage runs, measurements come from real casts, the
errors of every stage are pinned and the chosen view is checked against eq. 6 recomputed exactly."""
from __future__ import annotations

import numpy as np
import pytest

import pins

from pipeline.body import skeleton
from pipeline.evaluation.episodes import stage_metrics
from pipeline.loop.closed_loop import ClosedLoop, LoopConfig
from pipeline.sensing.detections import Detection2D
from pipeline.estimation.estimator import CameraEstimator
from pipeline.visibility.ground_truth import INSTANCE_IDS
from pipeline.estimation.prior import default_pose_prior
from pipeline.scene.resolve import view_eye_target
from pipeline.scene.spec import ViewSpec, load_scene
from pipeline.sensing.simulated_detector import SimulatedDetector
from studio.scene_build import build_resolved
from pipeline.scene.sim_world import SimWorld


class NobodyDetector:
    """A detector that never finds anyone (BlazePose at 0.7 m)."""

    name = "nobody"

    def detect(self, observation) -> Detection2D:
        i = observation.camera.intrinsics
        return Detection2D.empty("nobody", (i.width, i.height), "nobody: no person found")


@pytest.fixture(scope="module")
def setup(body_model):
    from pipeline.body import skeleton

    model = body_model
    resolved = build_resolved(load_scene("standing"), model)
    world = SimWorld(resolved, model)
    joints = skeleton.joints_by_name(resolved.body.joints[0])
    eye, target = view_eye_target(ViewSpec(name="s", azimuth_deg=0.0, height_m=1.0, distance_m=0.7), resolved.spec,
                                  resolved.placement.translation, joints)
    plan = world.plan_view(eye, target)
    assert plan.success, plan.reason
    estimator = CameraEstimator(model, prior=default_pose_prior("standing"))
    return model, resolved, world, plan.state, estimator


def _run(setup, detector, **cfg):
    model, resolved, world, start, estimator = setup
    cfg = {"num_touches": 2, **cfg}
    config = LoopConfig(num_samples=16, touch_base="free", support_hint="floor", seed=0, **cfg)
    return ClosedLoop(model, estimator, config).run(world, detector, start)


# seed 0, S = 16, 2 touches, one torch thread (tests/conftest.py): all-joint error [mm] per stage
STAGES = ["initial", "camera", "touch", "lidar", "final"]
# the fit reads the simulated segmenter's degraded mask (never the ground truth's): its start view at
# 0.7 m is 135 mm off (26 mm with the exact mask before); the chosen view brings it to ~21 mm
# touches (session 6): the guarded move over the samples' depth interval and the 4 cm palm disc: touch row
# 19.81 -> 17.86 mm
# re-pinned session 7 (machine, not method: tests/studio/test_evaluate.py); one entry per kind of machine (tests/pins.py)
# session 20, the upright hinge (EstimatorConfig.upright_free_deg): (123.14, 22.18, 21.49, 18.63, 18.63) -> below on
# the AMD; the Intel Xeon's (134.77, 20.63, 17.85, 17.31, 17.31) were without it and are removed (it warns there)
# session 25, fusion holds the body to the map's support (the feet on the floor): (107.32, 36.48, 37.31, 38.45, 38.45)
# -> below (results/README.md, session 25)
# session 28, the view score on the keypoints with a step back weighed every time (LoopConfig.view_points, step_back):
# (107.32, 36.48, 37.94, 38.38, 38.38) -> below on the AVX-512 AMD (the chosen view at 1.4 m); other machines warn until pinned
SIMULATED_ALL = pins.expected({"AuthenticAMD/AVX512": (107.32, 32.25, 31.93, 27.05, 27.05)})
# nobody found: the loop localises the person by the LiDAR's legs first (1.3 m off without)
# (its touch misses: the swept palm paths are free space, fused: +12 mm at the touch row here)
# session 22: the estimator settles its priors' body at the localised place (the standing prior's mean pose, the feet
# on the floor) instead of keeping the neutral body the loop placed: AMD (120.74, 120.74, 132.44, 121.74, 121.74) ->
# below; the Intel Xeon's (120.74, 120.74, 132.44, 121.22, 121.22) were without it and are removed (it warns there)
# session 25, the settled body's posterior spreads over the legs' place (0.1 m), fusion holds the feet on the
# floor: (72.95, 72.82, 88.99, 77.73, 77.73) -> below
# session 26: the robot may step back when nobody is seen (LoopConfig.unseen_view_distances_m; the detector finds
# nobody from 2 m either here): (72.95, 72.82, 73.54, 74.86, 74.86) -> below on the AVX-512 AMD (sessions 7-25 were
# AVX2 machines; their entry is not remeasured: they warn until pinned)
NOBODY_ALL = pins.expected({"AuthenticAMD/AVX512": (72.95, 72.82, 74.99, 75.25, 75.25)})
BAND = {"rel": 0.03, "abs": 1.0}  # float differences between machines, not a change of method


@pytest.fixture(scope="module")
def simulated_episode(setup):
    return _run(setup, SimulatedDetector(seed=0))


def _all_joint_errors(setup, ep) -> list[float]:
    gt = setup[1].body.joints[0].double().numpy()
    return [rec["errors_mm"]["All"] for rec in stage_metrics(ep, gt)["stages"]]


def test_episode_runs_every_stage_with_real_measurements(setup, simulated_episode):
    model, resolved, world, start, _ = setup
    ep = simulated_episode
    assert [s.name for s in ep.stages] == STAGES
    gt = resolved.body.joints[0].double().numpy()
    m = stage_metrics(ep, gt)
    for rec in m["stages"]:
        assert set(rec["errors_mm"]) == {"Head", "Pelvis", "R Wrist", "L Wrist", "R Ankle", "L Ankle", "All"}
        assert np.isfinite(rec["mpjpe_mm"]) and np.isfinite(rec["pa_mpjpe_mm"])
    assert ep.view_reachable[ep.view_chosen]
    # touches were real casts; the measured points are what was fused: the contacts on the person
    # away from the map, and the LiDAR's leg points, which are body points (ground truth of the cast)
    # (a palm that lands on the floor or furniture is flagged as on the map and not fused)
    for c in ep.contacts:
        if c["contact"].success:
            assert c["contact"].hit_instance == INSTANCE_IDS["human"] or c["on_map"], c
    fused = [c for c in ep.contacts if c["contact"].success and not c["on_map"]]
    assert ep.legs is not None and ep.legs.leg_mask.sum() > 0
    assert np.all(ep.scan.hit_instance[ep.legs.leg_mask] == INSTANCE_IDS["human"])
    pts = ep.measurements.points
    assert len(pts) == len(fused) + int(ep.legs.leg_mask.sum())
    np.testing.assert_array_equal(pts[len(fused):], ep.scan.points_world[ep.legs.leg_mask])

    def mean_dist(stage):
        v = stage.vertices
        return np.mean([np.min(np.linalg.norm(v - p, axis=1)) for p in pts])

    # measurements fused: the final pose's surface lies closer to them than the camera stage's
    assert mean_dist(ep.stage("final")) < mean_dist(ep.stage("camera"))


def test_episode_numbers(setup, simulated_episode):
    """The standing episode's errors, pinned; the active camera halves the start view's error
    (README: "the active camera lowers the error")."""
    errs = _all_joint_errors(setup, simulated_episode)
    pins.check("closed-loop standing episode", errs, SIMULATED_ALL, BAND)
    assert errs[1] < 0.6 * errs[0]
    # a person found at the start: the candidates are the 0.7, 1.4 and 2.0 m circles (step_back "always")
    assert len(simulated_episode.view_candidates) == 72
    # the touches and the LiDAR do not undo it (session 20, the upright hinge: 36.5 -> 38.4 on this episode, one
    # of its touches lands on the floor, flagged on the map and not fused; before 22.2 -> 18.6)
    assert errs[-1] <= errs[1] + 2.5


def test_the_chosen_view_maximises_the_exact_view_score(setup, simulated_episode):
    """Eq. 6 recomputed without the loop's code: exact Embree visibility of the initial ML mesh from
    each candidate's free look-at camera, weighted by the initial sigma_mesh. The loop's z-buffer
    scores agree with it (the z-buffer counts a few more silhouette vertices), the chosen view is
    (within 5 %) the exact best among the reachable ones, and it sees far more uncertainty than
    the start view."""
    from pipeline.visibility.ground_truth import vertex_visibility
    from pipeline.visibility.raycast import RayCaster

    model, resolved, world, start, _ = setup
    ep = simulated_episode
    init = ep.stage("initial")
    V, F = init.vertices, np.asarray(model.faces)
    caster = RayCaster([(V, F)])
    intr = ep.observations["initial"].camera.intrinsics
    exact = np.array([vertex_visibility(c.camera(intr), caster, V).astype(float) @ init.sigma
                      for c in ep.view_candidates])
    ratio = ep.view_scores / exact
    # the 0.7 m circle (the first 24); from 1.4 and 2.0 m a vertex covers fewer of the 1/4-resolution
    # z-buffer's pixels and the silhouette's count grows (up to +44 % here)
    assert np.all((ratio[:24] > 0.95) & (ratio[:24] < 1.25)), ratio[:24].round(3)
    assert np.all((ratio > 0.95) & (ratio < 1.5)), ratio.round(3)
    reach = ep.view_reachable
    assert exact[ep.view_chosen] >= 0.95 * exact[reach].max()
    start_score = vertex_visibility(ep.observations["initial"].camera, caster, V).astype(float) @ init.sigma
    assert exact[ep.view_chosen] > 2.0 * start_score
    # the robot took the chosen view: its second image is from (close to) that candidate's eye
    cam2 = ep.observations["camera"].camera
    assert np.linalg.norm(cam2.position - ep.view_candidates[ep.view_chosen].eye) < 0.01


def test_a_detector_that_finds_nobody_does_not_crash_the_loop(setup):
    """Prior only (no keypoints, no silhouette), but the loop localises the person by the LiDAR's legs
    and the map before it fits, and the estimator settles its priors' body there: the estimate starts
    73 mm off (all joints) instead of 1.3 m (the prior in front of the camera; 121 mm before session
    22), and the rest of the loop does not undo it (the missed touch's free space costs a little)."""
    ep = _run(setup, NobodyDetector(), num_touches=1)
    assert not ep.detections["initial"].person_found
    assert ep.stages[0].info["person_found"] is False
    assert len(ep.stages) == 5
    assert all(np.all(np.isfinite(s.joints)) for s in ep.stages)
    errs = _all_joint_errors(setup, ep)
    pins.check("closed-loop nobody-found episode", errs, NOBODY_ALL, BAND)
    assert ep.stages[0].info["localised"]["source"] == "legs"
    # session 22: 72.9 -> 77.7 mm (the touch misses; its free space and the LiDAR move the settled body a little)
    assert errs[0] < 200.0 and errs[-1] < errs[0] + 10.0
    # session 26: nobody in the start view, so the robot may also step back (LoopConfig.
    # unseen_view_distances_m): 3 circles x 24 candidates, the farther ones named by their distance
    cands = ep.view_candidates
    assert len(cands) == 72 and [c.name for c in cands[24:27]] == ["az000_h100_d140", "az045_h100_d140", "az090_h100_d140"]
    root = ep.stage("initial").joints[skeleton.EVAL_JOINT_NAMES.index("Pelvis")][:2]
    dist = np.array([np.linalg.norm(c.eye[:2] - root) for c in cands])
    np.testing.assert_allclose(dist, np.repeat([0.7, 1.4, 2.0], 24), atol=1e-6)
    assert len(ep.free_space) == sum(not c["contact"].success and not str(c["contact"].reason).startswith("IK")
                                     for c in ep.contacts)


class LosesThePersonNearby:
    """The simulated detector, but a second view nearer than 1 m to the person finds no one (as the
    information rule's view behind a person does for the simulated detector, and BlazePose's at 0.7 m)."""

    name = "simulated"

    def __init__(self, root_xy):
        self.inner, self.root_xy, self.calls = SimulatedDetector(seed=0), np.asarray(root_xy), 0

    def detect(self, observation) -> Detection2D:
        self.calls += 1
        eye = observation.camera.world_from_camera[:2, 3]
        if self.calls > 1 and np.linalg.norm(eye - self.root_xy) < 1.0:
            i = observation.camera.intrinsics
            return Detection2D.empty("simulated", (i.width, i.height), "no person found")
        return self.inner.detect(observation)


def test_a_chosen_view_that_shows_nobody_is_retried_from_farther(setup):
    """``LoopConfig.retry_unseen_view``: a person found at the start, the chosen 0.7 m view shows no
    one: the loop chooses again among the 1.4 and 2.0 m circles (eq. 6) and fits that view with the
    start's; off, it keeps the empty view."""
    resolved = setup[1]
    root = resolved.body.joints[0, 0, :2].double().numpy()  # the rig's root: the pelvis
    old = {"view_points": "vertices", "step_back": "unseen"}  # the session-27 view score: a 0.7 m view first
    ep = _run(setup, LosesThePersonNearby(root), num_touches=0, use_lidar=False, **old)
    retried = ep.stage("camera").info["retried"]
    assert "_d" not in retried["view"]  # a 0.7 m candidate first
    chosen = ep.view_candidates[ep.view_chosen]
    assert ep.view_chosen >= 24 and chosen.name.endswith(("_d140", "_d200")) and len(ep.view_candidates) == 72
    assert ep.detections["camera"].person_found and retried["reachable"] > 0
    off = _run(setup, LosesThePersonNearby(root), num_touches=0, use_lidar=False, retry_unseen_view=False, **old)
    assert "retried" not in off.stage("camera").info and not off.detections["camera"].person_found
    assert len(off.view_candidates) == 24
    gt = resolved.body.joints[0].double().numpy()
    err = lambda e: stage_metrics(e, gt)["stages"][1]["errors_mm"]["All"]
    assert err(ep) < err(off), (err(ep), err(off))


class FindsThePersonOnce:
    """The simulated detector in the start view, nobody in any later view."""

    name = "simulated"

    def __init__(self):
        self.inner, self.calls = SimulatedDetector(seed=0), 0

    def detect(self, observation) -> Detection2D:
        self.calls += 1
        if self.calls > 1:
            i = observation.camera.intrinsics
            return Detection2D.empty("simulated", (i.width, i.height), "no person found")
        return self.inner.detect(observation)


def test_the_retry_does_not_capture_the_view_that_showed_nobody_again(setup):
    """step_back "always": the first choice may already be a 1.4 or 2.0 m view; when it shows nobody
    the retry chooses among the far circles without it."""
    ep = _run(setup, FindsThePersonOnce(), num_touches=0, use_lidar=False)
    info = ep.stage("camera").info
    assert len(ep.view_candidates) == 72 + 48 and ep.view_chosen >= 72
    assert ep.view_candidates[ep.view_chosen].name != info["retried"]["view"]
    assert not ep.view_reachable[72:][[c.name == info["retried"]["view"] for c in ep.view_candidates[72:]]].any()


def test_information_rule_chooses_by_the_expected_joint_variance_reduction(setup):
    """``am_rule="information"``: the chosen view is the reachable one of largest information score
    (finite, positive: a variance reduction), every touch target is a vertex, and the episode ends no worse than the camera stage."""
    ep = _run(setup, SimulatedDetector(seed=0), am_rule="information")
    assert [s.name for s in ep.stages] == STAGES
    ok = np.asarray(ep.view_reachable)
    scores = np.asarray(ep.view_scores)
    assert np.all(np.isinf(scores[~ok])) and np.all(np.isfinite(scores[ok]))
    assert ep.view_chosen == int(np.argmax(np.where(ok, scores, -np.inf)))
    assert scores[ep.view_chosen] > 0
    assert len(ep.contacts) >= 1 and all(c["vertex"] >= 0 for c in ep.contacts)
    errs = _all_joint_errors(setup, ep)
    assert errs[-1] <= errs[1] + 0.5


def test_keypoint_view_score_counts_the_keypoints_the_detector_would_report(setup):
    """``view_points="keypoints"``: the information rule scores each candidate by the COCO keypoints
    visible on the ML body there (times P(found)), over the 0.7, 1.4 and 2.0 m circles with
    ``step_back="always"``; the chosen view is the best reachable one, shows
    keypoints on the estimate and a person to the detector; a view showing no keypoint scores 0."""
    ep = _run(setup, SimulatedDetector(seed=0), am_rule="information", view_points="keypoints",
              step_back="always", num_touches=0, use_lidar=False)
    # step_back "always": the 1.4 and 2.0 m circles are candidates although a person was found
    names = [c.name for c in ep.view_candidates]
    assert len(names) == 72 and sum(n.endswith("_d200") for n in names) == 24
    ok = np.asarray(ep.view_reachable)
    scores = np.asarray(ep.view_scores)
    assert ep.view_chosen == int(np.argmax(np.where(ok, scores, -np.inf))) and scores[ep.view_chosen] > 0
    info = ep.stage("camera").info
    assert info["keypoints_seen"] >= 1 and info["found_probability"] == 1.0
    assert ep.detections["camera"].person_found
    seen = np.asarray(ep.view_keypoints["visible"])
    assert np.all(scores[ok & (seen == 0)] == 0.0)
    # the vertices' rule on the same start scores differently
    other = _run(setup, SimulatedDetector(seed=0), am_rule="information", view_points="vertices",
                 step_back="unseen", num_touches=0, use_lidar=False)
    assert other.view_keypoints is None and len(other.view_candidates) == 24
    assert not np.array_equal(np.asarray(other.view_scores), scores[:24])


def test_information_rule_spreads_over_the_body_when_nobody_is_found(setup):
    """No detection: the information rule does not rank the prior's spread (the feet); its touches
    follow a farthest-point spread seeded at the torso, so the first target lies above the knees."""
    ep = _run(setup, NobodyDetector(), am_rule="information")
    assert [s.name for s in ep.stages] == STAGES
    targets = [np.asarray(c["target"]) for c in ep.contacts]
    if targets:
        cam = ep.stage("camera").vertices
        z0, z1 = cam[:, 2].min(), cam[:, 2].max()
        assert targets[0][2] > z0 + 0.3 * (z1 - z0)


def test_paper_code_rule_runs_and_is_deterministic(setup):
    a = _run(setup, SimulatedDetector(seed=0), am_rule="paper-code", num_touches=1)
    b = _run(setup, SimulatedDetector(seed=0), am_rule="paper-code", num_touches=1)
    assert [c["vertex"] for c in a.contacts] == [c["vertex"] for c in b.contacts]
    assert _all_joint_errors(setup, a) == _all_joint_errors(setup, b)
