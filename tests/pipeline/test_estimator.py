"""The camera estimator: fit accuracy in a fully visible view, determinism, prior-only fallback."""
import dataclasses
import functools

import numpy as np
import pytest
import torch

from pipeline import skeleton
from pipeline.detections import Detection2D, Evidence
from pipeline.estimator import CameraEstimator
from pipeline.pose_distribution import PARAM_DIM, params_to_vector, vector_to_params
from pipeline.pose_prior import PhenotypePrior, PosePrior
from pipeline.scene_resolve import resolve_scene, view_camera
from pipeline.scene_spec import ViewSpec, load_scene
from pipeline.simulated_detector import SimulatedDetector, observe_ground_truth, simulated_evidence


@functools.lru_cache(maxsize=1)
def _scene(model):
    spec = load_scene("standing")
    # a larger room so that a camera 3 m away is not inside the wall
    spec = dataclasses.replace(
        spec, robot=dataclasses.replace(spec.robot, enabled=False), room=dataclasses.replace(spec.room, size=(10.0, 10.0))
    )
    return resolve_scene(spec, model)


@pytest.fixture(scope="module")
def far_fit(body_model):
    r = _scene(body_model)
    joints = {n: r.body.joints[0, i].double().numpy() for i, n in enumerate(skeleton.EVAL_JOINT_NAMES)}
    cam = view_camera(ViewSpec("far", 0.0, 1.1, 3.0, "Spine"), r.spec, r.placement.translation, joints)
    obs = observe_ground_truth(r, cam, body_model)
    assert obs.keypoints.visible.all()
    ev = simulated_evidence(obs, SimulatedDetector(seed=1))
    est = CameraEstimator(body_model)
    return r, ev, est, est.fit(ev, support_hint="floor")


def test_vector_roundtrip():
    x = torch.randn(4, PARAM_DIM, dtype=torch.float64)
    np.testing.assert_array_equal(params_to_vector(vector_to_params(x)).numpy(), x.numpy())


def test_pose_prior_prefers_library_poses():
    prior = PosePrior("standing")
    neutral = prior.mean_pose[None].double()
    bent = neutral.clone()
    bent[0, skeleton.POSE_JOINT_NAMES.index("knee.L"), 0] += 0.8
    outside = neutral.clone()
    outside[0, skeleton.POSE_JOINT_NAMES.index("knee.L"), 0] = -0.5  # beyond the limits
    nll = prior.neg_log_prob(torch.cat([neutral, bent, outside]))
    assert nll[0] < nll[1] < nll[2]
    x = neutral.clone().requires_grad_(True)
    prior.neg_log_prob(x).sum().backward()
    assert torch.isfinite(x.grad).all()
    ph = PhenotypePrior()
    assert ph.neg_log_prob(ph.mean[None]) < ph.neg_log_prob(torch.full((1, 6), 0.05, dtype=torch.float64))


def test_fit_recovers_joints_in_full_view(far_fit):
    r, ev, est, dist = far_fit
    with torch.no_grad():
        j = est.model(dist.ml.to(torch.float64)).joints[0]
    err = (j - r.body.joints[0].double()).norm(dim=-1).numpy()
    assert err.mean() < 0.08, err  # measured ~5 cm: depth/size stays ambiguous from one view
    assert err.max() < 0.15, err
    res = dist.diagnostics["keypoint_residual_px"]
    assert np.median(list(res.values())) < 5.0
    assert dist.diagnostics["timings"]["total"] < 60


def test_distribution_shapes_and_density(far_fit):
    r, ev, est, dist = far_fit
    assert dist.samples.batch_size == est.config.num_samples and dist.ml.batch_size == 1
    assert dist.detector == "simulated"
    assert est.prior.limits.within(dist.samples.pose, tol=1e-5)
    p = dist.samples.to(torch.float64)
    p.pose.requires_grad_(True)
    ld = dist.log_density(p)
    assert ld.shape == (dist.samples.batch_size,)
    ld.sum().backward()
    assert torch.isfinite(p.pose.grad).all() and p.pose.grad.abs().sum() > 0
    assert float(dist.log_density(dist.ml.to(torch.float64))[0]) >= float(ld.detach().max())


def test_same_seed_same_samples(far_fit):
    r, ev, est, dist = far_fit
    a, b, c = dist.draw(16, seed=4), dist.draw(16, seed=4), dist.draw(16, seed=5)
    for x, y in zip(a.tensors(), b.tensors()):
        assert torch.equal(x, y)
    assert not torch.equal(a.pose, c.pose)


def test_no_person_gives_prior_only(body_model, far_fit):
    r, ev, est, _ = far_fit
    empty = Evidence(Detection2D.empty("simulated", (640, 480)), ev.camera)
    d1 = est.fit(empty, seed=3)
    d2 = est.fit(empty, seed=3)
    assert d1.diagnostics["prior_only"]
    for x, y in zip(d1.samples.tensors(), d2.samples.tensors()):
        assert torch.equal(x, y)
    std = d1.std_params()
    assert float(std.transl.min()) > 0.5  # nothing says where the person is
    assert float(std.global_orient[0, 2]) > 1.0  # nor which way they face
    with torch.no_grad():
        v = body_model(d1.samples).vertices
    assert torch.isfinite(v).all()
