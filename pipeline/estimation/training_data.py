"""Training data for a learned estimator, without Cycles: bodies, robot head-camera views,
occluders, exact keypoint visibility by ray casting, and a detector model (numpy, torch, Embree).

A batch is drawn from one seed (docs/estimator.md, "Training data")::

    gen = TrainingDataGenerator(TrainingDataConfig())          # body model, robot, phenotype pool
    batch = gen.generate(seed)                                 # TrainingBatch, bodies x views samples

Per body: a support (floor / chair / bed), a pose (:class:`PoseSource`: library poses +
``sample_pose`` noise and/or uniform draws within the joint limits), an adult phenotype
(``sample_phenotype``, through a seeded pool: :class:`PhenotypeSource`), one batched Anny forward,
the placement of ``pipeline.scene.placement`` (chair and bed boxes), on a bed optionally a blanket
(a draped height field). Per view: the HSR head camera on the circle about the body root
(0.4-1.5 m, or the 0.7 m ring), its lift drawn within the joint limits and its tilt solved by the
robot's own kinematics to look at a random joint (clamped to the tilt limits), views the robot
could not take (its base or column inside the person or the furniture) rejected; optionally the
robot's raised arm (its links' primitives posed by FK) and a random box in front of the camera.

Visibility follows ``pipeline.visibility.ground_truth.point_flags`` exactly: a COCO keypoint is
visible when it is in frame and the first surface on the ray from the optical centre to it is
the person no further in front of it than its depth under the skin (distance to the nearest body
vertex) plus 3 cm. The person, furniture and blanket are one Embree scene per body whose BVH is
*refit* (same triangles, moved vertices) rather than rebuilt; the per-view boxes (arm, random
box) are intersected analytically. The detector model turns ground truth into what a detector
reports (:class:`DetectorModel`; :class:`SimulatedDetectorModel` calls
``SimulatedDetector.detect`` view by view).

Frames and units: docs/conventions.md (OpenCV camera, metres, radians). Normalised camera
coordinates are ``((u - cx) / fx, (v - cy) / fy)`` = ``(x / z, y / z)`` in the camera frame.
"""
from __future__ import annotations

import dataclasses
import functools
import hashlib
import io
import json
import math
import time
from typing import Mapping, Protocol, Sequence

import numpy as np
import torch

from pipeline.body import skeleton
from pipeline.body.model import PHENOTYPE_NAMES, BodyModel, BodyParams
from pipeline.camera import HSR_HFOV_RAD, HSR_IMAGE_SIZE, Intrinsics
from pipeline.scene.resolve import SUPPORT_GROUP  # support -> pose group: floor/standing, chair/sitting, bed/lying
from pipeline.visibility.ground_truth import JOINT_OCCLUSION_MARGIN_M
from pipeline.visibility.raycast import RayCaster
from pipeline.visibility.refit import RefitScene, embree, refit_available

__all__ = [
    "LOOK_AT_JOINTS", "SUPPORTS", "SUPPORT_GROUP", "PoseSource", "PhenotypeSource", "TrainingDataConfig",
    "TrainingBatch", "DetectorModel", "SimulatedDetectorModel", "OrientedBox", "ViewFlags",
    "TrainingDataGenerator", "visibility_flags", "blanket_heightfield", "phenotype_pool", "ray_box_hits",
    "refit_available",
]

# The occlusion suite's look-at joints (pipeline/evaluation/cases.py OCCLUSION_LOOK_AT; estimation
# may not import evaluation, so the same values are repeated here).
LOOK_AT_JOINTS: tuple[str, ...] = ("Spine", "Pelvis", "Thorax", "Neck", "L Knee", "R Knee", "L Elbow", "R Elbow")
SUPPORTS: tuple[str, ...] = ("floor", "chair", "bed")
# joints the uniform perturbation of PoseSource may redraw by default: arms, neck and head (the legs
# and the spine carry the support contact)
UPPER_BODY_JOINTS: tuple[str, ...] = tuple(
    n for n in skeleton.POSE_JOINT_NAMES if n.split(".")[0] in ("neck", "head", "clavicle", "shoulder", "elbow", "wrist")
)

# one independent generator per kind of choice: numpy.random.default_rng([seed, stream])
_STREAM_SUPPORT, _STREAM_POSE, _STREAM_PHENOTYPE, _STREAM_VIEW = 1, 2, 3, 4
_STREAM_ARM, _STREAM_BOX, _STREAM_BLANKET, _STREAM_DETECTOR = 5, 6, 7, 8
_STREAM_MASK = 9
_POOL_FORMAT = 1


# ================================================================================== configuration


@dataclasses.dataclass(frozen=True)
class PoseSource:
    """Where the poses come from: a subset of the pose library, perturbed.

    keys:                library keys ("standing/neutral", ...; ``load_pose_library()``); None = all
    exclude:             keys removed from ``keys`` (e.g. the lead's held-out test poses):
                         ``PoseSource(exclude=("standing/waving", "sitting/typing"))``
    noise_frac:          ``sample_pose``'s noise (None: its ``DEFAULT_NOISE_FRAC``; 0: the library
                         poses exactly; a float or a mapping joint kind/name -> fraction of the range)
    uniform_probability: each joint of ``uniform_joints`` is, with this probability, redrawn
                         uniformly within its limits (all three axes) after the library draw
    uniform_joints:      the joints that perturbation may redraw (default: arms, neck, head)

    A support whose group has no key left is never drawn (``TrainingDataConfig.supports``).
    """

    keys: tuple[str, ...] | None = None
    exclude: tuple[str, ...] = ()
    noise_frac: float | Mapping[str, float] | None = None
    uniform_probability: float = 0.0
    uniform_joints: tuple[str, ...] = UPPER_BODY_JOINTS

    def library(self) -> dict:
        """{key: PoseEntry} of the poses this source draws from."""
        lib = _pose_library()
        keys = tuple(lib) if self.keys is None else tuple(self.keys)
        unknown = [k for k in (*keys, *self.exclude) if k not in lib]
        if unknown:
            raise ValueError(f"PoseSource: unknown library pose(s) {unknown}; known: {', '.join(lib)}")
        return {k: lib[k] for k in keys if k not in set(self.exclude)}

    def groups(self) -> set[str]:
        return {e.group for e in self.library().values()}

    def draw(self, rng: np.random.Generator, group: str, n: int) -> tuple[np.ndarray, list[str]]:
        """``n`` poses of ``group``: (n, 19, 3) float32 [rad] within the joint limits, and the
        library key each started from."""
        from pipeline.body import samplers
        from pipeline.body.joint_limits import default_joint_limits

        if n == 0:
            return np.zeros((0, skeleton.NUM_POSE_JOINTS, 3), np.float32), []
        lib = {k: e for k, e in self.library().items() if e.group == group}
        if not lib:
            raise ValueError(f"PoseSource: no library pose of group {group!r} is left")
        noise = None if self.noise_frac is None else (
            dict(self.noise_frac) if isinstance(self.noise_frac, Mapping) else float(self.noise_frac))
        poses, keys = samplers.sample_pose(rng, group, n, noise_frac=noise, library=lib, return_base=True)
        poses = poses.numpy().astype(np.float64)
        if self.uniform_probability > 0:
            limits = default_joint_limits()
            lo, hi = limits.lower.numpy(), limits.upper.numpy()
            allowed = np.array([j in set(self.uniform_joints) for j in skeleton.POSE_JOINT_NAMES])
            redraw = (rng.random((n, skeleton.NUM_POSE_JOINTS)) < self.uniform_probability) & allowed
            uniform = lo + rng.random((n, skeleton.NUM_POSE_JOINTS, 3)) * (hi - lo)
            poses = np.where(redraw[..., None], uniform, poses)
        return poses.astype(np.float32), list(keys)


@dataclasses.dataclass(frozen=True)
class PhenotypeSource:
    """Adult phenotypes from ``pipeline.body.samplers.sample_phenotype`` (the suites' adults).

    pool_size: None draws fresh phenotypes for every batch (exact, ~50 ms per accepted adult on
               this CPU: rejection sampling with a full Anny forward per candidate); an int draws
               each body uniformly from a pool of that many ``sample_phenotype`` adults made once
               from ``pool_seed`` (and cached on disk, see ``phenotype_pool``)
    pool_seed: seed of the pool; the ranges are ``sample_phenotype``'s (the paper's adults)
    batch_size: candidates per rejection round of ``sample_phenotype`` (part of the pool's definition;
               64 draws a pool about twice as fast as its default 256 on this CPU)
    cache:     keep the pool in ``$HMR_STUDIO_CACHE/phenotypes`` (False: in this process only)
    """

    pool_size: int | None = 2048
    pool_seed: int = 0
    height_range_m: tuple[float, float] = (1.63, 1.87)
    mass_range_kg: tuple[float, float] = (60.0, 110.0)
    age_range_years: tuple[float, float] = (20.0, 65.0)
    batch_size: int = 64
    cache: bool = True


@dataclasses.dataclass(frozen=True)
class TrainingDataConfig:
    """Everything a batch's draws depend on (with the seed). Lengths [m], angles [rad] unless named.

    bodies_per_batch:   bodies per batch (one batched Anny forward); views_per_body views each, so a
                        batch has up to ``bodies_per_batch * views_per_body`` samples
    supports:           (support, probability) for "floor" (standing), "chair" (sitting), "bed" (lying);
                        default as the occlusion suite: 4 : 3 : 3
    poses, phenotypes:  :class:`PoseSource`, :class:`PhenotypeSource`
    distance_range_m:   horizontal distance of the eye from the body root, uniform (floor, chair)
    bed_distance_range_m: the same beside a bed (the suite's bedside range)
    ring_probability:   probability that the distance is exactly ``ring_distance_m`` instead
    bed_azimuth_deg:    bedside azimuth range; the other side (+180 deg) with probability 1/2. Floor
                        and chair views: azimuth uniform over 360 deg (0 = in front of the person)
    look_at:            joints the camera aims at (uniform), plus uniform jitter of +-``look_at_jitter_m``
    lift_range_m, tilt_range_rad: the head's lift and tilt; None = the robot's joint limits (HSR:
                        arm_lift 0-0.69 m, the head rising 0.5x; head_tilt -1.57..0.52 rad). The eye
                        height comes from the kinematics: 0.83-1.24 m for the HSR
    robot:              robot description (``pipeline.robot.Robot.load``)
    image_size, hfov_rad: the head camera (HSR: 640 x 480, 1.047 rad)
    robot_clearance_m:  the robot's footprint (base disc of the description's radius up to
                        ``robot_base_height_m``, a column of ``robot_column_radius_m`` up to the eye)
                        must stay this far from the person and clear of the furniture
    eye_clearance_m:    no body vertex this close to the optical centre
    arm_probability:    the robot's arm raised in front of its camera (HSR arm_flex / wrist_flex
                        ranges of ``generate``'s default config; arm_roll 1.57); its links' primitives
                        become boxes; dropped for a view where it would cut into the person
    box_probability:    a random box (edges ``box_size_m``) between camera and look-at target, at a
                        fraction ``box_position`` of the way, shifted sideways by up to ``box_shift_m``;
                        moved towards the camera when it would cut into the person, else dropped
    blanket_probability: a blanket over a person on a bed (``blanket_heightfield``), cover drawn from
                        ``blanket_cover``, size (across, along) uniform in the ranges (the suite's)
    detector:           the :class:`DetectorModel` (default: the simulated detector's)
    mask_grid:          (cols, rows) of the coarse person mask (``pipeline.estimation.flow.mask_cells``:
                        the mask read at cell centres), cast here as a segmenter would see it: the
                        first surface along each cell-centre ray is the person (None: no mask). The
                        segmenter's errors (``pipeline.sensing.segmentation.SimulatedSegmenter``) at
                        this scale: the ray grid shifted per view by U(+-``mask_shift_px``) and each
                        ray by N(0, ``mask_wobble_px``) (its contour growth and wobble), with
                        probability ``mask_bleed_probability`` blanket cells next to the person taken
                        for the person, and with ``mask_missing_probability`` no mask at all (the
                        segmenter found nobody, or none ran)
    ray_backend:        "auto" (refit Embree scenes when the Embree library can be loaded, else
                        ``RayCaster``), "refit" or "raycaster" (one ``RayCaster`` per body; slow to build)
    """

    bodies_per_batch: int = 32
    views_per_body: int = 32
    supports: tuple[tuple[str, float], ...] = (("floor", 0.4), ("chair", 0.3), ("bed", 0.3))
    poses: PoseSource = PoseSource()
    phenotypes: PhenotypeSource = PhenotypeSource()
    distance_range_m: tuple[float, float] = (0.4, 1.5)
    bed_distance_range_m: tuple[float, float] = (0.55, 1.5)
    ring_distance_m: float = 0.7
    ring_probability: float = 0.25
    bed_azimuth_deg: tuple[float, float] = (50.0, 130.0)
    look_at: tuple[str, ...] = LOOK_AT_JOINTS
    look_at_jitter_m: float = 0.0
    lift_range_m: tuple[float, float] | None = None
    tilt_range_rad: tuple[float, float] | None = None
    robot: str = "hsr"
    image_size: tuple[int, int] = HSR_IMAGE_SIZE
    hfov_rad: float = HSR_HFOV_RAD
    robot_clearance_m: float = 0.02
    robot_base_height_m: float = 0.30
    robot_column_radius_m: float = 0.12
    eye_clearance_m: float = 0.15
    arm_probability: float = 0.15
    arm_flex_rad: tuple[float, float] = (-1.0, -0.4)
    wrist_flex_rad: tuple[float, float] = (-1.57, 0.0)
    arm_roll_rad: float = 1.57
    arm_links: tuple[str, ...] = ("arm_flex_link", "wrist_flex_link", "wrist_roll_link", "hand_palm_link")
    box_probability: float = 0.15
    box_size_m: tuple[float, float] = (0.10, 0.45)
    box_position: tuple[float, float] = (0.3, 0.75)
    box_shift_m: float = 0.15
    blanket_probability: float = 0.5
    blanket_cover: tuple[str, ...] = ("legs", "lower_body", "full")
    blanket_across_m: tuple[float, float] = (1.5, 1.9)
    blanket_along_m: tuple[float, float] = (1.1, 1.6)
    blanket_resolution: int = 40
    detector: "DetectorModel | None" = None
    mask_grid: tuple[int, int] | None = (16, 12)
    mask_shift_px: float = 6.0
    mask_wobble_px: float = 4.0
    mask_bleed_probability: float = 0.3
    mask_missing_probability: float = 0.05
    ray_backend: str = "auto"

    def __post_init__(self):
        names = [s for s, _ in self.supports]
        if not names or any(s not in SUPPORTS for s in names) or len(set(names)) != len(names):
            raise ValueError(f"TrainingDataConfig.supports: expected distinct supports of {SUPPORTS}, got {names}")
        if any(p < 0 for _, p in self.supports) or sum(p for _, p in self.supports) <= 0:
            raise ValueError(f"TrainingDataConfig.supports: probabilities must be >= 0 and not all 0, got {self.supports}")
        if self.ray_backend not in ("auto", "refit", "raycaster"):
            raise ValueError(f"TrainingDataConfig.ray_backend: expected auto, refit or raycaster, got {self.ray_backend!r}")
        for j in self.look_at:
            if j not in skeleton.EVAL_JOINT_NAMES:
                raise ValueError(f"TrainingDataConfig.look_at: unknown joint {j!r}")
        if self.bodies_per_batch < 1 or self.views_per_body < 1:
            raise ValueError("TrainingDataConfig: bodies_per_batch and views_per_body must be >= 1")

    @property
    def intrinsics(self) -> Intrinsics:
        return Intrinsics.from_hfov(self.image_size[0], self.image_size[1], self.hfov_rad)


# ========================================================================================= output


@dataclasses.dataclass
class TrainingBatch:
    """N samples (one view of one body each). Arrays are numpy, float32 unless said.

    Targets (what the estimator predicts):
      pose (N, 19, 3)          Euler angles [rad], ``skeleton.POSE_JOINT_NAMES``, within the joint limits
      orient_cam (N, 3)        rotation vector of camera_from_body (the global orientation RELATIVE TO
                               THE CAMERA; |angle| <= pi); orient_cam_matrix (N, 3, 3) the same matrix
      phenotype (N, 6)         ``PHENOTYPE_NAMES`` order, in [0, 1]
      root_image (N, 2)        body root (pelvis, the body-frame origin) in normalised camera coordinates
      root_log_depth (N,)      log of the root's depth along the optical axis [log m]
      root_cam (N, 3)          the root in the camera frame [m] (= root_image * depth, depth)
    Conditioning (what a real robot has):
      keypoints (N, 17, 2)     detected COCO keypoints, normalised camera coordinates, 0 where not detected
      detected (N, 17) bool    confidence (N, 17) in [0, 1], 0 where not detected
      camera_height (N,)       optical centre above the floor [m]; camera_pitch (N,) optical axis above
                               the horizontal [rad] (+ up); camera_roll (N,) [rad] (0: image x level),
                               all from the robot's kinematics (FK of lift and tilt)
    Ground truth (losses, evaluation):
      keypoints_true (N, 17, 2) true projections, normalised; keypoints_depth (N, 17) [m]
      in_frame, visible (N, 17) bool  (``point_flags`` semantics; truncation = 1 - in_frame.mean(1))
      keypoints3d_cam (N, 17, 3), joints3d_cam (N, 17, 3) COCO keypoints and ``EVAL_JOINT_NAMES``
                               joints in the camera frame [m]
    Bookkeeping:
      body_index (N,) int32    the body within the batch; support (N,) int8 index into ``SUPPORTS``
      pose_key (N,) int16      index into ``pose_keys``; look_at (N,) int8 index into ``look_at_names``
      distance (N,) [m], azimuth (N,) [rad] of the eye about the root; lift (N,) [m]
      blanket, arm, box (N,) bool  which occluders the view has
    seed, intrinsics (shared), timings (ms per stage for this batch).
    mask (N, cols * rows) bool, or None: the coarse person mask as the segmenter would give it
                               (``TrainingDataConfig.mask_grid``; conditioning).
    """

    pose: np.ndarray
    orient_cam: np.ndarray
    orient_cam_matrix: np.ndarray
    phenotype: np.ndarray
    root_image: np.ndarray
    root_log_depth: np.ndarray
    root_cam: np.ndarray
    keypoints: np.ndarray
    detected: np.ndarray
    confidence: np.ndarray
    camera_height: np.ndarray
    camera_pitch: np.ndarray
    camera_roll: np.ndarray
    keypoints_true: np.ndarray
    keypoints_depth: np.ndarray
    in_frame: np.ndarray
    visible: np.ndarray
    keypoints3d_cam: np.ndarray
    joints3d_cam: np.ndarray
    body_index: np.ndarray
    support: np.ndarray
    pose_key: np.ndarray
    look_at: np.ndarray
    distance: np.ndarray
    azimuth: np.ndarray
    lift: np.ndarray
    blanket: np.ndarray
    arm: np.ndarray
    box: np.ndarray
    seed: int
    intrinsics: Intrinsics
    pose_keys: tuple[str, ...]
    look_at_names: tuple[str, ...]
    timings: dict = dataclasses.field(default_factory=dict)
    mask: np.ndarray | None = None

    def __len__(self) -> int:
        return int(self.pose.shape[0])

    @property
    def truncation(self) -> np.ndarray:
        """(N,) fraction of the 17 keypoints outside the image."""
        return 1.0 - self.in_frame.mean(1)

    def arrays(self) -> dict[str, np.ndarray]:
        """The per-sample arrays by field name."""
        return {f.name: getattr(self, f.name) for f in dataclasses.fields(self)
                if isinstance(getattr(self, f.name), np.ndarray)}

    def uv_pixels(self, normalised: np.ndarray) -> np.ndarray:
        """Normalised camera coordinates (..., 2) -> pixels (..., 2) with this batch's intrinsics."""
        i = self.intrinsics
        return np.asarray(normalised, np.float64) * [i.fx, i.fy] + [i.cx, i.cy]


# ================================================================================ detector models


class DetectorModel(Protocol):
    """What a 2D keypoint detector reports, given the ground truth of N views.

    ``apply(keypoints_uv (N, 17, 2) px, in_frame (N, 17) bool, visible (N, 17) bool,
    depth (N, 17) m, rng) -> (uv (N, 17, 2) px, detected (N, 17) bool, confidence (N, 17))``;
    ``uv`` is 0 where not detected; ``image_size`` (W, H) is the image the model was made for.
    """

    name: str
    image_size: tuple[int, int]

    def apply(self, keypoints_uv: np.ndarray, in_frame: np.ndarray, visible: np.ndarray, depth: np.ndarray,
              rng: np.random.Generator) -> tuple[np.ndarray, np.ndarray, np.ndarray]: ...


class _DetectorView:
    """The part of an ``Observation`` that ``SimulatedDetector.detect`` reads."""

    __slots__ = ("camera", "keypoints")

    def __init__(self, intrinsics: Intrinsics):
        self.camera = type("_Cam", (), {"intrinsics": intrinsics})()
        self.keypoints = None


class _KeypointFlags:
    __slots__ = ("uv", "visible")

    def __init__(self, uv: np.ndarray, visible: np.ndarray):
        self.uv, self.visible = uv, visible


@dataclasses.dataclass
class SimulatedDetectorModel:
    """The simulated detector (``pipeline.sensing.simulated_detector.SimulatedDetector``) as a
    detector model: view i is ``detector.detect(view_i, rng)`` with the one ``rng`` passed on in
    order, so its noise (3 px), drop-outs (5 %), false positives (2 %), confidences and "no person
    found" rule are exactly the class's. Only ``visible`` is read (as the class does)."""

    detector: object = None
    image_size: tuple[int, int] = HSR_IMAGE_SIZE
    name: str = "simulated"

    def __post_init__(self):
        if self.detector is None:
            from pipeline.sensing.simulated_detector import SimulatedDetector

            self.detector = SimulatedDetector()
        w, h = self.image_size
        self._view = _DetectorView(Intrinsics.from_hfov(int(w), int(h), HSR_HFOV_RAD))

    def apply(self, keypoints_uv, in_frame, visible, depth, rng):
        kp = np.asarray(keypoints_uv, dtype=np.float64)
        vis = np.asarray(visible, dtype=bool)
        n = kp.shape[0]
        uv = np.zeros((n, kp.shape[1], 2))
        conf = np.zeros((n, kp.shape[1]))
        view = self._view
        for i in range(n):
            view.keypoints = _KeypointFlags(kp[i], vis[i])
            det = self.detector.detect(view, rng)
            uv[i] = det.keypoints_uv
            conf[i] = det.confidence
        return uv, conf > 0, conf


# ================================================================================ geometry pieces


@dataclasses.dataclass(frozen=True)
class OrientedBox:
    """A box: centre (3,) [m], axes (3, 3) (columns: the box's unit axes in the world), half (3,) [m]."""

    center: np.ndarray
    axes: np.ndarray
    half: np.ndarray

    @staticmethod
    def from_box(box) -> "OrientedBox":
        """From a ``pipeline.scene.placement.Box``."""
        T = box.world_from_box()
        return OrientedBox(np.asarray(box.center, float), T[:3, :3].copy(), np.asarray(box.size, float) / 2)

    def triangles(self) -> tuple[np.ndarray, np.ndarray]:
        """Vertices (8, 3) and outward faces (12, 3), as ``placement.Box.triangles``."""
        corners = np.array([[x, y, z] for x in (-1, 1) for y in (-1, 1) for z in (-1, 1)], float)
        return (corners * self.half) @ self.axes.T + self.center, _BOX_FACES.copy()

    def inside(self, points: np.ndarray, margin: float = 0.0) -> np.ndarray:
        """(N,) bool: points within the box grown by ``margin``."""
        local = (np.asarray(points, float) - self.center) @ self.axes
        return np.all(np.abs(local) <= self.half + margin, axis=-1)


_BOX_FACES = np.array([[0, 1, 3], [0, 3, 2], [4, 6, 7], [4, 7, 5], [0, 4, 5], [0, 5, 1],
                       [2, 3, 7], [2, 7, 6], [0, 2, 6], [0, 6, 4], [1, 5, 7], [1, 7, 3]])


def ray_box_hits(origins: np.ndarray, directions: np.ndarray, centers: np.ndarray, axes: np.ndarray,
                 half: np.ndarray) -> np.ndarray:
    """First-hit parameters of rays against boxes (slab test), inf where missed.

    origins (M, 3), directions (M, P, 3) (P rays from each origin), centers (M, 3), axes (M, 3, 3),
    half (M, 3): ray set m against box m. Returns t (M, P) of ``origin + t * direction``, t >= 0; a
    ray starting inside a box hits its exit face (as a ray cast against the box's triangles)."""
    o = np.einsum("mij,mi->mj", axes, origins - centers)[:, None, :]
    d = np.einsum("mij,mpi->mpj", axes, directions)
    h = half[:, None, :]
    with np.errstate(divide="ignore", invalid="ignore"):
        t1 = (-h - o) / d
        t2 = (h - o) / d
    tn = np.fmax.reduce(np.fmin(t1, t2), axis=-1)
    tf = np.fmin.reduce(np.fmax(t1, t2), axis=-1)
    hit = (tf >= tn) & (tf >= 0)
    return np.where(hit, np.where(tn >= 0, tn, tf), np.inf)


def _grid_faces(rows: int, cols: int) -> np.ndarray:
    """Faces of a rows x cols vertex grid (vertex i * cols + k): (q0, q1, q2), (q0, q2, q3) per quad."""
    i, k = np.meshgrid(np.arange(rows - 1), np.arange(cols - 1), indexing="ij")
    q0 = (i * cols + k).ravel()
    q1, q2, q3 = q0 + 1, q0 + cols + 1, q0 + cols
    return np.concatenate([np.stack([q0, q1, q2], 1), np.stack([q0, q2, q3], 1)])


def blanket_heightfield(vertices: np.ndarray, joints: np.ndarray, mattress, cover: str = "lower_body",
                        size: tuple[float, float] = (1.6, 1.3), resolution: int = 40, thickness_m: float = 0.01,
                        hang_m: float = 0.3) -> tuple[np.ndarray, np.ndarray]:
    """A cheap draped blanket over a person lying on a bed: a height field, (R*R, 3) vertices and
    (2 (R-1)^2, 3) faces (R = ``resolution``), world frame.

    vertices (V, 3) the posed body, joints (17, 3) its ``EVAL_JOINT_NAMES`` joints, ``mattress`` the
    bed's mattress ``Box``. As the studio's blanket it is centred over the ``cover`` span (legs:
    knees to ankles, lower_body: pelvis to ankles, full: neck to ankles), its long side along the
    floor projection of neck -> mid-ankles; ``size`` = (across, along) [m]. Each node lies at least
    ``thickness_m`` above every body vertex of the four cells around it (so the triangles stay above
    the skin), dilated and smoothed over one node (the cloth spans between high points), never below
    the mattress top; nodes outside the mattress hang ``hang_m`` below it (a steep skirt)."""
    from scipy import ndimage

    J = {n: np.asarray(joints[i], float) for i, n in enumerate(skeleton.EVAL_JOINT_NAMES)}
    ankles = 0.5 * (J["L Ankle"] + J["R Ankle"])
    start = {"full": J["Neck"], "lower_body": J["Pelvis"], "legs": 0.5 * (J["L Knee"] + J["R Knee"])}[cover]
    along = ankles[:2] - J["Neck"][:2]
    along = along / max(np.linalg.norm(along), 1e-9)
    across = np.array([-along[1], along[0]])
    centre = 0.5 * (start[:2] + ankles[:2])
    R = int(resolution)
    sa, sb = float(size[0]), float(size[1])
    a = np.linspace(-sa / 2, sa / 2, R)
    b = np.linspace(-sb / 2, sb / 2, R)
    B, A = np.meshgrid(b, a, indexing="ij")  # rows along the body (toward the feet), columns across
    xy = centre + A[..., None] * across + B[..., None] * along
    # the highest body vertex of every cell, then of the four cells around every node
    rel = np.asarray(vertices, float)[:, :2] - centre
    va, vb = rel @ across, rel @ along
    ia = np.floor((va + sa / 2) / (sa / (R - 1))).astype(np.int64)
    ib = np.floor((vb + sb / 2) / (sb / (R - 1))).astype(np.int64)
    ok = (ia >= 0) & (ia < R - 1) & (ib >= 0) & (ib < R - 1)
    cells = np.full((R - 1) * (R - 1), -np.inf)
    np.maximum.at(cells, ib[ok] * (R - 1) + ia[ok], np.asarray(vertices, float)[ok, 2])
    padded = np.full((R + 1, R + 1), -np.inf)
    padded[1:-1, 1:-1] = cells.reshape(R - 1, R - 1)
    body = np.maximum.reduce([padded[:-1, :-1], padded[:-1, 1:], padded[1:, :-1], padded[1:, 1:]])
    top = float(mattress.center[2] + mattress.size[2] / 2)
    on_bed = mattress.inside_depth(np.c_[xy.reshape(-1, 2), np.full(R * R, mattress.center[2])]).reshape(R, R) > 0
    floor_level = np.where(on_bed, top, top - hang_m)
    h0 = np.maximum(floor_level, body + thickness_m)
    h = np.maximum(ndimage.uniform_filter(ndimage.maximum_filter(h0, size=3, mode="nearest"), size=3, mode="nearest"), h0)
    h = np.where(on_bed, np.maximum(h, top + thickness_m), h)
    verts = np.c_[xy.reshape(-1, 2), h.reshape(-1)]
    return verts, _grid_faces(R, R)


class _Casters:
    """One scene per topology key (refit) or a fresh ``RayCaster`` per call."""

    def __init__(self, backend: str):
        emb = embree() if backend in ("auto", "refit") else None
        if backend == "refit" and emb is None:
            raise RuntimeError("ray_backend='refit': the Embree library of embreex could not be loaded")
        self._emb = emb
        self._scenes: dict = {}

    @property
    def backend(self) -> str:
        return "refit" if self._emb is not None else "raycaster"

    def caster(self, key, meshes: Sequence[tuple[np.ndarray, np.ndarray]]):
        if self._emb is None:
            return RayCaster(list(meshes))
        shapes = [(len(v), len(f)) for v, f in meshes]
        key = (key, tuple(shapes))
        scene = self._scenes.get(key)
        if scene is None:
            scene = self._scenes[key] = RefitScene(self._emb, meshes)
        else:
            scene.update(meshes)
        return scene


# ============================================================================ visibility, one body


@dataclasses.dataclass
class ViewFlags:
    """Projection and visibility of P points in V views (``point_flags`` semantics).

    uv (V, P, 2) pixels, depth (V, P) [m] along the optical axis, in_frame / occluded / visible (V, P) bool."""

    uv: np.ndarray
    depth: np.ndarray
    in_frame: np.ndarray
    occluded: np.ndarray
    visible: np.ndarray


def _project(world_from_camera: np.ndarray, intr: Intrinsics, points: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """points (P, 3) in V cameras (V, 4, 4): uv (V, P, 2), z (V, P) -- ``Camera.project``'s arithmetic."""
    Rwc = world_from_camera[:, :3, :3]
    Rcw = np.transpose(Rwc, (0, 2, 1))
    tcw = -np.einsum("vji,vj->vi", Rwc, world_from_camera[:, :3, 3])
    p = np.einsum("pj,vij->vpi", points, Rcw) + tcw[:, None, :]
    z = p[..., 2]
    with np.errstate(divide="ignore", invalid="ignore"):
        u = intr.fx * p[..., 0] / z + intr.cx
        v = intr.fy * p[..., 1] / z + intr.cy
    return np.stack([u, v], -1), z


def _in_frame(uv: np.ndarray, z: np.ndarray, intr: Intrinsics) -> np.ndarray:
    w, h = intr.width, intr.height
    return (z > 0) & (uv[..., 0] >= -0.5) & (uv[..., 0] < w - 0.5) & (uv[..., 1] >= -0.5) & (uv[..., 1] < h - 0.5)


def _under_skin(points: np.ndarray, vertices: np.ndarray) -> np.ndarray:
    """(..., P) distance of each point to the nearest body vertex; points (..., P, 3), vertices (..., V, 3)."""
    p = torch.as_tensor(np.asarray(points, np.float64))
    v = torch.as_tensor(np.asarray(vertices, np.float64))
    d = torch.cdist(p, v, compute_mode="donot_use_mm_for_euclid_dist")
    return d.min(-1).values.numpy()


def _box_hits_per_view(eyes: np.ndarray, d: np.ndarray, boxes: Sequence[Sequence[OrientedBox]] | None) -> np.ndarray | None:
    """(V, P) ray parameter of the first hit of ``eyes[v] + t d[v, p]`` with view v's boxes
    (inf: none); None when no view has a box."""
    if boxes is None or not any(len(b) for b in boxes):
        return None
    owner = np.array([i for i, bs in enumerate(boxes) for _ in bs])
    flat = [b for bs in boxes for b in bs]
    tb = ray_box_hits(eyes[owner], d[owner], np.stack([b.center for b in flat]), np.stack([b.axes for b in flat]),
                      np.stack([b.half for b in flat]))
    t_box = np.full(d.shape[:2], np.inf)
    np.minimum.at(t_box, owner, tb)
    return t_box


def _flags_from_hits(caster, world_from_camera: np.ndarray, intr: Intrinsics, points: np.ndarray,
                     under_skin: np.ndarray, boxes: Sequence[Sequence[OrientedBox]] | None,
                     margin_m: float) -> ViewFlags:
    V, P = len(world_from_camera), len(points)
    uv, z = _project(world_from_camera, intr, points)
    in_frame = _in_frame(uv, z, intr)
    eyes = world_from_camera[:, :3, 3]
    d = points[None, :, :] - eyes[:, None, :]  # t = 1 at the point
    hits = caster.cast(np.repeat(eyes, P, axis=0), d.reshape(-1, 3))
    t = hits.t.reshape(V, P)
    human = (hits.mesh == 0).reshape(V, P)
    t_box = _box_hits_per_view(eyes, d, boxes)
    if t_box is not None:
        human = human & (t <= t_box)
        t = np.minimum(t, t_box)
    hit = np.isfinite(t)
    dist = np.linalg.norm(d, axis=-1)
    with np.errstate(invalid="ignore"):
        gap = np.where(hit, (1.0 - t) * dist, -np.inf)
    blocked_by_other = hit & ~human & (t < 1.0)
    too_deep = gap > under_skin[None, :] + margin_m
    occluded = blocked_by_other | too_deep
    return ViewFlags(uv=uv, depth=z, in_frame=in_frame, occluded=occluded, visible=in_frame & ~occluded)


def visibility_flags(world_from_camera: np.ndarray, intrinsics: Intrinsics, points: np.ndarray,
                     body_vertices: np.ndarray, body_faces: np.ndarray,
                     static_meshes: Sequence[tuple[np.ndarray, np.ndarray]] = (),
                     boxes: Sequence[Sequence[OrientedBox]] | None = None, backend: str = "auto",
                     margin_m: float = JOINT_OCCLUSION_MARGIN_M) -> ViewFlags:
    """Flags of ``points`` (P, 3) (on or inside the body) in V views ``world_from_camera`` (V, 4, 4),
    against the body (mesh 0), ``static_meshes`` (furniture, blanket: [(vertices, faces)]) and, per
    view, ``boxes[v]`` (analytic). The rule is ``point_flags``'s; this is what the generator runs."""
    wfc = np.asarray(world_from_camera, np.float64).reshape(-1, 4, 4)
    pts = np.asarray(points, np.float64)
    verts = np.asarray(body_vertices, np.float64)
    caster = _Casters(backend).caster("visibility_flags", [(verts, body_faces), *static_meshes])
    return _flags_from_hits(caster, wfc, intrinsics, pts, _under_skin(pts, verts), boxes, margin_m)


def coarse_masks(caster, world_from_camera: np.ndarray, intr: Intrinsics, boxes: Sequence[Sequence[OrientedBox]] | None,
                 grid: tuple[int, int], rng: np.random.Generator, shift_px: float = 0.0, wobble_px: float = 0.0,
                 bleed_mesh: int | None = None, bleed_probability: float = 0.0,
                 missing_probability: float = 0.0) -> np.ndarray:
    """(V, rows * cols) bool coarse person masks of V views: the first surface on the ray through
    each cell centre (``pipeline.estimation.flow.mask_cell_centres``, shifted per view by
    U(+-shift_px) and per ray by N(0, wobble_px)) is the person (mesh 0), not a box of ``boxes[v]``
    nor another mesh. With ``bleed_probability`` per view, cells whose first surface is mesh
    ``bleed_mesh`` (the blanket) and that touch a person cell (8-neighbourhood) count as person;
    with ``missing_probability`` a view's mask is empty. All draws come first, in a fixed order."""
    from pipeline.estimation.flow import mask_cell_centres

    wfc = np.asarray(world_from_camera, np.float64).reshape(-1, 4, 4)
    V = len(wfc)
    cols, rows = int(grid[0]), int(grid[1])
    cen = mask_cell_centres(intr.width, intr.height, (cols, rows))
    C = len(cen)
    shift = rng.uniform(-shift_px, shift_px, (V, 1, 2))
    wobble = rng.standard_normal((V, C, 2)) * wobble_px
    bleed = rng.random(V) < bleed_probability
    missing = rng.random(V) < missing_probability
    uv = cen[None] + shift + wobble
    ray_cam = np.concatenate([(uv[..., :1] - intr.cx) / intr.fx, (uv[..., 1:] - intr.cy) / intr.fy, np.ones((V, C, 1))], -1)
    d = np.einsum("vij,vpj->vpi", wfc[:, :3, :3], ray_cam)
    eyes = wfc[:, :3, 3]
    hits = caster.cast(np.repeat(eyes, C, axis=0), d.reshape(-1, 3))
    t = np.asarray(hits.t, np.float64).reshape(V, C)
    mesh = np.asarray(hits.mesh).reshape(V, C)
    t_box = _box_hits_per_view(eyes, d, boxes)
    if t_box is not None:
        mesh = np.where(np.isfinite(t) & (t <= t_box), mesh, -1)
    person = np.isfinite(t) & (mesh == 0)
    if bleed_mesh is not None and bleed.any():
        from scipy import ndimage

        grid_p = person.reshape(V, rows, cols)
        near = ndimage.binary_dilation(grid_p, structure=np.ones((1, 3, 3), bool))
        other = (np.isfinite(t) & (mesh == bleed_mesh)).reshape(V, rows, cols)
        person = person | (bleed[:, None] & (near & other).reshape(V, C))
    person[missing] = False
    return person


# ============================================================================== phenotype pool


@functools.lru_cache(maxsize=8)
def _pool_in_memory(key: str, source: PhenotypeSource) -> np.ndarray:
    from pipeline.body import samplers

    ph = samplers.sample_phenotype(np.random.default_rng([source.pool_seed, _STREAM_PHENOTYPE]), int(source.pool_size),
                                   tuple(source.height_range_m), tuple(source.mass_range_kg),
                                   age_range_years=tuple(source.age_range_years), batch_size=int(source.batch_size))
    return np.asarray(ph, dtype=np.float32)


def phenotype_pool(source: PhenotypeSource) -> np.ndarray:
    """(pool_size, 6) float32 adults of ``sample_phenotype`` drawn from ``pool_seed`` (stream 3).
    With ``source.cache`` the pool is kept in ``$HMR_STUDIO_CACHE/phenotypes/<sha256>.npy`` keyed by
    its inputs (the same file for every process: a 2,048-adult pool takes minutes to draw)."""
    if source.pool_size is None or source.pool_size < 1:
        raise ValueError(f"phenotype_pool: pool_size must be >= 1, got {source.pool_size}")
    desc = json.dumps({"format": _POOL_FORMAT, "size": int(source.pool_size), "seed": int(source.pool_seed),
                       "height": list(source.height_range_m), "mass": list(source.mass_range_kg),
                       "age": list(source.age_range_years), "batch": int(source.batch_size),
                       "stream": _STREAM_PHENOTYPE}, sort_keys=True)
    key = hashlib.sha256(desc.encode()).hexdigest()[:24]
    if not source.cache:
        return _pool_in_memory(key, source)
    from pipeline.files import atomic_write_bytes, cache_dir

    path = cache_dir("phenotypes") / f"{key}.npy"
    if path.is_file():
        pool = np.load(path)
        if pool.shape == (source.pool_size, len(PHENOTYPE_NAMES)):
            return pool
    pool = _pool_in_memory(key, source)
    buf = io.BytesIO()
    np.save(buf, pool)
    path.parent.mkdir(parents=True, exist_ok=True)
    atomic_write_bytes(path, buf.getvalue())
    return pool


@functools.lru_cache(maxsize=1)
def _pose_library():
    from pipeline.body.pose_library import load_pose_library

    return load_pose_library()


# ================================================================================== the generator


class _Timer:
    def __init__(self):
        self.ms: dict[str, float] = {}

    def __call__(self, name: str):
        timer = self

        class _Ctx:
            def __enter__(self):
                self.t = time.perf_counter()

            def __exit__(self, *exc):
                timer.ms[name] = timer.ms.get(name, 0.0) + 1e3 * (time.perf_counter() - self.t)

        return _Ctx()


class _BodyIndex:
    """k-d trees of a body's vertices (every 4th; every 8th for the footprint): the robot-footprint,
    lens and occluder checks."""

    def __init__(self, vertices: np.ndarray, base_height_m: float):
        from scipy.spatial import cKDTree

        sub = vertices[::4]
        self.points = sub
        self.tree = cKDTree(sub)
        coarse = vertices[::8]  # the footprint checks have a 2 cm clearance: every 8th vertex is enough
        self.z = coarse[:, 2]
        self.all_xy = cKDTree(coarse[:, :2])
        low = coarse[coarse[:, 2] < base_height_m]
        self.low_xy = cKDTree(low[:, :2]) if len(low) else None

    def cuts(self, box: OrientedBox) -> bool:
        """Whether any indexed vertex lies inside ``box``."""
        near = self.tree.query_ball_point(box.center, float(np.linalg.norm(box.half)))
        return bool(near) and bool(box.inside(self.points[near]).any())


@dataclasses.dataclass
class _Body:
    support: str
    pose: np.ndarray        # (19, 3)
    pose_key: str
    phenotype: np.ndarray   # (6,)
    vertices: np.ndarray    # (V, 3) world
    keypoints: np.ndarray   # (17, 3) world
    joints: np.ndarray      # (17, 3) world
    rotation: np.ndarray    # world_from_body (3, 3)
    root: np.ndarray        # (3,) world
    furniture: tuple        # placement Boxes
    under_skin: np.ndarray | None = None
    index: _BodyIndex | None = None


class TrainingDataGenerator:
    """Draws :class:`TrainingBatch` es. Holds the body model, the robot, the phenotype pool and the
    ray-casting scenes (refit from batch to batch). ``generate(seed)`` is a pure function of
    (config, seed): the same seed gives the same batch in any process."""

    def __init__(self, config: TrainingDataConfig | None = None, body_model: BodyModel | None = None, robot=None):
        from pipeline.robot import Robot

        self.config = cfg = config or TrainingDataConfig()
        self.model = body_model or BodyModel()
        self.robot = robot or Robot.load(cfg.robot)
        self.intrinsics = cfg.intrinsics
        self.detector = cfg.detector or SimulatedDetectorModel(image_size=tuple(cfg.image_size))
        if tuple(self.detector.image_size) != tuple(cfg.image_size):
            raise ValueError(f"detector model made for {self.detector.image_size}, camera is {cfg.image_size}")
        self._casters = _Casters(cfg.ray_backend)
        lib = cfg.poses.library()
        self.pose_keys: tuple[str, ...] = tuple(lib)
        groups = {e.group for e in lib.values()}
        sup = [(s, p) for s, p in cfg.supports if p > 0 and SUPPORT_GROUP[s] in groups]
        if not sup:
            raise ValueError("TrainingDataConfig: no support has both a probability > 0 and library poses")
        self._supports = [s for s, _ in sup]
        w = np.array([p for _, p in sup], float)
        self._support_p = w / w.sum()
        ph = cfg.phenotypes
        self._pool = phenotype_pool(ph) if ph.pool_size is not None else None
        r = self.robot
        c = r.config
        self._cam_link = c.camera_link
        self._i_lift, self._i_tilt, self._i_pan = r.dof_index(c.camera_lift_joint), r.dof_index(c.camera_tilt_joint), r.dof_index(c.camera_pan_joint)
        self._lift = tuple(cfg.lift_range_m) if cfg.lift_range_m is not None else r.limits[c.camera_lift_joint]
        self._tilt = tuple(cfg.tilt_range_rad) if cfg.tilt_range_rad is not None else r.limits[c.camera_tilt_joint]
        stow = r.stow_state()
        self._q0 = r.q_vector(stow)
        self._q0[self._i_pan] = 0.0
        self._arm_geoms = []
        if cfg.arm_probability > 0:  # the HSR's arm joints (a swapped-in description must name them alike)
            self._i_flex, self._i_roll = r.dof_index("arm_flex_joint"), r.dof_index("arm_roll_joint")
            self._i_wflex, self._i_wroll = r.dof_index("wrist_flex_joint"), r.dof_index("wrist_roll_joint")
            self._arm_geoms = [(link, g) for link in cfg.arm_links for g in r.visuals.get(link, ())]
        self._base_radius = float(c.base_radius_m)
        self._look_idx = np.array([skeleton.EVAL_JOINT_NAMES.index(j) for j in cfg.look_at])
        self._eye_coef = None
        self._eye_coef = self._fit_eye_height()

    def _fit_eye_height(self) -> np.ndarray | None:
        """The eye height as ``a + b lift + c cos(tilt) + d sin(tilt)`` (prismatic lifts along z and
        a tilt about a horizontal axis: exact for the HSR); None when FK does not fit that form."""
        rng = np.random.default_rng(0)
        lift = rng.uniform(*self._lift, 64)
        tilt = rng.uniform(*self._tilt, 64)
        z = self._eye_z_fk(lift, tilt)
        A = np.c_[np.ones(64), lift, np.cos(tilt), np.sin(tilt)]
        coef = np.linalg.lstsq(A, z, rcond=None)[0]
        return coef if np.abs(A @ coef - z).max() < 1e-9 else None

    @property
    def backend(self) -> str:
        """The ray-casting backend in use ("refit" or "raycaster")."""
        return self._casters.backend

    def camera_height_range(self) -> tuple[float, float]:
        """The eye heights the head reaches over the lift and tilt ranges [m] (FK on a grid)."""
        L, T = np.meshgrid(np.linspace(*self._lift, 8), np.linspace(*self._tilt, 64))
        z = self._eye_z(L.ravel(), T.ravel())
        return float(z.min()), float(z.max())

    # ---------------------------------------------------------------- bodies
    def _draw_bodies(self, seed: int, timer: _Timer) -> list[_Body]:
        cfg = self.config
        B = cfg.bodies_per_batch
        with timer("pose draw"):
            rng_s = np.random.default_rng([seed, _STREAM_SUPPORT])
            rng_p = np.random.default_rng([seed, _STREAM_POSE])
            rng_ph = np.random.default_rng([seed, _STREAM_PHENOTYPE])
            support = [self._supports[i] for i in rng_s.choice(len(self._supports), size=B, p=self._support_p)]
            poses = np.zeros((B, skeleton.NUM_POSE_JOINTS, 3), np.float32)
            keys = [""] * B
            for s in self._supports:
                idx = [i for i in range(B) if support[i] == s]
                p, k = cfg.poses.draw(rng_p, SUPPORT_GROUP[s], len(idx))
                poses[idx] = p
                for i, kk in zip(idx, k):
                    keys[i] = kk
            if self._pool is not None:
                phen = self._pool[rng_ph.integers(0, len(self._pool), size=B)]
            else:
                from pipeline.body import samplers

                ph = cfg.phenotypes
                phen = np.asarray(samplers.sample_phenotype(rng_ph, B, tuple(ph.height_range_m), tuple(ph.mass_range_kg),
                                                            age_range_years=tuple(ph.age_range_years),
                                                            batch_size=int(ph.batch_size), model=self.model),
                                  dtype=np.float32)
        bodies: list[_Body | None] = [None] * B
        todo = list(range(B))
        for attempt in range(12):
            with timer("anny forward"):
                out = self._forward(poses[todo], phen[todo])
            failed = []
            with timer("placement"):
                for j, i in enumerate(todo):
                    b = self._place(support[i], poses[i], keys[i], phen[i], *(x[j] for x in out))
                    if b is None:
                        failed.append(i)
                    else:
                        bodies[i] = b
            if not failed:
                break
            with timer("pose draw"):  # a chair pose that does not fit a chair: draw again
                p, k = cfg.poses.draw(rng_p, "sitting", len(failed))
                poses[failed] = p
                for i, kk in zip(failed, k):
                    keys[i] = kk
            todo = failed
        else:
            raise RuntimeError(f"TrainingDataGenerator: {len(todo)} chair poses could not be placed after 12 draws")
        with timer("under-skin"):
            kp = np.stack([b.keypoints for b in bodies])
            verts = np.stack([b.vertices for b in bodies])
            us = np.concatenate([_under_skin(kp[i:i + 8], verts[i:i + 8]) for i in range(0, B, 8)])
            for b, u in zip(bodies, us):
                b.under_skin = u
        with timer("views"):
            for b in bodies:
                b.index = _BodyIndex(b.vertices, cfg.robot_base_height_m)
        return bodies

    def _forward(self, poses: np.ndarray, phen: np.ndarray):
        n = len(poses)
        params = BodyParams(pose=torch.as_tensor(poses), global_orient=torch.zeros(n, 3), transl=torch.zeros(n, 3),
                            phenotype=torch.as_tensor(phen))
        with torch.no_grad():
            out = self.model(params.to(self.model.dtype))
        return (out.vertices.double().numpy(), out.keypoints.double().numpy(), out.joints.double().numpy())

    def _place(self, support, pose, key, phen, v_local, kp_local, j_local) -> _Body | None:
        from pipeline.scene import placement as plc

        try:
            if support == "floor":
                p = plc.place_on_floor(v_local, (0.0, 0.0), 0.0)
            elif support == "chair":
                p = plc.place_on_chair(v_local, self.model.vertex_parts, (0.0, 0.0), 0.0)
            else:
                p = plc.place_on_bed(v_local, (0.0, 0.0), 0.0)
        except plc.PlacementError:
            return None
        return _Body(support, pose, key, phen, p.to_world(v_local), p.to_world(kp_local), p.to_world(j_local),
                     p.rotation, p.translation.copy(), tuple(p.furniture))

    # ---------------------------------------------------------------- views
    def _eye_z(self, lift: np.ndarray, tilt: np.ndarray) -> np.ndarray:
        """Eye height [m] for lift and tilt (pan 0, base on the floor): the robot's FK."""
        c = self._eye_coef
        if c is None:
            return self._eye_z_fk(lift, tilt)
        return c[0] + c[1] * lift + c[2] * np.cos(tilt) + c[3] * np.sin(tilt)

    def _eye_z_fk(self, lift: np.ndarray, tilt: np.ndarray) -> np.ndarray:
        Q = np.repeat(self._q0[None], len(lift), 0)
        Q[:, self._i_lift], Q[:, self._i_tilt] = lift, tilt
        return self.robot.fk_batch(Q, [self._cam_link])[self._cam_link][:, 2, 3]

    def _candidates(self, body: _Body, rng: np.random.Generator, k: int) -> dict:
        cfg = self.config
        bed = body.support == "bed"
        ring = rng.random(k) < cfg.ring_probability
        dr = cfg.bed_distance_range_m if bed else cfg.distance_range_m
        dist = np.where(ring, cfg.ring_distance_m, dr[0] + rng.random(k) * (dr[1] - dr[0]))
        if bed:
            lo, hi = np.radians(cfg.bed_azimuth_deg)
            az = lo + rng.random(k) * (hi - lo) + np.where(rng.random(k) < 0.5, math.pi, 0.0)
        else:
            az = rng.random(k) * 2 * math.pi
        look = rng.integers(0, len(self._look_idx), size=k)
        jitter = (rng.random((k, 3)) * 2 - 1) * cfg.look_at_jitter_m
        lift = self._lift[0] + rng.random(k) * (self._lift[1] - self._lift[0])
        # the view azimuth's convention (pipeline.scene.resolve.view_eye_target, person yaw 0)
        eye = np.c_[body.root[0] + dist * np.sin(az), body.root[1] - dist * np.cos(az), np.zeros(k)]
        target = body.joints[self._look_idx[look]] + jitter
        horiz = np.linalg.norm(target[:, :2] - eye[:, :2], axis=1)
        tilt = np.zeros(k)
        for _ in range(8):  # the eye height depends on the tilt (the camera sits off the tilt axis)
            z = self._eye_z(lift, tilt)
            tilt = np.clip(np.arctan2(target[:, 2] - z, horiz), *self._tilt)
        yaw = np.arctan2(target[:, 1] - eye[:, 1], target[:, 0] - eye[:, 0])
        Q = np.repeat(self._q0[None], k, 0)
        Q[:, 2], Q[:, self._i_lift], Q[:, self._i_tilt] = yaw, lift, tilt
        T_cam = self.robot.fk_batch(Q, [self._cam_link])[self._cam_link]
        eye[:, 2] = T_cam[:, 2, 3]
        shift = eye - T_cam[:, :3, 3]  # moves the robot (base at the origin in Q) so the eye lands on the circle
        wfc = T_cam.copy()
        wfc[:, :3, 3] = eye
        return {"dist": dist, "az": az, "look": look, "lift": lift, "tilt": tilt, "yaw": yaw, "eye": eye,
                "wfc": wfc, "base": shift[:, :2], "Q": Q, "shift": shift}

    def _valid(self, body: _Body, c: dict, boxes: list[OrientedBox]) -> np.ndarray:
        """Which candidate views the robot could take: its base disc and column clear of the person
        and the furniture, the lens clear of the person, the body root in front of the camera."""
        cfg = self.config
        eye, base = c["eye"], c["base"]
        k = len(eye)
        idx = body.index
        r_base = self._base_radius + cfg.robot_clearance_m
        r_col = cfg.robot_column_radius_m + cfg.robot_clearance_m
        ok = np.ones(k, bool)
        if idx.low_xy is not None:
            ok &= idx.low_xy.query(base, distance_upper_bound=r_base)[0] > r_base
        for i, near in enumerate(idx.all_xy.query_ball_point(base, r_col)):
            if ok[i] and near and idx.z[near].min() < eye[i, 2]:
                ok[i] = False
        if boxes:  # points on the base's rim and axis, and on the column up to the eye
            ang = np.linspace(0, 2 * math.pi, 12, endpoint=False)
            ring = np.c_[np.cos(ang), np.sin(ang)]
            hb = cfg.robot_base_height_m
            base_pts = np.concatenate([np.c_[np.r_[ring * r_base, [[0.0, 0.0]]], np.full(13, z)] for z in (0.02, hb / 2, hb)])
            fr = np.repeat([0.25, 0.5, 0.75, 1.0], 12)
            col_xy = np.tile(ring * r_col, (4, 1))
            pts = np.concatenate([np.broadcast_to(base_pts, (k, *base_pts.shape)),
                                  np.concatenate([np.broadcast_to(col_xy, (k, *col_xy.shape)),
                                                  (fr[None, :] * eye[:, 2:3])[..., None]], -1)], 1)
            pts = pts + np.c_[base, np.zeros(k)][:, None, :]
            for b in boxes:
                ok &= ~b.inside(pts.reshape(-1, 3)).reshape(k, -1).any(1)
                ok &= ~b.inside(eye, margin=0.05)
        ok &= idx.tree.query(eye, distance_upper_bound=cfg.eye_clearance_m)[0] > cfg.eye_clearance_m
        root_z = np.einsum("ki,ki->k", body.root[None, :] - eye, c["wfc"][:, :3, 2])
        return ok & (root_z > 0.1)

    def _views(self, body: _Body, rng: np.random.Generator) -> dict:
        n = self.config.views_per_body
        boxes = [OrientedBox.from_box(b) for b in body.furniture]
        keep, have = [], 0
        for _round in range(10):
            c = self._candidates(body, rng, 2 * n)
            ok = self._valid(body, c, boxes)
            idx = np.flatnonzero(ok)[: n - have]
            keep.append({key: val[idx] for key, val in c.items()})
            have += len(idx)
            if have >= n:
                break
        return {key: np.concatenate([kk[key] for kk in keep]) for key in keep[0]}

    # ---------------------------------------------------------------- occluders
    def _arm_boxes(self, body: _Body, views: dict, rng: np.random.Generator) -> tuple[np.ndarray, list]:
        cfg = self.config
        k = len(views["eye"])
        raised = rng.random(k) < cfg.arm_probability
        flex = cfg.arm_flex_rad[0] + rng.random(k) * (cfg.arm_flex_rad[1] - cfg.arm_flex_rad[0])
        wflex = cfg.wrist_flex_rad[0] + rng.random(k) * (cfg.wrist_flex_rad[1] - cfg.wrist_flex_rad[0])
        out: list[list[OrientedBox]] = [[] for _ in range(k)]
        if not self._arm_geoms:
            return np.zeros(k, bool), out
        idx = np.flatnonzero(raised)
        if len(idx) == 0:
            return raised, out
        Q = views["Q"][idx].copy()
        Q[:, self._i_flex], Q[:, self._i_roll] = flex[idx], cfg.arm_roll_rad
        Q[:, self._i_wflex], Q[:, self._i_wroll] = wflex[idx], 0.0
        T = self.robot.fk_batch(Q, list(dict.fromkeys(link for link, _ in self._arm_geoms)))
        for j, v in enumerate(idx):
            bs = []
            for link, g in self._arm_geoms:
                W = T[link][j] @ g.origin
                if g.kind == "box":
                    half = np.asarray(g.size, float) / 2
                elif g.kind == "cylinder":
                    half = np.array([g.radius, g.radius, g.length / 2])
                else:
                    half = np.full(3, g.radius)
                bs.append(OrientedBox(W[:3, 3] + views["shift"][v], W[:3, :3], half))
            if any(body.index.cuts(b) for b in bs):
                raised[v] = False  # the arm would cut into the person: no arm in this view
                continue
            out[v] = bs
        return raised, out

    def _random_boxes(self, body: _Body, views: dict, rng: np.random.Generator) -> tuple[np.ndarray, list]:
        cfg = self.config
        k = len(views["eye"])
        want = rng.random(k) < cfg.box_probability
        frac = cfg.box_position[0] + rng.random(k) * (cfg.box_position[1] - cfg.box_position[0])
        size = cfg.box_size_m[0] + rng.random((k, 3)) * (cfg.box_size_m[1] - cfg.box_size_m[0])
        shift = (rng.random((k, 2)) * 2 - 1) * cfg.box_shift_m
        yaw = rng.random(k) * 2 * math.pi
        out: list[list[OrientedBox]] = [[] for _ in range(k)]
        wfc = views["wfc"]
        for v in np.flatnonzero(want):
            eye = wfc[v, :3, 3]
            target = body.joints[self._look_idx[views["look"][v]]]
            c_, s_ = math.cos(yaw[v]), math.sin(yaw[v])
            axes = np.array([[c_, -s_, 0.0], [s_, c_, 0.0], [0.0, 0.0, 1.0]])
            placed = None
            for f in (frac[v], 0.6 * frac[v], 0.35 * frac[v]):  # towards the camera when it cuts into the person
                centre = eye + f * (target - eye) + shift[v, 0] * wfc[v, :3, 0] + shift[v, 1] * wfc[v, :3, 1]
                b = OrientedBox(centre, axes, size[v] / 2)
                if not b.inside(eye[None], margin=0.05)[0] and not body.index.cuts(b):
                    placed = b
                    break
            if placed is None:
                want[v] = False
            else:
                out[v] = [placed]
        return want, out

    # ---------------------------------------------------------------- one batch
    def generate(self, seed: int) -> TrainingBatch:
        """One batch: ``bodies_per_batch`` bodies x ``views_per_body`` views, from ``seed``."""
        cfg = self.config
        timer = _Timer()
        t_all = time.perf_counter()
        bodies = self._draw_bodies(int(seed), timer)
        rng_v = np.random.default_rng([seed, _STREAM_VIEW])
        rng_a = np.random.default_rng([seed, _STREAM_ARM])
        rng_b = np.random.default_rng([seed, _STREAM_BOX])
        rng_bl = np.random.default_rng([seed, _STREAM_BLANKET])
        rng_m = np.random.default_rng([seed, _STREAM_MASK])
        intr = self.intrinsics
        per_body = []
        for bi, body in enumerate(bodies):
            with timer("views"):
                views = self._views(body, rng_v)
            with timer("occluders"):
                blanket = None
                use_blanket = rng_bl.random() < cfg.blanket_probability
                cover = cfg.blanket_cover[int(rng_bl.integers(len(cfg.blanket_cover)))]
                size = (cfg.blanket_across_m[0] + rng_bl.random() * (cfg.blanket_across_m[1] - cfg.blanket_across_m[0]),
                        cfg.blanket_along_m[0] + rng_bl.random() * (cfg.blanket_along_m[1] - cfg.blanket_along_m[0]))
                if body.support == "bed" and use_blanket:
                    mattress = next(b for b in body.furniture if b.name == "bed_mattress")
                    blanket = blanket_heightfield(body.vertices, body.joints, mattress, cover, size, cfg.blanket_resolution)
                arm, arm_boxes = self._arm_boxes(body, views, rng_a)
                box, rand_boxes = self._random_boxes(body, views, rng_b)
                boxes = [a + r for a, r in zip(arm_boxes, rand_boxes)]
            with timer("bvh build"):
                meshes = [(body.vertices, self.model.faces)]
                if body.furniture:
                    tri = [b.triangles() for b in body.furniture]
                    offs = np.cumsum([0] + [len(v) for v, _ in tri[:-1]])
                    meshes.append((np.concatenate([v for v, _ in tri]), np.concatenate([f + o for (_, f), o in zip(tri, offs)])))
                if blanket is not None:
                    meshes.append(blanket)
                caster = self._casters.caster((body.support, blanket is not None), meshes)
            with timer("casts"):
                flags = _flags_from_hits(caster, views["wfc"], intr, body.keypoints, body.under_skin, boxes,
                                         JOINT_OCCLUSION_MARGIN_M)
            mask = None
            if cfg.mask_grid is not None:
                with timer("mask casts"):
                    mask = coarse_masks(caster, views["wfc"], intr, boxes, cfg.mask_grid, rng_m, cfg.mask_shift_px,
                                        cfg.mask_wobble_px, len(meshes) - 1 if blanket is not None else None,
                                        cfg.mask_bleed_probability, cfg.mask_missing_probability)
            per_body.append((bi, body, views, flags, arm, box, blanket is not None, mask))
        with timer("detector model"):
            uv_true = np.concatenate([p[3].uv for p in per_body])
            vis = np.concatenate([p[3].visible for p in per_body])
            inf = np.concatenate([p[3].in_frame for p in per_body])
            dep = np.concatenate([p[3].depth for p in per_body])
            uv_det, detected, conf = self.detector.apply(np.where(np.isfinite(uv_true), uv_true, 0.0), inf, vis, dep,
                                                         np.random.default_rng([seed, _STREAM_DETECTOR]))
        with timer("assemble"):
            batch = self._assemble(int(seed), per_body, uv_det, detected, conf)
        timer.ms["total"] = 1e3 * (time.perf_counter() - t_all)
        batch.timings = dict(timer.ms)
        return batch

    def _assemble(self, seed, per_body, uv_det, detected, conf) -> TrainingBatch:
        from scipy.spatial.transform import Rotation

        intr = self.intrinsics
        f = np.array([intr.fx, intr.fy])
        c0 = np.array([intr.cx, intr.cy])
        cols: dict[str, list] = {k: [] for k in (
            "pose", "R_cb", "phenotype", "root_cam", "height", "pitch", "roll", "kp_cam", "j_cam", "body_index",
            "support", "pose_key", "look", "dist", "az", "lift", "blanket", "arm", "box", "uv", "in_frame", "visible",
            "depth")}
        key_index = {k: i for i, k in enumerate(self.pose_keys)}
        for bi, body, views, flags, arm, box, blanket, _mask in per_body:
            wfc = views["wfc"]
            n = len(wfc)
            Rwc = wfc[:, :3, :3]
            eye = wfc[:, :3, 3]
            cols["pose"].append(np.repeat(body.pose[None], n, 0))
            cols["R_cb"].append(np.einsum("vji,jk->vik", Rwc, body.rotation))
            cols["phenotype"].append(np.repeat(body.phenotype[None], n, 0))
            cols["root_cam"].append(np.einsum("vji,vj->vi", Rwc, body.root[None] - eye))
            cols["kp_cam"].append(np.einsum("vji,vpj->vpi", Rwc, body.keypoints[None] - eye[:, None]))
            cols["j_cam"].append(np.einsum("vji,vpj->vpi", Rwc, body.joints[None] - eye[:, None]))
            cols["height"].append(eye[:, 2])
            cols["pitch"].append(np.arcsin(np.clip(Rwc[:, 2, 2], -1, 1)))
            cols["roll"].append(np.arctan2(Rwc[:, 2, 0], -Rwc[:, 2, 1]))
            cols["body_index"].append(np.full(n, bi))
            cols["support"].append(np.full(n, SUPPORTS.index(body.support)))
            cols["pose_key"].append(np.full(n, key_index[body.pose_key]))
            cols["look"].append(views["look"])
            cols["dist"].append(views["dist"])
            cols["az"].append(views["az"])
            cols["lift"].append(views["lift"])
            cols["blanket"].append(np.full(n, blanket))
            cols["arm"].append(arm)
            cols["box"].append(box)
            cols["uv"].append(flags.uv)
            cols["in_frame"].append(flags.in_frame)
            cols["visible"].append(flags.visible)
            cols["depth"].append(flags.depth)
        a = {k: np.concatenate(v) for k, v in cols.items()}
        R_cb = a["R_cb"]
        root = a["root_cam"]
        with np.errstate(divide="ignore", invalid="ignore"):
            kp_true = (a["uv"] - c0) / f
        kp_true = np.where(np.isfinite(kp_true), kp_true, 0.0)
        kp_det = np.where(detected[..., None], (uv_det - c0) / f, 0.0)
        f32 = np.float32
        return TrainingBatch(
            pose=a["pose"].astype(f32), orient_cam=Rotation.from_matrix(R_cb).as_rotvec().astype(f32),
            orient_cam_matrix=R_cb.astype(f32), phenotype=a["phenotype"].astype(f32),
            root_image=(root[:, :2] / root[:, 2:3]).astype(f32), root_log_depth=np.log(root[:, 2]).astype(f32),
            root_cam=root.astype(f32), keypoints=kp_det.astype(f32), detected=detected.astype(bool),
            confidence=conf.astype(f32), camera_height=a["height"].astype(f32), camera_pitch=a["pitch"].astype(f32),
            camera_roll=a["roll"].astype(f32), keypoints_true=kp_true.astype(f32), keypoints_depth=a["depth"].astype(f32),
            in_frame=a["in_frame"], visible=a["visible"], keypoints3d_cam=a["kp_cam"].astype(f32),
            joints3d_cam=a["j_cam"].astype(f32), body_index=a["body_index"].astype(np.int32),
            support=a["support"].astype(np.int8), pose_key=a["pose_key"].astype(np.int16),
            look_at=a["look"].astype(np.int8), distance=a["dist"].astype(f32), azimuth=a["az"].astype(f32),
            lift=a["lift"].astype(f32), blanket=a["blanket"].astype(bool), arm=a["arm"].astype(bool),
            box=a["box"].astype(bool), seed=seed, intrinsics=intr, pose_keys=self.pose_keys,
            look_at_names=tuple(self.config.look_at),
            mask=None if self.config.mask_grid is None else np.concatenate([p[7] for p in per_body]).astype(bool),
        )
