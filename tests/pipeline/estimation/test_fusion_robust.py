"""Robust fusion (pipeline/estimation/fusion.py): the robust data losses and the free-space term.

The distribution is built by hand, centred on a known posed body (so that whatever moves, moves
because of the term under test); the measurements and capsules are placed on that body's real
Anny surface.
"""
import numpy as np
import pytest
import torch

from pipeline.body import skeleton
from pipeline.body.model import BodyParams
from pipeline.body.surface import downsampled_surface, point_to_surface
from pipeline.estimation import fusion as fu
from pipeline.estimation.distribution import PARAM_DIM, SLICES, PoseDistribution, params_to_vector, sample_gaussian, vector_to_params
from pipeline.estimation.fusion import FusionConfig, free_space_cost, fuse, surface_forward
from pipeline.sensing.measurements import FreeSpaceCapsule, SurfacePoints

J = skeleton.POSE_JOINT_NAMES


def _true_params() -> BodyParams:
    pose = torch.zeros(1, skeleton.NUM_POSE_JOINTS, 3)
    for name, v in {"hip.L": [-0.5, 0, 0.1], "knee.L": [0.8, 0, 0], "hip.R": [-0.2, 0, 0], "knee.R": [0.3, 0, 0]}.items():
        pose[0, J.index(name)] = torch.tensor(v)
    return BodyParams(pose, torch.tensor([[0.0, 0.0, 0.3]]), torch.tensor([[0.2, 1.5, 0.9]]), torch.full((1, 6), 0.5))


def _centred_distribution(S: int = 8, seed: int = 1) -> PoseDistribution:
    """Centred on the true body: sd 0.08 rad on the pose, 0.02 on the orientation, 2 cm on the
    translation, 0.05 on the phenotype."""
    mean = params_to_vector(_true_params()).double()[0]
    sd = torch.full((PARAM_DIM,), 0.08, dtype=torch.float64)
    sd[SLICES["global_orient"]] = 0.02
    sd[SLICES["transl"]] = 0.02
    sd[SLICES["phenotype"]] = 0.05
    prec = torch.diag(1.0 / sd**2)
    samples = sample_gaussian(mean, torch.linalg.cholesky(prec), S, seed=seed)
    return PoseDistribution(samples, vector_to_params(mean[None]).to(torch.float32), mean, prec, "hand-made")


@pytest.fixture(scope="module")
def truth(body_model):
    with torch.no_grad():
        return body_model(_true_params())


def _part_vertices(body_model, truth, part: str) -> np.ndarray:
    return truth.vertices[0].numpy()[body_model.vertex_parts == skeleton.BODY_PART_IDS[part]]


def test_robust_losses_equal_the_gaussian_one_for_small_distances_and_saturate():
    d = torch.tensor([[0.001, 0.01, 0.03, 0.3, 1.0]], dtype=torch.float32)
    sig = torch.full((5,), 0.02, dtype=torch.float64)
    g = fu._data_cost(d, sig, "gaussian", 0.01)
    for robust in ("geman-mcclure", "cauchy"):
        big = fu._data_cost(d, sig, "gaussian", 0.01, robust, 1e4)
        assert big.item() == pytest.approx(g.item(), rel=1e-6)
    per = lambda robust, c: fu._data_cost(d[:, -1:], sig[:1], "gaussian", 0.01, robust, c).item()  # noqa: E731
    # a point 1 m off: Gaussian 1250 nats; Geman-McClure bounded by c^2 / 2 sigma^2 = 12.5 (c = 0.1)
    assert per("none", 0.1) == pytest.approx(1250.0)
    assert per("geman-mcclure", 0.1) == pytest.approx(1250.0 * 0.01 / 1.01)
    assert per("cauchy", 0.1) == pytest.approx(12.5 * np.log1p(100.0))


def test_fusion_config_checks_the_new_fields():
    with pytest.raises(ValueError, match="FusionConfig.robust"):
        FusionConfig(robust="huber")
    with pytest.raises(ValueError, match="robust_scale_m"):
        FusionConfig(robust="cauchy", robust_scale_m=0.0)
    with pytest.raises(ValueError, match="needs data_term 'gaussian'"):
        FusionConfig(robust="cauchy", data_term="paper")
    with pytest.raises(ValueError, match="FusionConfig.space"):
        FusionConfig(space="z")
    with pytest.raises(ValueError, match="free_space_sigma_m"):
        FusionConfig(free_space_sigma_m=-1.0)


def test_a_far_outlier_moves_a_limb_under_the_gaussian_loss_but_not_under_a_robust_one(body_model, truth):
    """Six exact points on the torso and one outlier 30 cm in front of the left foot (a false
    LiDAR return): the Gaussian term drags the foot towards it, Geman-McClure (c = 5 cm) leaves it
    where the torso points and the density put it, Cauchy pulls less."""
    dist = _centred_distribution()
    rng = np.random.default_rng(0)
    torso = _part_vertices(body_model, truth, "torso")
    foot = _part_vertices(body_model, truth, "foot.L")
    tip = foot[np.argmin(foot[:, 1])]  # the front of the left foot (the body faces about -y)
    outlier = tip + np.array([0.0, -0.30, 0.0])
    pts = np.vstack([torso[rng.choice(len(torso), 6, replace=False)], outlier])
    meas = SurfacePoints(pts, ["lidar"] * 7, [0.02] * 7)
    surface = downsampled_surface()
    fwd = surface_forward(body_model, surface)
    out = torch.as_tensor(outlier[None], dtype=torch.float32)

    def outlier_distance(params):
        with torch.no_grad():
            return point_to_surface(fwd(params), out, surface)[0].double().mean().item()

    start = outlier_distance(dist.ml)
    assert start > 0.25
    moved = {}
    for robust in ("none", "geman-mcclure", "cauchy"):
        cfg = FusionConfig(offset="none", robust=robust, robust_scale_m=0.05)
        res = fuse(body_model, dist, meas, cfg, seed=0)
        moved[robust] = start - outlier_distance(res.ml)
        samples_moved = np.mean([outlier_distance(dist.samples.index(i)) - outlier_distance(res.samples.index(i))
                                 for i in range(dist.num_samples)])
        moved[robust + " samples"] = samples_moved
    assert moved["none"] > 0.04 and moved["none samples"] > 0.04
    # Geman-McClure's pull vanishes far out; Cauchy's only decays (c^2 / sigma^2 d / (c^2 + d^2))
    assert moved["geman-mcclure"] < 0.05 * moved["none"], moved
    assert moved["geman-mcclure samples"] < 0.05 * moved["none samples"], moved
    assert moved["cauchy"] < 0.8 * moved["none"] and moved["cauchy samples"] < 0.8 * moved["none samples"], moved


def test_free_space_cost_against_the_capsule_distance():
    cap = FreeSpaceCapsule(np.array([0.0, 0.0, 0.0]), np.array([0.2, 0.0, 0.1]), 0.05)
    pts = np.random.default_rng(3).uniform(-0.1, 0.3, size=(500, 3))
    e = np.maximum(0.0, -cap.distance(pts))
    ours = free_space_cost(torch.as_tensor(pts[None]), fu.capsule_tensor([cap]), 0.01)
    assert (e > 0).sum() > 10
    assert ours.item() == pytest.approx(float((0.5 * e**2 / 0.01**2).sum()), rel=1e-9)
    with pytest.raises(ValueError, match="FreeSpaceCapsule.radius"):
        FreeSpaceCapsule(np.zeros(3), np.ones(3), 0.0)
    with pytest.raises(ValueError, match="FreeSpaceCapsule.start"):
        FreeSpaceCapsule(np.zeros(2), np.ones(3), 0.04)
    with pytest.raises(TypeError, match="free_space\\[0\\]"):
        fu.capsule_tensor([(np.zeros(3), np.ones(3), 0.04)])


def test_the_free_space_term_pushes_the_surface_out_of_a_capsule(body_model, truth):
    """A missed touch that swept along the front of the left shin (a 4 cm capsule whose axis runs
    2 cm in front of the shin's front-most vertex, no contact): fused with no point measurement at
    all, the samples' and the ML's shins leave the capsule. (A capsule through a limb's centre
    pushes its two sides apart and barely moves it: the term sees surface vertices, not the
    volume.)"""
    dist = _centred_distribution()
    shin = _part_vertices(body_model, truth, "shin.L")
    front = shin[np.argmin(shin[:, 1])] + np.array([0.0, -0.02, 0.0])  # the body faces about -y
    cap = FreeSpaceCapsule(front - np.array([0.15, 0.0, 0.0]), front + np.array([0.15, 0.0, 0.0]), 0.04)
    surface = downsampled_surface()
    fwd = surface_forward(body_model, surface)

    def depth_inside(params):  # (S,) deepest kept vertex inside the capsule [m]
        with torch.no_grad():
            V = fwd(params).double().numpy()
        return np.array([max(0.0, -cap.distance(v).min()) for v in V])

    empty = SurfacePoints(np.zeros((0, 3)), [], [])
    before_s, before_ml = depth_inside(dist.samples), depth_inside(dist.ml)[0]
    assert before_ml > 0.01 and before_s.mean() > 0.008
    res = fuse(body_model, dist, empty, FusionConfig(), free_space=[cap], seed=0)
    after_s, after_ml = depth_inside(res.samples), depth_inside(res.ml)[0]
    assert after_ml < 0.25 * before_ml
    assert after_s.mean() < 0.4 * before_s.mean()
    assert res.diagnostics["mean_distance_after_m"] != res.diagnostics["mean_distance_after_m"]  # no point: NaN
    # without the capsule nothing is fused (no measurement): the samples come back unchanged
    same = fuse(body_model, dist, empty, FusionConfig(), free_space=[], seed=0)
    assert all(torch.equal(a, b) for a, b in zip(same.samples.tensors(), dist.samples.tensors()))
