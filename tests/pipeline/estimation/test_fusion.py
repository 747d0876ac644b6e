"""Sensor fusion (pipeline/estimation/fusion.py) and the coarse surface distance (pipeline/body/surface.py).

The pose distribution is built by hand (no estimator): mean = a known pose with offsets on the leg
joints, precision = diag(1 / sigma^2) with sigma 0.15 rad on the legs; the objective's tests use a
full (non-diagonal) precision with the same marginals, as a fit's Laplace posterior has, and check
the objective against an independent computation (numpy quadratic forms, Anny's own forward,
trimesh's closest points).
"""
import numpy as np
import pytest
import torch
import trimesh

from pipeline.body import skeleton
from pipeline.body.model import BodyParams
from pipeline.estimation.fusion import (
    FusionConfig,
    SurfaceForward,
    closest_sample,
    fuse,
    global_offset,
    posterior_after,
    surface_forward,
)
from pipeline.sensing.measurements import SurfacePoints
from pipeline.estimation.distribution import PARAM_DIM, SLICES, PoseDistribution, params_to_vector, sample_gaussian, vector_to_params
from pipeline.body.surface import downsampled_surface, point_to_surface
from pipeline.estimation.uncertainty import forward_samples

J = skeleton.POSE_JOINT_NAMES
LEGS = ["hip.L", "hip.R", "knee.L", "knee.R", "ankle.L", "ankle.R"]
LEG_PARTS = ["thigh.L", "thigh.R", "shin.L", "shin.R", "foot.L", "foot.R"]


def _true_params() -> BodyParams:
    pose = torch.zeros(1, skeleton.NUM_POSE_JOINTS, 3)
    for name, v in {"hip.L": [-0.5, 0, 0.1], "knee.L": [0.8, 0, 0], "hip.R": [-0.2, 0, 0], "knee.R": [0.3, 0, 0]}.items():
        pose[0, J.index(name)] = torch.tensor(v)
    return BodyParams(pose, torch.tensor([[0.0, 0.0, 0.3]]), torch.tensor([[0.2, 1.5, 0.9]]), torch.full((1, 6), 0.5))


def _distribution(S: int, seed: int = 1, depth_error_m: float = 0.0) -> PoseDistribution:
    true = _true_params()
    sd = torch.full((PARAM_DIM,), 0.05, dtype=torch.float64)
    off = torch.zeros(PARAM_DIM, dtype=torch.float64)
    for n in LEGS:
        j = J.index(n)
        sd[3 * j : 3 * j + 3] = 0.15
        off[3 * j] = 0.15 if j % 2 else -0.15
    sd[SLICES["transl"]] = 0.05
    off[SLICES["transl"].start + 1] = depth_error_m  # the camera's depth ambiguity (the offset's job)
    mean = params_to_vector(true).double()[0] + off
    prec = torch.diag(1.0 / sd**2)
    samples = sample_gaussian(mean, torch.linalg.cholesky(prec), S, seed=seed)
    return PoseDistribution(samples, vector_to_params(mean[None]).to(torch.float32), mean, prec, "hand-made")


@pytest.fixture(scope="module")
def truth(body_model):
    with torch.no_grad():
        return body_model(_true_params())


def _leg_measurements(body_model, truth, K=10, sigma=0.01, seed=0) -> SurfacePoints:
    rng = np.random.default_rng(seed)
    ids = [skeleton.BODY_PART_IDS[n] for n in LEG_PARTS]
    cand = np.flatnonzero(np.isin(body_model.vertex_parts, ids))
    sel = rng.choice(cand, K, replace=False)
    return SurfacePoints(truth.vertices[0].numpy()[sel], ["touch"] * K, [sigma] * K)


def _joint_error(body_model, params, truth) -> torch.Tensor:
    out = forward_samples(body_model, params)
    return (out.joints - truth.joints).norm(dim=-1).mean(-1)


def test_downsampled_surface_is_deterministic_and_of_anny_vertices(body_model):
    s = downsampled_surface()
    assert 1500 <= s.num_vertices <= 2500
    assert s.vertex_index.min() >= 0 and s.vertex_index.max() < body_model.num_vertices
    assert len(np.unique(s.vertex_index)) == s.num_vertices
    assert s.faces.max() < s.num_vertices and s.faces.shape[1] == 3
    from pipeline.body.surface import build_downsampled_surface

    with torch.no_grad():
        v = body_model(BodyParams.neutral(1)).vertices[0].double().numpy()
    again = build_downsampled_surface(v, body_model.faces, s.num_vertices)
    np.testing.assert_array_equal(again.vertex_index, s.vertex_index)
    np.testing.assert_array_equal(again.faces, s.faces)


def test_surface_forward_matches_body_model(body_model):
    g = torch.Generator().manual_seed(3)
    S = 3
    p = BodyParams(torch.randn(S, 19, 3, generator=g) * 0.3, torch.randn(S, 3, generator=g) * 0.5,
                   torch.randn(S, 3, generator=g), torch.rand(S, 6, generator=g))
    f = SurfaceForward(body_model)
    with torch.no_grad():
        ref = body_model(p).vertices[:, downsampled_surface().vertex_index]
        mine = f(p)
    assert float((ref - mine).abs().max()) < 1e-5


def test_point_to_surface_exact_on_coarse_and_close_to_full_mesh(body_model, truth):
    s = downsampled_surface()
    v = truth.vertices[0].double()
    coarse = trimesh.Trimesh(v[s.vertex_index].numpy(), s.faces, process=False)
    full = trimesh.Trimesh(v.numpy(), body_model.faces, process=False)
    rng = np.random.default_rng(1)
    # points around the body (not hands or head, whose detail the coarse surface drops)
    body = [skeleton.BODY_PART_IDS[n] for n in ("torso", "pelvis", "thigh.L", "thigh.R", "shin.L", "shin.R",
                                                "upper_arm.L", "upper_arm.R", "forearm.L", "forearm.R")]
    cand = np.flatnonzero(np.isin(body_model.vertex_parts, body) & (s.cluster >= 0))
    idx = rng.choice(cand, 400, replace=False)
    q = v.numpy()[idx] + full.vertex_normals[idx] * rng.uniform(-0.005, 0.03, (400, 1))
    d, cp = point_to_surface(v[None], torch.tensor(q), s)
    d = d[0].numpy()
    _, d_coarse, _ = trimesh.proximity.closest_point(coarse, q)
    np.testing.assert_allclose(d, d_coarse, atol=1e-5)  # distances are floored at 1 um (gradient at 0)
    np.testing.assert_allclose(np.linalg.norm(cp[0].numpy() - q, axis=1), d, atol=1e-5)
    _, d_full, _ = trimesh.proximity.closest_point(full, q)
    err = np.abs(d - d_full)
    assert np.median(err) < 0.002 and np.percentile(err, 95) < 0.006, (np.median(err), np.percentile(err, 95))


def test_point_to_surface_over_distinct_candidates_is_the_full_candidate_search(body_model, truth, monkeypatch):
    """The candidate triangles de-duplicated (first occurrences) give the same triangle, point and
    distance as all 8 nearest vertices' triangles with their repeats."""
    from pipeline.body import surface as su

    g = torch.Generator().manual_seed(3)
    V = truth.vertices.double().expand(4, -1, -1) + 0.01 * torch.randn(4, truth.vertices.shape[1], 3, generator=g,
                                                                        dtype=torch.float64)
    V = V.float()
    pts = V[0, torch.randint(0, V.shape[1], (12,), generator=g)] + 0.03 * torch.randn(12, 3, generator=g)
    first_occurrences = su._first_occurrences
    ids = torch.tensor([[5, 3, 5, 1, 3, 3], [2, 2, 2, 2, 2, 2], [7, 6, 5, 4, 3, 2]])
    assert first_occurrences(ids).tolist() == [[5, 3, 1, 5, 5, 5], [2, 2, 2, 2, 2, 2], [7, 6, 5, 4, 3, 2]]
    a = point_to_surface(V, pts, return_faces=True)
    monkeypatch.setattr(su, "_first_occurrences", lambda cand: cand)
    b = point_to_surface(V, pts, return_faces=True)
    assert all(torch.equal(x, y) for x, y in zip(a, b))


def test_point_to_surface_is_differentiable(truth):
    v = truth.vertices[:, downsampled_surface().vertex_index].double().clone().requires_grad_(True)
    q = v.detach()[0, :5] + torch.tensor([0.0, 0.0, 0.02], dtype=torch.float64)
    d, _ = point_to_surface(v, q)
    d.sum().backward()
    assert torch.isfinite(v.grad).all() and float(v.grad.abs().sum()) > 0


def test_global_offset_recovers_a_translation(body_model, truth):
    shift = torch.tensor([0.1, -0.05, 0.02], dtype=torch.float64)
    rng = np.random.default_rng(2)
    s = downsampled_surface()
    sel = rng.choice(np.flatnonzero(s.cluster >= 0), 10, replace=False)  # points over the whole body
    m = truth.vertices[0].double()[sel]
    V = truth.vertices.double() + shift  # the estimate sits 11 cm off
    t = global_offset(V, m, method="icp", iters=20)
    assert float((t - shift).norm()) < 0.005, t
    # the sign: shifting the samples by -t_offset brings them onto the measurements
    d_before = point_to_surface(V, m)[0].mean()
    d_after = point_to_surface(V - t, m)[0].mean()
    assert d_after < 0.2 * d_before
    # the paper's single step points the same way
    tp = global_offset(V, m, method="paper")
    assert float(tp @ shift) > 0


def test_fusion_reduces_joint_error(body_model, truth):
    dist = _distribution(16, depth_error_m=0.1)
    meas = _leg_measurements(body_model, truth, K=10)
    e_ml0 = float(_joint_error(body_model, dist.ml, truth))
    e_s0 = float(_joint_error(body_model, dist.samples, truth).mean())
    res = fuse(body_model, dist, meas, FusionConfig(iters=30))
    e_ml1 = float(_joint_error(body_model, res.ml, truth))
    e_s1 = float(_joint_error(body_model, res.samples, truth).mean())
    assert e_ml1 < 0.75 * e_ml0, (e_ml0, e_ml1)
    assert e_s1 < 0.85 * e_s0, (e_s0, e_s1)
    assert res.diagnostics["mean_distance_after_m"] < 0.5 * res.diagnostics["mean_distance_before_m"]
    assert res.samples.batch_size == 16 and res.ml.batch_size == 1 and res.loss.shape == (16,)
    assert res.ml_loss <= float(res.loss.min()) + 1e-9
    assert set(res.timings) >= {"rest", "offset", "optimise", "final", "total"}


def test_fusion_is_deterministic(body_model, truth):
    dist = _distribution(8)
    meas = _leg_measurements(body_model, truth, K=5)
    a = fuse(body_model, dist, meas, FusionConfig(iters=5))
    b = fuse(body_model, dist, meas, FusionConfig(iters=5))
    for x, y in zip(a.samples.tensors() + a.ml.tensors(), b.samples.tensors() + b.ml.tensors()):
        assert torch.equal(x, y)
    assert torch.equal(a.t_offset, b.t_offset) and torch.equal(a.loss, b.loss)


def test_a_second_fusion_into_the_same_posterior_reuses_its_rest_state_with_the_same_result(body_model, truth):
    from pipeline.estimation import fusion

    dist = _distribution(8)
    fusion._REST_CACHE.clear()
    first = fuse(body_model, dist, _leg_measurements(body_model, truth, K=3, seed=1), FusionConfig(iters=5))
    assert len(fusion._REST_CACHE) == 1
    cached = fusion._REST_CACHE[0][2]
    other = _leg_measurements(body_model, truth, K=5, seed=2)
    a = fuse(body_model, dist, other, FusionConfig(iters=5))  # the same candidates: the kept rest state
    assert len(fusion._REST_CACHE) == 1 and fusion._REST_CACHE[0][2] is cached
    fusion._REST_CACHE.clear()
    b = fuse(body_model, dist, other, FusionConfig(iters=5))  # recomputed
    for x, y in zip(a.samples.tensors() + a.ml.tensors(), b.samples.tensors() + b.ml.tensors()):
        assert torch.equal(x, y)
    assert torch.equal(a.loss, b.loss) and not torch.equal(a.loss, first.loss)


def test_paper_data_term_with_alpha_001_barely_moves(body_model, truth):
    """Documents the calibration: alpha = 0.01 against our Gaussian density is negligible."""
    dist = _distribution(8)
    meas = _leg_measurements(body_model, truth, K=10)
    g = fuse(body_model, dist, meas, FusionConfig(iters=10, offset="none"))
    p = fuse(body_model, dist, meas, FusionConfig(iters=10, offset="none", data_term="paper"))
    assert p.diagnostics["mean_distance_after_m"] > 0.9 * p.diagnostics["mean_distance_before_m"]
    assert g.diagnostics["mean_distance_after_m"] < 0.5 * g.diagnostics["mean_distance_before_m"]


def test_closest_sample_picks_the_sample_nearest_the_measurements(body_model, truth):
    true = _true_params()
    S = 6
    # sample i is the true body moved by 4 (i - 3) cm along x: sample 3 is exact
    tr = true.transl + torch.tensor([[0.04, 0.0, 0.0]]) * (torch.arange(S)[:, None] - 3)
    samples = BodyParams(true.pose.expand(S, -1, -1).clone(), true.global_orient.expand(S, -1).clone(), tr,
                         true.phenotype.expand(S, -1).clone())
    mean = params_to_vector(true).double()[0]
    dist = PoseDistribution(samples, true, mean, torch.eye(PARAM_DIM, dtype=torch.float64) * 100, "hand-made")
    meas = _leg_measurements(body_model, truth, K=6)
    best, i = closest_sample(body_model, dist, meas, return_index=True)
    assert i == 3
    assert torch.equal(best.transl, samples.transl[3:4])
    r = fuse(body_model, dist, meas, FusionConfig(method="cs"))
    assert torch.equal(r.ml.transl, samples.transl[3:4])


def test_closest_sample_never_picks_a_sample_that_is_not_finite(body_model, truth):
    """A NaN sample (a flow draw that overflowed) must not win the CS argmin (argmin returns a NaN's
    index)."""
    true = _true_params()
    S = 6
    tr = true.transl + torch.tensor([[0.04, 0.0, 0.0]]) * (torch.arange(S)[:, None] - 3)
    tr[1] = float("nan")
    samples = BodyParams(true.pose.expand(S, -1, -1).clone(), true.global_orient.expand(S, -1).clone(), tr,
                         true.phenotype.expand(S, -1).clone())
    mean = params_to_vector(true).double()[0]
    dist = PoseDistribution(samples, true, mean, torch.eye(PARAM_DIM, dtype=torch.float64) * 100, "hand-made")
    _, i = closest_sample(body_model, dist, _leg_measurements(body_model, truth, K=6), return_index=True)
    assert i == 3


def test_posterior_after_replaces_samples_and_keeps_density(body_model, truth):
    dist = _distribution(8)
    meas = _leg_measurements(body_model, truth, K=5)
    res = fuse(body_model, dist, meas, FusionConfig(iters=5))
    post = posterior_after(dist, res)
    assert torch.equal(post.samples.pose, res.samples.pose) and torch.equal(post.ml.pose, res.ml.pose)
    assert torch.equal(post.mean, dist.mean) and torch.equal(post.precision, dist.precision)
    # the next update keeps the image-density anchors of the samples
    assert torch.equal(post.diagnostics["fusion_state"]["anchor"], params_to_vector(dist.samples).double())
    res2 = fuse(body_model, post, _leg_measurements(body_model, truth, K=8), FusionConfig(iters=5))
    assert res2.samples.batch_size == 8
    # it starts from the fused samples and brings them nearer all eight points
    assert res2.diagnostics["mean_distance_after_m"] < res2.diagnostics["mean_distance_before_m"]
    d_post = point_to_surface(surface_forward(body_model)(post.samples).double(),
                              torch.as_tensor(_leg_measurements(body_model, truth, K=8).points))[0].mean()
    assert res2.diagnostics["mean_distance_before_m"] == pytest.approx(float(d_post), rel=1e-3)


def test_fusion_config_defaults_and_validation():
    import dataclasses

    cfg = FusionConfig()
    assert (cfg.method, cfg.iters, cfg.data_term, cfg.prior, cfg.offset, cfg.offset_from) == (
        "sf", 10, "gaussian", "sample", "paper", "ml")
    with pytest.raises(dataclasses.FrozenInstanceError):
        cfg.iters = 3
    assert dataclasses.replace(cfg, iters=3).iters == 3
    for field in ("method", "data_term", "prior", "offset", "offset_from"):
        with pytest.raises(ValueError, match=f"FusionConfig.{field}: unknown value 'bogus'"):
            FusionConfig(**{field: "bogus"})


# ----------------------------------------------------------------------------------------------
# the objective with a full precision, against an independent computation

def _full_precision(seed: int = 7) -> torch.Tensor:
    """A full (non-diagonal) 69 x 69 precision like a fit's Laplace posterior gives: the marginal
    standard deviations of ``_distribution`` (0.15 rad on the legs, 0.05 elsewhere) with strong
    correlations between parameters (|rho| up to ~0.8)."""
    g = torch.Generator().manual_seed(seed)
    A = torch.randn(PARAM_DIM, 8, generator=g, dtype=torch.float64)
    C = A @ A.T + 2.0 * torch.eye(PARAM_DIM, dtype=torch.float64)
    d = torch.sqrt(torch.diag(C))
    corr = C / d[:, None] / d[None, :]
    sd = torch.full((PARAM_DIM,), 0.05, dtype=torch.float64)
    for n in LEGS:
        j = J.index(n)
        sd[3 * j: 3 * j + 3] = 0.15
    cov = corr * sd[:, None] * sd[None, :]
    return torch.linalg.inv(cov)


def _full_distribution(S: int, seed: int = 1) -> PoseDistribution:
    base = _distribution(S, seed)
    prec = _full_precision()
    samples = sample_gaussian(base.mean, torch.linalg.cholesky(prec), S, seed=seed)
    return PoseDistribution(samples, base.ml, base.mean, prec, "hand-made")


def _coarse_distances(body_model, params: BodyParams, points: np.ndarray) -> np.ndarray:
    """(S, K) distances from the points to each body's coarse surface: Anny's own forward and
    trimesh's exact closest point (neither the fast forward nor point_to_surface of fusion)."""
    s = downsampled_surface()
    with torch.no_grad():
        v = body_model(params.to(torch.float64)).vertices[:, s.vertex_index].numpy()
    return np.stack([trimesh.proximity.closest_point(trimesh.Trimesh(vi, s.faces, process=False), points)[1] for vi in v])


def _mahalanobis_np(x: np.ndarray, mean: np.ndarray, P: np.ndarray) -> np.ndarray:
    r = x - mean
    return 0.5 * np.einsum("ri,ij,rj->r", r, P, r)


def test_objective_helpers_with_a_full_precision():
    from pipeline.estimation import fusion as fu

    P = _full_precision()
    assert float((P - torch.diag(torch.diag(P))).abs().max()) > 0.3 * float(torch.diag(P).min())  # not diagonal
    g = torch.Generator().manual_seed(2)
    mean = torch.randn(PARAM_DIM, generator=g, dtype=torch.float64)
    x = mean + 0.1 * torch.randn(5, PARAM_DIM, generator=g, dtype=torch.float64)
    chol = torch.linalg.cholesky(P)
    np.testing.assert_allclose(fu._mahalanobis(x, mean, chol).numpy(), _mahalanobis_np(x.numpy(), mean.numpy(), P.numpy()),
                               rtol=1e-10)
    # whitened coordinates: x = x0 + z L^-1 over the first 63 numbers, so the density term is |z|^2 / 2
    for nopt in (63, PARAM_DIM):
        minv_t = fu._whitening(P, nopt)
        z = torch.randn(5, nopt, generator=g, dtype=torch.float64)
        xo = fu._from_whitened(z, x, minv_t)
        dx = (xo - x)[:, :nopt].numpy()
        np.testing.assert_allclose(0.5 * np.einsum("ri,ij,rj->r", dx, P[:nopt, :nopt].numpy(), dx),
                                   0.5 * (z ** 2).sum(1).numpy(), rtol=1e-9)
        assert torch.equal(xo[:, nopt:], x[:, nopt:])
    # the data terms
    d = torch.tensor([[0.01, 0.02, 0.0], [0.03, 0.0, 0.05]], dtype=torch.float32)
    sig = torch.tensor([0.01, 0.02, 0.005], dtype=torch.float64)
    np.testing.assert_allclose(fu._data_cost(d, sig, "gaussian", 0.01).numpy(),
                               [0.5 * (1.0 + 1.0 + 0.0), 0.5 * (9.0 + 0.0 + 100.0)], rtol=1e-6)
    np.testing.assert_allclose(fu._data_cost(d, sig, "paper", 0.01).numpy(), [0.01 * 0.03 / 3, 0.01 * 0.08 / 3], rtol=1e-6)


def test_candidate_costs_with_a_full_precision(body_model, truth):
    """Eq. 14 of every candidate, with the sample prior: row 0 (the image ML) pays -log p(x + o | I),
    the sample rows 1/2 (x + o - anchor)^T P (x + o - anchor); all pay sum d^2 / (2 sigma^2) with
    their own measurement rows; o is the accumulated offset in the translation slot."""
    from pipeline.estimation import fusion as fu

    dist = _full_distribution(4)
    meas = _leg_measurements(body_model, truth, K=6)
    P = dist.precision
    chol = torch.linalg.cholesky(P)
    surface = downsampled_surface()
    fwd = surface_forward(body_model, surface)
    X0 = torch.cat([params_to_vector(dist.ml).double(), params_to_vector(dist.samples).double()])
    g = torch.Generator().manual_seed(4)
    x = X0 + 0.02 * torch.randn(X0.shape, generator=g, dtype=torch.float64)
    x[:, SLICES["phenotype"]] = X0[:, SLICES["phenotype"]]
    anchor = params_to_vector(dist.samples).double() + 0.03 * torch.randn(4, PARAM_DIM, generator=g, dtype=torch.float64)
    o = torch.zeros(PARAM_DIM, dtype=torch.float64)
    o[SLICES["transl"]] = torch.tensor([0.02, -0.05, 0.01], dtype=torch.float64)
    sig = torch.tensor([0.01, 0.02, 0.01, 0.03, 0.01, 0.02], dtype=torch.float64)
    obj = fu._Objective(fwd, surface, sig, dist.mean, chol, anchor, o, 1, "gaussian", 0.01)
    pts = torch.as_tensor(meas.points, dtype=torch.float32)
    rows = pts[None].repeat(5, 1, 1) + 0.01 * torch.randn(5, 6, 3, generator=g)
    state = fwd.rest_state(x[:, SLICES["phenotype"]])
    cost, d = fu._candidate_costs(obj, x, rows, state, "sample")
    d_ref = np.stack([_coarse_distances(body_model, vector_to_params(x[r:r + 1]).to(torch.float32), rows[r].double().numpy())[0]
                      for r in range(5)])
    np.testing.assert_allclose(d.double().numpy(), d_ref, atol=2e-5)
    data = (0.5 * d_ref ** 2 / sig.numpy()[None] ** 2).sum(1)
    xn, on, Pn = x.numpy(), o.numpy(), P.numpy()
    prior = np.r_[_mahalanobis_np(xn[:1] + on, dist.mean.numpy(), Pn), _mahalanobis_np(xn[1:] + on - anchor.numpy(), 0.0, Pn)]
    np.testing.assert_allclose(cost.numpy(), prior + data, rtol=1e-4)
    dens, _ = fu._candidate_costs(obj, x, rows, state, "density")
    np.testing.assert_allclose(dens.numpy(), _mahalanobis_np(xn + on, dist.mean.numpy(), Pn) + data, rtol=1e-4)


def test_fused_loss_is_the_posterior_objective_with_a_full_precision(body_model, truth):
    """fuse's reported loss of every optimised sample (and of ml) is -log p(x | I) with the full
    precision plus the Gaussian data term of the measured points, recomputed here from the returned
    parameters alone; and the optimisation lowered it from where the samples started."""
    dist = _full_distribution(8)
    meas = _leg_measurements(body_model, truth, K=8)
    res = fuse(body_model, dist, meas, FusionConfig(iters=8))
    P, mean = dist.precision.numpy(), dist.mean.numpy()
    sig = 0.01  # the measurements' sigma (above the 5 mm floor)
    for params, loss in ((res.samples, res.loss.numpy()), (res.ml, np.array([res.ml_loss]))):
        x = params_to_vector(params).double().numpy()
        d = _coarse_distances(body_model, params, meas.points)
        expected = _mahalanobis_np(x, mean, P) + (0.5 * d ** 2 / sig ** 2).sum(1)
        np.testing.assert_allclose(loss, expected, rtol=2e-3)
    x0 = params_to_vector(dist.samples).double().numpy()
    before = _mahalanobis_np(x0, mean, P) + (0.5 * _coarse_distances(body_model, dist.samples, meas.points) ** 2 / sig ** 2).sum(1)
    assert res.ml_loss < before.min() and np.median(res.loss.numpy()) < np.median(before)
