"""The learned estimator with the committed weights: it conforms, its single-view refinement
places the mode better than the flow alone (keypoints, mask, the floor)."""
from __future__ import annotations

import numpy as np
import pytest
import torch

from pipeline.estimation.conformance import check_estimator, standing_views
from pipeline.estimation.estimator import CameraEstimator, EstimatorConfig
from pipeline.estimation.learned import LearnedEstimator
from pipeline.estimation.prior import default_pose_prior


@pytest.fixture(scope="module")
def views(body_model):
    return standing_views(body_model)


def _refiner(model):
    return CameraEstimator(model, prior=default_pose_prior("standing"),
                           config=EstimatorConfig(global_iters=6, coarse_iters=6, lbfgs_iters=10))


def test_the_learned_estimator_conforms(body_model, views):
    rep = check_estimator(LearnedEstimator(body_model, refine_views=_refiner(body_model)), body_model, views=views)
    assert rep.checks["determinism"] == "ok" and rep.checks["no_detection"] == "ok"


def test_single_view_refinement_improves_the_mode_and_moves_the_samples(body_model, views):
    evs, gt = views
    flow_only = LearnedEstimator(body_model, refine_views=None).fit(evs[0], support_hint="floor", num_samples=16, seed=0)
    refined = LearnedEstimator(body_model, refine_views=_refiner(body_model)).fit(
        evs[0], support_hint="floor", num_samples=16, seed=0)
    assert refined.diagnostics["estimator"] == "learned+refined"
    with torch.no_grad():
        j_flow = body_model(flow_only.ml.to(body_model.dtype)).joints[0].double().numpy()
        j_ref = body_model(refined.ml.to(body_model.dtype)).joints[0].double().numpy()
    err = lambda j: float(np.linalg.norm(j - gt, axis=1).mean())  # absolute (world) joint error [m]
    assert err(j_ref) < err(j_flow), (err(j_ref), err(j_flow))
    # the returned spread is the refinement's Laplace posterior, centred on the refined mode
    shift = np.array(refined.diagnostics["transl_shift_m"])
    np.testing.assert_allclose(refined.ml.transl[0].numpy() - flow_only.ml.transl[0].numpy(), shift, atol=1e-5)
    assert refined.precision.shape == (69, 69)
