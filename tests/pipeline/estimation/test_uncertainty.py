"""sigma_mesh (paper eq. 4-5): truncated body parts come out wider than seen ones."""
import dataclasses

import numpy as np
import pytest
import torch

from pipeline.body import skeleton
from pipeline.sensing.detections import Detection2D, Evidence
from pipeline.estimation.estimator import CameraEstimator
from pipeline.scene.resolve import resolve_scene
from pipeline.scene.spec import load_scene
from pipeline.sensing.simulated_detector import SimulatedDetector, observation_evidence
from pipeline.scene.sim_world import SimWorld
from pipeline.estimation.uncertainty import positional_variance, uncertainty, vertex_sigma


@pytest.fixture(scope="module")
def truncated(body_model):
    spec = load_scene("standing")
    spec = dataclasses.replace(spec, robot=dataclasses.replace(spec.robot, enabled=False))
    r = resolve_scene(spec, body_model)
    obs = SimWorld(r, body_model).ground_truth(r.cameras["front"])  # 0.7 m: head and legs cut off
    ev = observation_evidence(obs, SimulatedDetector(seed=1))
    est = CameraEstimator(body_model)
    return r, obs, est, est.fit(ev)


def test_positional_variance_is_eq4():
    rng = np.random.default_rng(0)
    pts = rng.normal(size=(5000, 3, 3)) * np.array([0.1, 0.2, 0.3])[None, :, None]
    var = positional_variance(pts)
    np.testing.assert_allclose(var, 3 * np.array([0.01, 0.04, 0.09]), rtol=0.05)
    same = np.repeat(rng.normal(size=(1, 4, 3)), 8, 0)
    np.testing.assert_allclose(positional_variance(same), 0, atol=1e-20)


def test_truncated_parts_are_uncertain(body_model, truncated):
    r, obs, est, dist = truncated
    sigma = vertex_sigma(body_model, dist)
    assert sigma.shape == (body_model.num_vertices,) and np.all(sigma >= 0)
    parts = body_model.vertex_parts
    ids = skeleton.BODY_PART_IDS
    feet = np.isin(parts, [ids["foot.L"], ids["foot.R"]])
    torso = np.isin(parts, [ids["torso"], ids["pelvis"]])
    # the feet are out of frame, the torso fills the image
    assert obs.vertex_visibility[feet].mean() == 0 and obs.vertex_visibility[torso].mean() > 0.3
    ratio = np.sqrt(sigma[feet].mean() / sigma[torso].mean())
    assert ratio > 3.0, ratio  # measured ~5.5 (in RMS spread, ~30 in variance)
    u = uncertainty(body_model, dist)
    js = u.joint_std_by_name()
    for ankle in ("L Ankle", "R Ankle"):
        assert js[ankle] > 2.5 * js["Spine"], js
    np.testing.assert_allclose(u.vertex_var, sigma, rtol=1e-6)


def test_prior_only_is_wide_everywhere(body_model, truncated):
    r, obs, est, dist = truncated
    empty = Evidence(Detection2D.empty("simulated", (640, 480)), obs.camera)
    wide = vertex_sigma(body_model, est.fit(empty))
    seen = vertex_sigma(body_model, dist)
    torso = np.isin(body_model.vertex_parts, [skeleton.BODY_PART_IDS["torso"]])
    assert np.sqrt(wide.min()) > 0.3
    assert wide[torso].mean() > 20 * seen[torso].mean()


@pytest.mark.parametrize("shape", [(2, 1, 3), (16, 17, 3), (64, 13718, 3)])
@pytest.mark.parametrize("dtype", [torch.float32, torch.float64])
def test_positional_variance_is_bit_identical_to_the_summed_form(shape, dtype):
    """The two-add x² + y² + z² gives exactly what ``sum(-1)`` gave (the suites' pins rely on it)."""
    g = torch.Generator().manual_seed(shape[0])
    pts = (torch.randn(*shape, generator=g) * 0.4 + 1.5).to(dtype)
    p = pts.double()
    ref = (p - p.mean(0, keepdim=True)).square().sum(-1).mean(0).numpy()
    np.testing.assert_array_equal(positional_variance(pts), ref)
