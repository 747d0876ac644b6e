"""The learned estimator: a conditional normalising flow (``pipeline.estimation.flow``) trained on
the studio's own data (``pipeline.estimation.training_data``), behind the estimator interface.

``LearnedEstimator.fit(evidence)`` reads only what a robot has: the detector's keypoints (pixels,
a confidence; undetected keypoints are inputs too: "not seen") and the camera's pose from the
robot's kinematics (height, pitch, roll); never a mask of the ground truth. It draws S samples and
the mode (z = 0) in the camera frame and puts them in the world with the known camera pose.

Several views (the start view and the chosen view): the flow reads one view; the views are then
used together by refining the flow's mode with the camera estimator's fit over all views
(``refine_views``), whose Laplace posterior is returned, its samples the flow's where one view is
given. With one view the returned distribution is the flow's own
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

    def __init__(self, model: BodyModel, weights: str | pathlib.Path = DEFAULT_WEIGHTS, refine_views=None):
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
        flow_dist = self._flow_distribution(evs[0], num_samples, seed)
        samples, ml = flow_dist.samples, flow_dist.ml
        if self.refine_views is not None and len(evs) > 1:
            dist = self.refine_views.fit(evs, init=ml if init is None else init, support_hint=support_hint,
                                         num_samples=num_samples, seed=seed)
            dist.diagnostics["estimator"] = "learned+refined"
            return dist
        return flow_dist

    def _flow_distribution(self, ev: Evidence, num_samples: int, seed: int) -> PoseDistributionBase:
        """The flow's distribution of one view (:class:`FlowDistributionBuilder`)."""
        if self._build is None:
            self._build = FlowDistributionBuilder(self.flow)
        samples, ml = self._flow_params(ev, num_samples, seed)  # the float32 codec path's (unchanged numbers)
        return self._build(ev, num_samples, seed, {"estimator": "learned",
                                                   "person_found": bool(ev.detection.person_found)},
                           samples=samples, ml=ml)
