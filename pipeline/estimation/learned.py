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

from pipeline.body.model import BodyModel, BodyParams
from pipeline.body.joint_limits import default_joint_limits
from pipeline.estimation.distribution import PoseDistributionBase
from pipeline.estimation.flow import ConditionalFlow, TargetCodec, camera_attitude, features
from pipeline.paths import ASSETS_DIR
from pipeline.rotations import axis_angle_to_matrix, matrix_to_axis_angle_stable
from pipeline.sensing.detections import Evidence

DEFAULT_WEIGHTS = ASSETS_DIR / "estimators" / "learned-simulated.pt"


def evidence_features(ev: Evidence) -> torch.Tensor:
    """(1, 71) flow features of one view: keypoints in normalised camera coordinates, detected,
    confidence, and the camera's height, pitch and roll (its pose, which the robot knows)."""
    det = ev.detection
    K = ev.camera.intrinsics.K
    uv = np.asarray(det.keypoints_uv, dtype=np.float64)
    xy = (uv - K[:2, 2]) / np.array([K[0, 0], K[1, 1]])
    detected = np.asarray(det.confidence) > 0
    h, p, r = camera_attitude(ev.camera.world_from_camera)
    t = torch.as_tensor
    return features(t(xy[None]), t(detected[None]), t(np.asarray(det.confidence, dtype=np.float64)[None]),
                    t(np.array([h])), t(np.array([p])), t(np.array([r])))


def to_world(params_cam: BodyParams, world_from_camera: np.ndarray) -> BodyParams:
    """Camera-frame bodies (global orientation = camera_from_body) placed in the world."""
    T = torch.as_tensor(np.asarray(world_from_camera), dtype=torch.float32)
    R = T[:3, :3] @ axis_angle_to_matrix(params_cam.global_orient.float())
    t = params_cam.transl.float() @ T[:3, :3].T + T[:3, 3]
    return BodyParams(params_cam.pose.float(), matrix_to_axis_angle_stable(R), t, params_cam.phenotype.float())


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

        return flow_distribution(self.flow64, evidence_features(ev), ev.camera.world_from_camera, num_samples, seed,
                                 ev.detection.detector, diagnostics, samples=samples, ml=ml)


class LearnedEstimator:
    """``fit(evidence or [evidence, ...], *, init, support_hint, num_samples, seed)`` -> PoseDistributionBase."""

    name = "learned"

    def __init__(self, model: BodyModel, weights: str | pathlib.Path = DEFAULT_WEIGHTS, refine_views=None,
                 refine_single_view: bool = True):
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
        self._build = None  # FlowDistributionBuilder, made on first use

    @torch.no_grad()
    def _flow_params(self, ev: Evidence, num_samples: int, seed: int) -> tuple[BodyParams, BodyParams]:
        from pipeline.estimation.training import camera_frame_params

        f = evidence_features(ev)
        g = torch.Generator().manual_seed(int(seed))
        ys = self.flow.sample(f, num_samples, g)[:, 0]
        y0 = self.flow.mode(f)
        T = ev.camera.world_from_camera
        samples = to_world(camera_frame_params(self.codec.decode(ys)), T)
        ml = to_world(camera_frame_params(self.codec.decode(y0)), T)
        return samples, ml

    def fit(self, evidence: Evidence | Sequence[Evidence], *, init: BodyParams | None = None,
            support_hint: str | None = None, num_samples: int = 64, seed: int = 0) -> PoseDistributionBase:
        evs = [evidence] if isinstance(evidence, Evidence) else list(evidence)
        samples, ml = self._flow_params(evs[0], num_samples, seed)  # the float32 codec path's
        det = evs[0].detection
        if self.refine_views is not None and len(evs) > 1:
            dist = self.refine_views.fit(evs, init=ml if init is None else init, support_hint=support_hint,
                                         num_samples=num_samples, seed=seed)
            dist.diagnostics["estimator"] = "learned+refined"
            return dist
        if not det.person_found and init is not None and self.refine_views is not None:
            # nobody seen, but the caller knows where the person is (e.g. the LiDAR's legs): the
            # priors around that place, as the camera estimator gives them
            dist = self.refine_views.fit(evs[0], init=init, support_hint=support_hint,
                                         num_samples=num_samples, seed=seed)
            dist.diagnostics.update(estimator="learned+placed", person_found=False)
            return dist
        if self.refine_views is not None and self.refine_single_view and det.person_found:
            return self._refine_single_view(evs[0], ml, init, support_hint, num_samples, seed)
        return self._flow_distribution(evs[0], num_samples, seed, samples, ml)

    def _refine_single_view(self, ev: Evidence, ml: BodyParams, init, support_hint, num_samples: int,
                            seed: int) -> PoseDistributionBase:
        """The flow's mode refined by the camera estimator's fit against this view's keypoints and
        mask (and the support: the floor under a standing person's feet), one start instead of the
        fit's fixed yaw guesses; returns the fit's Laplace posterior at the refined mode.

        Why not the flow's own samples: the committed flow's samples are far too narrow (about 1 cm
        of root spread where its root error is tens of cm; its training's keypoint losses on the
        samples collapse their spread, docs/estimator.md); the Laplace posterior at the refined
        mode is the better calibrated of the two (measured: benchmarks/calibration.py)."""
        start = ml if init is None else init
        dist = self.refine_views.fit(ev, init=start, support_hint=support_hint, num_samples=num_samples, seed=seed)
        flow_t = ml.transl.float()[0]
        dist.diagnostics.update(estimator="learned+refined", person_found=True,
                                flow_mode_transl=[float(v) for v in flow_t],
                                transl_shift_m=[float(v) for v in (dist.ml.transl.float()[0] - flow_t)])
        return dist

    def _flow_distribution(self, ev: Evidence, num_samples: int, seed: int, samples: BodyParams,
                           ml: BodyParams) -> PoseDistributionBase:
        """The flow's distribution of one view (:class:`FlowDistributionBuilder`) around the flow's
        ``samples`` and mode ``ml`` (from ``_flow_params``)."""
        if self._build is None:
            self._build = FlowDistributionBuilder(self.flow)
        return self._build(ev, num_samples, seed, {"estimator": "learned",
                                                   "person_found": bool(ev.detection.person_found)},
                           samples=samples, ml=ml)
