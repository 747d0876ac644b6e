"""The learned estimator's pose distribution: the conditional flow's density, carried to BodyParams
in the world frame, with the flow's base space as its latent space.

The flow (``pipeline.estimation.flow``) models targets y (72) in the camera frame given one view's
features; ``z = T(y)`` is standard normal. A world BodyParams x (the 69-vector of
``pipeline.estimation.distribution``) maps to y by

    pose       y = logit((a - lower) / range)                 per joint and axis
    orient     y = (s1 c1, s3 c1 + s2 c2), c1, c2 the first two columns of R_cb = R_wc^T R_wb,
               R_wb = axis_angle(global_orient), s the fibre coordinates (below)
    phenotype  y = logit(p)
    root       c = R_wc^T (transl - o_wc),  y = (c_x / c_z, c_y / c_z, log c_z)

(``world_from_camera = [R_wc | o_wc]``; the codec's map ``TargetCodec``, evaluated here in float64
with a clip of 1e-9 instead of 1e-3, so that decode(encode(x)) = x for every sample the flow can
draw).

**The orientation's fibre.** The 6D orientation (a, b) has three dimensions more than a rotation:
every R_cb is decoded from the fibre ``a = s1 c1, b = s3 c1 + s2 c2`` (c1, c2 R_cb's first two
columns, s1, s2 > 0), and the flow's samples do not lie on the orthonormal pairs (s = (1, 1, 0)):
the committed flow puts its mass near |a| ~ 1.2, |b| ~ 3.6, where the codec's orthonormal
encoding has a log-density of about -3e8. So encoding a rotation needs fibre coordinates s: those
of a reference latent (``encode(params, like=z)``: a sample's own z gives back exactly that z), by
default those of the flow's mode (z = 0). The density of x is the change of variables at fixed
fibre coordinates,

    log p(x) = log p_flow(y(x; s)) + log sqrt det(J^T J),   J = dy/dx (72 x 69), s fixed

J is block diagonal: pose and phenotype ``1 / (range p (1 - p))`` and ``1 / (p (1 - p))`` per
entry, root ``1 / c_z^3`` (the world -> camera rotation has determinant 1), and the orientation's
3 -> 6 embedding ``s1 s2 sqrt(s1^2 + s2^2 + s3^2) * 2 (1 - cos theta) / theta^2`` (theta =
|global_orient|: the Haar measure in axis-angle coordinates times the volume of the fibre-point
embedding of SO(3); its metric in body-frame angular velocity w is
``s2^2 w1^2 + (s1^2 + s3^2) w2^2 + (s1^2 + s2^2 + s3^2) w3^2 - 2 s2 s3 w1 w2``). This is the
density of x given the fibre coordinates: exact up to an additive constant per distribution (the
flow's density of s), which neither fusion nor a ranking of poses sees.
``tests/pipeline/estimation/test_flow_distribution.py`` checks it against the flow's own
``log_prob`` plus an autograd Jacobian.
"""
from __future__ import annotations

import dataclasses
import math

import numpy as np
import torch

from pipeline.body.joint_limits import default_joint_limits
from pipeline.body.model import BodyParams
from pipeline.estimation.distribution import PoseDistributionBase
from pipeline.estimation.flow import (ROOT_IMAGE_MAX, ROOT_LOG_DEPTH, TARGET_DIM, TARGET_SLICES, ConditionalFlow,
                                      rotation_from_6d)
from pipeline.rotations import axis_angle_to_matrix, matrix_to_axis_angle_stable

LATENT_EPS = 1e-9  # the logit's clip in float64 (the codec's 1e-3 would move samples near a limit)
_DT = torch.float64


def _logit(p: torch.Tensor) -> torch.Tensor:
    p = p.clamp(LATENT_EPS, 1.0 - LATENT_EPS)
    return torch.log(p) - torch.log1p(-p)


@dataclasses.dataclass(frozen=True)
class WorldTargets:
    """The world <-> flow-target map of one view (float64).

    world_from_camera: (4, 4) the view's camera pose (known from the robot's kinematics)
    lower, range:      (19, 3) the joint limits of the codec
    offset:            (3,) a world translation [m] taken off every decoded body (a fusion's global
                       offset): the distribution of x is the flow's of x + offset
    """

    world_from_camera: torch.Tensor
    lower: torch.Tensor
    range: torch.Tensor
    offset: torch.Tensor

    @staticmethod
    def of(world_from_camera) -> "WorldTargets":
        lim = default_joint_limits()
        T = torch.as_tensor(np.asarray(world_from_camera, dtype=np.float64) if not torch.is_tensor(world_from_camera)
                            else world_from_camera, device="cpu").to(_DT)
        return WorldTargets(T, lim.lower.to(_DT), (lim.upper - lim.lower).to(_DT), torch.zeros(3, dtype=_DT, device="cpu"))

    def shifted(self, offset: torch.Tensor) -> "WorldTargets":
        """The same map with ``offset`` (3,) more taken off every decoded body."""
        return dataclasses.replace(self, offset=self.offset + offset.to(dtype=_DT, device=self.offset.device))

    def to_targets(self, params: BodyParams, fibre: torch.Tensor) -> torch.Tensor:
        """(B, 72) float64 flow targets of world BodyParams (differentiable), the 6D orientation at
        the fibre coordinates ``fibre`` (B or 1, 3) = (s1, s2, s3) (:func:`fibre_of`)."""
        B = params.batch_size
        Rwc, o = self.world_from_camera[:3, :3], self.world_from_camera[:3, 3]
        pose = _logit((params.pose.to(_DT) - self.lower) / self.range).reshape(B, -1)
        Rcb = Rwc.T @ axis_angle_to_matrix(params.global_orient.to(_DT))
        c1, c2 = Rcb[..., :, 0], Rcb[..., :, 1]
        s1, s2, s3 = fibre[:, 0:1], fibre[:, 1:2], fibre[:, 2:3]
        orient = torch.cat([s1 * c1, s3 * c1 + s2 * c2], -1)
        phen = _logit(params.phenotype.to(_DT))
        c = (params.transl.to(_DT) + self.offset - o) @ Rwc  # (B, 3) = R_wc^T (t + offset - o)
        root = torch.cat([c[:, :2] / c[:, 2:3], torch.log(c[:, 2:3])], -1)
        return torch.cat([pose, orient, phen, root], -1)

    def to_params(self, y: torch.Tensor) -> BodyParams:
        """World BodyParams (float64) of flow targets y (B, 72) (differentiable); the root's image
        position and log depth clamped to ``ROOT_IMAGE_MAX`` and ``ROOT_LOG_DEPTH``."""
        B = y.shape[0]
        Rwc, o = self.world_from_camera[:3, :3], self.world_from_camera[:3, 3]
        y = y.to(_DT)
        pose = self.lower + self.range * torch.sigmoid(y[:, TARGET_SLICES["pose"]].reshape(B, -1, 3))
        Rwb = Rwc @ rotation_from_6d(y[:, TARGET_SLICES["orient6d"]])
        phen = torch.sigmoid(y[:, TARGET_SLICES["phenotype"]])
        r = y[:, TARGET_SLICES["root"]]
        # the root inside a physical box (a latent far out can give any log depth: exp overflows)
        r = torch.cat([r[:, :2].clamp(-ROOT_IMAGE_MAX, ROOT_IMAGE_MAX), r[:, 2:3].clamp(*ROOT_LOG_DEPTH)], -1)
        z = torch.exp(r[:, 2:3])
        c = torch.cat([r[:, :2] * z, z], -1)
        return BodyParams(pose, matrix_to_axis_angle_stable(Rwb), c @ Rwc.T + o - self.offset, phen)

    def log_abs_det(self, params: BodyParams, fibre: torch.Tensor) -> torch.Tensor:
        """(B,) float64 log sqrt det(J^T J) of x -> y at fixed fibre coordinates (B or 1, 3) (see
        the module docstring)."""
        B = params.batch_size
        p = ((params.pose.to(_DT) - self.lower) / self.range).clamp(LATENT_EPS, 1 - LATENT_EPS)
        pose = -(torch.log(self.range) + torch.log(p) + torch.log1p(-p)).reshape(B, -1).sum(-1)
        q = params.phenotype.to(_DT).clamp(LATENT_EPS, 1 - LATENT_EPS)
        phen = -(torch.log(q) + torch.log1p(-q)).sum(-1)
        Rwc, o = self.world_from_camera[:3, :3], self.world_from_camera[:3, 3]
        cz = ((params.transl.to(_DT) + self.offset - o) @ Rwc)[:, 2]
        root = -3.0 * torch.log(cz)
        g = params.global_orient.to(_DT)
        theta = torch.sqrt((g * g).sum(-1) + 1e-30)
        haar = 2.0 * torch.log(torch.sinc(theta / (2 * math.pi)))  # log (sin(t/2) / (t/2))^2 = log 2 (1 - cos t) / t^2
        f = fibre.to(_DT)
        emb = torch.log(f[:, 0]) + torch.log(f[:, 1]) + 0.5 * torch.log((f * f).sum(-1))
        return pose + phen + root + haar + emb


def fibre_of(y: torch.Tensor) -> torch.Tensor:
    """(B, 3) fibre coordinates (s1, s2, s3) of the 6D orientations in flow targets y (B, 72):
    a = s1 c1, b = s3 c1 + s2 c2 with c1, c2 the Gram-Schmidt columns."""
    o6 = y[:, TARGET_SLICES["orient6d"]]
    a, b = o6[:, :3], o6[:, 3:]
    s1 = torch.sqrt((a * a).sum(-1) + 1e-24)
    s3 = (a * b).sum(-1) / s1
    perp = b - s3[:, None] * a / s1[:, None]
    s2 = torch.sqrt((perp * perp).sum(-1) + 1e-24)
    return torch.stack([s1, s2, s3], -1)


@dataclasses.dataclass
class FlowPoseDistribution(PoseDistributionBase):
    """p(theta, beta | one view) of the conditional flow, in the world frame.

    samples:     BodyParams (S) = decode(latent), float32
    ml:          BodyParams (1): the flow's mode (z = 0), float32
    detector:    name of the detector whose keypoints conditioned the flow
    flow:        the ConditionalFlow in float64, parameters without gradient (shared, not copied)
    features:    (1, 71) float64 the view's features (``pipeline.estimation.flow.features``)
    frame:       :class:`WorldTargets` of the view
    latent:      (S, 72) float64 the samples' base-space z
    diagnostics: estimator name, person found, fusion history, ...
    latent_ml:   (1, 72) float64 z of ``ml``, or None: ``ml`` is the flow's mode (z = 0)
    """

    samples: BodyParams
    ml: BodyParams
    detector: str
    flow: ConditionalFlow
    features: torch.Tensor
    frame: WorldTargets
    latent: torch.Tensor
    diagnostics: dict = dataclasses.field(default_factory=dict)
    latent_ml: torch.Tensor | None = None

    has_latent = True
    latent_dim = TARGET_DIM

    def _nf(self):
        return self.flow.distribution(self.features)

    def fibre(self, like: torch.Tensor | None = None) -> torch.Tensor:
        """(B, 3) fibre coordinates of latents ``like`` (B, 72); None: the mode's (1, 3)."""
        nf = self._nf()
        if like is None:
            like = torch.zeros(1, TARGET_DIM, dtype=_DT, device=self.features.device)
        return fibre_of(nf.transform.inv(like.to(_DT)))

    def best_fibre(self, params: BodyParams, iters: int = 20) -> torch.Tensor:
        """(B, 3) the fibre coordinates that maximise the density of ``params`` (no gradient):
        L-BFGS over (log s1, log s2, s3) from the mode's."""
        nf = self._nf()
        with torch.no_grad():
            x = BodyParams(*(t.detach().to(_DT) for t in params.tensors()))
            f0 = self.fibre().expand(x.batch_size, 3)
        u = torch.cat([torch.log(f0[:, :2]), f0[:, 2:]], -1).clone().requires_grad_(True)
        opt = torch.optim.LBFGS([u], lr=1.0, max_iter=int(iters), line_search_fn="strong_wolfe")

        def closure():
            opt.zero_grad()
            fib = torch.cat([torch.exp(u[:, :2]), u[:, 2:]], -1)
            loss = -(nf.log_prob(self.frame.to_targets(x, fib)) + self.frame.log_abs_det(x, fib)).sum()
            loss.backward()
            return loss

        opt.step(closure)
        u = u.detach()
        return torch.cat([torch.exp(u[:, :2]), u[:, 2:]], -1)

    def log_density(self, params: BodyParams, like: torch.Tensor | None = None) -> torch.Tensor:
        """(B,) log p(params | view) (see the module docstring), differentiable w.r.t. params, at
        the fibre coordinates of the latents ``like`` (B or 1, 72), or (default) at those that
        maximise it (:meth:`best_fibre`: the profile density; its gradient w.r.t. params at the
        maximum is that at fixed fibre coordinates)."""
        fib = (self.best_fibre(params) if like is None else self.fibre(like)).detach()
        y = self.frame.to_targets(params, fib)
        lp = self._nf().log_prob(y) + self.frame.log_abs_det(params, fib)
        return lp.to(params.pose.dtype)

    def encode(self, params: BodyParams, like: torch.Tensor | None = None) -> torch.Tensor:
        """(B, 72) float64 z = T(y(params)) at the fibre coordinates of ``like`` (B or 1, 72)
        (default the mode's; a sample's own z gives that z back), differentiable w.r.t. params."""
        fib = self.fibre(like).detach()
        return self._nf().transform(self.frame.to_targets(params, fib))

    def decode(self, z: torch.Tensor) -> BodyParams:
        """World BodyParams (B) float64 of latents z (B, 72) (differentiable)."""
        return self.frame.to_params(self._nf().transform.inv(z.to(_DT)))

    def draw(self, n: int, seed: int = 0) -> BodyParams:
        """``n`` samples, z from ``torch.Generator(seed)`` (the draw of ``ConditionalFlow.sample``)."""
        return self.decode(_base_draw(n, seed).to(self.features.device)).to(self.samples.pose.dtype)

    def with_samples(self, samples: BodyParams, ml: BodyParams, diagnostics: dict | None = None,
                     latent: torch.Tensor | None = None, latent_ml: torch.Tensor | None = None,
                     offset: torch.Tensor | None = None) -> "FlowPoseDistribution":
        """The same flow density, shifted by ``offset`` (3,) more if given (:meth:`WorldTargets.shifted`),
        with other samples and mode; their latents given, else encoded at the mode's fibre
        coordinates."""
        frame = self.frame if offset is None else self.frame.shifted(offset)
        with torch.no_grad():
            z = (self.encode(samples) if offset is None else dataclasses.replace(self, frame=frame).encode(samples)) \
                if latent is None else latent.to(_DT)
            zml = (self.encode(ml) if offset is None else dataclasses.replace(self, frame=frame).encode(ml)) \
                if latent_ml is None else latent_ml.to(_DT)
        return FlowPoseDistribution(samples=samples, ml=ml, detector=self.detector, flow=self.flow,
                                    features=self.features, frame=frame, latent=z.detach(),
                                    diagnostics=dict(self.diagnostics if diagnostics is None else diagnostics),
                                    latent_ml=zml.detach())


def _base_draw(n: int, seed: int) -> torch.Tensor:
    """(n, 72) float64 standard normal draws, the same numbers ``ConditionalFlow.sample`` draws."""
    g = torch.Generator().manual_seed(int(seed))
    return torch.randn((n, 1, TARGET_DIM), generator=g, device="cpu")[:, 0].to(_DT)


def float64_flow(flow: ConditionalFlow) -> ConditionalFlow:
    """A float64 copy of ``flow`` whose parameters need no gradient (for distributions)."""
    import copy

    f = copy.deepcopy(flow).to(_DT)
    for p in f.parameters():
        p.requires_grad_(False)
    f.eval()
    return f


@torch.no_grad()
def flow_distribution(flow64: ConditionalFlow, features: torch.Tensor, world_from_camera, num_samples: int,
                      seed: int, detector: str, diagnostics: dict | None = None, samples: BodyParams | None = None,
                      ml: BodyParams | None = None) -> FlowPoseDistribution:
    """The flow distribution of one view: S samples (z from ``torch.Generator(seed)``) and the mode
    (z = 0), decoded in float64 and kept in float32 like every other distribution's samples.

    flow64: from :func:`float64_flow`; features (1, 71); world_from_camera (4, 4); ``samples`` and
    ``ml``, if given, are the same draws decoded otherwise (the learned estimator passes its float32
    codec path's, so that what it returns does not move by a float32 rounding): they must equal
    decode(latent) and decode(0) to float32 rounding."""
    feats = features.to(_DT).reshape(1, -1)
    frame = WorldTargets.of(world_from_camera)
    z = _base_draw(num_samples, seed)
    nf = flow64.distribution(feats)
    if samples is None:
        samples = frame.to_params(nf.transform.inv(z)).to(torch.float32)
    if ml is None:
        ml = frame.to_params(nf.transform.inv(torch.zeros(1, TARGET_DIM, dtype=_DT, device=feats.device))).to(torch.float32)
    return FlowPoseDistribution(samples=samples, ml=ml, detector=detector, flow=flow64, features=feats, frame=frame,
                                latent=z, diagnostics=dict(diagnostics or {}))
