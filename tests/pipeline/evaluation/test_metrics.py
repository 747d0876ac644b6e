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


def test_lsp14_is_the_papers_joint_set():
    # ProHMR's KEYPOINT_LIST [25..37, 43]: SPIN's R/L ankle, knee, hip, wrist, elbow, shoulder, Neck (LSP), Head (H36M)
    assert len(metrics.LSP14_JOINTS) == 14 and len(set(metrics.LSP14_JOINTS)) == 14
    assert set(skeleton.EVAL_JOINT_NAMES) - set(metrics.LSP14_JOINTS) == {"Pelvis", "Spine", "Thorax"}
    assert [skeleton.EVAL_JOINT_NAMES[i] for i in metrics.LSP14_INDEX] == list(metrics.LSP14_JOINTS)


def test_paper_metric_on_a_hand_made_skeleton():
    names = skeleton.EVAL_JOINT_NAMES
    gt = _gt(4)
    # the spine and thorax are not among the 14: moving them changes ours only
    pred = gt.copy()
    pred[names.index("Spine")] += [0.1, 0.0, 0.0]
    pred[names.index("Thorax")] += [0.0, 0.1, 0.0]
    assert metrics.mpjpe_paper(pred, gt) == pytest.approx(0.0, abs=1e-12)
    assert metrics.mpjpe(pred, gt) == pytest.approx(0.2 / J)
    # one of the 14 moved by 14 cm: 1 cm on average over the 14, 14/17 cm over ours
    pred = gt.copy()
    pred[names.index("L Wrist")] += [0.0, 0.0, 0.14]
    assert metrics.mpjpe_paper(pred, gt) == pytest.approx(0.01)
    assert metrics.mpjpe(pred, gt) == pytest.approx(0.14 / J)
    assert metrics.abs_error_paper(pred, gt) == pytest.approx(0.01)
    # the pelvis alone moved by d: after root alignment the 14 are all d off, ours 16 of 17
    pred = gt.copy()
    pred[names.index("Pelvis")] += [0.03, 0.04, 0.0]
    assert metrics.mpjpe_paper(pred, gt) == pytest.approx(0.05)
    assert metrics.mpjpe(pred, gt) == pytest.approx(0.05 * (J - 1) / J)
    assert metrics.abs_error_paper(pred, gt) == pytest.approx(0.0, abs=1e-12)  # unaligned: the pelvis is not counted
    # a translation: root-aligned 0, absolute its length; a similarity of the 14: PA 0
    assert metrics.mpjpe_paper(gt + [0.3, 0.0, 0.4], gt) == pytest.approx(0.0, abs=1e-12)
    assert metrics.abs_error_paper(gt + [0.3, 0.0, 0.4], gt) == pytest.approx(0.5)
    R = np.array([[0.0, -1.0, 0.0], [1.0, 0.0, 0.0], [0.0, 0.0, 1.0]])
    sim = 1.2 * gt @ R.T + 0.1
    sim[names.index("Spine")] += 1.0  # outside the 14: does not enter the fit
    assert metrics.pa_mpjpe_paper(sim, gt) == pytest.approx(0.0, abs=1e-9)
    assert metrics.pa_mpjpe(sim, gt) > 0.01


def test_error_table_has_the_paper_columns_and_old_records_recompute():
    gt = _gt(5)
    pred = gt + np.random.default_rng(6).normal(0.0, 0.05, gt.shape)
    t = metrics.error_table(pred, gt)
    assert t["mpjpe_paper_mm"] == pytest.approx(1000 * metrics.mpjpe_paper(pred, gt))
    assert t["pa_mpjpe_paper_mm"] == pytest.approx(1000 * metrics.pa_mpjpe_paper(pred, gt))
    assert t["all_paper_mm"] == pytest.approx(1000 * metrics.abs_error_paper(pred, gt))
    old = {k: v for k, v in t.items() if not k.endswith("_paper_mm")}
    assert metrics.abs_error_paper_from_record(old) == pytest.approx(t["all_paper_mm"])
    assert metrics.abs_error_paper_from_record({"errors_mm": {}}) is None
    with pytest.raises(ValueError, match="17 evaluation joints"):
        metrics.mpjpe_paper(np.zeros((14, 3)), np.zeros((14, 3)))
