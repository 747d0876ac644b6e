"""The information rule's arithmetic (pipeline.loop.information) and the paper-code draw
(pipeline.loop.am_rules), on hand-made sample sets whose answers are known in closed form."""
import numpy as np
import pytest

from pipeline.loop.am_rules import AM_RULES, check_rule, contact_probability, paper_code_draws
from pipeline.loop.information import (InformationSelector, joint_state, normal_observations, spread_points,
                                       view_gain)


def _two_vertex_case(a=0.1):
    """S = 4 samples of a 2-joint body (pelvis + one joint whose x is +-a) and a 2-vertex mesh:
    vertex 0 moves with the joint along x (its normal), vertex 1 moves along x in a pattern
    orthogonal to the joint's (and along y, which its normal +x does not see)."""
    s = np.array([1.0, -1.0, 1.0, -1.0])
    o = np.array([1.0, 1.0, -1.0, -1.0])
    joints = np.zeros((4, 2, 3))
    joints[:, 0] = [0.3, 0.2, 1.0]          # the pelvis, the same in every sample
    joints[:, 1] = joints[:, 0] + np.stack([a * s, np.zeros(4), np.zeros(4)], 1)
    verts = np.zeros((4, 2, 3))
    verts[:, 0, 0] = 0.5 + a * s            # follows the joint along x
    verts[:, 1, 0] = 0.7 + a * o            # orthogonal sample pattern
    verts[:, 1, 1] = a * s                  # correlated with the joint, but along y
    normals = np.array([[1.0, 0, 0], [1.0, 0, 0]])
    return joints, verts, normals


def test_two_vertex_case_gives_the_kalman_gain_and_zero_for_orthogonal():
    a, r = 0.1, 0.02
    joints, verts, normals = _two_vertex_case(a)
    x = joint_state(joints)
    assert x.shape == (4, 3) and np.allclose(x[:, 0], a * np.array([1, -1, 1, -1])) and np.allclose(x[:, 1:], 0)
    h = normal_observations(verts, normals)
    assert h.shape == (4, 2) and np.allclose(h[:, 0], 0.5 + x[:, 0])
    sel = InformationSelector.from_samples(x, h, r)
    assert sel.variance() == pytest.approx(a * a)
    g = sel.gains()
    # scalar Kalman: var x = cov(x, h) = var h = a^2 -> a^4 / (a^2 + r^2); vertex 1's n.v is uncorrelated
    assert g[0] == pytest.approx(a ** 4 / (a * a + r * r), rel=1e-12)
    assert g[1] == pytest.approx(0.0, abs=1e-15)
    # after measuring vertex 0 the state's variance is the Kalman posterior a^2 r^2 / (a^2 + r^2)
    sel.condition(0)
    assert sel.variance() == pytest.approx(a * a * r * r / (a * a + r * r), rel=1e-12)
    # the same vertex again: the gain of a second look at what is already known
    v1 = a * a * r * r / (a * a + r * r)
    assert sel.gains()[0] == pytest.approx(v1 * v1 / (v1 + r * r), rel=1e-10)


def test_the_normal_is_what_is_seen():
    """Vertex 1 of the hand-made case does carry the joint's variance, but along y: seen along +x it
    gains nothing, seen along +y it gains what vertex 0 gains along x."""
    a, r = 0.1, 0.02
    joints, verts, _ = _two_vertex_case(a)
    x = joint_state(joints)
    g_y = InformationSelector.from_samples(x, normal_observations(verts, np.array([[1.0, 0, 0], [0, 1.0, 0]])), r).gains()
    assert g_y[1] == pytest.approx(a ** 4 / (a * a + r * r), rel=1e-12)


def test_condition_is_the_exact_kalman_covariance_update():
    rng = np.random.default_rng(0)
    S, D, K, r = 40, 6, 5, 0.03
    X = rng.normal(size=(S, D)) * 0.1
    H = X @ rng.normal(size=(D, K)) * 0.5 + rng.normal(size=(S, K)) * 0.02
    sel = InformationSelector.from_samples(X, H, r)
    A = np.concatenate([X - X.mean(0), H - H.mean(0)], 1)
    P = A.T @ A / S
    k = 2
    i = D + k
    P_post = P - np.outer(P[:, i], P[i]) / (P[i, i] + r * r)
    expect_gain = (P[:D, i] ** 2).sum() / (P[i, i] + r * r)
    assert sel.gains()[k] == pytest.approx(expect_gain, rel=1e-12)
    sel.condition(k)
    B = np.concatenate([sel.state, sel.obs], 1)
    assert np.allclose(B.T @ B / S, P_post, atol=1e-14, rtol=1e-10)
    assert np.allclose(B.mean(0), 0, atol=1e-14)
    assert np.trace(P[:D, :D]) - sel.variance() == pytest.approx(expect_gain, rel=1e-10)


def test_a_batch_spreads_by_itself():
    """Two copies of the best observation and a weaker independent one: the greedy batch of two
    takes the best and then the independent one, not the duplicate (no exclusion radius)."""
    rng = np.random.default_rng(1)
    S = 64
    z = rng.normal(size=(S, 2))
    z, _ = np.linalg.qr(z - z.mean(0))  # centred and exactly uncorrelated over the samples
    z *= np.sqrt(S)
    X = np.stack([0.10 * z[:, 0], 0.08 * z[:, 1]], 1)
    H = np.stack([X[:, 0], X[:, 0], X[:, 1]], 1)
    sel = InformationSelector.from_samples(X, H, 0.02)
    g0 = sel.gains()
    assert g0[0] == pytest.approx(g0[1]) and g0[0] > g0[2]
    picked, gains = sel.select(2)
    assert picked.tolist() == [0, 2]
    assert gains[1] == pytest.approx(g0[2], rel=1e-9)  # independent: its gain is untouched by the first pick


def test_view_gain_matches_the_direct_formula_and_conditioning():
    rng = np.random.default_rng(2)
    S, D, m, r = 30, 5, 8, 2.0
    X = rng.normal(size=(S, D)) * 0.05
    Y = X @ rng.normal(size=(D, m)) * 100 + rng.normal(size=(S, m))
    Xa, Ya = X - X.mean(0), Y - Y.mean(0)
    Cxy, Cyy = Xa.T @ Ya / S, Ya.T @ Ya / S
    direct = np.trace(Cxy @ np.linalg.solve(Cyy + r * r * np.eye(m), Cxy.T))
    assert view_gain(X, Y, r) == pytest.approx(direct, rel=1e-9)
    # a view of something uncorrelated with the joints gains nothing
    W = rng.normal(size=(S, 3))
    W = W - Xa @ np.linalg.lstsq(Xa, W - W.mean(0), rcond=None)[0]
    assert view_gain(X, W, r) == pytest.approx(0.0, abs=1e-12)
    # conditioning on the view removes exactly its gain, and a second look gains the Kalman rest
    sel = InformationSelector.from_samples(X, Y[:, :1], r)
    before = sel.variance()
    sel.condition_block(Y, r)
    assert before - sel.variance() == pytest.approx(direct, rel=1e-9)


def test_spread_points_starts_at_the_centre_and_spreads():
    pts = np.array([[0, 0, 0], [0.01, 0, 0], [1, 0, 0], [-1, 0, 0], [0, 1, 0.0]])
    assert spread_points(pts, 3).tolist() == [0, 2, 3]
    assert spread_points(pts, 2, exclude_points=pts[[2]]).tolist() == [3, 4]
    assert spread_points(pts, 2, allowed=np.array([0, 1, 0, 1, 1], bool)).tolist() == [1, 3]


def test_paper_code_draws():
    rng = np.random.default_rng(0)
    V = 200
    v = np.random.default_rng(5).normal(size=(V, 3))
    cost = np.zeros(V)
    cost[17] = 50.0  # dominant: drawn first almost surely
    a = paper_code_draws(np.random.default_rng(3), cost, v, 10)
    b = paper_code_draws(np.random.default_rng(3), cost, v, 10)
    assert a.tolist() == b.tolist() and a[0] == 17 and len(set(a.tolist())) == 10
    # the distance term pushes later draws away from earlier ones: far more than uniform
    d = np.linalg.norm(v[a[1:]] - v[17], axis=1).mean()
    assert d > np.linalg.norm(v - v[17], axis=1).mean()
    with pytest.raises(ValueError, match="requested"):
        paper_code_draws(rng, cost, v, 3, allowed=np.arange(V) < 2)


def test_rule_names():
    assert AM_RULES == ("information", "argmax", "paper-code")
    with pytest.raises(ValueError, match="am_rule: must be one of information, argmax, paper-code"):
        check_rule("max")


def test_contact_probability_counts_the_samples_on_the_palms_path():
    """One vertex at the origin, normal +z; the palm starts 0.10 m above and travels 0.20 m down,
    half width 4 cm. Of 5 samples: on the path at z = 0, -0.09 and +0.05; below the travel
    (z = -0.11); beside the axis (x = 0.05)."""
    v = np.array([[[0, 0, 0.0]], [[0, 0, -0.09]], [[0, 0, 0.05]], [[0, 0, -0.11]], [[0.05, 0, 0]]])
    p = contact_probability(v, np.zeros((1, 3)), np.array([[0, 0, 1.0]]), 0.10, 0.20)
    assert p.tolist() == [pytest.approx(3 / 5)]
    # a sample above the palm's start is not met either
    assert contact_probability(np.array([[[0, 0, 0.12]]]), np.zeros((1, 3)), np.array([[0, 0, 1.0]]), 0.10, 0.20)[0] == 0
