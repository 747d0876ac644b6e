"""Fusion holds the candidates to the map's support (pipeline/estimation/fusion.py ``support_terms``,
``support_cost``, ``fuse(..., support=...)``): the feet on the floor, a seat under the pelvis and
thighs, a mattress under the body, as the camera estimator's own support terms."""
import numpy as np
import pytest
import torch

from pipeline.body import skeleton
from pipeline.body.surface import downsampled_surface
from pipeline.estimation.distribution import PARAM_DIM, SLICES, PoseDistribution, params_to_vector, sample_gaussian, vector_to_params
from pipeline.estimation.fusion import FusionConfig, fuse, support_cost, support_terms, surface_forward
from pipeline.sensing.detections import Support
from pipeline.sensing.measurements import SurfacePoints

from tests.pipeline.estimation.test_fusion import _true_params


def _softmin(z: np.ndarray, tau: float) -> np.ndarray:
    m = z.min(-1, keepdims=True)
    return (m - tau * np.log(np.exp(-(z - m) / tau).sum(-1, keepdims=True)))[..., 0]


def test_support_terms_name_the_groups_of_each_support(body_model):
    surf = downsampled_surface()
    parts = np.asarray(body_model.vertex_parts)[surf.vertex_index]
    ids = skeleton.BODY_PART_IDS
    assert support_terms(body_model, surf, None, 0.01) is None
    floor = support_terms(body_model, surf, "floor", 0.01)
    (feet, h, tau, mean), = floor.terms
    assert (h, tau, mean) == (0.0, 0.005, True) and set(parts[feet.numpy()]) == {ids["foot.L"], ids["foot.R"]}
    chair = support_terms(body_model, surf, Support("chair", 0.45), 0.01)
    assert [t[1:] for t in chair.terms] == [(0.0, 0.005, True), (0.45, 0.002, False)]
    assert set(parts[chair.terms[1][0].numpy()]) == {ids["pelvis"], ids["thigh.L"], ids["thigh.R"]}
    bed = support_terms(body_model, surf, Support("bed", 0.6), 0.01)
    (every, h, tau, mean), = bed.terms
    assert (h, tau, mean) == (0.6, 0.002, False) and every.numel() == surf.num_vertices


def test_support_cost_is_the_camera_estimators_soft_min_against_each_support(body_model):
    """The estimator's own forms: the floor's "mean" soft-min (tau 5 mm, + tau log m), the seat's
    plain one (tau 2 mm); on the neutral body's kept vertices the floor's lies within 1 mm of the
    estimator's on all its foot vertices, so fusion holds the feet where the fit put them."""
    surf = downsampled_surface()
    rng = np.random.default_rng(0)
    verts = rng.uniform(0.0, 1.6, (3, surf.num_vertices, 3))
    verts[1, :, 2] += 0.05  # the same body lifted 5 cm
    chair = support_terms(body_model, surf, Support("chair", 0.45), 0.01)
    ours = support_cost(torch.as_tensor(verts), chair).numpy()
    feet, seat = chair.terms[0][0].numpy(), chair.terms[1][0].numpy()
    ref = 0.5 * ((_softmin(verts[:, feet, 2], 0.005) + 0.005 * np.log(len(feet))) / 0.01) ** 2
    ref += 0.5 * ((_softmin(verts[:, seat, 2], 0.002) - 0.45) / 0.01) ** 2
    np.testing.assert_allclose(ours, ref, rtol=1e-9)
    # lifting a body whose feet were on the floor costs (0.05 / 0.01)^2 / 2 more on the floor term
    floor = support_terms(body_model, surf, "floor", 0.01)
    v = verts.copy()
    v[0, :, 2] -= _softmin(v[0, feet, 2], 0.005) + 0.005 * np.log(len(feet))  # the feet's soft-min on z = 0
    v[1] = v[0]
    v[1, :, 2] += 0.05
    c = support_cost(torch.as_tensor(v[:2]), floor).numpy()
    assert c[0] == pytest.approx(0.0, abs=1e-12) and c[1] == pytest.approx(12.5, rel=1e-9)
    # the same height as the estimator's floor term on the full mesh's foot vertices (neutral body)
    from pipeline.body.model import BodyParams

    with torch.no_grad():
        full = body_model(BodyParams.neutral(1)).vertices[0].double().numpy()
    parts = np.asarray(body_model.vertex_parts)
    all_feet = np.isin(parts, [skeleton.BODY_PART_IDS["foot.L"], skeleton.BODY_PART_IDS["foot.R"]])
    est = _softmin(full[None, all_feet, 2], 0.005)[0] + 0.005 * np.log(all_feet.sum())
    kept = full[np.asarray(surf.vertex_index)][feet]
    ours_h = _softmin(kept[None, :, 2], 0.005)[0] + 0.005 * np.log(len(feet))
    assert abs(ours_h - est) < 0.001, (ours_h, est)


def test_fusion_keeps_a_body_on_its_support_where_the_points_would_lift_it(body_model):
    """Points 10 cm above the true legs move a free body off the height it lay at (its lowest
    vertices > 4 cm from it); held to the mattress under it, the fused body stays on it (within 2 cm)."""
    true = _true_params()
    surf = downsampled_surface()
    fwd = surface_forward(body_model, surf)
    mean = params_to_vector(true).double()[0]
    sd = torch.full((PARAM_DIM,), 0.1, dtype=torch.float64)
    sd[SLICES["transl"]] = 0.1
    prec = torch.diag(1.0 / sd**2)
    samples = sample_gaussian(mean, torch.linalg.cholesky(prec), 8, seed=3)
    dist = PoseDistribution(samples, vector_to_params(mean[None]).to(torch.float32), mean, prec, "hand-made")
    with torch.no_grad():
        verts = body_model(true).vertices[0].numpy()
    low = float(_softmin(verts[np.asarray(surf.vertex_index)][None, :, 2], 0.005)[0])
    ids = [skeleton.BODY_PART_IDS[n] for n in ("shin.L", "shin.R", "thigh.L", "thigh.R")]
    cand = np.flatnonzero(np.isin(body_model.vertex_parts, ids))
    sel = np.random.default_rng(1).choice(cand, 8, replace=False)
    pts = verts[sel] + np.array([0.0, 0.0, 0.10])
    meas = SurfacePoints(pts, ["touch"] * 8, [0.01] * 8)
    cfg = FusionConfig(iters=30)

    def lowest(res):
        p = vector_to_params(params_to_vector(res.ml).double())
        state = fwd.rest_state(p.phenotype)
        v = fwd.vertices(state, p.pose, p.global_orient, p.transl)[0, :, 2].double().numpy()
        return float(_softmin(v[None], 0.005)[0])

    free = fuse(body_model, dist, meas, cfg)
    held = fuse(body_model, dist, meas, cfg, support=Support("bed", low))
    assert abs(lowest(free) - low) > 0.04, lowest(free) - low
    assert abs(lowest(held) - low) < 0.02, lowest(held) - low
    again = fuse(body_model, dist, meas, cfg, support=Support("bed", low))
    assert torch.equal(again.ml.pose, held.ml.pose)  # deterministic
    # no support: the result of no argument, bit for bit
    none = fuse(body_model, dist, meas, cfg, support=None)
    assert torch.equal(none.ml.pose, free.ml.pose) and torch.equal(none.samples.transl, free.samples.transl)


def test_fusion_config_checks_the_support_scales():
    for name in ("support_sigma_m", "floor_softmin_m", "seat_softmin_m"):
        with pytest.raises(ValueError, match=name):
            FusionConfig(**{name: 0.0})
