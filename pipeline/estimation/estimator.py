"""The probabilistic camera estimator p(theta, beta | I) on Anny, without learned weights.

``CameraEstimator.fit(evidence)`` fits Anny (pose, global_orient, transl, phenotype: 69 numbers)
to 2D keypoints (and optionally a silhouette) seen through a known camera, or through several known
cameras at once (``fit([ev1, ev2, ...])``: every view's image terms are summed, the priors counted
once), then represents the posterior by a Laplace approximation at the optimum: the Gauss-Newton Hessian ``H = J^T J`` of the
whitened residuals (image terms and priors), ``Sigma = H^-1``, and ``S`` samples from
``N(theta*, Sigma)``. Parameters no image term constrains keep the priors' width; clearly seen
parts become narrow. Design notes and the terms' weights: docs/estimator.md.

Energy (all terms are whitened residuals r, cost 1/2 |r|^2, except the keypoints' robust cost):

* keypoints: ``e_k = (pi(K_k) - uv_k) / sigma_kp``, cost ``conf_k * c^2/2 * log(1 + |e_k|^2 / c^2)``
  (Cauchy, so low-confidence false positives far away barely pull), over detected keypoints;
* silhouette, one way: model vertices that project into the frame must fall inside the mask (or on
  an occluder): residual = distance transform outside the mask at the vertex (bilinear) / sigma_sil;
* silhouette coverage: each point of the mask's contour (not on the image border nor next to an
  occluder) must be near a projected model vertex: residual = that distance / sigma_sil;
  both silhouette terms are scaled by sqrt(n_eff / n) since neighbouring pixels are not independent;
* pose prior (Gaussian + joint-limit barrier, ``pipeline.estimation.prior``), phenotype prior;
* orientation prior of the group (standing/sitting: body up ~ world up; lying: front ~ world up);
* weak priors on transl (around the initialisation, 1 m) and global_orient, so H is invertible;
* support (``support_hint``: "floor" or a ``pipeline.sensing.Support`` from the robot's map): on the
  floor the soft-min height of the feet is 0 (the floor plane z = 0); on a chair the feet are on the
  floor and the soft-min height of the pelvis and thighs is the seat's top; on a bed the soft-min
  height of the whole body is the mattress's top;
* place (``Support.place_xy``, where the robot localised the person: its LiDAR's legs or the mapped
  seat): ``(transl_xy - place_xy) / place_sigma_m``, the root's horizontal position.
"""
from __future__ import annotations

import copy
import dataclasses
import math
import time
from typing import Callable, Sequence

import numpy as np
import torch
from scipy import ndimage
from scipy.spatial.transform import Rotation

from pipeline.body import skeleton
from pipeline.body.device import to_cpu
from pipeline.body.model import BodyModel, BodyParams
from pipeline.sensing.detections import Evidence, Support, as_support
from pipeline.estimation.distribution import PARAM_DIM, SLICES, PoseDistribution, sample_gaussian, vector_to_params
from pipeline.estimation.prior import PhenotypePrior, PosePrior, default_pose_prior
from pipeline.rotations import axis_angle_to_matrix

_DT = torch.float64


@dataclasses.dataclass
class EstimatorConfig:
    keypoint_sigma_px: float = 4.0  # std of a detected keypoint (detector noise + regressor mismatch)
    robust_c: float = 3.0  # Cauchy scale, in units of keypoint_sigma_px
    robust_c_init: float = 25.0  # ... during the first two stages (a coarse start must not look like outliers)
    silhouette_sigma_px: float = 4.0
    silhouette_neff: float = 30.0  # effective number of independent measurements per silhouette term
    silhouette_vertex_step: int = 11  # every n-th vertex for the one-way term (~1,250 vertices)
    coverage_vertex_step: int = 3  # every n-th vertex for the coverage term (~4,600)
    n_contour: int = 150
    tilt_sigma_deg: float = 10.0
    lying_tilt_sigma_deg: float = 25.0
    # standing / sitting: a hinge on the angle of the body's up axis from the world's up beyond this
    # angle (the Gaussian tilt term above saturates at 90 deg and cannot hold a fit that the keypoints
    # or the flow's density pull over). Every training body (pipeline.estimation.training_data) and every
    # placed floor/chair body (pipeline.scene.placement: yaw only) has 0 deg; 20 leaves room for a real
    # person's pelvis tilt. None: off.
    upright_free_deg: float | None = 20.0
    upright_sigma: float = 0.02  # of the hinge on cos(angle): 30 deg costs (cos 20 - cos 30)/0.02 = 3.7 sigma
    transl_sigma_m: float = 1.0
    orient_sigma_rad: float = math.pi
    floor_sigma_m: float = 0.01
    floor_softmin_m: float = 0.005
    seat_sigma_m: float = 0.01  # chair / bed: the seat's or mattress's top under the body (soft-min height)
    seat_softmin_m: float = 0.002  # a plain soft-min (<= the min): a few mm below the lowest vertex at most
    bed_vertex_step: int = 3  # every n-th vertex for the bed term (~4,600)
    seat_weight_init: float = 0.0  # the chair's and bed's support terms' weight in the first two stages
    chair_feet_on_floor: bool = True  # on a chair, the feet's soft-min height is 0 too
    default_depth_m: float = 2.0  # where to put the person when the keypoints do not tell
    yaw_hypotheses_deg: tuple[float, ...] = (0.0, 180.0)  # relative to facing the camera
    silhouette_weight_init: float = 0.05  # silhouette terms' weight in the first two stages
    global_iters: int = 20  # L-BFGS on (orientation, translation) of every hypothesis at once
    coarse_iters: int = 40  # then on everything, best hypothesis, keypoints first
    lbfgs_iters: int = 80  # then with the final weights
    lbfgs_tolerance_change: float = 1e-4  # stop a stage when the loss changes less than this per iteration
    optimise_float32: bool = True  # run Anny in float32 during L-BFGS (the Laplace step stays float64)
    num_threads: int | None = None  # torch threads during fit (None: leave torch's setting); see docs/estimator.md
    num_samples: int = 64
    seed: int = 0
    fd_chunk: int = 46  # bodies per batched forward when differencing the Jacobian
    pose_prior_weight: float = 1.0  # the pose prior's (mixture's) weight in the L-BFGS cost (the Laplace keeps 1)


@dataclasses.dataclass
class _View:
    """One view's evidence turned into torch tensors (float64)."""

    R_cw: torch.Tensor  # (3, 3) camera_from_world rotation
    t_cw: torch.Tensor  # (3,)
    fx: float
    fy: float
    cx: float
    cy: float
    W: int
    H: int
    kp_uv: torch.Tensor  # (K, 2) detected keypoints
    kp_conf: torch.Tensor  # (K,)
    kp_index: torch.Tensor  # (K,) indices into the 17 COCO keypoints
    dt: torch.Tensor | None  # (H, W) distance outside the allowed region [px]
    contour: torch.Tensor | None  # (C, 2) contour points (u, v)


@dataclasses.dataclass
class _Context:
    """All views plus what is shared (the transl prior's centre, the support hint)."""

    views: list[_View]
    transl0: torch.Tensor  # (3,) centre of the transl prior
    support: Support | None
    # an image-conditioned prior: (B, 69) float64 vectors -> (B,) -log density (e.g. the learned
    # flow's, ``pipeline.estimation.learned.FlowImagePrior``); in the L-BFGS cost, not the Laplace
    image_prior: Callable[[torch.Tensor], torch.Tensor] | None = None

    @property
    def num_keypoints(self) -> int:
        return sum(int(v.kp_index.numel()) for v in self.views)

    @property
    def has_image(self) -> bool:
        return any(v.kp_index.numel() > 0 or v.dt is not None for v in self.views)


_VIEW_TERMS = ("keypoints", "silhouette", "coverage")


def _split_key(key: str) -> tuple[str, int | None]:
    """'keypoints:1' -> ('keypoints', 1); 'floor' -> ('floor', None)."""
    kind, _, v = key.partition(":")
    return kind, (int(v) if v else None)


class CameraEstimator:
    """Fit Anny to image evidence through known cameras; return a Laplace posterior (samples)."""

    def __init__(
        self,
        model: BodyModel,
        prior: PosePrior | None = None,
        phenotype_prior: PhenotypePrior | None = None,
        config: EstimatorConfig | None = None,
        **overrides,
    ):
        # Anny computes in float64; a float64 wrapper keeps the finite-difference Jacobian exact
        self.model = model if model.dtype == torch.float64 else BodyModel(torch.float64, device=model.device)
        self.out_dtype = model.dtype
        # computes on its model's device; takes and returns CPU data (pipeline/body/device.py)
        self.device = dev = self.model.device
        self.prior = prior or default_pose_prior("standing")
        self.phenotype_prior = phenotype_prior or PhenotypePrior()
        self.config = dataclasses.replace(config or EstimatorConfig(), **overrides)
        c = self.config
        V = self.model.num_vertices
        self._sil_idx = torch.arange(0, V, c.silhouette_vertex_step, device=dev)
        self._cov_idx = torch.arange(0, V, c.coverage_vertex_step, device=dev)
        parts = self.model.vertex_parts
        feet = np.isin(parts, [skeleton.BODY_PART_IDS["foot.L"], skeleton.BODY_PART_IDS["foot.R"]])
        self._foot_idx = torch.from_numpy(np.nonzero(feet)[0]).to(dev)
        seat = np.isin(parts, [skeleton.BODY_PART_IDS[n] for n in ("pelvis", "thigh.L", "thigh.R")])
        self._seat_idx = torch.from_numpy(np.nonzero(seat)[0]).to(dev)
        self._bed_idx = torch.arange(0, V, c.bed_vertex_step, device=dev)
        self.name = "camera-laplace"
        # the mixture's -log p at its best point, so the reported pose_prior term is >= ~0
        self._pose_nll_floor = float(self.prior.neg_log_prob(self.prior.mean_pose[None].double())[0])
        self._opt_model_cache: BodyModel | None = None

    @property
    def _opt_model(self) -> BodyModel:
        """The body model L-BFGS evaluates: ``self.model``, or (``optimise_float32``) a copy whose
        Anny computes in float32 (outputs still float64; vertices within ~3e-7 m of float64's)."""
        if not self.config.optimise_float32:
            return self.model
        if self._opt_model_cache is None:
            m = copy.copy(self.model)
            m.__dict__ = dict(self.model.__dict__)
            for d in ("_modules", "_buffers", "_parameters"):
                setattr(m, d, dict(getattr(self.model, d)))
            m._modules["_anny"] = copy.deepcopy(self.model._anny).to(torch.float32)
            m._coco_weights = self.model._coco_weights.to(torch.float32)
            self._opt_model_cache = m  # m.dtype stays float64: outputs are cast back
        return self._opt_model_cache

    # ------------------------------------------------------------------------------------ scales
    def _scale(self) -> torch.Tensor:
        """(69,) a natural unit per parameter: the optimiser works in x = x0 + scale * z."""
        s = torch.empty(PARAM_DIM, dtype=_DT, device=self.device)
        s[SLICES["pose"]] = self.prior.scale.to(s.device)
        s[SLICES["global_orient"]] = 0.1
        s[SLICES["transl"]] = 0.05
        s[SLICES["phenotype"]] = self.phenotype_prior.gaussian.std.to(s.device)
        return s

    # ---------------------------------------------------------------------------------- evidence
    def _view(self, ev: Evidence) -> _View:
        cam = ev.camera
        i = cam.intrinsics
        T = cam.camera_from_world
        det = ev.detection
        idx = np.nonzero(det.confidence > 0)[0] if det.person_found else np.zeros(0, int)
        dt = contour = None
        dev = self.device
        if ev.silhouette is not None and det.person_found and ev.silhouette.any():
            mask = ev.silhouette
            allowed = mask | ev.occluders if ev.occluders is not None else mask
            dt = torch.from_numpy(ndimage.distance_transform_edt(~allowed)).to(dtype=_DT, device=dev)
            contour = torch.from_numpy(_contour_points(mask, ev.occluders, self.config.n_contour)).to(dtype=_DT, device=dev)
            if contour.shape[0] == 0:
                contour = None
        return _View(
            R_cw=torch.from_numpy(T[:3, :3]).to(dtype=_DT, device=dev),
            t_cw=torch.from_numpy(T[:3, 3]).to(dtype=_DT, device=dev),
            fx=i.fx, fy=i.fy, cx=i.cx, cy=i.cy, W=i.width, H=i.height,
            kp_uv=torch.from_numpy(det.keypoints_uv[idx]).to(dtype=_DT, device=dev),
            kp_conf=torch.from_numpy(det.confidence[idx]).to(dtype=_DT, device=dev),
            kp_index=torch.from_numpy(idx).long().to(dev),
            dt=dt, contour=contour,
        )

    def _context(self, evidence: Sequence[Evidence], transl0: torch.Tensor, support: Support | None,
                 image_prior=None) -> _Context:
        return _Context([self._view(ev) for ev in evidence], transl0, support, image_prior)

    def _project(self, view: _View, X: torch.Tensor) -> tuple[torch.Tensor, torch.Tensor]:
        """(B, N, 3) world -> uv (B, N, 2), z (B, N)."""
        c = X @ view.R_cw.T + view.t_cw
        z = c[..., 2]
        zs = z.clamp_min(0.05)
        u = view.fx * c[..., 0] / zs + view.cx
        v = view.fy * c[..., 1] / zs + view.cy
        return torch.stack([u, v], -1), z

    def _in_frame(self, view: _View, uv: torch.Tensor, z: torch.Tensor) -> torch.Tensor:
        return (z > 0.05) & (uv[..., 0] >= -0.5) & (uv[..., 0] < view.W - 0.5) & (uv[..., 1] >= -0.5) & (uv[..., 1] < view.H - 0.5)

    # ---------------------------------------------------------------------------------- residuals
    def _local(self, x: torch.Tensor, model: BodyModel | None = None) -> tuple[torch.Tensor, torch.Tensor]:
        """(vertices, keypoints) of the bodies x (B, 69) in their own frame (global_orient = 0, transl = 0)."""
        x = x.clone()
        x[:, SLICES["global_orient"]] = 0.0
        x[:, SLICES["transl"]] = 0.0
        return self._body(x, model)

    def _body(self, x: torch.Tensor, model: BodyModel | None = None, local=None) -> tuple[torch.Tensor, torch.Tensor]:
        """World vertices (B, V, 3) and keypoints (B, 17, 3) of the bodies x (B, 69).

        local: (vertices, keypoints) from ``_local`` of a body with the same pose and phenotype as
        every row of x: then only the rigid placement is applied (as ``BodyModel.forward`` does).
        Rows sharing one phenotype share Anny's rest model (computed once)."""
        p = vector_to_params(x)
        if local is not None:
            R = axis_angle_to_matrix(p.global_orient)
            t = p.transl[:, None, :]
            return local[0] @ R.transpose(-1, -2) + t, local[1] @ R.transpose(-1, -2) + t
        if x.shape[0] > 1 and torch.equal(p.phenotype, p.phenotype[:1].expand_as(p.phenotype)):
            p = BodyParams(p.pose, p.global_orient, p.transl, p.phenotype[:1])
        out = (model or self.model)(p)
        return out.vertices, out.keypoints

    def _terms(
        self, x: torch.Tensor, ctx: _Context, cov_assign: list | None = None, prior_component=None,
        model: BodyModel | None = None, local=None,
    ) -> dict[str, torch.Tensor]:
        """Whitened residuals of (B, 69) parameter vectors, by term (keypoints: (B, K, 2), not robustified).

        The image terms are keyed per view, "keypoints:0", "silhouette:0", "coverage:0", "keypoints:1", ...
        cov_assign: per view, (C,) index (into the coverage vertices) of each contour point's nearest
        vertex, held fixed (for the finite-difference Jacobian: the min's derivative is its argmin's);
        prior_component likewise holds the pose prior's responsible component fixed.
        "_pose_nll" (B,) is the pose prior's exact -log p (the mixture), used by the cost; "_upright" (B, 1)
        the upright hinge, in the cost only (keys with "_" stay out of the Laplace Hessian)."""
        c = self.config
        p = vector_to_params(x)
        vertices, keypoints = self._body(x, model, local)
        B = x.shape[0]
        terms: dict[str, torch.Tensor] = {}
        for vi, view in enumerate(ctx.views):
            if view.kp_index.numel():
                uv, _ = self._project(view, keypoints[:, view.kp_index])
                terms[f"keypoints:{vi}"] = (uv - view.kp_uv) / c.keypoint_sigma_px
            if view.dt is not None:
                uv, z = self._project(view, vertices[:, self._sil_idx])
                inside = self._in_frame(view, uv, z)
                d = _bilinear(view.dt, uv)
                w = math.sqrt(c.silhouette_neff / self._sil_idx.numel()) / c.silhouette_sigma_px
                terms[f"silhouette:{vi}"] = torch.where(inside, d, torch.zeros_like(d)) * w
            if view.contour is not None:
                assign = None if cov_assign is None else cov_assign[vi]
                if assign is None:
                    uv, z = self._project(view, vertices[:, self._cov_idx])
                    inside = self._in_frame(view, uv, z)
                    # the nearest vertex of each contour point without autograd (the (B, C, Nv)
                    # distance table is the costly part), then the distance to it with autograd:
                    # the same value and gradient as the min over the table
                    with torch.no_grad():
                        arg = _nearest(view.contour, uv, inside)  # (B, C)
                    uv_a = torch.gather(uv, 1, arg[..., None].expand(-1, -1, 2))
                    d2min = ((view.contour[None] - uv_a) ** 2).sum(-1)
                    d2min = torch.where(torch.gather(inside, 1, arg), d2min, torch.full_like(d2min, 1e8))
                else:
                    uv, _ = self._project(view, vertices[:, self._cov_idx[assign]])  # (B, C, 2)
                    d2min = ((view.contour[None] - uv) ** 2).sum(-1)
                dmin = torch.sqrt(d2min.clamp_max(1e6) + 1.0)
                w = math.sqrt(c.silhouette_neff / view.contour.shape[0]) / c.silhouette_sigma_px
                terms[f"coverage:{vi}"] = dmin * w
        terms["pose_prior"] = self.prior.residuals(p.pose, prior_component)
        if cov_assign is None and prior_component is None:
            terms["_pose_nll"] = self.prior.neg_log_prob(p.pose)
            if ctx.image_prior is not None:
                terms["_image_nll"] = ctx.image_prior(x)
        terms["phenotype_prior"] = self.phenotype_prior.residuals(p.phenotype)
        terms.update(self._orientation_terms(p.global_orient))
        terms["transl_prior"] = (p.transl - ctx.transl0) / c.transl_sigma_m
        if ctx.support is not None and ctx.support.place_xy is not None:
            place = torch.tensor(ctx.support.place_xy, dtype=p.transl.dtype, device=p.transl.device)
            terms["place"] = (p.transl[:, :2] - place) / ctx.support.place_sigma_m
        if ctx.support is not None and ctx.support.facing_xy is not None:
            # the body's front (-Y at yaw 0, docs/conventions.md) on the floor plane, against the map's facing
            front = -axis_angle_to_matrix(p.global_orient)[:, :2, 1]
            front = front / front.norm(dim=-1, keepdim=True).clamp_min(1e-6)
            facing = torch.tensor(ctx.support.facing_xy, dtype=front.dtype, device=front.device)
            terms["facing"] = (front - facing) / ctx.support.facing_sigma_rad
        kind = None if ctx.support is None else ctx.support.kind
        if kind == "floor" or (kind == "chair" and c.chair_feet_on_floor):
            zf = vertices[:, self._foot_idx, 2]
            tau = c.floor_softmin_m
            softmin = -tau * torch.logsumexp(-zf / tau, 1) + tau * math.log(zf.shape[1])
            terms["floor"] = (softmin / c.floor_sigma_m)[:, None]
        if kind in ("chair", "bed"):
            zs = vertices[:, self._seat_idx if kind == "chair" else self._bed_idx, 2]
            tau = c.seat_softmin_m
            softmin = -tau * torch.logsumexp(-zs / tau, 1)
            terms["seat"] = ((softmin - ctx.support.height_m) / c.seat_sigma_m)[:, None]
        assert all(t.shape[0] == B for t in terms.values())
        return terms

    def _orientation_terms(self, rotvec: torch.Tensor) -> dict[str, torch.Tensor]:
        c = self.config
        R = axis_angle_to_matrix(rotvec)
        out = {"orient_prior": rotvec / c.orient_sigma_rad}
        group = self.prior.group
        if group in ("standing", "sitting"):
            out["tilt"] = R[:, :2, 2] / math.sin(math.radians(c.tilt_sigma_deg))  # body up -> world up
            if c.upright_free_deg is not None:  # monotonic to 180 deg, unlike the sine above
                hinge = torch.relu(math.cos(math.radians(c.upright_free_deg)) - R[:, 2, 2])
                # "_": in the cost, not in the Laplace Hessian (JᵀJ): a one-sided bound has no curvature
                # on the side it allows, and a fit resting on it must not look certain of its tilt
                out["_upright"] = (hinge / c.upright_sigma)[:, None]
        elif group == "lying":
            out["tilt"] = -R[:, :2, 1] / math.sin(math.radians(c.lying_tilt_sigma_deg))  # body front -> world up
        return out

    def _loss(
        self, terms: dict[str, torch.Tensor], ctx: _Context, robust_c: float | None = None, silhouette_weight: float = 1.0,
        seat_weight: float = 1.0,
    ) -> tuple[torch.Tensor, dict[str, torch.Tensor]]:
        """(B,) total cost and (B,) per term (the silhouette terms scaled by ``silhouette_weight``; a
        chair's or bed's support terms, the seat and the feet on the floor, by ``seat_weight``)."""
        c2 = (robust_c or self.config.robust_c) ** 2
        seated = ctx.support is not None and ctx.support.kind in ("chair", "bed")
        parts = {}
        for k, r in terms.items():
            if k == "_pose_nll":
                continue
            if k == "_image_nll":
                parts["image_prior"] = r
                continue
            if k == "_upright":
                parts["upright"] = 0.5 * (r * r).sum(-1)
                continue
            kind, vi = _split_key(k)
            if k == "pose_prior" and "_pose_nll" in terms:
                parts[k] = terms["_pose_nll"] - self._pose_nll_floor
                if self.config.pose_prior_weight != 1.0:
                    parts[k] = parts[k] * self.config.pose_prior_weight
            elif kind == "keypoints":
                s = (r * r).sum(-1)
                parts[k] = 0.5 * (ctx.views[vi].kp_conf * c2 * torch.log1p(s / c2)).sum(-1)
            else:
                parts[k] = 0.5 * (r * r).sum(-1)
                if kind in ("silhouette", "coverage"):
                    parts[k] = parts[k] * silhouette_weight
                elif seated and kind in ("seat", "floor") and seat_weight != 1.0:
                    parts[k] = parts[k] * seat_weight
        return sum(parts.values()), parts

    def _coverage_assignment(self, x: torch.Tensor, ctx: _Context) -> list[torch.Tensor | None]:
        """Per view, (C,) nearest coverage vertex of each contour point for the body x (1, 69)."""
        out = []
        with torch.no_grad():
            vertices = None
            for view in ctx.views:
                if view.contour is None:
                    out.append(None)
                    continue
                if vertices is None:
                    vertices = self._body(x)[0]
                uv, z = self._project(view, vertices[:, self._cov_idx])
                inside = self._in_frame(view, uv, z)
                d2 = ((view.contour[:, None, :] - uv[0, None, :, :]) ** 2).sum(-1)
                d2 = torch.where(inside[0][None, :], d2, torch.full_like(d2, 1e8))
                out.append(d2.argmin(-1))
        return out

    def _residual_vector(
        self, x: torch.Tensor, ctx: _Context, kp_weights: list[torch.Tensor], cov_assign=None, prior_component=None, local=None
    ) -> torch.Tensor:
        """(B, R) all whitened residuals, keypoints weighted by sqrt(conf * IRLS weight)."""
        terms = self._terms(x, ctx, cov_assign, prior_component, local=local)
        rs = []
        for k, r in terms.items():
            if k.startswith("_"):
                continue
            kind, vi = _split_key(k)
            if kind == "keypoints":
                r = r * torch.sqrt(kp_weights[vi])[None, :, None]
            rs.append(r.flatten(1))
        return torch.cat(rs, 1)

    # ------------------------------------------------------------------------------------ init
    def _hypotheses(self, ev: Evidence) -> list[np.ndarray]:
        """World-from-body rotations to try: the group's canonical orientation, facing the camera."""
        f = ev.camera.world_from_camera[:3, 2]
        yaw_face = math.atan2(-f[0], f[1])  # the body's front (-Y) points back at the camera
        base = Rotation.from_euler("x", -90, degrees=True) if self.prior.group == "lying" else Rotation.identity()
        return [
            (Rotation.from_euler("z", yaw_face + math.radians(d)) * base).as_matrix()
            for d in self.config.yaw_hypotheses_deg
        ]
    def _init_transl(self, ev: Evidence, R: np.ndarray, kp_local: np.ndarray) -> np.ndarray:
        """transl placing the (rotated) model keypoints on the detections: linear least squares in
        the camera-frame translation; without >= 2 keypoints, ``default_depth_m`` along the axis."""
        cam = ev.camera
        i = cam.intrinsics
        T = cam.camera_from_world
        det = ev.detection
        idx = np.nonzero(det.confidence > 0.3)[0] if det.person_found else np.zeros(0, int)
        if len(idx) >= 2:
            a = (kp_local[idx] @ R.T) @ T[:3, :3].T + T[:3, 3]  # camera coords with transl = 0
            u, v = det.keypoints_uv[idx, 0] - i.cx, det.keypoints_uv[idx, 1] - i.cy
            w = np.sqrt(det.confidence[idx])
            A = np.zeros((2 * len(idx), 3))
            b = np.zeros(2 * len(idx))
            A[0::2, 0], A[0::2, 2], b[0::2] = i.fx, -u, u * a[:, 2] - i.fx * a[:, 0]
            A[1::2, 1], A[1::2, 2], b[1::2] = i.fy, -v, v * a[:, 2] - i.fy * a[:, 1]
            A *= np.repeat(w, 2)[:, None]
            b *= np.repeat(w, 2)
            s, *_ = np.linalg.lstsq(A, b, rcond=None)
            if s[2] + a[:, 2].min() > 0.2:
                return cam.world_from_camera[:3, :3] @ s
        # nobody (or one keypoint): the root on the optical axis at the default depth
        root_cam = np.array([0.0, 0.0, self.config.default_depth_m])
        if len(idx) == 1:
            k = idx[0]
            ray = np.array([(det.keypoints_uv[k, 0] - i.cx) / i.fx, (det.keypoints_uv[k, 1] - i.cy) / i.fy, 1.0])
            root_cam = ray * self.config.default_depth_m
        return cam.world_from_camera[:3, :3] @ root_cam + cam.world_from_camera[:3, 3]

    def _initial_vectors(self, ev: Evidence, init: BodyParams | None) -> torch.Tensor:
        """(Hyp, 69) initial parameter vectors."""
        from pipeline.estimation.distribution import params_to_vector

        dev = self.device
        if init is not None:  # every row is a start (stage 1 places each, the best one goes on)
            return params_to_vector(init.to(dtype=_DT, device=dev)).detach()
        pose = self.prior.mean_pose.to(dtype=_DT, device=dev)
        phen = self.phenotype_prior.mean.to(dtype=_DT, device=dev)
        zero = torch.zeros(1, 3, dtype=_DT, device=dev)
        local = BodyParams(pose[None], zero, zero, phen[None])
        with torch.no_grad():
            kp_local = self.model(local).keypoints[0].cpu().numpy()
        xs = []
        for R in self._hypotheses(ev):
            t = self._init_transl(ev, R, kp_local)
            rv = Rotation.from_matrix(R).as_rotvec()
            xs.append(torch.cat([pose.flatten(), torch.from_numpy(rv).to(dev), torch.from_numpy(t).to(dev), phen]))
        return torch.stack(xs).to(_DT)

    # --------------------------------------------------------------------------------------- fit
    def fit(self, evidence: Evidence | Sequence[Evidence], *args, **kwargs) -> PoseDistribution:
        """Fit to ``evidence``; returns the Laplace posterior with ``num_samples`` seeded samples.

        evidence: one ``Evidence``, or a sequence of them (several images of the same, unmoved
            person, each with its own camera, detection, silhouette and occluders): every view's
            keypoint, silhouette and coverage terms are summed (and all enter the Gauss-Newton
            Hessian); the priors and the floor term count once. One view = exactly the one-Evidence fit.
        init: start from these parameters instead of the prior mean in front of the camera (the
            camera of the first evidence in which a person was found); a batch of B > 1 is B starts:
            each is placed (stage 1) and the one with the lowest loss is refined.
        support_hint: None, "floor" (a standing person's feet are on the plane z = 0) or a
            ``Support`` from the robot's map (``Support("chair", seat_top_m)``,
            ``Support("bed", mattress_top_m)``; ``Support("floor")`` is "floor").
        num_samples, seed: of the returned samples (default: the config's).
        image_prior: an image-conditioned prior, (B, 69) float64 vectors -> (B,) -log density (the
            learned flow's density given the views' detections, ProHMR's fitting prior:
            ``pipeline.estimation.learned.FlowImagePrior``), added to the L-BFGS cost in every stage;
            the Laplace posterior is the other terms' (the image prior holds no residual form).
        """
        n = self.config.num_threads
        if n is None:
            return self._fit(evidence, *args, **kwargs)
        saved = torch.get_num_threads()
        torch.set_num_threads(n)
        try:
            return self._fit(evidence, *args, **kwargs)
        finally:
            torch.set_num_threads(saved)

    def _fit(
        self, evidence: Evidence | Sequence[Evidence], init: BodyParams | None = None, support_hint: str | None = None,
        num_samples: int | None = None, seed: int | None = None, image_prior=None,
    ) -> PoseDistribution:
        support = as_support(support_hint)
        evs = [evidence] if isinstance(evidence, Evidence) else list(evidence)
        if not evs:
            raise ValueError("fit: no evidence given")
        for i, ev in enumerate(evs):
            if not isinstance(ev, Evidence):
                raise TypeError(f"fit: evidence[{i}] is a {type(ev).__name__}, not an Evidence")
        cfg = self.config
        S = cfg.num_samples if num_samples is None else num_samples
        seed = cfg.seed if seed is None else seed
        t0 = time.perf_counter()
        timings: dict[str, float] = {}
        first = next((ev for ev in evs if ev.detection.person_found), evs[0])
        x0s = self._initial_vectors(first, init)
        ctx = self._context(evs, x0s[0, SLICES["transl"]].clone(), support, image_prior)
        has_image = ctx.has_image
        scale = self._scale()

        best_hyp = 0
        settled = False
        if has_image:
            x, best_hyp, n_iter = self._optimise(x0s, ctx, scale)
            timings["optimise"] = time.perf_counter() - t0
        elif init is not None and self.prior.group in ("standing", "sitting"):
            # nobody seen, but the caller says where the person is (the LiDAR's legs, the mapped
            # seat: pipeline.loop.localise): the priors' own body there (their mean pose and
            # phenotype at init's place and heading), settled onto the support (the feet on the
            # floor, a seat under the pelvis and thighs) by the same staged optimisation over the
            # priors and support terms alone. (Lying: init as given.)
            x0 = x0s[:1].clone()
            x0[:, SLICES["pose"]] = self.prior.mean_pose.to(dtype=_DT, device=x0.device).flatten()
            x0[:, SLICES["phenotype"]] = self.phenotype_prior.mean.to(dtype=_DT, device=x0.device)
            x, best_hyp, n_iter = self._optimise(x0, dataclasses.replace(ctx, image_prior=None), scale)
            settled = True
            timings["optimise"] = time.perf_counter() - t0
        else:
            # prior only: the optimum of the priors is (nearly) the initialisation
            x, n_iter = x0s[:1], 0
        x = x.detach()

        t2 = time.perf_counter()
        with torch.no_grad():
            terms = self._terms(x, ctx)
            total, parts = self._loss(terms, ctx)
            kp_weights = []
            for vi, view in enumerate(ctx.views):
                r = terms.get(f"keypoints:{vi}")
                if r is None:
                    kp_weights.append(torch.zeros(0, dtype=_DT, device=x.device))
                else:
                    s = (r[0] ** 2).sum(-1)
                    kp_weights.append(view.kp_conf / (1.0 + s / cfg.robust_c ** 2))  # conf x IRLS weight
        J = self._jacobian(x[0], ctx, kp_weights, scale)
        H = J.T @ J
        H = 0.5 * (H + H.T) + 1e-9 * torch.diag(1.0 / scale ** 2)
        timings["laplace"] = time.perf_counter() - t2

        t3 = time.perf_counter()
        chol = torch.linalg.cholesky(H)
        samples = sample_gaussian(x[0], chol, S, seed, self.prior.limits, dtype=self.out_dtype)
        timings["sampling"] = time.perf_counter() - t3
        timings["total"] = time.perf_counter() - t0

        term_sums: dict[str, float] = {}
        for k, v in parts.items():
            kind, _ = _split_key(k)
            term_sums[kind] = term_sums.get(kind, 0.0) + float(v[0])
        views = []
        for vi, (ev, view) in enumerate(zip(evs, ctx.views)):
            vd = {
                "num_keypoints": int(view.kp_index.numel()),
                "silhouette": view.dt is not None,
                "terms": {kind: float(parts[f"{kind}:{vi}"][0]) for kind in _VIEW_TERMS if f"{kind}:{vi}" in parts},
                "message": ev.detection.message,
            }
            r = terms.get(f"keypoints:{vi}")
            if r is not None:
                e = r[0] * cfg.keypoint_sigma_px
                vd["keypoint_residual_px"] = {
                    skeleton.COCO_KEYPOINT_NAMES[int(k)]: float(torch.linalg.norm(e[j])) for j, k in enumerate(view.kp_index)
                }
            views.append(vd)
        diag = {
            "loss": float(total[0]),
            "terms": term_sums,
            "num_keypoints": ctx.num_keypoints,
            "silhouette": any(v.dt is not None for v in ctx.views),
            "support_hint": None if support is None else (
                support.kind if support.kind == "floor" and support.place_xy is None and support.facing_xy is None
                else dataclasses.asdict(support)),
            "hypothesis": best_hyp,
            "lbfgs_iterations": n_iter,
            "timings": timings,
            "prior_only": not has_image,
            "settled": settled,
            "message": evs[0].detection.message if len(evs) == 1 else " | ".join(ev.detection.message for ev in evs),
            "num_views": len(evs),
            "views": views,
        }
        if len(evs) == 1:
            if "keypoint_residual_px" in views[0]:
                diag["keypoint_residual_px"] = views[0]["keypoint_residual_px"]
        elif any("keypoint_residual_px" in v for v in views):
            diag["keypoint_residual_px"] = {
                f"{name}@{vi}": e for vi, v in enumerate(views) for name, e in v.get("keypoint_residual_px", {}).items()
            }
        detectors = list(dict.fromkeys(ev.detection.detector for ev in evs))
        return to_cpu(PoseDistribution(
            samples=samples,
            ml=vector_to_params(x).to(self.out_dtype),
            mean=x[0],
            precision=H,
            detector="+".join(detectors),
            diagnostics=diag,
        ))

    def _optimise(self, x0s: torch.Tensor, ctx: _Context, scale: torch.Tensor) -> tuple[torch.Tensor, int, int]:
        """Staged L-BFGS: (1) the global placement of every orientation hypothesis at once, keypoints
        first (wide robust scale, silhouette down-weighted); (2) everything, same weights, best
        hypothesis; (3) everything with the final weights. Returns (1, 69), hypothesis, iterations.

        Stage 1 moves only global_orient and transl, and every hypothesis has the same pose and
        phenotype: the body is posed once and only placed rigidly in each evaluation."""
        cfg = self.config
        mask = torch.zeros(PARAM_DIM, dtype=_DT, device=x0s.device)
        mask[SLICES["global_orient"]] = 1
        mask[SLICES["transl"]] = 1
        ones = torch.ones(PARAM_DIM, dtype=_DT, device=x0s.device)
        w0 = cfg.silhouette_weight_init if ctx.num_keypoints >= 2 else 1.0
        shape = torch.cat([x0s[:, SLICES["pose"]], x0s[:, SLICES["phenotype"]]], 1)
        local = None
        if torch.equal(shape, shape[:1].expand_as(shape)):
            with torch.no_grad():
                local = self._local(x0s[:1])
        ws = cfg.seat_weight_init  # a seat or mattress pulls only once the body is placed (stage 3)
        x, n1 = self._lbfgs(x0s, ctx, scale, mask, cfg.global_iters, cfg.robust_c_init, w0, local=local, seat_weight=ws)
        x = _canonical(x)
        with torch.no_grad():
            loss, _ = self._loss(self._terms(x, ctx, local=local), ctx, cfg.robust_c_init, w0, ws)
        best = int(torch.argmin(loss))
        model = self._opt_model
        x, n2 = self._lbfgs(x[best : best + 1], ctx, scale, ones, cfg.coarse_iters, cfg.robust_c_init, w0, model=model,
                            seat_weight=ws)
        x, n3 = self._lbfgs(_canonical(x), ctx, scale, ones, cfg.lbfgs_iters, cfg.robust_c, 1.0, model=model)
        return _canonical(x), best, n1 + n2 + n3

    def _lbfgs(self, x0, ctx, scale, mask, iters, robust_c, silhouette_weight, model=None, local=None,
               seat_weight: float = 1.0) -> tuple[torch.Tensor, int]:
        z = torch.zeros_like(x0, requires_grad=True)
        opt = torch.optim.LBFGS(
            [z], lr=1.0, max_iter=iters, history_size=20,
            line_search_fn="strong_wolfe", tolerance_grad=1e-6, tolerance_change=self.config.lbfgs_tolerance_change,
        )

        def closure():
            opt.zero_grad()
            terms = self._terms(x0 + scale * z * mask, ctx, model=model, local=local)
            loss, _ = self._loss(terms, ctx, robust_c, silhouette_weight, seat_weight)
            loss = loss.sum()
            loss.backward()
            return loss

        opt.step(closure)
        n_iter = int(opt.state[opt._params[0]].get("n_iter", 0))
        return (x0 + scale * z * mask).detach(), n_iter

    def _jacobian(self, x: torch.Tensor, ctx: _Context, kp_weights: list[torch.Tensor], scale: torch.Tensor) -> torch.Tensor:
        """(R, 69) Jacobian of the whitened residual vector at x, central differences (batched).

        The 12 global_orient / transl steps only move the posed body rigidly (posed once); the
        114 pose steps share the phenotype, so Anny's rest model is computed once for them."""
        n = PARAM_DIM
        h = 1e-3 * scale
        E = torch.diag(h)
        X = torch.cat([x + E, x - E])  # (138, 69)
        assign = self._coverage_assignment(x[None], ctx)
        comp = self.prior.responsible(vector_to_params(x[None]).pose)
        col = torch.arange(2 * n, device=x.device) % n
        rigid = (col >= SLICES["global_orient"].start) & (col < SLICES["transl"].stop)
        phen = (col >= SLICES["phenotype"].start) & (col < SLICES["phenotype"].stop)
        chunk = self.config.fd_chunk
        order, rows = [], []
        with torch.no_grad():
            idx = torch.nonzero(rigid)[:, 0]
            rows.append(self._residual_vector(X[idx], ctx, kp_weights, assign, comp, local=self._local(x[None])))
            order.append(idx)
            for group in (~rigid & ~phen, phen):
                idx = torch.nonzero(group)[:, 0]
                for start in range(0, idx.numel(), chunk):
                    sub = idx[start : start + chunk]
                    rows.append(self._residual_vector(X[sub], ctx, kp_weights, assign, comp))
                    order.append(sub)
        r = torch.empty(2 * n, rows[0].shape[1], dtype=_DT, device=x.device)
        r[torch.cat(order)] = torch.cat(rows)
        return ((r[:n] - r[n:]) / (2 * h[:, None])).T


def _canonical(x: torch.Tensor) -> torch.Tensor:
    """The same bodies with global_orient wrapped to a rotation angle <= pi (the axis-angle map is
    singular at 2 pi, where the Laplace step would see no curvature)."""
    x = x.clone()
    rv = x[:, SLICES["global_orient"]].detach().cpu().numpy()
    x[:, SLICES["global_orient"]] = torch.from_numpy(Rotation.from_rotvec(rv).as_rotvec()).to(x)
    return x


def _nearest(contour: torch.Tensor, uv: torch.Tensor, inside: torch.Tensor) -> torch.Tensor:
    """(B, C) index of the nearest in-frame point of uv (B, N, 2) to each contour point (C, 2):
    |c|^2 + |p|^2 - 2 c.p in float32 by one matrix product per body (for the argmin only), over
    the in-frame points alone (the first of equal distances, as over all points with the others at
    infinity; 0 where none is in frame)."""
    c = contour.float()
    cc = (c * c).sum(-1)[None, :, None]
    p = uv.detach().float()
    out = torch.zeros(p.shape[0], c.shape[0], dtype=torch.long, device=p.device)
    for b in range(p.shape[0]):
        idx = torch.nonzero(inside[b])[:, 0]
        if idx.numel() == 0:
            continue
        q = p[b : b + 1, idx]  # (1, n, 2)
        d2 = torch.baddbmm((q * q).sum(-1)[:, None, :], c[None], q.transpose(1, 2), alpha=-2.0) + cc
        out[b] = idx[d2[0].argmin(-1)]
    return out


def _bilinear(img: torch.Tensor, uv: torch.Tensor) -> torch.Tensor:
    """Bilinear lookup of (H, W) ``img`` at (B, N, 2) pixel coordinates (u = column, v = row),
    clamped to the image; differentiable w.r.t. uv."""
    H, W = img.shape
    u = uv[..., 0].clamp(0, W - 1)
    v = uv[..., 1].clamp(0, H - 1)
    u0 = u.detach().floor().clamp(0, W - 2)
    v0 = v.detach().floor().clamp(0, H - 2)
    fu, fv = u - u0, v - v0
    u0l, v0l = u0.long(), v0.long()
    flat = img.reshape(-1)

    def at(vv, uu):
        return flat[vv * W + uu]

    return (
        at(v0l, u0l) * (1 - fu) * (1 - fv) + at(v0l, u0l + 1) * fu * (1 - fv)
        + at(v0l + 1, u0l) * (1 - fu) * fv + at(v0l + 1, u0l + 1) * fu * fv
    )


def _contour_points(mask: np.ndarray, occluders: np.ndarray | None, n: int) -> np.ndarray:
    """(C, 2) (u, v) of up to ``n`` mask pixels on the mask's boundary, evenly spread, excluding the
    image border (truncation) and pixels next to an occluder (the person's outline is unknown there)."""
    er = ndimage.binary_erosion(mask, structure=np.ones((3, 3), bool), border_value=1)
    edge = mask & ~er
    edge[0, :] = edge[-1, :] = edge[:, 0] = edge[:, -1] = False
    edge[:2, :] = edge[-2:, :] = edge[:, :2] = edge[:, -2:] = False
    if occluders is not None and occluders.any():
        edge &= ~ndimage.binary_dilation(occluders, iterations=3)
    vv, uu = np.nonzero(edge)
    if len(uu) == 0:
        return np.zeros((0, 2))
    pick = np.linspace(0, len(uu) - 1, min(n, len(uu))).round().astype(int)
    return np.stack([uu[pick], vv[pick]], 1).astype(np.float64)
