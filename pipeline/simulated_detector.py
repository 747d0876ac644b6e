"""A simulated 2D keypoint detector and person segmenter, reading an observation's ground truth.

``SimulatedDetector`` stands in for a real detector (e.g. a ViTPose/OpenPose model) where none is
available: it reports the COCO keypoints that are in the frame and not occluded
(``observation.keypoints.visible``), with Gaussian pixel noise, random drop-outs and occasional
false positives (a random in-frame location with low confidence). ``simulated_silhouette`` stands in
for a person segmenter: the ground-truth instance pass's human pixels.

``observe_ground_truth`` builds an :class:`Observation` of a resolved scene without Blender (RGB is
black; the ground-truth passes and flags are exact ray casts), for tests and scripts.
"""
from __future__ import annotations

import dataclasses

import numpy as np

from pipeline.detections import NUM_KEYPOINTS, Detection2D, Evidence
from pipeline.ground_truth import INSTANCE_IDS

# confidences of true detections ~ N(0.85, 0.08) clipped to [0.5, 1]; false positives ~ U(0.05, 0.3)
TRUE_CONFIDENCE = (0.85, 0.08, 0.5, 1.0)
FALSE_POSITIVE_CONFIDENCE = (0.05, 0.3)


@dataclasses.dataclass
class SimulatedDetector:
    """Noisy COCO keypoints from ground truth.

    pixel_noise_px:      std of the Gaussian noise added to u and v of a true detection [px]
    dropout:             probability that a visible keypoint is not reported
    false_positive_rate: probability, per keypoint slot, that the report is a random in-frame point
                         with low confidence instead (whether or not the keypoint is visible)
    seed:                the n-th call of ``detect`` uses ``np.random.default_rng([seed, n])``, so a
                         fresh detector with the same seed repeats the same sequence; pass ``rng``
                         to ``detect`` to control it explicitly
    """

    pixel_noise_px: float = 3.0
    dropout: float = 0.05
    false_positive_rate: float = 0.02
    seed: int = 0
    name: str = "simulated"

    def __post_init__(self):
        self._calls = 0

    def detect(self, observation, rng: np.random.Generator | None = None) -> Detection2D:
        if rng is None:
            rng = np.random.default_rng([self.seed, self._calls])
            self._calls += 1
        cam = observation.camera
        w, h = cam.intrinsics.width, cam.intrinsics.height
        flags = observation.keypoints
        if flags is None:
            raise ValueError("SimulatedDetector needs the observation's ground-truth keypoint flags")
        visible = np.asarray(flags.visible, dtype=bool)
        # draw everything up front so the stream does not depend on which keypoints are visible
        noise = rng.standard_normal((NUM_KEYPOINTS, 2)) * self.pixel_noise_px
        dropped = rng.random(NUM_KEYPOINTS) < self.dropout
        conf_true = np.clip(rng.normal(TRUE_CONFIDENCE[0], TRUE_CONFIDENCE[1], NUM_KEYPOINTS), *TRUE_CONFIDENCE[2:])
        false_pos = rng.random(NUM_KEYPOINTS) < self.false_positive_rate
        fp_uv = rng.random((NUM_KEYPOINTS, 2)) * np.array([w, h]) - 0.5
        fp_conf = rng.uniform(*FALSE_POSITIVE_CONFIDENCE, NUM_KEYPOINTS)

        true_det = visible & ~dropped
        if not true_det.any():
            return Detection2D.empty(self.name, (w, h), "no person found")
        uv = np.zeros((NUM_KEYPOINTS, 2))
        conf = np.zeros(NUM_KEYPOINTS)
        lim_hi = np.array([w - 0.5 - 1e-6, h - 0.5 - 1e-6])
        uv[true_det] = np.clip(flags.uv[true_det] + noise[true_det], -0.5, lim_hi)
        conf[true_det] = conf_true[true_det]
        uv[false_pos] = fp_uv[false_pos]
        conf[false_pos] = fp_conf[false_pos]
        n_fp = int(false_pos.sum())
        msg = f"ok: {int((true_det & ~false_pos).sum())} keypoints" + (f", {n_fp} false positive(s)" if n_fp else "")
        return Detection2D(self.name, uv, conf, True, msg, (w, h))


def simulated_silhouette(observation) -> np.ndarray:
    """A simulated person segmenter: (H, W) bool, the ground-truth instance pass's human pixels."""
    if observation.gt is None:
        raise ValueError("simulated_silhouette needs the observation's ground-truth passes")
    return observation.gt.instance == INSTANCE_IDS["human"]


def simulated_occluders(observation) -> np.ndarray:
    """(H, W) bool: pixels where the robot, a blanket or furniture is seen (ground truth)."""
    if observation.gt is None:
        raise ValueError("simulated_occluders needs the observation's ground-truth passes")
    inst = observation.gt.instance
    return np.isin(inst, [INSTANCE_IDS["robot"], INSTANCE_IDS["blanket"], INSTANCE_IDS["furniture"]])


def simulated_evidence(observation, detector: SimulatedDetector | None = None, silhouette: bool = True) -> Evidence:
    """Detection (default ``SimulatedDetector()``) + simulated silhouette and occluders + the camera."""
    det = (detector or SimulatedDetector()).detect(observation)
    return Evidence(
        det,
        observation.camera,
        simulated_silhouette(observation) if silhouette else None,
        simulated_occluders(observation) if silhouette else None,
    )


def observe_ground_truth(resolved, camera, body_model, caster=None):
    """An :class:`~pipeline.observation.Observation` of ``resolved`` (a ``ResolvedScene``) from
    ``camera``, without Blender: black RGB, exact ground-truth passes, vertex visibility and flags."""
    import time

    import torch

    from pipeline import ground_truth as gtm
    from pipeline.observation import Observation
    from pipeline.raycast import RayCaster

    t0 = time.perf_counter()
    meshes = resolved.meshes
    caster = caster or RayCaster([(m.vertices, m.faces) for m in meshes])
    ids = [m.instance_id for m in meshes]
    human = resolved.human_index
    verts = resolved.human_vertices
    images = gtm.render_passes(camera, caster, ids, human, body_model.face_parts)
    vis = gtm.vertex_visibility(camera, caster, verts)
    with torch.no_grad():
        joints = resolved.body.joints[0].double().numpy()
        kps = resolved.body.keypoints[0].double().numpy()
    jf = gtm.point_flags(camera, caster, joints, human, verts)
    kf = gtm.point_flags(camera, caster, kps, human, verts)
    w, h = camera.intrinsics.width, camera.intrinsics.height
    return Observation(
        rgb=np.zeros((h, w, 3), np.uint8), camera=camera, gt=images, vertex_visibility=vis,
        joints=jf, keypoints=kf, timings={"gt": time.perf_counter() - t0},
    )
