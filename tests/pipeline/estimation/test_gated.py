"""The depth gate: the flow prior only within the flows' training distances (``DepthGatedEstimator``)."""
from __future__ import annotations

import pytest
import torch

from pipeline.estimation.conformance import check_estimator, standing_views
from pipeline.estimation.gated import DepthGatedEstimator, camera_depth
from pipeline.estimation.learned import DEFAULT_WEIGHTS, MASK_WEIGHTS, LearnedEstimator


@pytest.fixture(scope="module")
def views(body_model):
    return standing_views(body_model)[0]  # evidence of a front view at 0.7 m and a side view at 1.5 m


@pytest.fixture(scope="module")
def flows(body_model):
    """Two cheap estimators (the flows' own distributions, no refinement) that differ."""
    return (LearnedEstimator(body_model, weights=MASK_WEIGHTS, refine_single_view=False),
            LearnedEstimator(body_model, weights=DEFAULT_WEIGHTS, refine_single_view=False))


def test_the_flow_mode_depth_is_the_modes_root_depth_in_the_first_camera(flows, views):
    near, _ = flows
    ev = views[0]
    _, ml, _ = near._flow_draws(ev, 2, 0)
    depth = near.flow_mode_depth(ev)
    assert depth == pytest.approx(camera_depth(ml.transl[0].double().numpy(), ev.camera.world_from_camera), abs=1e-5)
    assert 0.3 < depth < 1.75  # a close view: within the default gate


def test_the_gate_fits_with_near_within_the_depth_and_with_far_beyond(flows, views):
    near, far = flows
    ev = views[0]
    depth = near.flow_mode_depth(ev)
    for max_depth, which, est in ((depth + 0.01, "near", near), (depth - 0.01, "far", far)):
        gated = DepthGatedEstimator(near, far, max_depth)
        assert gated.branch(ev) == (which, pytest.approx(depth))
        got = gated.fit(ev, num_samples=8, seed=3)
        ref = est.fit(ev, num_samples=8, seed=3)
        for a, b in zip(got.ml.tensors(), ref.ml.tensors()):
            assert torch.equal(a, b)
        assert got.diagnostics["depth_gate"] == {"branch": which, "flow_mode_depth_m": round(depth, 4),
                                                 "max_depth_m": max_depth}
    # several views: the first view decides
    gated = DepthGatedEstimator(near, far, near.flow_mode_depth(views[1]) + 0.01)
    assert gated.branch([views[1], views[0]])[0] == "near"
    assert gated.branch([views[1], views[0]])[1] == pytest.approx(near.flow_mode_depth(views[1]))


def test_the_gated_estimator_conforms(body_model, flows, views):
    near, far = flows
    rep = check_estimator(DepthGatedEstimator(near, far), body_model, views=standing_views(body_model))
    assert rep.checks["determinism"] == "ok" and rep.checks["several_views"] == "ok"


def test_bad_settings_are_one_clear_error(flows):
    near, far = flows
    with pytest.raises(TypeError, match="flow_mode_depth"):
        DepthGatedEstimator(object(), far)
    with pytest.raises(ValueError, match="max_depth_m must be > 0, got 0"):
        DepthGatedEstimator(near, far, 0)
