"""Calibration statistics on hand-made samples: a calibrated Gaussian gives e²/σ² ≈ 1 and the
nominal coverage, an overconfident one does not; Spearman on known ranks; the normal component of
a hand-made mesh; min-of-S; the suite aggregation, its markdown and its figure."""
from __future__ import annotations

import numpy as np
import pytest

from pipeline.body import skeleton
from pipeline.evaluation import calibration as cal

J = len(skeleton.EVAL_JOINT_NAMES)
ROOT = skeleton.EVAL_JOINT_NAMES.index("Pelvis")

# an octahedron centred at the origin, counter-clockwise seen from outside: vertex normals are radial
OCTA_V = np.array([[1, 0, 0], [-1, 0, 0], [0, 1, 0], [0, -1, 0], [0, 0, 1], [0, 0, -1]], dtype=float)
OCTA_F = np.array([[0, 2, 4], [2, 1, 4], [1, 3, 4], [3, 0, 4], [2, 0, 5], [1, 2, 5], [3, 1, 5], [0, 3, 5]])


def _gaussian_cases(num_cases: int, S: int, truth_scale: float, seed: int = 0) -> list[dict]:
    """Per case: a random mode, per-joint anisotropic spreads; samples ~ N(mode, Σ_j), truth ~
    N(mode, (truth_scale² Σ_j)): calibrated for truth_scale = 1, overconfident for > 1."""
    rng = np.random.default_rng(seed)
    recs = []
    for _ in range(num_cases):
        mode = rng.normal(0.0, 0.3, (J, 3))
        sd = rng.uniform(0.01, 0.08, (J, 3))
        samples = mode + sd * rng.normal(size=(S, J, 3))
        truth = mode + truth_scale * sd * rng.normal(size=(J, 3))
        recs.append(cal.calibration_record(samples, mode, truth))
    return recs


def test_calibrated_gaussian_gives_one_and_nominal_coverage():
    s = cal.summarise_calibration(_gaussian_cases(150, 200, 1.0))
    for variant in cal.VARIANTS:
        j = s[variant]["joints"]
        assert j["z2_mean"] == pytest.approx(1.0, abs=0.08), variant
        assert j["z2_axis_mean"] == pytest.approx(1.0, abs=0.08), variant
        for p, observed in j["coverage"].items():
            assert observed == pytest.approx(float(p), abs=0.035), (variant, p)
    assert s["cases"] == 150 and s["levels"] == list(cal.LEVELS)


def test_overconfident_gaussian_is_caught():
    s = cal.summarise_calibration(_gaussian_cases(60, 200, 3.0, seed=1))
    j = s["absolute"]["joints"]
    assert j["z2_mean"] == pytest.approx(9.0, rel=0.15)  # errors 3x the spread: e²/σ² = 9
    assert j["coverage"]["0.5"] < 0.15 and j["coverage"]["0.95"] < 0.5
    under = cal.summarise_calibration(_gaussian_cases(60, 200, 0.5, seed=2))["absolute"]["joints"]
    assert under["z2_mean"] == pytest.approx(0.25, rel=0.15) and under["coverage"]["0.5"] > 0.8


def test_predictive_variance_and_rank_by_hand():
    x = np.array([[[0.0, 0.0, 0.0]], [[2.0, 0.0, 0.0]]])  # two samples of one point
    mu, var, var_axis = cal.predictive_variance(x)
    assert mu.tolist() == [[1.0, 0.0, 0.0]]
    # unbiased variance along x: ((1)² + (1)²) / 1 = 2, times (1 + 1/2)
    assert var_axis.tolist() == [[3.0, 0.0, 0.0]] and var.tolist() == [3.0]
    # the truth beyond 3 of 4 sample distances: u = (3 + 0.5) / 5
    u = cal.pit(np.array([2.5]), np.array([[1.0], [2.0], [3.0], [2.4]]))
    assert u.tolist() == [pytest.approx(0.7)]
    assert cal.coverage(np.array([0.1, 0.5, 0.9]), (0.5,)) == {"0.5": pytest.approx(2 / 3)}
    with pytest.raises(ValueError, match="at least 2 samples"):
        cal.predictive_variance(x[:1])


def test_spearman_on_known_ranks():
    assert cal.spearman([1, 2, 3, 4, 5], [10, 20, 30, 40, 50]) == pytest.approx(1.0)
    assert cal.spearman([1, 2, 3, 4, 5], [5, 4, 3, 2, 1]) == pytest.approx(-1.0)
    # rank differences (-1, 1, -1, 1, 0): 1 - 6 * 4 / (5 * 24) = 0.8
    assert cal.spearman([1, 2, 3, 4, 5], [2, 1, 4, 3, 5]) == pytest.approx(0.8)
    # ties take average ranks: x ranks (1.5, 1.5, 3, 4), y ranks (1, 2, 3, 4)
    rx, ry = np.array([1.5, 1.5, 3, 4]) - 2.5, np.array([1, 2, 3, 4]) - 2.5
    assert cal.spearman([7, 7, 8, 9], [1, 2, 3, 4]) == pytest.approx((rx @ ry) / np.sqrt((rx @ rx) * (ry @ ry)))
    assert cal.rankdata([3.0, 1.0, 3.0, 2.0]).tolist() == [3.5, 1.0, 3.5, 2.0]
    assert np.isnan(cal.spearman([1, 2], [1, 2])) and np.isnan(cal.spearman([1, 1, 1], [1, 2, 3]))


def test_spearman_across_cases_in_the_suite():
    """σ proportional to the mode's error per joint across cases: ρ = 1 for every joint."""
    rng = np.random.default_rng(4)
    direction = rng.normal(size=(J, 3))  # the mode's error direction per joint, the same in every case
    recs = []
    for k in range(8):
        truth = rng.normal(0.0, 0.3, (J, 3))
        sd = 0.01 * (k + 1)  # case k: spread and error both grow with k
        mode = truth + sd * direction
        samples = mode + sd * rng.normal(size=(256, J, 3))
        recs.append(cal.calibration_record(samples, mode, truth))
    s = cal.summarise_calibration(recs)
    for variant, n in (("absolute", J), ("relative", J - 1)):  # no pelvis once root-relative
        sp = s[variant]["joints"]["spearman_per_joint"]
        assert len(sp) == n and ("Pelvis" in sp) == (variant == "absolute")
        assert min(sp.values()) > 0.9 and s[variant]["joints"]["spearman_mean"] > 0.95, variant
    # shuffled spreads against the same errors: no rank correlation left
    sig = [r["absolute"]["sigma_mm"] for r in recs]
    for r, k in zip(recs, rng.permutation(8)):
        r["absolute"]["sigma_mm"] = sig[k]
    assert abs(cal.summarise_calibration(recs)["absolute"]["joints"]["spearman_mean"]) < 0.6


def test_normal_component_on_a_hand_made_mesh():
    """Octahedron, noise σ_n along the (radial) normals and σ_t across: calibrated along the
    normal, and the normal's share of the variance is σ_n² / (σ_n² + 2 σ_t²)."""
    rng = np.random.default_rng(5)
    sn, st, S = 0.03, 0.06, 400
    n = OCTA_V / np.linalg.norm(OCTA_V, axis=1, keepdims=True)
    t1 = np.roll(n, 1, axis=1)  # a unit vector perpendicular to each axis-aligned normal
    t2 = np.cross(n, t1)
    recs = []
    for _ in range(60):
        def draw(k):
            a, b, c = rng.normal(size=(3, k, len(OCTA_V), 1))
            return OCTA_V + sn * a * n + st * (b * t1 + c * t2)
        joints = rng.normal(0.0, 0.3, (J, 3))
        sj = np.repeat(joints[None], S, 0)
        recs.append(cal.calibration_record(sj, joints, joints, draw(S), OCTA_V, draw(1)[0], OCTA_F))
    s = cal.summarise_calibration(recs)
    for key in ("normal_mode", "normal_true"):
        nm = s["relative"][key]
        assert nm["variance_fraction"] == pytest.approx(sn ** 2 / (sn ** 2 + 2 * st ** 2), rel=0.05)
        assert nm["z2_mean"] == pytest.approx(1.0, abs=0.15)
        assert nm["sigma_rms_mm"] == pytest.approx(1000 * sn, rel=0.05)
    assert s["absolute"]["vertices"]["sigma_rms_mm"] == pytest.approx(1000 * np.sqrt(sn ** 2 + 2 * st ** 2), rel=0.05)


def test_min_of_s_and_mode():
    rng = np.random.default_rng(6)
    truth = rng.normal(0.0, 0.3, (J, 3))
    mode = truth + 0.05
    samples = truth + rng.normal(0.0, 0.1, (16, J, 3))
    samples[3] = truth + [0.2, -0.1, 0.3]  # a pure translation of the truth: 0 after root alignment
    m = cal.calibration_record(samples, mode, truth)["min_of_s"]
    assert m["mpjpe_mm"] == pytest.approx(0.0, abs=1e-9) and m["mpjpe_paper_mm"] == pytest.approx(0.0, abs=1e-9)
    assert m["mode_mpjpe_mm"] == pytest.approx(0.0, abs=1e-9)  # the mode is translated too


def test_summary_skips_old_records_and_markdown_shows_dashes():
    assert cal.summarise_calibration([None, None]) is None
    lines = cal.calibration_lines(None, "old run")
    assert any("—" in x for x in lines)
    s = cal.summarise_calibration([None] + _gaussian_cases(5, 32, 1.0))
    assert s["cases"] == 5
    md = "\n".join(cal.calibration_lines(s, "simulated", "camera only"))
    assert "| camera only | 5 | relative | joints |" in md and "min-of-S" in md
    md2 = "\n".join(cal.calibration_table_lines({"a": s, "b": None}, "two"))
    assert "| a | 5 | absolute | joints |" in md2 and "| b | 0 |" in md2


def test_bad_shapes_name_the_input():
    with pytest.raises(ValueError, match="sample_joints"):
        cal.calibration_record(np.zeros((4, J, 2)), np.zeros((J, 3)), np.zeros((J, 3)))
    with pytest.raises(ValueError, match="vertices"):
        cal.calibration_record(np.zeros((4, J, 3)), np.zeros((J, 3)), np.zeros((J, 3)), np.zeros((3, 6, 3)),
                               np.zeros((6, 3)), np.zeros((6, 3)), OCTA_F)
