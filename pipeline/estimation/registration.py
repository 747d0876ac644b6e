"""Rigid registration of candidate bodies onto sparse surface points: a rotation about the world's
vertical axis (Z up, docs/conventions.md) and a translation per candidate, by point-to-point ICP from
several yaw starts (the global search a wide posterior needs before local fusion).

Where no person is detected the estimator's samples spread over every heading; a lying body turned
head to foot is a local minimum that the local optimisation of :func:`pipeline.estimation.fusion.fuse`
does not leave (docs/estimator.md, "Wide posteriors"). Each candidate is therefore aligned to the
measured points from ``YAW_STARTS`` (0, 90, 180, 270 degrees about its own centroid), each start
refined by ICP on the nearest of its (sub-sampled) surface vertices, and the start whose aligned
surface lies closest to the points is kept. Only yaw and translation move: a person stands on the
floor or lies on a support, so roll and pitch are left to the pose.

    world point after alignment:  p' = R_z(phi) p + t      (R_z: rotation about world Z)
    a body x = (pose, global_orient, transl):  global_orient' = log(R_z R(global_orient)),
                                               transl' = R_z transl + t      (vertices v = R v_local + transl)

Pure torch; no Blender.
"""
from __future__ import annotations

import dataclasses
import math

import torch

from pipeline.body.model import BodyParams
from pipeline.rotations import axis_angle_to_matrix, matrix_to_axis_angle_stable

YAW_STARTS = (0.0, 0.5 * math.pi, math.pi, 1.5 * math.pi)  # [rad] about each candidate's centroid
ICP_ITERATIONS = 10
VERTEX_STRIDE = 4  # every 4th kept surface vertex (~500 of the ~2,000) for the correspondences


@dataclasses.dataclass(frozen=True)
class YawAlignment:
    """Per candidate (R of them): ``rotation`` (R, 3, 3) about world Z and ``translation`` (R, 3) [m]
    with aligned = rotation @ p + translation; ``rms_before`` / ``rms_after`` (R,) [m] the RMS
    distance from the points to the nearest used vertex; ``start`` (R,) the winning yaw start."""

    rotation: torch.Tensor
    translation: torch.Tensor
    rms_before: torch.Tensor
    rms_after: torch.Tensor
    start: torch.Tensor


def rotation_z(phi: torch.Tensor) -> torch.Tensor:
    """(..., 3, 3) rotations about +Z by ``phi`` (...) [rad] (right-handed)."""
    c, s = torch.cos(phi), torch.sin(phi)
    o, i = torch.zeros_like(phi), torch.ones_like(phi)
    return torch.stack([c, -s, o, s, c, o, o, o, i], -1).reshape(phi.shape + (3, 3))


def _nearest_sq(points: torch.Tensor, verts: torch.Tensor) -> tuple[torch.Tensor, torch.Tensor]:
    """points (K, 3), verts (B, n, 3) -> squared distance (B, K) and index (B, K) of the nearest vertex."""
    d = torch.cdist(points[None].expand(verts.shape[0], -1, -1), verts)  # (B, K, n)
    m, j = d.min(-1)
    return m * m, j


def align_yaw(vertices: torch.Tensor, points: torch.Tensor, starts=YAW_STARTS, iterations: int = ICP_ITERATIONS,
              stride: int = VERTEX_STRIDE) -> YawAlignment:
    """Yaw + translation alignment of each candidate surface onto ``points``.

    vertices: (R, n, 3) candidate surface vertices (world, [m]); points: (K, 3) measured points.
    Each of the ``len(starts)`` yaw starts (about the candidate's centroid) is refined by
    ``iterations`` ICP steps (nearest vertex of every ``stride``-th vertex, then the closed-form
    planar Procrustes: the yaw from the centred horizontal coordinates, the translation from the
    centroids); the start with the smallest mean squared distance wins."""
    V = vertices.detach().double()[:, ::stride]
    P = points.detach().double()
    R, H = V.shape[0], len(starts)
    centroid = V.mean(1)  # (R, 3)
    rot = rotation_z(torch.tensor(starts, dtype=torch.float64, device=V.device))[None].expand(R, H, 3, 3).clone()  # (R, H, 3, 3)
    trans = (centroid[:, None, :] - (centroid[:, None, None, :] @ rot.transpose(-1, -2))[:, :, 0])  # keeps the centroid
    Vh = V[:, None]  # (R, 1, n, 3)

    def moved() -> torch.Tensor:  # (R * H, n, 3)
        return (Vh @ rot.transpose(-1, -2) + trans[:, :, None, :]).reshape(R * H, -1, 3)

    before, _ = _nearest_sq(P, V)
    pc = P - P.mean(0)
    for _ in range(int(iterations)):
        W = moved()
        _, j = _nearest_sq(P, W)
        Q = torch.gather(W, 1, j[..., None].expand(-1, -1, 3)).reshape(R, H, -1, 3)  # matched vertices
        qbar = Q.mean(2)  # (R, H, 3)
        q = Q - qbar[:, :, None, :]
        num = (q[..., 0] * pc[:, 1] - q[..., 1] * pc[:, 0]).sum(-1)
        den = (q[..., 0] * pc[:, 0] + q[..., 1] * pc[:, 1]).sum(-1)
        d_rot = rotation_z(torch.atan2(num, den))  # (R, H, 3, 3)
        d_t = P.mean(0) - (qbar[:, :, None, :] @ d_rot.transpose(-1, -2))[:, :, 0]
        rot = d_rot @ rot
        trans = (trans[:, :, None, :] @ d_rot.transpose(-1, -2))[:, :, 0] + d_t
    after, _ = _nearest_sq(P, moved())
    score = after.mean(-1).reshape(R, H)
    best = score.argmin(1)
    rows = torch.arange(R, device=V.device)
    return YawAlignment(rot[rows, best], trans[rows, best], before.mean(-1).sqrt(), score[rows, best].sqrt(), best)


def apply_alignment(params: BodyParams, rotation: torch.Tensor, translation: torch.Tensor) -> BodyParams:
    """The bodies ``params`` (R) moved rigidly by (rotation (R, 3, 3), translation (R, 3)): float64."""
    r_body = axis_angle_to_matrix(params.global_orient.double())
    orient = matrix_to_axis_angle_stable(rotation @ r_body)
    transl = (params.transl.double()[:, None, :] @ rotation.transpose(-1, -2))[:, 0] + translation
    return BodyParams(params.pose.double(), orient, transl, params.phenotype.double())
