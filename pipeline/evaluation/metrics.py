"""Pose-error metrics on the 17 evaluation joints (``pipeline.body.skeleton.EVAL_JOINT_NAMES``), in mm.

- ``joint_errors``: absolute world-frame Euclidean distance per joint, no alignment (the paper's
  robot tables, Tables II and III).
- ``mpjpe``: mean per-joint position error after aligning the roots (Pelvis) — translation only.
- ``pa_mpjpe``: MPJPE after a Procrustes alignment (rotation, translation and scale, Umeyama's
  least-squares similarity) of the estimate to the ground truth.
"""
from __future__ import annotations

import numpy as np

from pipeline.body import skeleton

# the paper's table columns
TABLE_JOINTS: tuple[str, ...] = ("Head", "Pelvis", "R Wrist", "L Wrist", "R Ankle", "L Ankle")
ROOT_JOINT = "Pelvis"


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


def error_table(pred, gt) -> dict:
    """The stage record of ``metrics.json``: per-column absolute errors, MPJPE and PA-MPJPE, in mm.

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
    }
