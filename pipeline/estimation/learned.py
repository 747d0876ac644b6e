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
from the flow's mode of the first view. Without refinement (or when no person was found) the
returned :class:`PoseDistribution` holds the flow's samples and mode, with a Gaussian density of the
samples' moments (a moment match, not the flow's density).
"""
from __future__ import annotations

import pathlib
from typing import Sequence

import numpy as np
import torch

from pipeline.body.model import BodyModel, BodyParams
from pipeline.body.joint_limits import default_joint_limits
from pipeline.estimation.distribution import PARAM_DIM, PoseDistribution, params_to_vector
from pipeline.estimation.flow import ConditionalFlow, TargetCodec, camera_attitude, features
from pipeline.paths import ASSETS_DIR
from pipeline.rotations import axis_angle_to_matrix, matrix_to_axis_angle_stable
from pipeline.sensing.detections import Evidence

DEFAULT_WEIGHTS = ASSETS_DIR / "estimators" / "learned-simulated.pt"
COVARIANCE_FLOOR = 1e-4   # added to the sample covariance's diagonal (rad², m²) before inverting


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


class LearnedEstimator:
    """``fit(evidence or [evidence, ...], *, init, support_hint, num_samples, seed)`` -> PoseDistribution."""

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
            support_hint: str | None = None, num_samples: int = 64, seed: int = 0) -> PoseDistribution:
        evs = [evidence] if isinstance(evidence, Evidence) else list(evidence)
        samples, ml = self._flow_params(evs[0], num_samples, seed)
        det = evs[0].detection
        if self.refine_views is not None and len(evs) > 1:
            dist = self.refine_views.fit(evs, init=ml if init is None else init, support_hint=support_hint,
                                         num_samples=num_samples, seed=seed)
            dist.diagnostics["estimator"] = "learned+refined"
            return dist
        diag = {"estimator": "learned", "person_found": bool(det.person_found)}
        if not det.person_found and init is not None and self.refine_views is not None:
            # nobody seen, but the caller knows where the person is (e.g. the LiDAR's legs): the
            # priors around that place, as the camera estimator gives them
            dist = self.refine_views.fit(evs[0], init=init, support_hint=support_hint,
                                         num_samples=num_samples, seed=seed)
            dist.diagnostics.update(estimator="learned+placed", person_found=False)
            return dist
        if self.refine_views is not None and self.refine_single_view and det.person_found:
            return self._refine_single_view(evs[0], ml, init, support_hint, num_samples, seed)
        return self._moment_matched(samples, ml, det.detector, diag)

    def _refine_single_view(self, ev: Evidence, ml: BodyParams, init, support_hint, num_samples: int,
                            seed: int) -> PoseDistribution:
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

    @staticmethod
    def _moment_matched(samples: BodyParams, ml: BodyParams, detector: str, diag: dict) -> PoseDistribution:
        """A Gaussian density with the samples' moments around ``ml`` (floored, see COVARIANCE_FLOOR)."""
        x = params_to_vector(samples).double()
        mean = params_to_vector(ml).double()[0]
        d = x - mean
        cov = d.T @ d / max(1, len(x) - 1) + COVARIANCE_FLOOR * torch.eye(PARAM_DIM, dtype=torch.float64)
        return PoseDistribution(samples=samples, ml=ml, mean=mean, precision=torch.linalg.inv(cov),
                                detector=detector, diagnostics=diag)
