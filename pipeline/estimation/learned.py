"""The learned estimator: a conditional normalising flow (``pipeline.estimation.flow``) trained on
the studio's own data (``pipeline.estimation.training_data``), behind the estimator interface.

``LearnedEstimator.fit(evidence)`` reads only what a robot has: the detector's keypoints (pixels,
a confidence; undetected keypoints are inputs too: "not seen") and the camera's pose from the
robot's kinematics (height, pitch, roll); never a mask of the ground truth. It draws S samples and
the mode (z = 0) in the camera frame and puts them in the world with the known camera pose.

Refinement (``refine_views``, a ``CameraEstimator``; on by default in the registry): the flow's mode
starts the camera estimator's fit against the view's keypoints, the segmenter's mask and the support
(one start instead of the fit's two fixed yaw guesses), and the fit's Laplace posterior at the
refined mode is returned. Several views (the start view and the chosen view) are refined together
from the flow's mode of the first view. Without refinement (``refine_single_view=False``, or when no
person was found and no place is given) the returned distribution is the flow's own
(:class:`~pipeline.estimation.flow_distribution.FlowPoseDistribution`, built by
:class:`FlowDistributionBuilder`): its density is the flow's, carried to world BodyParams by the
change of variables, and its latent space the flow's base space, where fusion optimises.
"""
from __future__ import annotations

import pathlib
from typing import Sequence

import numpy as np
import torch

from pipeline.body.device import module_on
from pipeline.body.model import BodyModel, BodyParams
from pipeline.body.joint_limits import default_joint_limits
from pipeline.estimation.distribution import PoseDistributionBase
from pipeline.estimation.flow import ConditionalFlow, TargetCodec, camera_attitude, features
from pipeline.paths import ASSETS_DIR
from pipeline.rotations import axis_angle_to_matrix, matrix_to_axis_angle_stable
from pipeline.sensing.detections import Evidence

DEFAULT_WEIGHTS = ASSETS_DIR / "estimators" / "learned-simulated.pt"  # the first model (keypoints only)
MASK_WEIGHTS = ASSETS_DIR / "estimators" / "learned-simulated-mask.pt"  # the second: with the coarse person mask
# trained on the BlazePose-like detector model (pipeline.estimation.detector_models), with the mask
BLAZEPOSE_WEIGHTS = ASSETS_DIR / "estimators" / "learned-blazepose-mask.pt"
SPREADS = ("laplace", "flow")
FLOW_PRIOR_VIEWS = ("each", "first", "none")
DEFAULT_SPREAD = "laplace"


def carry_samples(samples: BodyParams, frm: BodyParams, to: BodyParams) -> BodyParams:
    """Samples (S) of a distribution whose mode is ``frm`` (1) moved so that the mode lands on ``to``
    (1), each by the same change: each orientation keeps its rotation relative to the mode in the
    world frame (``R_s R_frm^T = R_s' R_to^T``: a spread about the camera's or the world's axes
    stays one), the translation, pose and phenotype by their differences (pose clamped to the joint
    limits, phenotype to [0, 1]). The samples' spread about their mode is kept."""
    from pipeline.body.joint_limits import default_joint_limits

    R = axis_angle_to_matrix(samples.global_orient.double())
    corr = axis_angle_to_matrix(frm.global_orient.double()).transpose(1, 2) @ axis_angle_to_matrix(to.global_orient.double())
    orient = matrix_to_axis_angle_stable((R @ corr).float())
    transl = samples.transl.double() + (to.transl.double() - frm.transl.double())
    pose = default_joint_limits().clamp(samples.pose.double() + (to.pose.double() - frm.pose.double()))
    phen = (samples.phenotype.double() + (to.phenotype.double() - frm.phenotype.double())).clamp(0.0, 1.0)
    return BodyParams(pose.float(), orient.float(), transl.float(), phen.float())


def evidence_features(ev: Evidence, mask_grid: tuple[int, int] | None = None) -> torch.Tensor:
    """(1, 71) flow features of one view: keypoints in normalised camera coordinates, detected,
    confidence, and the camera's height, pitch and roll (its pose, which the robot knows); with
    ``mask_grid`` (1, 71 + cols * rows): the segmenter's mask (``ev.silhouette``; none: all 0) read
    at the grid's cell centres (``pipeline.estimation.flow.mask_cells``)."""
    from pipeline.estimation.flow import mask_cells

    det = ev.detection
    K = ev.camera.intrinsics.K
    uv = np.asarray(det.keypoints_uv, dtype=np.float64)
    xy = (uv - K[:2, 2]) / np.array([K[0, 0], K[1, 1]])
    detected = np.asarray(det.confidence) > 0
    h, p, r = camera_attitude(ev.camera.world_from_camera)
    def t(a):  # the features are CPU data (the flow moves them where it computes)
        return torch.as_tensor(a, device="cpu")

    mask = None if mask_grid is None else t(mask_cells(ev.silhouette, mask_grid)[None])
    return features(t(xy[None]), t(detected[None]), t(np.asarray(det.confidence, dtype=np.float64)[None]),
                    t(np.array([h])), t(np.array([p])), t(np.array([r])), mask)


def to_world(params_cam: BodyParams, world_from_camera: np.ndarray) -> BodyParams:
    """Camera-frame bodies (global orientation = camera_from_body) placed in the world."""
    T = torch.as_tensor(np.asarray(world_from_camera), dtype=torch.float32, device=params_cam.transl.device)
    R = T[:3, :3] @ axis_angle_to_matrix(params_cam.global_orient.float())
    t = params_cam.transl.float() @ T[:3, :3].T + T[:3, 3]
    return BodyParams(params_cam.pose.float(), matrix_to_axis_angle_stable(R), t, params_cam.phenotype.float())


def _root_spread(samples: BodyParams) -> float:
    """RMS distance of the samples' roots from their mean [m]."""
    t = samples.transl.double()
    return float(((t - t.mean(0)) ** 2).sum(-1).mean().sqrt())


class FlowImagePrior:
    """The flow's density given each view's detections as a prior of the refinement (ProHMR's
    fitting prior): ``prior(x)`` -> (B,) ``weight`` x the mean over the views of -log p(y_v(x) | f_v),
    x (B, 69) float64 world parameter vectors (``pipeline.estimation.distribution.SLICES``), y_v(x)
    the body in view v's camera frame as the flow's targets (``TargetCodec.encode``: pose logits
    within the joint limits, the 6D camera_from_body rotation, phenotype logits, the root's image
    position and log depth), f_v the view's features (``evidence_features``). Differentiable in x
    (a float64 copy of the flow, its weights frozen). Views where nobody was found are left out."""

    def __init__(self, flow64: ConditionalFlow, evidence: Sequence[Evidence], weight: float = 1.0):
        self.flow64 = flow64
        self.codec = TargetCodec()
        self.weight = float(weight)
        grid = flow64.config.mask_grid
        views = [ev for ev in evidence if ev.detection.person_found] or list(evidence[:1])
        self.feats = [evidence_features(ev, grid).to(torch.float64) for ev in views]
        self.T = [torch.as_tensor(np.asarray(ev.camera.world_from_camera), dtype=torch.float64, device="cpu")
                  for ev in views]

    def __call__(self, x: torch.Tensor) -> torch.Tensor:
        from pipeline.estimation.distribution import vector_to_params
        from pipeline.estimation.flow import Targets

        p = vector_to_params(x)
        R_w = axis_angle_to_matrix(p.global_orient)
        flow64 = module_on(self.flow64, x.device)  # the fit's device (pipeline/body/device.py)
        nll = 0.0
        for f, T in zip(self.feats, self.T):
            f, T = f.to(x.device), T.to(x.device)
            R = T[:3, :3]
            t_cam = (p.transl - T[:3, 3]) @ R  # R^T (t - c) per row
            t_cam = torch.cat([t_cam[:, :2], t_cam[:, 2:3].clamp_min(0.05)], 1)
            y = self.codec.encode(Targets(p.pose, R.T @ R_w, p.phenotype, t_cam), dtype=torch.float64)
            nll = nll - flow64.log_prob(y, f.expand(x.shape[0], -1))
        return self.weight * nll / len(self.feats)


class FlowDistributionBuilder:
    """Builds the returned distribution of one view from the flow: a float64 copy of the flow made
    once, S samples and the mode decoded through ``flow_distribution`` (the flow's density and
    latent space; ``pipeline.estimation.flow_distribution``)."""

    def __init__(self, flow: ConditionalFlow):
        from pipeline.estimation.flow_distribution import float64_flow

        self.flow64 = float64_flow(flow)

    def __call__(self, ev: Evidence, num_samples: int, seed: int, diagnostics: dict | None = None,
                 samples: BodyParams | None = None, ml: BodyParams | None = None):
        from pipeline.estimation.flow_distribution import flow_distribution

        return flow_distribution(self.flow64, evidence_features(ev, self.flow64.config.mask_grid), ev.camera.world_from_camera, num_samples, seed,
                                 ev.detection.detector, diagnostics, samples=samples, ml=ml)


class LearnedEstimator:
    """``fit(evidence or [evidence, ...], *, init, support_hint, num_samples, seed)`` -> PoseDistributionBase."""

    name = "learned"

    def __init__(self, model: BodyModel, weights: str | pathlib.Path = DEFAULT_WEIGHTS, refine_views=None,
                 refine_single_view: bool = True, spread: str = "laplace", starts: int = 1,
                 flow_prior_weight: float = 0.0, flow_prior_views: str = "each"):
        from pipeline.estimation.training import load_weights

        path = pathlib.Path(weights)
        if not path.is_file():
            raise FileNotFoundError(f"estimator 'learned': no trained weights at {path}; train them with "
                                    f"`hmr-studio train-estimator --out DIR` and pass the file")
        self.model = model
        self.flow: ConditionalFlow = load_weights(path)
        self.codec = TargetCodec()
        self.limits = default_joint_limits()
        self.refine_views = refine_views  # a CameraEstimator (or None: the flow's samples only)
        self.refine_single_view = bool(refine_single_view)  # refine one view's mode too (where a person was found)
        if spread not in SPREADS:
            raise ValueError(f"LearnedEstimator: spread must be one of {SPREADS}, got {spread!r}")
        # after a refinement: "laplace" returns the fit's Laplace posterior at the refined mode;
        # "flow" the flow's own samples carried to the refined mode (carry_samples), as a Gaussian
        # of their moments about it (fusion then works in parameter space, as for ``fit``)
        self.spread = spread
        if int(starts) < 1:
            raise ValueError(f"LearnedEstimator: starts must be >= 1, got {starts!r}")
        # refinement starts: the flow's mode and the (starts - 1) of its samples it finds likeliest
        self.starts = int(starts)
        # > 0: the refinement's cost adds this x the flow's -log density given the views
        # (FlowImagePrior, ProHMR's fitting prior); 0: the refinement sees only its own priors
        if not float(flow_prior_weight) >= 0.0:
            raise ValueError(f"LearnedEstimator: flow_prior_weight must be >= 0, got {flow_prior_weight!r}")
        self.flow_prior_weight = float(flow_prior_weight)
        # with several views: "each" (the mean of every view's density), "first" (the first view's
        # with a person found), "none" (only single-view refinements get the image prior)
        if flow_prior_views not in FLOW_PRIOR_VIEWS:
            raise ValueError(f"LearnedEstimator: flow_prior_views must be one of {FLOW_PRIOR_VIEWS}, got {flow_prior_views!r}")
        self.flow_prior_views = flow_prior_views
        self._flow64 = None  # float64 copy for the image prior, made on first use
        self._build = None  # FlowDistributionBuilder, made on first use

    def _image_prior(self, evs: Sequence[Evidence]) -> dict:
        """``{"image_prior": FlowImagePrior}`` for the refinement's fit, or {} (weight 0)."""
        if self.flow_prior_weight <= 0.0:
            return {}
        if len(evs) > 1 and self.flow_prior_views != "each":
            if self.flow_prior_views == "none":
                return {}
            evs = [next((ev for ev in evs if ev.detection.person_found), evs[0])]
        if self._flow64 is None:
            from pipeline.estimation.flow_distribution import float64_flow

            self._flow64 = float64_flow(self.flow)
        return {"image_prior": FlowImagePrior(self._flow64, evs, self.flow_prior_weight)}

    @torch.no_grad()
    def _flow_draws(self, ev: Evidence, num_samples: int, seed: int) -> tuple[BodyParams, BodyParams, torch.Tensor]:
        """The flow's ``num_samples`` draws (world BodyParams), its mode (1) and the draws'
        log-densities (S,) for ``ev``."""
        from pipeline.estimation.training import camera_frame_params

        f = evidence_features(ev, self.flow.config.mask_grid)
        g = torch.Generator().manual_seed(int(seed))
        ys = self.flow.sample(f, num_samples, g)[:, 0]
        y0 = self.flow.mode(f)
        T = ev.camera.world_from_camera
        samples = to_world(camera_frame_params(self.codec.decode(ys, clamp_root=True)), T)
        ml = to_world(camera_frame_params(self.codec.decode(y0, clamp_root=True)), T)
        return samples, ml, self.flow.log_prob(ys, f.expand(len(ys), -1))

    def flow_mode_depth(self, ev: Evidence) -> float:
        """The root depth [m] of the flow's mode for ``ev`` in its camera (OpenCV z): what
        ``pipeline.estimation.gated.DepthGatedEstimator`` reads."""
        from pipeline.estimation.training import camera_frame_params

        with torch.no_grad():
            y0 = self.flow.mode(evidence_features(ev, self.flow.config.mask_grid))
        return float(camera_frame_params(self.codec.decode(y0, clamp_root=True)).transl[0, 2])

    def _flow_params(self, ev: Evidence, num_samples: int, seed: int) -> tuple[BodyParams, BodyParams]:
        return self._flow_draws(ev, num_samples, seed)[:2]

    def _start(self, samples: BodyParams, ml: BodyParams, log_prob: torch.Tensor) -> BodyParams:
        """The refinement's start(s): the flow's mode, then the ``starts - 1`` of ``samples`` with
        the highest ``log_prob`` (S,)."""
        if self.starts == 1:
            return ml
        order = torch.argsort(log_prob, descending=True)[: self.starts - 1]
        return BodyParams(*(torch.cat([a.float(), b[order].float()]) for a, b in zip(ml.tensors(), samples.tensors())))

    def fit(self, evidence: Evidence | Sequence[Evidence], *, init: BodyParams | None = None,
            support_hint: str | None = None, num_samples: int = 64, seed: int = 0) -> PoseDistributionBase:
        evs = [evidence] if isinstance(evidence, Evidence) else list(evidence)
        samples, ml, log_prob = self._flow_draws(evs[0], num_samples, seed)  # the float32 codec path's
        det = evs[0].detection
        if self.refine_views is not None and len(evs) > 1:
            start = self._start(samples, ml, log_prob) if init is None else init
            dist = self.refine_views.fit(evs, init=start, support_hint=support_hint,
                                         num_samples=num_samples, seed=seed, **self._image_prior(evs))
            dist.diagnostics["estimator"] = "learned+refined"
            if self.spread == "flow":
                # the narrowest view's flow (in root position: what the views pin down least)
                best = (samples, ml)
                for k, ev in enumerate(evs[1:], start=1):
                    if not ev.detection.person_found:
                        continue
                    s_k, m_k = self._flow_params(ev, num_samples, seed + k)
                    if _root_spread(s_k) < _root_spread(best[0]):
                        best = (s_k, m_k)
                return self._with_flow_spread(dist, *best)
            return dist
        if not det.person_found and init is not None and self.refine_views is not None:
            # nobody seen, but the caller knows where the person is (e.g. the LiDAR's legs): the
            # priors around that place, as the camera estimator gives them
            dist = self.refine_views.fit(evs[0], init=init, support_hint=support_hint,
                                         num_samples=num_samples, seed=seed)
            dist.diagnostics.update(estimator="learned+placed", person_found=False)
            return dist
        if self.refine_views is not None and self.refine_single_view and det.person_found:
            return self._refine_single_view(evs[0], ml, init, support_hint, num_samples, seed, samples, log_prob)
        return self._flow_distribution(evs[0], num_samples, seed, samples, ml)

    def _refine_single_view(self, ev: Evidence, ml: BodyParams, init, support_hint, num_samples: int,
                            seed: int, samples: BodyParams, log_prob: torch.Tensor) -> PoseDistributionBase:
        """The flow's mode refined by the camera estimator's fit against this view's keypoints and
        mask (and the support: the floor under a standing person's feet), one start instead of the
        fit's fixed yaw guesses; returns the fit's Laplace posterior at the refined mode.

        Why not the flow's own samples: the committed flow's samples are far too narrow (about 1 cm
        of root spread where its root error is tens of cm; its training's keypoint losses on the
        samples collapse their spread, docs/estimator.md); the Laplace posterior at the refined
        mode is the better calibrated of the two (measured: benchmarks/calibration.py)."""
        start = self._start(samples, ml, log_prob) if init is None else init
        dist = self.refine_views.fit(ev, init=start, support_hint=support_hint, num_samples=num_samples, seed=seed,
                                     **self._image_prior([ev]))
        flow_t = ml.transl.float()[0]
        dist.diagnostics.update(estimator="learned+refined", person_found=True,
                                flow_mode_transl=[float(v) for v in flow_t],
                                transl_shift_m=[float(v) for v in (dist.ml.transl.float()[0] - flow_t)])
        if self.spread == "flow":
            return self._with_flow_spread(dist, samples, ml)
        return dist

    def _with_flow_spread(self, dist: PoseDistributionBase, samples: BodyParams, ml: BodyParams) -> PoseDistributionBase:
        """The refinement's mode with the flow's spread: ``samples`` (about the flow's mode ``ml``)
        carried to ``dist.ml``, as the Gaussian of their moments about it."""
        from pipeline.estimation.distribution import moment_matched

        carried = carry_samples(samples, ml, dist.ml)
        diag = dict(dist.diagnostics, spread="flow", laplace_root_spread_m=_root_spread(dist.samples))
        out = moment_matched(dist.with_samples(carried, dist.ml.to(torch.float32), diag))
        out.diagnostics["estimator"] = str(dist.diagnostics.get("estimator", "learned")) + "+flow-spread"
        return out

    def _flow_distribution(self, ev: Evidence, num_samples: int, seed: int, samples: BodyParams,
                           ml: BodyParams) -> PoseDistributionBase:
        """The flow's distribution of one view (:class:`FlowDistributionBuilder`) around the flow's
        ``samples`` and mode ``ml`` (from ``_flow_params``)."""
        if self._build is None:
            self._build = FlowDistributionBuilder(self.flow)
        return self._build(ev, num_samples, seed, {"estimator": "learned",
                                                   "person_found": bool(ev.detection.person_found)},
                           samples=samples, ml=ml)
