"""Pose-error metrics on the 17 evaluation joints (``pipeline.body.skeleton.EVAL_JOINT_NAMES``), in mm.

- ``joint_errors``: absolute world-frame Euclidean distance per joint, no alignment (the paper's
  robot tables, Tables II and III).
- ``mpjpe``: mean per-joint position error after aligning the roots (Pelvis) — translation only.
- ``pa_mpjpe``: MPJPE after a Procrustes alignment (rotation, translation and scale, Umeyama's
  least-squares similarity) of the estimate to the ground truth.

The paper's metric (``*_paper``) averages the 14 LSP joints instead (``LSP14_JOINTS``: no pelvis,
spine or thorax). Source: the paper's released evaluation (github.com/meaten/HMRinCloseProximity,
``utils/pose_utils.py`` ``Evaluator.__call__`` and ``eval_pose``; ``configs/datasets.yaml``
3DPW-TEST-OC ``KEYPOINT_LIST: [25, ..., 37, 43]``), which is ProHMR's (github.com/nkolot/ProHMR,
``prohmr/configs/prohmr.yaml`` ``PELVIS_IND: 39``). Those indices are into ProHMR's 44 joints,
25 OpenPose joints followed by SPIN's ``constants.JOINT_NAMES[25:44]`` (github.com/nkolot/SPIN):
25-36 R/L ankle, knee, hip, wrist, elbow, shoulder, 37 "Neck (LSP)", 43 "Head (H36M)"; the root
39 is "Pelvis (MPII)". The paper's steps, here on our evaluation joints (Neck = neck01's head,
Head = the centre of the head, Pelvis = the rig's root):

- ``mpjpe_paper``: subtract each set's own Pelvis from all its joints, then the mean Euclidean
  error over the 14 joints (the pelvis itself is not averaged);
- ``pa_mpjpe_paper``: the similarity (rotation, translation, scale) fitted to the 14 joints only,
  then their mean error (``reconstruction_error`` of the released code);
- ``abs_error_paper``: the mean absolute (unaligned, world-frame) error over the 14 joints: the
  "All" column of our robot tables computed on the paper's joint set. The paper does not list the
  joints its robot tables (II, III) average; we use the same 14 for both tables.
"""
from __future__ import annotations

import numpy as np

from pipeline.body import skeleton

# the paper's table columns
TABLE_JOINTS: tuple[str, ...] = ("Head", "Pelvis", "R Wrist", "L Wrist", "R Ankle", "L Ankle")
ROOT_JOINT = "Pelvis"
# the paper's 14 LSP joints, in the order of its KEYPOINT_LIST (see the module docstring)
LSP14_JOINTS: tuple[str, ...] = ("R Ankle", "R Knee", "R Hip", "L Hip", "L Knee", "L Ankle", "R Wrist", "R Elbow",
                                 "R Shoulder", "L Shoulder", "L Elbow", "L Wrist", "Neck", "Head")
LSP14_INDEX: tuple[int, ...] = tuple(skeleton.EVAL_JOINT_NAMES.index(n) for n in LSP14_JOINTS)


def _as(points) -> np.ndarray:
    p = np.asarray(points, dtype=np.float64)
    if p.ndim != 2 or p.shape[1] != 3:
        raise ValueError(f"expected (J, 3) joints, got shape {p.shape}")
    return p


def joint_errors(pred, gt) -> np.ndarray:
    """(J,) Euclidean distance [same unit as the input] between predicted and true joints (J, 3)."""
    pred, gt = _as(pred), _as(gt)
    if pred.shape != gt.shape:
        raise ValueError(f"pred {pred.shape} and gt {gt.shape} differ")
    return np.linalg.norm(pred - gt, axis=1)


def mpjpe(pred, gt, root: int | None = None) -> float:
    """Mean per-joint error after subtracting each set's root joint (default: Pelvis)."""
    pred, gt = _as(pred), _as(gt)
    r = skeleton.EVAL_JOINT_NAMES.index(ROOT_JOINT) if root is None else root
    return float(np.mean(joint_errors(pred - pred[r], gt - gt[r])))


def procrustes_align(pred, gt) -> np.ndarray:
    """``pred`` (J, 3) mapped by the similarity s·R·x + t that best fits it to ``gt`` (least squares)."""
    pred, gt = _as(pred), _as(gt)
    mu_p, mu_g = pred.mean(0), gt.mean(0)
    X, Y = pred - mu_p, gt - mu_g
    var_p = float((X ** 2).sum())
    if var_p < 1e-18:
        return np.broadcast_to(mu_g, pred.shape).copy()
    U, S, Vt = np.linalg.svd(X.T @ Y)
    d = np.sign(np.linalg.det(U @ Vt))
    D = np.diag([1.0, 1.0, d])
    R = (U @ D @ Vt).T  # maps pred onto gt: y = s R x
    s = float(np.trace(np.diag(S) @ D) / var_p)
    return (s * (R @ X.T)).T + mu_g


def pa_mpjpe(pred, gt) -> float:
    """MPJPE after Procrustes alignment (rotation, translation, scale)."""
    return float(np.mean(joint_errors(procrustes_align(pred, gt), gt)))


def _check_17(p: np.ndarray, name: str) -> np.ndarray:
    if p.shape[0] != len(skeleton.EVAL_JOINT_NAMES):
        raise ValueError(f"{name}: expected the {len(skeleton.EVAL_JOINT_NAMES)} evaluation joints, got shape {p.shape}")
    return p


def mpjpe_paper(pred, gt) -> float:
    """The paper's MPJPE: both sets' own Pelvis subtracted, mean error over ``LSP14_JOINTS``.
    pred, gt: (17, 3) evaluation joints; same unit out as in."""
    pred, gt = _check_17(_as(pred), "pred"), _check_17(_as(gt), "gt")
    r = skeleton.EVAL_JOINT_NAMES.index(ROOT_JOINT)
    idx = list(LSP14_INDEX)
    return float(np.mean(joint_errors((pred - pred[r])[idx], (gt - gt[r])[idx])))


def pa_mpjpe_paper(pred, gt) -> float:
    """The paper's PA-MPJPE: Procrustes (rotation, translation, scale) fitted to the 14 LSP joints
    only, then their mean error. pred, gt: (17, 3) evaluation joints."""
    pred, gt = _check_17(_as(pred), "pred"), _check_17(_as(gt), "gt")
    idx = list(LSP14_INDEX)
    return pa_mpjpe(pred[idx], gt[idx])


def abs_error_paper(pred, gt) -> float:
    """Mean absolute (no alignment) error over the 14 LSP joints. pred, gt: (17, 3)."""
    pred, gt = _check_17(_as(pred), "pred"), _check_17(_as(gt), "gt")
    return float(np.mean(joint_errors(pred, gt)[list(LSP14_INDEX)]))


def abs_error_paper_from_record(rec: dict) -> float | None:
    """``all_paper_mm`` of an ``error_table`` record; recomputed from ``per_joint_mm`` for a record
    written before the key existed; None when neither is there."""
    if rec.get("all_paper_mm") is not None:
        return float(rec["all_paper_mm"])
    pj = rec.get("per_joint_mm")
    if isinstance(pj, dict) and all(n in pj for n in LSP14_JOINTS):
        return float(np.mean([pj[n] for n in LSP14_JOINTS]))
    return None


def error_table(pred, gt) -> dict:
    """The stage record of ``metrics.json``: per-column absolute errors, MPJPE and PA-MPJPE, in mm,
    and the paper's metric beside them (``mpjpe_paper_mm``, ``pa_mpjpe_paper_mm``, and
    ``all_paper_mm``: the absolute error averaged over the 14 LSP joints).

    pred, gt: (17, 3) evaluation joints in metres, world frame."""
    e = joint_errors(pred, gt) * 1000.0
    names = skeleton.EVAL_JOINT_NAMES
    out = {n: float(e[names.index(n)]) for n in TABLE_JOINTS}
    out["All"] = float(e.mean())
    return {
        "errors_mm": out,
        "per_joint_mm": {n: float(e[i]) for i, n in enumerate(names)},
        "mpjpe_mm": 1000.0 * mpjpe(pred, gt),
        "pa_mpjpe_mm": 1000.0 * pa_mpjpe(pred, gt),
        "mpjpe_paper_mm": 1000.0 * mpjpe_paper(pred, gt),
        "pa_mpjpe_paper_mm": 1000.0 * pa_mpjpe_paper(pred, gt),
        "all_paper_mm": 1000.0 * abs_error_paper(pred, gt),
    }
