"""Priors over Anny's body parameters: pose (19 x 3 Euler angles) and phenotype (6 values).

Pose prior, per pose group ("standing" | "sitting" | "lying" | None = all)::

    -log p(pose) = -log sum_k w_k N(x; mu_k, Sigma_k)                 (GMM, x = pose.flatten(), 57-d)
                 + 1/2 sum_(j,a) (softplus_tau(lo - x) + softplus_tau(x - hi))^2 / tau^2   (limits)

* The GMM is fitted to ``n_samples`` poses of ``pipeline.body.samplers.sample_pose`` of the group
  (library poses plus the sampler's per-joint noise, seeded, hence reproducible): one component
  per library pose (mean and diagonal std of the samples drawn from it), and one broad component
  (mean and full covariance of all the samples) of weight ``broad_weight`` = 0.1, for poses between
  and beyond the library's. Standard deviations are multiplied by ``inflate`` (default 1.5: real
  people are not library poses) and floored at ``min_std_deg`` per axis. A single Gaussian over a
  group is too broad: "standing" holds crouching and bending, so its knees would get a 55 deg std
  and a fit from a frontal view happily crouches.
* ``residuals`` gives the Gauss-Newton form used by the estimator's Laplace step: the whitened
  residual of the responsible component (plus the limits).
* The joint-limit term is a soft barrier from ``blend_assets/joint_limits.yaml``
  (``pipeline.body.joint_limits``): zero well inside the box, quadratic (std ``tau``, default 3 deg)
  outside it. It is written as a residual so that the estimator's Gauss-Newton / Laplace step can
  use it (``residuals``); ``neg_log_prob`` is ``0.5 * sum(residuals**2)``.

Phenotype prior: a Gaussian (full covariance) over the 6 phenotype values fitted to 2,000 adults of
``samplers.sample_phenotype`` (seed 0: the paper's subjects, 163-187 cm, 60-110 kg, 20-65 years);
the numbers are stored below because the rejection sampler takes ~2 minutes on this CPU
(``fit_phenotype_prior`` recomputes them), plus a barrier keeping the values in [0, 1].

Everything is differentiable torch, batched over the leading dimension (B, 19, 3) / (B, 6).
"""
from __future__ import annotations

import dataclasses
import functools
import math

import numpy as np
import torch

from pipeline.body import skeleton
from pipeline.body.joint_limits import JointLimits, default_joint_limits
from pipeline.body.pose_library import GROUPS

NUM_POSE = skeleton.NUM_POSE_JOINTS * 3

# Fitted with fit_phenotype_prior(seed=0, n=2000): PHENOTYPE_NAMES order
# (gender, age, muscle, weight, height, proportions).
PHENOTYPE_MEAN = (0.4656, 0.8022, 0.5075, 0.6010, 0.4374, 0.5143)
PHENOTYPE_STD = (0.2821, 0.0173, 0.2870, 0.2610, 0.0754, 0.2855)
PHENOTYPE_CORR = (
    (1.00, 0.03, -0.03, 0.14, 0.52, 0.08),
    (0.03, 1.00, 0.02, 0.03, 0.00, -0.03),
    (-0.03, 0.02, 1.00, -0.04, -0.03, 0.01),
    (0.14, 0.03, -0.04, 1.00, -0.32, -0.00),
    (0.52, 0.00, -0.03, -0.32, 1.00, 0.10),
    (0.08, -0.03, 0.01, -0.00, 0.10, 1.00),
)


def _softplus_tau(x: torch.Tensor, tau: float) -> torch.Tensor:
    """A smooth hinge max(0, x) with a rounding of width ~tau/4 (so it is ~0 inside the box)."""
    beta = 4.0 / tau
    return torch.nn.functional.softplus(x, beta=beta)


@dataclasses.dataclass
class GaussianPrior:
    """A Gaussian over flat vectors: mean (D,), covariance (D, D); ``whiten`` gives L^-1 (x - mean)."""

    mean: torch.Tensor
    cov: torch.Tensor

    def __post_init__(self):
        self.mean = self.mean.double()
        self.cov = self.cov.double()
        self.chol = torch.linalg.cholesky(self.cov)
        self.precision = torch.cholesky_inverse(self.chol)
        self.log_norm = 0.5 * self.mean.numel() * math.log(2 * math.pi) + torch.log(torch.diagonal(self.chol)).sum()

    @property
    def std(self) -> torch.Tensor:
        return torch.sqrt(torch.diagonal(self.cov))

    def whiten(self, x: torch.Tensor) -> torch.Tensor:
        """(B, D) -> (B, D) residuals L^-1 (x - mean): their squared sum is the Mahalanobis distance."""
        d = (x.double() - self.mean.to(x.device)).T  # (D, B)
        return torch.linalg.solve_triangular(self.chol.to(x.device), d, upper=False).T.to(x.dtype)

    def neg_log_prob(self, x: torch.Tensor) -> torch.Tensor:
        r = self.whiten(x)
        return 0.5 * (r * r).sum(-1) + self.log_norm.to(x.dtype)


class PosePrior:
    """GMM + joint-limit barrier over (B, 19, 3) poses [rad] of one pose group (None = all).

    Components: one per library pose of the group (mean and diagonal std fitted to the
    ``sample_pose`` samples drawn from that pose, std x ``inflate``, floored at ``min_std_deg``),
    plus one broad component (mean and full covariance of all the group's samples, std x
    ``inflate``) of weight ``broad_weight`` for poses the library does not have.
    """

    def __init__(
        self,
        group: str | None = "standing",
        n_samples: int = 4000,
        seed: int = 0,
        inflate: float = 1.5,
        min_std_deg: float = 2.0,
        limit_tau_deg: float = 3.0,
        broad_weight: float = 0.1,
        limits: JointLimits | None = None,
    ):
        if group is not None and group not in GROUPS:
            raise ValueError(f"unknown pose group {group!r} (known: {', '.join(GROUPS)}, or None for all)")
        self.group = group
        self.limits = limits or default_joint_limits()
        self.tau = math.radians(limit_tau_deg)
        self.inflate = inflate
        self.min_std = math.radians(min_std_deg)
        fit = _fit_pose_gmm(group, n_samples, seed, inflate, self.min_std)
        self.keys: list[str] = fit["keys"]
        self.means = fit["means"]  # (K, 57)
        self.stds = fit["stds"]  # (K, 57)
        self.broad = GaussianPrior(fit["broad_mean"], fit["broad_cov"])
        K = self.means.shape[0]
        w = torch.full((K,), (1.0 - broad_weight) / K, dtype=torch.float64)
        self.log_weights = torch.log(torch.cat([w, torch.tensor([broad_weight], dtype=torch.float64)]))
        self._log_norm = torch.cat([
            torch.log(self.stds).sum(1) + 0.5 * NUM_POSE * math.log(2 * math.pi),
            self.broad.log_norm[None],
        ])

    @property
    def num_components(self) -> int:
        return self.means.shape[0] + 1

    # ----------------------------------------------------------------------------------- accessors
    @property
    def mean_pose(self) -> torch.Tensor:
        """(19, 3) the most neutral library pose of the group (its first), a good initialisation."""
        return self.limits.clamp(self.means[0].reshape(skeleton.NUM_POSE_JOINTS, 3))

    @property
    def std_pose(self) -> torch.Tensor:
        """(19, 3) standard deviations of the broad component [rad]."""
        return self.broad.std.reshape(skeleton.NUM_POSE_JOINTS, 3)

    @property
    def scale(self) -> torch.Tensor:
        """(57,) a natural unit per angle (the component stds' median) for optimisers [rad]."""
        return self.stds.median(0).values

    # -------------------------------------------------------------------------------- the density
    def _component_residuals(self, flat: torch.Tensor) -> torch.Tensor:
        """(B, 57) -> (B, K+1, 57) whitened residuals under every component."""
        d = self.means.to(flat) [None]
        lib = (flat[:, None, :] - d) / self.stds.to(flat)[None]
        return torch.cat([lib, self.broad.whiten(flat)[:, None, :]], 1)

    def component_log_probs(self, pose: torch.Tensor) -> torch.Tensor:
        """(B, 19, 3) -> (B, K+1) log w_k + log N_k(pose)."""
        r = self._component_residuals(pose.flatten(1))
        return self.log_weights.to(pose) - self._log_norm.to(pose) - 0.5 * (r * r).sum(-1)

    def responsible(self, pose: torch.Tensor) -> torch.Tensor:
        """(B,) index of the component with the largest responsibility."""
        with torch.no_grad():
            return self.component_log_probs(pose).argmax(1)

    def limit_residuals(self, pose: torch.Tensor) -> torch.Tensor:
        """(B, 19, 3) -> (B, 57): soft distance outside the limits over tau (0 well inside)."""
        lo = self.limits.lower.to(pose)
        hi = self.limits.upper.to(pose)
        r = (_softplus_tau(lo - pose, self.tau) + _softplus_tau(pose - hi, self.tau)) / self.tau
        return r.flatten(1)

    def residuals(self, pose: torch.Tensor, component: torch.Tensor | None = None) -> torch.Tensor:
        """(B, 19, 3) -> (B, 114) whitened residuals: of one component (default: the responsible
        one, per pose; the Gauss-Newton approximation of the mixture) (57), then the limits (57)."""
        if component is None:
            component = self.responsible(pose)
        r = self._component_residuals(pose.flatten(1))
        k = torch.as_tensor(component, device=pose.device).reshape(-1).expand(pose.shape[0])
        rk = r[torch.arange(pose.shape[0], device=pose.device), k]
        return torch.cat([rk, self.limit_residuals(pose)], 1)

    def neg_log_prob(self, pose: torch.Tensor) -> torch.Tensor:
        """(B, 19, 3) -> (B,) -log p(pose): -logsumexp over the mixture + the limits' barrier."""
        lim = self.limit_residuals(pose)
        return -torch.logsumexp(self.component_log_probs(pose), 1) + 0.5 * (lim * lim).sum(-1)

    __call__ = neg_log_prob


class PhenotypePrior:
    """Gaussian around the adult range (see module doc) plus a barrier keeping values in [0, 1]."""

    def __init__(self, mean=PHENOTYPE_MEAN, std=PHENOTYPE_STD, corr=PHENOTYPE_CORR, inflate: float = 1.0, tau: float = 0.02):
        std_t = torch.tensor(std, dtype=torch.float64) * inflate
        corr_t = torch.tensor(corr, dtype=torch.float64)
        cov = std_t[:, None] * corr_t * std_t[None, :] + 1e-8 * torch.eye(len(std))
        self.gaussian = GaussianPrior(torch.tensor(mean, dtype=torch.float64), cov)
        self.tau = tau

    @property
    def mean(self) -> torch.Tensor:
        return self.gaussian.mean

    def residuals(self, phenotype: torch.Tensor) -> torch.Tensor:
        """(B, 6) -> (B, 12): whitened Gaussian (6) then the [0, 1] barrier (6)."""
        box = (_softplus_tau(-phenotype, self.tau) + _softplus_tau(phenotype - 1.0, self.tau)) / self.tau
        return torch.cat([self.gaussian.whiten(phenotype), box], 1)

    def neg_log_prob(self, phenotype: torch.Tensor) -> torch.Tensor:
        r = self.residuals(phenotype)
        return 0.5 * (r * r).sum(-1) + self.gaussian.log_norm.to(phenotype.dtype)

    __call__ = neg_log_prob


@functools.lru_cache(maxsize=None)
def _fit_pose_gmm(group, n_samples, seed, inflate, min_std):
    from pipeline.body import samplers
    from pipeline.body.pose_library import load_pose_library

    lib = load_pose_library()
    keys = [k for k, e in lib.items() if group is None or e.group == group]
    samples, base = samplers.sample_pose(seed, group, n_samples, return_base=True)
    x = samples.double().flatten(1)  # (N, 57)
    base = np.asarray(base)
    means, stds = [], []
    for k in keys:
        xk = torch.cat([x[torch.from_numpy(base == k)], lib[k].angles.double().flatten()[None]])
        means.append(xk.mean(0))
        stds.append(torch.clamp(xk.std(0) * inflate, min=min_std) if xk.shape[0] > 2 else torch.full((NUM_POSE,), 0.2, dtype=torch.float64))
    mean = x.mean(0)
    d = x - mean
    cov = d.T @ d / (x.shape[0] - 1)
    std = torch.sqrt(torch.diagonal(cov))
    corr = cov / (std[:, None] * std[None, :])
    new_std = torch.clamp(std * inflate, min=min_std)
    cov = new_std[:, None] * corr * new_std[None, :] + 1e-10 * torch.eye(NUM_POSE, dtype=torch.float64)
    return {"keys": keys, "means": torch.stack(means), "stds": torch.stack(stds), "broad_mean": mean, "broad_cov": cov}


@functools.lru_cache(maxsize=None)
def default_pose_prior(group: str | None = "standing") -> PosePrior:
    """A cached PosePrior with the default settings."""
    return PosePrior(group)


def fit_phenotype_prior(seed: int = 0, n: int = 2000) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """Recompute (mean (6,), std (6,), corr (6, 6)) from ``samplers.sample_phenotype`` (slow)."""
    from pipeline.body import samplers

    ph = samplers.sample_phenotype(seed, n).double().numpy()
    return ph.mean(0), ph.std(0, ddof=1), np.corrcoef(ph.T)
