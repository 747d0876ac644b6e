"""Per-vertex positional variance sigma_mesh of a pose distribution (paper eq. 4-5).

    M_bar      = E_{p(theta, beta | I)} [ M(theta, beta) ]                       (eq. 5)
    sigma_mesh = E_{p(theta, beta | I)} [ (M(theta, beta) - M_bar)^2 ]           (eq. 4)

estimated over the distribution's S samples, with the square of each vertex's 3-vector read as its
squared length: ``sigma_i = 1/S sum_s |v_i^s - v_bar_i|^2`` [m^2], i.e. the per-axis variances
summed over x, y, z (the trace of the vertex's positional covariance). One value per vertex
(13,718 for Anny, 6,890 for SMPL in the paper). ``vertex_std`` is its square root [m], the RMS
distance of a sample's vertex from the mean, easier to read. The same for joints and keypoints.
"""
from __future__ import annotations

import dataclasses

import numpy as np
import torch

from pipeline.body import skeleton
from pipeline.body.model import BodyModel, BodyOutput, BodyParams
from pipeline.estimation.distribution import PoseDistribution


def forward_samples(model: BodyModel, params: BodyParams, chunk: int = 256) -> BodyOutput:
    """Batched, gradient-free forward of S parameter sets (chunked)."""
    outs = []
    with torch.no_grad():
        for s in range(0, params.batch_size, chunk):
            p = BodyParams(*(t[s : s + chunk] for t in params.tensors()))
            outs.append(model(p.to(model.dtype)))
    return BodyOutput(*(torch.cat(ts, 0) for ts in zip(*(dataclasses.astuple(o) for o in outs))))


def forward_vertices(model: BodyModel, params: BodyParams, chunk: int = 256) -> torch.Tensor:
    """(S, V, 3) vertices of S parameter sets, gradient-free and chunked: exactly
    ``forward_samples(model, params).vertices`` without computing joints and keypoints."""
    outs = []
    with torch.no_grad():
        for s in range(0, params.batch_size, chunk):
            p = BodyParams(*(t[s : s + chunk] for t in params.tensors()))
            outs.append(model.vertices(p.to(model.dtype)))
    return torch.cat(outs, 0)


def positional_variance(points: torch.Tensor | np.ndarray) -> np.ndarray:
    """(S, N, 3) sample positions -> (N,) E|p - E p|^2 (population variance, summed over xyz) [m^2]."""
    p = torch.as_tensor(points)
    p = p.double() if p.dtype != torch.float64 else p.clone()  # a float64 copy, worked on in place
    mean = p.mean(0, keepdim=True)
    p.sub_(mean).square_()
    # x² + y² + z² as two adds: the same sums as ``p.sum(-1)`` (bit-identical, checked on S = 2-256,
    # N = 1-13,718, float32/64 inputs) in a third of the time (a reduction over a last axis of 3 is slow)
    s = p[..., 0] + p[..., 1]
    s += p[..., 2]
    return s.mean(0).numpy()


@dataclasses.dataclass
class Uncertainty:
    """sigma_mesh and friends of one distribution.

    vertex_var:   (V,) sigma_mesh [m^2] (paper eq. 4)
    joint_var:    (17,) the same for the evaluation joints (``skeleton.EVAL_JOINT_NAMES``) [m^2]
    keypoint_var: (17,) the same for the COCO keypoints [m^2]
    mean_vertices: (V, 3) M_bar (eq. 5) [m]
    """

    vertex_var: np.ndarray
    joint_var: np.ndarray
    keypoint_var: np.ndarray
    mean_vertices: np.ndarray

    @property
    def vertex_std(self) -> np.ndarray:
        return np.sqrt(self.vertex_var)

    @property
    def joint_std(self) -> np.ndarray:
        return np.sqrt(self.joint_var)

    def joint_std_by_name(self) -> dict[str, float]:
        return {n: float(s) for n, s in zip(skeleton.EVAL_JOINT_NAMES, self.joint_std)}

    def part_std(self, vertex_parts: np.ndarray) -> dict[str, float]:
        """RMS spread [m] per body part: sqrt of the mean sigma_mesh over the part's vertices."""
        return {
            name: float(np.sqrt(self.vertex_var[vertex_parts == pid].mean()))
            for name, pid in skeleton.BODY_PART_IDS.items()
            if np.any(vertex_parts == pid)
        }


def uncertainty(model: BodyModel, dist: PoseDistribution) -> Uncertainty:
    """sigma_mesh, joint and keypoint variances over ``dist.samples``."""
    out = forward_samples(model, dist.samples)
    return Uncertainty(
        vertex_var=positional_variance(out.vertices),
        joint_var=positional_variance(out.joints),
        keypoint_var=positional_variance(out.keypoints),
        mean_vertices=out.vertices.double().mean(0).numpy(),
    )


def vertex_sigma(model: BodyModel, dist: PoseDistribution) -> np.ndarray:
    """(V,) sigma_mesh [m^2]: per-vertex positional variance over the samples (paper eq. 4-5)."""
    return positional_variance(forward_vertices(model, dist.samples))


def joint_sigma(model: BodyModel, dist: PoseDistribution) -> np.ndarray:
    """(17,) positional variance of the evaluation joints [m^2]."""
    out = forward_samples(model, dist.samples)
    return positional_variance(out.joints)
