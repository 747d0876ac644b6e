"""A simulated 2D keypoint detector and person segmenter, reading an observation's ground truth.

``SimulatedDetector`` stands in for a real detector (e.g. a ViTPose/OpenPose model) where none is
available: it reports the COCO keypoints that are in the frame and not occluded
(``observation.keypoints.visible``), with Gaussian pixel noise, random drop-outs and occasional
false positives (a random in-frame location with low confidence). Its ``segmenter`` is a
:class:`pipeline.sensing.segmentation.SimulatedSegmenter` (a degraded mask, never the exact ground
truth). ``simulated_silhouette`` / ``simulated_occluders`` are the exact ground-truth masks, for
evaluation and tests only: no estimator input is made from them.

``observation_evidence`` turns an observation into the estimator's :class:`Evidence`: the detector's
keypoints, the camera, and the masks of the detector's segmenter (``detector.segmenter``, where it
has one).
"""
from __future__ import annotations

import dataclasses

import numpy as np

from pipeline.sensing.detections import NUM_KEYPOINTS, Detection2D, Evidence
from pipeline.visibility.ground_truth import INSTANCE_IDS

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
        self._segmenter = None

    @property
    def segmenter(self):
        """The person segmenter that goes with this detector: a ``SimulatedSegmenter`` with its seed."""
        if self._segmenter is None:
            from pipeline.sensing.segmentation import SimulatedSegmenter

            self._segmenter = SimulatedSegmenter(seed=self.seed)
        return self._segmenter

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
    """(H, W) bool, the ground-truth instance pass's human pixels (evaluation and tests only)."""
    if observation.gt is None:
        raise ValueError("simulated_silhouette needs the observation's ground-truth passes")
    return observation.gt.instance == INSTANCE_IDS["human"]


def simulated_occluders(observation) -> np.ndarray:
    """(H, W) bool: ground-truth pixels of the robot, a blanket or furniture (evaluation and tests only)."""
    if observation.gt is None:
        raise ValueError("simulated_occluders needs the observation's ground-truth passes")
    inst = observation.gt.instance
    return np.isin(inst, [INSTANCE_IDS["robot"], INSTANCE_IDS["blanket"], INSTANCE_IDS["furniture"]])


def observation_evidence(observation, detector, silhouette: bool = True, segmenter=None) -> Evidence:
    """What the estimator fits to from one observation: ``detector``'s keypoints, the camera, and
    (``silhouette``) the person mask and occluder mask of ``segmenter`` (default: the detector's own
    ``segmenter`` attribute; none: no masks). The detection is ``Evidence.detection``."""
    det = detector.detect(observation)
    seg = segmenter if segmenter is not None else getattr(detector, "segmenter", None)
    if not silhouette or seg is None:
        return Evidence(det, observation.camera)
    person = seg.segment(observation)
    occluders = seg.occluders(observation)
    if person is None or not person.any():
        person = None
    return Evidence(det, observation.camera, person, occluders)
