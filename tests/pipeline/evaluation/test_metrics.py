"""Metrics against hand-computed cases."""
from __future__ import annotations

import numpy as np
import pytest

from pipeline.body import skeleton
from pipeline.evaluation import metrics

J = len(skeleton.EVAL_JOINT_NAMES)


def _gt(seed=0):
    return np.random.default_rng(seed).normal(0.0, 0.3, (J, 3))


def test_joint_errors_and_table_by_hand():
    gt = np.zeros((J, 3))
    pred = np.zeros((J, 3))
    pred[:, 0] = 0.03  # every joint 3 cm off along x
    pred[skeleton.EVAL_JOINT_NAMES.index("Head")] = [0.0, 0.04, 0.0]  # the head 4 cm along y
    t = metrics.error_table(pred, gt)
    assert t["errors_mm"]["Head"] == pytest.approx(40.0)
    assert t["errors_mm"]["Pelvis"] == pytest.approx(30.0)
    assert t["errors_mm"]["All"] == pytest.approx((40.0 + 30.0 * (J - 1)) / J)
    # root alignment removes the common shift; only the head differs from the pelvis' offset
    assert t["mpjpe_mm"] == pytest.approx(np.hypot(30.0, 40.0) / J)


def test_mpjpe_ignores_translation_only():
    gt = _gt()
    assert metrics.mpjpe(gt + [0.5, -0.2, 0.1], gt) == pytest.approx(0.0, abs=1e-12)
    R = np.array([[0.0, -1.0, 0.0], [1.0, 0.0, 0.0], [0.0, 0.0, 1.0]])
    assert metrics.mpjpe(gt @ R.T, gt) > 0.1


def test_pa_mpjpe_removes_similarity():
    gt = _gt(1)
    a = 0.7
    R = np.array([[np.cos(a), -np.sin(a), 0.0], [np.sin(a), np.cos(a), 0.0], [0.0, 0.0, 1.0]])
    pred = 1.3 * gt @ R.T + [0.2, 0.1, -0.3]
    assert metrics.pa_mpjpe(pred, gt) == pytest.approx(0.0, abs=1e-9)
    # a reflection is not a rotation: Procrustes must not undo it
    mirrored = gt * [-1.0, 1.0, 1.0]
    assert metrics.pa_mpjpe(mirrored, gt) > 0.01


def test_pa_alignment_is_least_squares_and_invariant():
    gt = _gt(2)
    pred = gt + np.random.default_rng(3).normal(0.0, 0.02, gt.shape)
    aligned = metrics.procrustes_align(pred, gt)
    # the identity is one candidate similarity: the optimum's squared error cannot be larger
    assert ((aligned - gt) ** 2).sum() <= ((pred - gt) ** 2).sum() + 1e-15
    # invariant to a similarity applied to the prediction
    R = np.array([[0.0, 0.0, 1.0], [0.0, 1.0, 0.0], [-1.0, 0.0, 0.0]])
    assert metrics.pa_mpjpe(0.5 * pred @ R.T - 1.0, gt) == pytest.approx(metrics.pa_mpjpe(pred, gt), rel=1e-9)


def test_bad_shapes_raise():
    with pytest.raises(ValueError, match="expected"):
        metrics.joint_errors(np.zeros((J, 2)), np.zeros((J, 2)))
