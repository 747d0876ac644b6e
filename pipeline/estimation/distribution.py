"""A distribution over body parameters p(theta, beta | I), represented by samples plus a density.

Parameter vectors (``PARAM_DIM`` = 69) are laid out as ``[pose (57, POSE_JOINT_NAMES x (x, y, z)) |
global_orient (3) | transl (3) | phenotype (6)]``; ``params_to_vector`` / ``vector_to_params``
convert.

:class:`PoseDistributionBase` is what every estimator returns and what fusion, sigma_mesh, the
conformance check and the evaluation read; it assumes no Gaussian:

* ``samples`` (BodyParams, S), ``ml`` (BodyParams, 1: the mode), ``detector``, ``diagnostics``;
* ``log_density(params) -> (B,)``, differentiable w.r.t. the parameters;
* ``draw(n, seed) -> BodyParams (n)``, seeded;
* ``covariance`` (69, 69): the samples' moments unless the density has its own;
* optionally a latent space (``has_latent``): ``encode(params) -> z (B, D)``, ``decode(z) ->
  params``, both differentiable, ``latent`` (S, D) the samples' own z, the base density of z a
  standard normal; sensor fusion then optimises z (``pipeline.estimation.fusion``);
* ``with_samples(samples, ml, diagnostics, latent=None)``: the same density with other samples
  (what a fusion update returns).

Two kinds: :class:`GaussianPoseDistribution` (``PoseDistribution`` is the same class, the name
every caller used so far): ``N(mean, precision^-1)`` over that vector (the camera estimator's
Laplace approximation, see docs/estimator.md), and the learned estimator's flow distribution
(``pipeline.estimation.flow_distribution.FlowPoseDistribution``).
"""
from __future__ import annotations

import abc
import dataclasses
import math

import torch

from pipeline.body import skeleton
from pipeline.body.model import PHENOTYPE_NAMES, BodyParams

NUM_POSE = skeleton.NUM_POSE_JOINTS * 3
SLICES: dict[str, slice] = {
    "pose": slice(0, NUM_POSE),
    "global_orient": slice(NUM_POSE, NUM_POSE + 3),
    "transl": slice(NUM_POSE + 3, NUM_POSE + 6),
    "phenotype": slice(NUM_POSE + 6, NUM_POSE + 6 + len(PHENOTYPE_NAMES)),
}
PARAM_DIM = NUM_POSE + 6 + len(PHENOTYPE_NAMES)


def params_to_vector(params: BodyParams) -> torch.Tensor:
    """BodyParams (batch B) -> (B, 69) vector (differentiable)."""
    B = params.batch_size
    return torch.cat(
        [params.pose.reshape(B, NUM_POSE), params.global_orient, params.transl, params.phenotype], 1
    )


def vector_to_params(x: torch.Tensor) -> BodyParams:
    """(B, 69) or (69,) vector -> BodyParams (differentiable views)."""
    if x.dim() == 1:
        x = x[None]
    B = x.shape[0]
    return BodyParams(
        pose=x[:, SLICES["pose"]].reshape(B, skeleton.NUM_POSE_JOINTS, 3),
        global_orient=x[:, SLICES["global_orient"]],
        transl=x[:, SLICES["transl"]],
        phenotype=x[:, SLICES["phenotype"]],
    )


class PoseDistributionBase(abc.ABC):
    """The interface of a pose distribution (see the module docstring). Subclasses are dataclasses
    with at least the fields ``samples``, ``ml``, ``detector`` and ``diagnostics``."""

    samples: BodyParams
    ml: BodyParams
    detector: str
    diagnostics: dict

    @property
    def num_samples(self) -> int:
        return self.samples.batch_size

    @abc.abstractmethod
    def log_density(self, params: BodyParams) -> torch.Tensor:
        """(B,) log p(params | I), differentiable w.r.t. ``params`` (BodyParams, batch B)."""

    def neg_log_density(self, params: BodyParams) -> torch.Tensor:
        return -self.log_density(params)

    @abc.abstractmethod
    def draw(self, n: int, seed: int = 0) -> BodyParams:
        """``n`` fresh samples (seeded: the same seed gives the same samples)."""

    @abc.abstractmethod
    def with_samples(self, samples: BodyParams, ml: BodyParams, diagnostics: dict | None = None,
                     latent: torch.Tensor | None = None, latent_ml: torch.Tensor | None = None) -> "PoseDistributionBase":
        """The same density with other samples and mode (and, with a latent space, their z: (S, D)
        and (1, D))."""

    @property
    def covariance(self) -> torch.Tensor:
        """(69, 69) float64: the samples' covariance (about their mean, S - 1 in the denominator)."""
        x = params_to_vector(self.samples).double()
        d = x - x.mean(0, keepdim=True)
        return d.T @ d / max(1, x.shape[0] - 1)

    @property
    def std(self) -> torch.Tensor:
        """(69,) marginal standard deviations."""
        return torch.sqrt(torch.diagonal(self.covariance))

    def std_params(self) -> BodyParams:
        """Marginal standard deviations laid out as BodyParams (batch 1)."""
        return vector_to_params(self.std[None])

    # the optional latent space (fusion optimises in it where there is one)
    has_latent: bool = False
    latent_dim: int | None = None
    latent: torch.Tensor | None = None  # (S, D) the samples' own latents, where ``has_latent``

    def encode(self, params: BodyParams) -> torch.Tensor:
        """(B, D) latent z of ``params`` (differentiable); only where ``has_latent``."""
        raise NotImplementedError(f"{type(self).__name__} has no latent space")

    def decode(self, z: torch.Tensor) -> BodyParams:
        """BodyParams (B) of latents z (B, D) (differentiable); only where ``has_latent``."""
        raise NotImplementedError(f"{type(self).__name__} has no latent space")


@dataclasses.dataclass
class GaussianPoseDistribution(PoseDistributionBase):
    """p(theta, beta | I) from one image, a Gaussian over the 69-vector.

    samples:      BodyParams, batch S, drawn from the density (pose clamped to the joint limits,
                  phenotype to [0, 1])
    ml:           BodyParams, batch 1: the maximum a posteriori parameters (the paper's "ML" pose)
    mean:         (69,) float64 centre of the Gaussian density (= params_to_vector(ml))
    precision:    (69, 69) float64 inverse covariance (Gauss-Newton Hessian of the fit's whitened
                  residuals at the optimum)
    detector:     name of the detector whose keypoints were fitted
    diagnostics:  loss terms at the optimum, fit time [s], chosen initialisation, ...
    """

    samples: BodyParams
    ml: BodyParams
    mean: torch.Tensor
    precision: torch.Tensor
    detector: str
    diagnostics: dict = dataclasses.field(default_factory=dict)

    def __post_init__(self):
        self.mean = self.mean.double().reshape(PARAM_DIM)
        self.precision = 0.5 * (self.precision.double() + self.precision.double().T)
        self._chol = torch.linalg.cholesky(self.precision)  # precision = L L^T
        self._log_norm = -0.5 * PARAM_DIM * math.log(2 * math.pi) + torch.log(torch.diagonal(self._chol)).sum()

    @property
    def covariance(self) -> torch.Tensor:
        """(69, 69) covariance = precision^-1."""
        return torch.cholesky_inverse(self._chol)

    def log_density(self, params: BodyParams) -> torch.Tensor:
        """(B,) log N(x; mean, precision^-1) of ``params`` (differentiable w.r.t. them)."""
        x = params_to_vector(params)
        d = x.to(torch.float64) - self.mean.to(x.device)
        y = d @ self._chol.to(x.device)  # (B, 69): y_b = L^T d_b, |y|^2 = d^T P d
        return (self._log_norm - 0.5 * (y * y).sum(-1)).to(x.dtype)

    def draw(self, n: int, seed: int = 0, limits=None) -> BodyParams:
        """``n`` fresh samples (seeded; same seed -> same samples), clamped like ``samples``."""
        return sample_gaussian(self.mean, self._chol, n, seed, limits, dtype=self.ml.pose.dtype)

    def with_samples(self, samples: BodyParams, ml: BodyParams, diagnostics: dict | None = None,
                     latent: torch.Tensor | None = None, latent_ml: torch.Tensor | None = None) -> "GaussianPoseDistribution":
        """The same Gaussian (mean, precision) with other samples and mode (the latents unused)."""
        return GaussianPoseDistribution(samples=samples, ml=ml, mean=self.mean, precision=self.precision,
                                        detector=self.detector,
                                        diagnostics=dict(self.diagnostics if diagnostics is None else diagnostics))


PoseDistribution = GaussianPoseDistribution  # the name the fit estimator and users construct


def moment_matched(dist: PoseDistributionBase, covariance_floor: float = 1e-4) -> GaussianPoseDistribution:
    """A Gaussian with ``dist``'s samples and mode: mean = the mode, covariance = the samples'
    second moments about it + ``covariance_floor`` I (rad^2, m^2). What the learned estimator
    returned before it returned its flow's own distribution (for comparisons)."""
    x = params_to_vector(dist.samples).double()
    mean = params_to_vector(dist.ml).double()[0]
    d = x - mean
    cov = d.T @ d / max(1, len(x) - 1) + covariance_floor * torch.eye(PARAM_DIM, dtype=torch.float64, device=x.device)
    return GaussianPoseDistribution(samples=dist.samples, ml=dist.ml, mean=mean, precision=torch.linalg.inv(cov),
                                    detector=dist.detector, diagnostics=dict(dist.diagnostics))


def sample_gaussian(mean: torch.Tensor, chol_precision: torch.Tensor, n: int, seed: int, limits=None, dtype=torch.float32) -> BodyParams:
    """x = mean + L^-T eps with precision = L L^T, eps ~ N(0, I) from ``torch.Generator(seed)``;
    pose clamped to ``limits`` (default: the repository's joint limits) and phenotype to [0, 1]."""
    from pipeline.body.joint_limits import default_joint_limits

    g = torch.Generator().manual_seed(int(seed))  # drawn on the CPU: the same draws on every device
    eps = torch.randn(PARAM_DIM, n, generator=g, dtype=torch.float64, device="cpu").to(mean.device)
    d = torch.linalg.solve_triangular(chol_precision.T, eps, upper=True)  # L^T d = eps
    x = (mean[:, None] + d).T
    p = vector_to_params(x)
    limits = limits or default_joint_limits()
    p = BodyParams(limits.clamp(p.pose), p.global_orient, p.transl, p.phenotype.clamp(0.0, 1.0))
    return p.to(dtype)
