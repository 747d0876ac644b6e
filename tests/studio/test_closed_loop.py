"""The closed loop against the simulated world (exact ray casts, no RGB: the simulated detector
reads the ground truth), end to end: every stage runs, measurements come from real casts."""
from __future__ import annotations

import numpy as np
import pytest

from pipeline.body.model import BodyModel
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
def setup():
    from pipeline.body import skeleton

    model = BodyModel()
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


def test_episode_runs_every_stage_with_real_measurements(setup):
    model, resolved, world, start, _ = setup
    ep = _run(setup, SimulatedDetector(seed=0))
    assert [s.name for s in ep.stages] == ["initial", "camera", "touch", "lidar", "final"]
    gt = resolved.body.joints[0].double().numpy()
    m = stage_metrics(ep, gt)
    for rec in m["stages"]:
        assert set(rec["errors_mm"]) == {"Head", "Pelvis", "R Wrist", "L Wrist", "R Ankle", "L Ankle", "All"}
        assert np.isfinite(rec["mpjpe_mm"]) and np.isfinite(rec["pa_mpjpe_mm"])
    # the chosen view was reachable and scored best among the reachable ones
    assert ep.view_reachable[ep.view_chosen]
    assert ep.view_scores[ep.view_chosen] == pytest.approx(np.max(ep.view_scores[ep.view_reachable]))
    # touches were real casts on the person; measured points are within the touch noise of the skin
    felt = [c["contact"] for c in ep.contacts if c["contact"].success]
    assert felt and all(c.hit_instance == INSTANCE_IDS["human"] for c in felt)
    # the LiDAR leg points are body points (ground truth of the cast)
    assert ep.legs is not None and ep.legs.leg_mask.sum() > 0
    assert np.all(ep.scan.hit_instance[ep.legs.leg_mask] == INSTANCE_IDS["human"])
    # measurements fused: the final pose's surface lies closer to them than the camera stage's
    pts = ep.measurements.points
    assert len(pts) == len(felt) + int(ep.legs.leg_mask.sum())

    def mean_dist(stage):
        v = stage.vertices
        return np.mean([np.min(np.linalg.norm(v - p, axis=1)) for p in pts])

    assert mean_dist(ep.stage("final")) < mean_dist(ep.stage("camera"))


def test_a_detector_that_finds_nobody_does_not_crash_the_loop(setup):
    ep = _run(setup, NobodyDetector(), num_touches=1)
    assert not ep.detections["initial"].person_found
    assert ep.stages[0].info["person_found"] is False
    assert len(ep.stages) == 5
    assert all(np.all(np.isfinite(s.joints)) for s in ep.stages)
