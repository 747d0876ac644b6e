"""The probabilistic camera estimator p(theta, beta | I) on Anny, without learned weights.

``CameraEstimator.fit(evidence)`` fits Anny (pose, global_orient, transl, phenotype: 69 numbers)
to 2D keypoints (and optionally a silhouette) seen through a known camera, then represents the
posterior by a Laplace approximation at the optimum: the Gauss-Newton Hessian ``H = J^T J`` of the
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
* pose prior (Gaussian + joint-limit barrier, ``pipeline.pose_prior``), phenotype prior;
* orientation prior of the group (standing/sitting: body up ~ world up; lying: front ~ world up);
* weak priors on transl (around the initialisation, 1 m) and global_orient, so H is invertible;
* support (``support_hint="floor"``): the soft-min height of the feet is 0 (the floor plane z = 0).
"""
from __future__ import annotations

import dataclasses
import math
import time

import numpy as np
import torch
from scipy import ndimage
from scipy.spatial.transform import Rotation

from pipeline import skeleton
from pipeline.body_model import BodyModel, BodyParams
from pipeline.detections import Evidence
from pipeline.pose_distribution import PARAM_DIM, SLICES, PoseDistribution, sample_gaussian, vector_to_params
from pipeline.pose_prior import PhenotypePrior, PosePrior, default_pose_prior

SUPPORT_HINTS = (None, "floor")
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
    transl_sigma_m: float = 1.0
    orient_sigma_rad: float = math.pi
    floor_sigma_m: float = 0.01
    floor_softmin_m: float = 0.005
    default_depth_m: float = 2.0  # where to put the person when the keypoints do not tell
    yaw_hypotheses_deg: tuple[float, ...] = (0.0, 180.0)  # relative to facing the camera
    silhouette_weight_init: float = 0.05  # silhouette terms' weight in the first two stages
    global_iters: int = 20  # L-BFGS on (orientation, translation) of every hypothesis at once
    coarse_iters: int = 40  # then on everything, best hypothesis, keypoints first
    lbfgs_iters: int = 80  # then with the final weights
    num_samples: int = 64
    seed: int = 0
    fd_chunk: int = 46  # bodies per batched forward when differencing the Jacobian


@dataclasses.dataclass
class _Context:
    """Evidence turned into torch tensors (float64)."""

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
    transl0: torch.Tensor  # (3,) centre of the transl prior
    support: str | None


class CameraEstimator:
    """Fit Anny to image evidence through a known camera; return a Laplace posterior (samples)."""

    def __init__(
        self,
        model: BodyModel,
        prior: PosePrior | None = None,
        phenotype_prior: PhenotypePrior | None = None,
        config: EstimatorConfig | None = None,
        **overrides,
    ):
        # Anny computes in float64; a float64 wrapper keeps the finite-difference Jacobian exact
        self.model = model if model.dtype == torch.float64 else BodyModel(torch.float64)
        self.out_dtype = model.dtype
        self.prior = prior or default_pose_prior("standing")
        self.phenotype_prior = phenotype_prior or PhenotypePrior()
        self.config = dataclasses.replace(config or EstimatorConfig(), **overrides)
        c = self.config
        V = self.model.num_vertices
        self._sil_idx = torch.arange(0, V, c.silhouette_vertex_step)
        self._cov_idx = torch.arange(0, V, c.coverage_vertex_step)
        parts = self.model.vertex_parts
        feet = np.isin(parts, [skeleton.BODY_PART_IDS["foot.L"], skeleton.BODY_PART_IDS["foot.R"]])
        self._foot_idx = torch.from_numpy(np.nonzero(feet)[0])
        self.name = "camera-laplace"
        # the mixture's -log p at its best point, so the reported pose_prior term is >= ~0
        self._pose_nll_floor = float(self.prior.neg_log_prob(self.prior.mean_pose[None].double())[0])

    # ------------------------------------------------------------------------------------ scales
    def _scale(self) -> torch.Tensor:
        """(69,) a natural unit per parameter: the optimiser works in x = x0 + scale * z."""
        s = torch.empty(PARAM_DIM, dtype=_DT)
        s[SLICES["pose"]] = self.prior.scale
        s[SLICES["global_orient"]] = 0.1
        s[SLICES["transl"]] = 0.05
        s[SLICES["phenotype"]] = self.phenotype_prior.gaussian.std
        return s

    # ---------------------------------------------------------------------------------- evidence
    def _context(self, ev: Evidence, transl0: torch.Tensor, support: str | None) -> _Context:
        cam = ev.camera
        i = cam.intrinsics
        T = cam.camera_from_world
        det = ev.detection
        idx = np.nonzero(det.confidence > 0)[0] if det.person_found else np.zeros(0, int)
        dt = contour = None
        if ev.silhouette is not None and det.person_found and ev.silhouette.any():
            mask = ev.silhouette
            allowed = mask | ev.occluders if ev.occluders is not None else mask
            dt = torch.from_numpy(ndimage.distance_transform_edt(~allowed)).to(_DT)
            contour = torch.from_numpy(_contour_points(mask, ev.occluders, self.config.n_contour)).to(_DT)
            if contour.shape[0] == 0:
                contour = None
        return _Context(
            R_cw=torch.from_numpy(T[:3, :3]).to(_DT), t_cw=torch.from_numpy(T[:3, 3]).to(_DT),
            fx=i.fx, fy=i.fy, cx=i.cx, cy=i.cy, W=i.width, H=i.height,
            kp_uv=torch.from_numpy(det.keypoints_uv[idx]).to(_DT),
            kp_conf=torch.from_numpy(det.confidence[idx]).to(_DT),
            kp_index=torch.from_numpy(idx).long(),
            dt=dt, contour=contour, transl0=transl0, support=support,
        )

    def _project(self, ctx: _Context, X: torch.Tensor) -> tuple[torch.Tensor, torch.Tensor]:
        """(B, N, 3) world -> uv (B, N, 2), z (B, N)."""
        c = X @ ctx.R_cw.T + ctx.t_cw
        z = c[..., 2]
        zs = z.clamp_min(0.05)
        u = ctx.fx * c[..., 0] / zs + ctx.cx
        v = ctx.fy * c[..., 1] / zs + ctx.cy
        return torch.stack([u, v], -1), z

    def _in_frame(self, ctx: _Context, uv: torch.Tensor, z: torch.Tensor) -> torch.Tensor:
        return (z > 0.05) & (uv[..., 0] >= -0.5) & (uv[..., 0] < ctx.W - 0.5) & (uv[..., 1] >= -0.5) & (uv[..., 1] < ctx.H - 0.5)

    # ---------------------------------------------------------------------------------- residuals
    def _terms(self, x: torch.Tensor, ctx: _Context, cov_assign: torch.Tensor | None = None, prior_component=None) -> dict[str, torch.Tensor]:
        """Whitened residuals of (B, 69) parameter vectors, by term (keypoints: (B, K, 2), not robustified).

        cov_assign: (C,) index (into the coverage vertices) of each contour point's nearest vertex,
        held fixed (for the finite-difference Jacobian: the min's derivative is its argmin's);
        prior_component likewise holds the pose prior's responsible component fixed.
        "_pose_nll" (B,) is the pose prior's exact -log p (the mixture), used by the cost."""
        c = self.config
        p = vector_to_params(x)
        out = self.model(p)
        B = x.shape[0]
        terms: dict[str, torch.Tensor] = {}
        if ctx.kp_index.numel():
            uv, _ = self._project(ctx, out.keypoints[:, ctx.kp_index])
            terms["keypoints"] = (uv - ctx.kp_uv) / c.keypoint_sigma_px
        if ctx.dt is not None:
            uv, z = self._project(ctx, out.vertices[:, self._sil_idx])
            inside = self._in_frame(ctx, uv, z)
            d = _bilinear(ctx.dt, uv)
            w = math.sqrt(c.silhouette_neff / self._sil_idx.numel()) / c.silhouette_sigma_px
            terms["silhouette"] = torch.where(inside, d, torch.zeros_like(d)) * w
        if ctx.contour is not None:
            if cov_assign is None:
                uv, z = self._project(ctx, out.vertices[:, self._cov_idx])
                inside = self._in_frame(ctx, uv, z)
                d2 = ((ctx.contour[None, :, None, :] - uv[:, None, :, :]) ** 2).sum(-1)  # (B, C, Nv)
                d2 = torch.where(inside[:, None, :], d2, torch.full_like(d2, 1e8))
                d2min = d2.min(-1).values
            else:
                uv, _ = self._project(ctx, out.vertices[:, self._cov_idx[cov_assign]])  # (B, C, 2)
                d2min = ((ctx.contour[None] - uv) ** 2).sum(-1)
            dmin = torch.sqrt(d2min.clamp_max(1e6) + 1.0)
            w = math.sqrt(c.silhouette_neff / ctx.contour.shape[0]) / c.silhouette_sigma_px
            terms["coverage"] = dmin * w
        terms["pose_prior"] = self.prior.residuals(p.pose, prior_component)
        if cov_assign is None and prior_component is None:
            terms["_pose_nll"] = self.prior.neg_log_prob(p.pose)
        terms["phenotype_prior"] = self.phenotype_prior.residuals(p.phenotype)
        terms.update(self._orientation_terms(p.global_orient))
        terms["transl_prior"] = (p.transl - ctx.transl0) / c.transl_sigma_m
        if ctx.support == "floor":
            zf = out.vertices[:, self._foot_idx, 2]
            tau = c.floor_softmin_m
            softmin = -tau * torch.logsumexp(-zf / tau, 1) + tau * math.log(zf.shape[1])
            terms["floor"] = (softmin / c.floor_sigma_m)[:, None]
        assert all(t.shape[0] == B for t in terms.values())
        return terms

    def _orientation_terms(self, rotvec: torch.Tensor) -> dict[str, torch.Tensor]:
        from pipeline.rotations import axis_angle_to_matrix

        c = self.config
        R = axis_angle_to_matrix(rotvec)
        out = {"orient_prior": rotvec / c.orient_sigma_rad}
        group = self.prior.group
        if group in ("standing", "sitting"):
            out["tilt"] = R[:, :2, 2] / math.sin(math.radians(c.tilt_sigma_deg))  # body up -> world up
        elif group == "lying":
            out["tilt"] = -R[:, :2, 1] / math.sin(math.radians(c.lying_tilt_sigma_deg))  # body front -> world up
        return out

    def _loss(
        self, terms: dict[str, torch.Tensor], ctx: _Context, robust_c: float | None = None, silhouette_weight: float = 1.0
    ) -> tuple[torch.Tensor, dict[str, torch.Tensor]]:
        """(B,) total cost and (B,) per term (the silhouette terms scaled by ``silhouette_weight``)."""
        c2 = (robust_c or self.config.robust_c) ** 2
        parts = {}
        for k, r in terms.items():
            if k == "_pose_nll":
                continue
            if k == "pose_prior" and "_pose_nll" in terms:
                parts[k] = terms["_pose_nll"] - self._pose_nll_floor
            elif k == "keypoints":
                s = (r * r).sum(-1)
                parts[k] = 0.5 * (ctx.kp_conf * c2 * torch.log1p(s / c2)).sum(-1)
            else:
                parts[k] = 0.5 * (r * r).sum(-1)
                if k in ("silhouette", "coverage"):
                    parts[k] = parts[k] * silhouette_weight
        return sum(parts.values()), parts

    def _coverage_assignment(self, x: torch.Tensor, ctx: _Context) -> torch.Tensor | None:
        """(C,) nearest coverage vertex of each contour point for the body x (1, 69)."""
        if ctx.contour is None:
            return None
        with torch.no_grad():
            out = self.model(vector_to_params(x))
            uv, z = self._project(ctx, out.vertices[:, self._cov_idx])
            inside = self._in_frame(ctx, uv, z)
            d2 = ((ctx.contour[:, None, :] - uv[0, None, :, :]) ** 2).sum(-1)
            d2 = torch.where(inside[0][None, :], d2, torch.full_like(d2, 1e8))
            return d2.argmin(-1)

    def _residual_vector(self, x: torch.Tensor, ctx: _Context, kp_weight: torch.Tensor | None, cov_assign=None, prior_component=None) -> torch.Tensor:
        """(B, R) all whitened residuals, keypoints weighted by sqrt(conf * IRLS weight)."""
        terms = self._terms(x, ctx, cov_assign, prior_component)
        rs = []
        for k, r in terms.items():
            if k.startswith("_"):
                continue
            if k == "keypoints":
                r = r * torch.sqrt(kp_weight)[None, :, None]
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
        from pipeline.pose_distribution import params_to_vector

        if init is not None:
            return params_to_vector(init.to(_DT)).detach()[:1]
        pose = self.prior.mean_pose.to(_DT)
        phen = self.phenotype_prior.mean.to(_DT)
        local = BodyParams(pose[None], torch.zeros(1, 3, dtype=_DT), torch.zeros(1, 3, dtype=_DT), phen[None])
        with torch.no_grad():
            kp_local = self.model(local).keypoints[0].numpy()
        xs = []
        for R in self._hypotheses(ev):
            t = self._init_transl(ev, R, kp_local)
            rv = Rotation.from_matrix(R).as_rotvec()
            xs.append(torch.cat([pose.flatten(), torch.from_numpy(rv), torch.from_numpy(t), phen]))
        return torch.stack(xs).to(_DT)

    # --------------------------------------------------------------------------------------- fit
    def fit(
        self, evidence: Evidence, init: BodyParams | None = None, support_hint: str | None = None,
        num_samples: int | None = None, seed: int | None = None,
    ) -> PoseDistribution:
        """Fit to ``evidence``; returns the Laplace posterior with ``num_samples`` seeded samples.

        init: start from these parameters (batch 1) instead of the prior mean in front of the camera.
        support_hint: None, or "floor" (a standing person's feet are on the plane z = 0).
        """
        if support_hint not in SUPPORT_HINTS:
            raise ValueError(f"support_hint must be one of {SUPPORT_HINTS}, got {support_hint!r}")
        cfg = self.config
        S = cfg.num_samples if num_samples is None else num_samples
        seed = cfg.seed if seed is None else seed
        t0 = time.perf_counter()
        timings: dict[str, float] = {}
        x0s = self._initial_vectors(evidence, init)
        ctx = self._context(evidence, x0s[0, SLICES["transl"]].clone(), support_hint)
        has_image = ctx.kp_index.numel() > 0 or ctx.dt is not None
        scale = self._scale()

        best_hyp = 0
        if has_image:
            x, best_hyp, n_iter = self._optimise(x0s, ctx, scale)
            timings["optimise"] = time.perf_counter() - t0
        else:
            # prior only: the optimum of the priors is (nearly) the initialisation
            x, n_iter = x0s[:1], 0
        x = x.detach()

        t2 = time.perf_counter()
        with torch.no_grad():
            terms = self._terms(x, ctx)
            total, parts = self._loss(terms, ctx)
            kp_weight = torch.zeros(0, dtype=_DT)
            if "keypoints" in terms:
                s = (terms["keypoints"][0] ** 2).sum(-1)
                kp_weight = ctx.kp_conf / (1.0 + s / cfg.robust_c ** 2)  # conf x IRLS weight
        J = self._jacobian(x[0], ctx, kp_weight, scale)
        H = J.T @ J
        H = 0.5 * (H + H.T) + 1e-9 * torch.diag(1.0 / scale ** 2)
        timings["laplace"] = time.perf_counter() - t2

        t3 = time.perf_counter()
        chol = torch.linalg.cholesky(H)
        samples = sample_gaussian(x[0], chol, S, seed, self.prior.limits, dtype=self.out_dtype)
        timings["sampling"] = time.perf_counter() - t3
        timings["total"] = time.perf_counter() - t0

        diag = {
            "loss": float(total[0]),
            "terms": {k: float(v[0]) for k, v in parts.items()},
            "num_keypoints": int(ctx.kp_index.numel()),
            "silhouette": ctx.dt is not None,
            "support_hint": support_hint,
            "hypothesis": best_hyp,
            "lbfgs_iterations": n_iter,
            "timings": timings,
            "prior_only": not has_image,
            "message": evidence.detection.message,
        }
        if "keypoints" in terms:
            e = terms["keypoints"][0] * cfg.keypoint_sigma_px
            diag["keypoint_residual_px"] = {
                skeleton.COCO_KEYPOINT_NAMES[int(k)]: float(torch.linalg.norm(e[j])) for j, k in enumerate(ctx.kp_index)
            }
        return PoseDistribution(
            samples=samples,
            ml=vector_to_params(x).to(self.out_dtype),
            mean=x[0],
            precision=H,
            detector=evidence.detection.detector,
            diagnostics=diag,
        )

    def _optimise(self, x0s: torch.Tensor, ctx: _Context, scale: torch.Tensor) -> tuple[torch.Tensor, int, int]:
        """Staged L-BFGS: (1) the global placement of every orientation hypothesis at once, keypoints
        first (wide robust scale, silhouette down-weighted); (2) everything, same weights, best
        hypothesis; (3) everything with the final weights. Returns (1, 69), hypothesis, iterations."""
        cfg = self.config
        mask = torch.zeros(PARAM_DIM, dtype=_DT)
        mask[SLICES["global_orient"]] = 1
        mask[SLICES["transl"]] = 1
        ones = torch.ones(PARAM_DIM, dtype=_DT)
        w0 = cfg.silhouette_weight_init if ctx.kp_index.numel() >= 2 else 1.0
        x, n1 = self._lbfgs(x0s, ctx, scale, mask, cfg.global_iters, cfg.robust_c_init, w0)
        x = _canonical(x)
        with torch.no_grad():
            loss, _ = self._loss(self._terms(x, ctx), ctx, cfg.robust_c_init, w0)
        best = int(torch.argmin(loss))
        x, n2 = self._lbfgs(x[best : best + 1], ctx, scale, ones, cfg.coarse_iters, cfg.robust_c_init, w0)
        x, n3 = self._lbfgs(_canonical(x), ctx, scale, ones, cfg.lbfgs_iters, cfg.robust_c, 1.0)
        return _canonical(x), best, n1 + n2 + n3

    def _lbfgs(self, x0, ctx, scale, mask, iters, robust_c, silhouette_weight) -> tuple[torch.Tensor, int]:
        z = torch.zeros_like(x0, requires_grad=True)
        opt = torch.optim.LBFGS(
            [z], lr=1.0, max_iter=iters, history_size=20,
            line_search_fn="strong_wolfe", tolerance_grad=1e-6, tolerance_change=1e-9,
        )

        def closure():
            opt.zero_grad()
            loss, _ = self._loss(self._terms(x0 + scale * z * mask, ctx), ctx, robust_c, silhouette_weight)
            loss = loss.sum()
            loss.backward()
            return loss

        opt.step(closure)
        n_iter = int(opt.state[opt._params[0]].get("n_iter", 0))
        return (x0 + scale * z * mask).detach(), n_iter

    def _jacobian(self, x: torch.Tensor, ctx: _Context, kp_weight: torch.Tensor, scale: torch.Tensor) -> torch.Tensor:
        """(R, 69) Jacobian of the whitened residual vector at x, central differences (batched)."""
        h = 1e-3 * scale
        E = torch.diag(h)
        X = torch.cat([x + E, x - E])  # (138, 69)
        assign = self._coverage_assignment(x[None], ctx)
        comp = self.prior.responsible(vector_to_params(x[None]).pose)
        rows = []
        with torch.no_grad():
            for start in range(0, X.shape[0], self.config.fd_chunk):
                rows.append(self._residual_vector(X[start : start + self.config.fd_chunk], ctx, kp_weight, assign, comp))
        r = torch.cat(rows)
        return ((r[:PARAM_DIM] - r[PARAM_DIM:]) / (2 * h[:, None])).T


def _canonical(x: torch.Tensor) -> torch.Tensor:
    """The same bodies with global_orient wrapped to a rotation angle <= pi (the axis-angle map is
    singular at 2 pi, where the Laplace step would see no curvature)."""
    x = x.clone()
    rv = x[:, SLICES["global_orient"]].detach().numpy()
    x[:, SLICES["global_orient"]] = torch.from_numpy(Rotation.from_rotvec(rv).as_rotvec()).to(x)
    return x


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
