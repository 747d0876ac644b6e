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


def test_carry_samples_keeps_the_spread_about_the_mode():
    from pipeline.body.model import BodyParams
    from pipeline.estimation.learned import carry_samples
    from pipeline.rotations import axis_angle_to_matrix

    g = torch.Generator().manual_seed(0)
    S = 8
    frm = BodyParams(torch.zeros(1, 19, 3), torch.tensor([[0.0, 0.0, 0.3]]), torch.tensor([[1.0, 2.0, 0.9]]),
                     torch.full((1, 6), 0.5))
    to = BodyParams(torch.full((1, 19, 3), 0.05), torch.tensor([[0.0, 0.0, 1.1]]), torch.tensor([[1.2, 1.7, 0.95]]),
                    torch.full((1, 6), 0.55))
    smp = BodyParams(0.02 * torch.randn(S, 19, 3, generator=g), torch.tensor([[0.0, 0.0, 0.3]]) + 0.1 * torch.randn(S, 3, generator=g),
                     frm.transl + 0.05 * torch.randn(S, 3, generator=g), (0.5 + 0.05 * torch.randn(S, 6, generator=g)).clamp(0, 1))
    out = carry_samples(smp, frm, to)
    # the mode itself lands on the target; translations keep their offsets
    m = carry_samples(frm, frm, to)
    assert torch.allclose(axis_angle_to_matrix(m.global_orient), axis_angle_to_matrix(to.global_orient), atol=1e-5)
    assert torch.allclose(m.transl, to.transl, atol=1e-6) and torch.allclose(m.phenotype, to.phenotype, atol=1e-6)
    assert torch.allclose(out.transl - to.transl, smp.transl - frm.transl, atol=1e-6)
    # relative rotations about the mode are kept: R_s R_frm^T = R_s' R_to^T
    rel = lambda p, mode: axis_angle_to_matrix(p.global_orient) @ axis_angle_to_matrix(mode.global_orient).transpose(1, 2)
    assert torch.allclose(rel(smp, frm), rel(out, to), atol=1e-5)


def test_flow_spread_returns_the_refined_mode_with_the_flows_samples(body_model, views):
    evs, _ = views
    kw = dict(support_hint="floor", num_samples=16, seed=0)
    lap = LearnedEstimator(body_model, refine_views=_refiner(body_model)).fit(evs[0], **kw)
    fs = LearnedEstimator(body_model, refine_views=_refiner(body_model), spread="flow").fit(evs[0], **kw)
    assert fs.diagnostics["estimator"] == "learned+refined+flow-spread"
    for a, b in zip(lap.ml.tensors(), fs.ml.tensors()):
        assert torch.allclose(a.float(), b.float(), atol=1e-6)  # the same refined mode
    assert fs.num_samples == 16 and not torch.allclose(fs.samples.transl, lap.samples.transl)
    two = LearnedEstimator(body_model, refine_views=_refiner(body_model), spread="flow").fit(evs[:2], **kw)
    assert two.diagnostics["estimator"] == "learned+refined+flow-spread" and two.num_samples == 16
    with pytest.raises(ValueError, match="spread"):
        LearnedEstimator(body_model, spread="wide")


def test_the_mask_model_reads_the_segmenters_mask_and_starts_from_several_samples(body_model, views):
    """The second committed flow sees the coarse person mask: the same keypoints with and without
    the mask give other samples; its refinement starts from the mode and the likeliest samples."""
    from pipeline.estimation.learned import MASK_WEIGHTS, evidence_features

    evs, _ = views
    est = LearnedEstimator(body_model, weights=MASK_WEIGHTS, refine_views=_refiner(body_model), spread="flow", starts=3)
    assert est.flow.config.mask_grid == (16, 12)
    f = evidence_features(evs[0], est.flow.config.mask_grid)
    assert evs[0].silhouette is not None and f.shape == (1, 71 + 192) and f[0, 71:].sum() > 5
    import dataclasses

    bare = dataclasses.replace(evs[0], silhouette=None)
    s_mask, _ = est._flow_params(evs[0], 8, 0)
    s_bare, ml, lp = est._flow_draws(bare, 8, 0)
    assert not torch.allclose(s_mask.transl, s_bare.transl)
    start = est._start(s_bare, ml, lp)
    assert start.batch_size == 3 and torch.allclose(start.transl[:1], ml.transl.float())
    dist = est.fit(evs[0], support_hint="floor", num_samples=8, seed=0)
    assert dist.diagnostics["estimator"] == "learned+refined+flow-spread" and dist.num_samples == 8
