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


def test_the_flow_image_prior_is_the_flows_density_of_the_body_in_each_camera(body_model, views):
    """FlowImagePrior(x) = -log p_flow(y(x) | f) with y the body in the view's camera frame: the
    same value where body and camera move by one yaw about the world's vertical (the camera's
    height, pitch and roll, the features, are kept), lower at the flow's mode than 0.5 m deeper,
    a finite gradient, the mean over the views, and the weight as a factor."""
    import dataclasses

    from pipeline.body.model import BodyParams
    from pipeline.estimation.distribution import params_to_vector
    from pipeline.estimation.learned import MASK_WEIGHTS, FlowImagePrior
    from pipeline.rotations import axis_angle_to_matrix, matrix_to_axis_angle_stable

    evs, _ = views
    est = LearnedEstimator(body_model, weights=MASK_WEIGHTS, refine_views=_refiner(body_model), flow_prior_weight=1.0)
    _, ml, _ = est._flow_draws(evs[0], 4, 0)
    prior = est._image_prior([evs[0]])["image_prior"]
    x = params_to_vector(ml.to(torch.float64)).detach()
    v0 = prior(x)
    assert v0.shape == (1,) and torch.isfinite(v0).all()
    # 0.5 m further along the optical axis is less likely than the flow's mode
    T = torch.as_tensor(evs[0].camera.world_from_camera, dtype=torch.float64)
    deeper = x.clone()
    deeper[0, 60:63] += 0.5 * T[:3, 2]
    assert float(prior(deeper)[0]) > float(v0[0]) + 1.0
    # yaw body and camera together about the world's z axis: the same density
    c, s = np.cos(0.7), np.sin(0.7)
    Rz = torch.tensor([[c, -s, 0.0], [s, c, 0.0], [0.0, 0.0, 1.0]], dtype=torch.float64)
    Tm = np.eye(4)
    Tm[:3, :3] = Rz.numpy()
    cam2 = dataclasses.replace(evs[0].camera, world_from_camera=Tm @ evs[0].camera.world_from_camera)
    moved = FlowImagePrior(prior.flow64, [dataclasses.replace(evs[0], camera=cam2)])
    p = ml.to(torch.float64)
    p2 = BodyParams(p.pose, matrix_to_axis_angle_stable(Rz @ axis_angle_to_matrix(p.global_orient)), p.transl @ Rz.T,
                    p.phenotype)
    assert float(moved(params_to_vector(p2))[0]) == pytest.approx(float(v0[0]), abs=1e-6)
    # differentiable, the views' mean, the weight a factor
    xg = x.clone().requires_grad_(True)
    prior(xg).sum().backward()
    assert torch.isfinite(xg.grad).all() and float(xg.grad.abs().sum()) > 0
    both = FlowImagePrior(prior.flow64, evs[:2], weight=2.0)
    one = [FlowImagePrior(prior.flow64, [e])(x) for e in evs[:2]]
    assert float(both(x)[0]) == pytest.approx(float(one[0][0] + one[1][0]), rel=1e-9)


def test_the_refinement_with_the_flow_prior_reports_it_and_zero_weight_changes_nothing(body_model, views):
    from pipeline.estimation.learned import MASK_WEIGHTS

    evs, _ = views
    kw = dict(support_hint="floor", num_samples=8, seed=0)
    make = lambda w: LearnedEstimator(body_model, weights=MASK_WEIGHTS, refine_views=_refiner(body_model),  # noqa: E731
                                      flow_prior_weight=w)
    plain = LearnedEstimator(body_model, weights=MASK_WEIGHTS, refine_views=_refiner(body_model)).fit(evs[0], **kw)
    zero = make(0.0).fit(evs[0], **kw)
    assert "image_prior" not in zero.diagnostics["terms"]
    for a, b in zip(plain.ml.tensors(), zero.ml.tensors()):
        assert torch.equal(a, b)
    fp = make(1.0).fit(evs[0], **kw)
    assert "image_prior" in fp.diagnostics["terms"] and np.isfinite(fp.diagnostics["terms"]["image_prior"])
    assert not torch.equal(fp.ml.transl, plain.ml.transl)
    with pytest.raises(ValueError, match="flow_prior_weight"):
        make(-1.0)
