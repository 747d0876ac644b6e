"""What a 2D person detector reports, and the evidence the camera estimator fits to.

``Detection2D``: COCO-17 keypoints in pixels (``skeleton.COCO_KEYPOINT_NAMES`` order, pixel centres
at integer coordinates, see docs/conventions.md) with per-keypoint confidence in [0, 1] (0 = not
detected). ``Evidence``: a detection, an optional person silhouette and the (known) camera.
"""
from __future__ import annotations

import dataclasses
import math
from typing import Protocol

import numpy as np

from pipeline.body import skeleton
from pipeline.camera import Camera

NUM_KEYPOINTS = len(skeleton.COCO_KEYPOINT_NAMES)


@dataclasses.dataclass(frozen=True)
class Detection2D:
    """One person's 2D keypoints in one image.

    detector:      name of the detector that made it (e.g. "simulated")
    keypoints_uv:  (17, 2) float pixels (u = column, v = row), COCO order; undefined where confidence is 0
    confidence:    (17,) in [0, 1]; 0 = not detected
    person_found:  False when the detector saw nobody (then every confidence is 0)
    message:       a human-readable note ("ok", "no person found", ...)
    image_size:    (W, H) of the image
    """

    detector: str
    keypoints_uv: np.ndarray
    confidence: np.ndarray
    person_found: bool
    message: str
    image_size: tuple[int, int]

    def __post_init__(self):
        uv = np.asarray(self.keypoints_uv, dtype=np.float64).reshape(NUM_KEYPOINTS, 2)
        c = np.asarray(self.confidence, dtype=np.float64).reshape(NUM_KEYPOINTS)
        if np.any(c < 0) or np.any(c > 1) or not np.all(np.isfinite(c)):
            raise ValueError(f"Detection2D: confidence must lie in [0, 1], got {c}")
        uv = np.where(c[:, None] > 0, uv, 0.0)
        if not np.all(np.isfinite(uv)):
            raise ValueError("Detection2D: detected keypoints must have finite pixel coordinates")
        object.__setattr__(self, "keypoints_uv", uv)
        object.__setattr__(self, "confidence", c)
        object.__setattr__(self, "image_size", (int(self.image_size[0]), int(self.image_size[1])))

    @property
    def detected(self) -> np.ndarray:
        """(17,) bool: confidence > 0."""
        return self.confidence > 0

    @staticmethod
    def empty(detector: str, image_size: tuple[int, int], message: str = "no person found") -> "Detection2D":
        return Detection2D(
            detector, np.zeros((NUM_KEYPOINTS, 2)), np.zeros(NUM_KEYPOINTS), False, message, image_size
        )


class Detector(Protocol):
    """Anything that finds a person's COCO keypoints in an observation (``pipeline.sensing.world``)."""

    name: str

    def detect(self, observation) -> Detection2D: ...


@dataclasses.dataclass(frozen=True)
class Evidence:
    """What the camera estimator fits to.

    detection:  the 2D keypoints
    camera:     the camera the image was taken with (known: the robot knows where its camera is)
    silhouette: optional (H, W) bool person mask
    occluders:  optional (H, W) bool mask of pixels where something else (robot, blanket, furniture)
                is in front: model vertices projecting there are not required to be in the silhouette
    """

    detection: Detection2D
    camera: Camera
    silhouette: np.ndarray | None = None
    occluders: np.ndarray | None = None

    def __post_init__(self):
        w, h = self.camera.intrinsics.width, self.camera.intrinsics.height
        if tuple(self.detection.image_size) != (w, h):
            raise ValueError(f"Evidence: detection image size {self.detection.image_size} != camera's {(w, h)}")
        for name in ("silhouette", "occluders"):
            m = getattr(self, name)
            if m is not None:
                m = np.asarray(m, dtype=bool)
                if m.shape != (h, w):
                    raise ValueError(f"Evidence: {name} must have shape {(h, w)}, got {m.shape}")
                object.__setattr__(self, name, m)


SUPPORT_KINDS = ("floor", "chair", "bed")


@dataclasses.dataclass(frozen=True)
class Support:
    """What the robot's map says the person rests on: the estimator's support term.

    kind:     "floor" (standing: the feet on the plane z = 0), "chair" (sitting: the buttocks and
              thighs on the seat's top, the feet on the floor) or "bed" (lying: the body's lowest
              surface on the mattress's top)
    height_m: the world height [m] of the seat's or mattress's top surface, read from the map's
              furniture (0 for the floor). Only the height: the furniture's footprint is not given
              to the estimator (the studio centres the bed under the body, so its footprint would
              tell where the person is).
    place_xy: None, or (2,) world (x, y) [m] where the robot localised the person before the
              image was read (``pipeline.loop.localise``: the LiDAR's legs, or the mapped seat of
              a chair the person sits on): the estimator's soft prior on the root's horizontal
              position, a Gaussian of ``place_sigma_m`` per axis (the "place" term).
    place_sigma_m: that Gaussian's std [m].
    facing_xy: None, or (2,) the world direction the person faces as the map tells it (a chair's
              front, away from its backrest: ``pipeline.loop.localise``), stored as a unit vector:
              the estimator's soft prior on the body's heading (the "facing" term,
              |front_xy - facing_xy| / facing_sigma_rad, front_xy the body's horizontal front).
    facing_sigma_rad: that prior's scale [rad] (for small angles, the heading's std).
    """

    kind: str
    height_m: float = 0.0
    place_xy: tuple[float, float] | None = None
    place_sigma_m: float = 0.1
    facing_xy: tuple[float, float] | None = None
    facing_sigma_rad: float = 0.5

    def __post_init__(self):
        if self.kind not in SUPPORT_KINDS:
            raise ValueError(f"Support.kind must be one of {SUPPORT_KINDS}, got {self.kind!r}")
        h = float(self.height_m)
        if not np.isfinite(h) or not 0.0 <= h <= 2.0:
            raise ValueError(f"Support.height_m must be a height in [0, 2] m, got {self.height_m!r}")
        if self.kind == "floor" and h != 0.0:
            raise ValueError(f"Support.height_m: the floor is at 0, got {h}")
        object.__setattr__(self, "height_m", h)
        if self.place_xy is not None:
            xy = np.asarray(self.place_xy, dtype=np.float64)
            if xy.shape != (2,) or not np.isfinite(xy).all():
                raise ValueError(f"Support.place_xy must be a finite world (x, y) in metres, got {self.place_xy!r}")
            object.__setattr__(self, "place_xy", (float(xy[0]), float(xy[1])))
        s = self.place_sigma_m
        if isinstance(s, bool) or not isinstance(s, (int, float)) or not (math.isfinite(s) and s > 0):
            raise ValueError(f"Support.place_sigma_m must be a positive number of metres, got {s!r}")
        object.__setattr__(self, "place_sigma_m", float(s))
        if self.facing_xy is not None:
            f = np.asarray(self.facing_xy, dtype=np.float64)
            n = float(np.linalg.norm(f)) if f.shape == (2,) and np.isfinite(f).all() else 0.0
            if not n > 1e-9:
                raise ValueError(f"Support.facing_xy must be a finite, non-zero world (x, y) direction, got {self.facing_xy!r}")
            object.__setattr__(self, "facing_xy", (float(f[0] / n), float(f[1] / n)))
        s = self.facing_sigma_rad
        if isinstance(s, bool) or not isinstance(s, (int, float)) or not (math.isfinite(s) and s > 0):
            raise ValueError(f"Support.facing_sigma_rad must be a positive angle in radians, got {s!r}")
        object.__setattr__(self, "facing_sigma_rad", float(s))


def as_support(hint) -> Support | None:
    """``None`` -> None; "floor" -> ``Support("floor")``; a ``Support`` -> itself; else ValueError."""
    if hint is None or isinstance(hint, Support):
        return hint
    if hint == "floor":
        return Support("floor")
    raise ValueError(f"support_hint must be None, 'floor' or a Support, got {hint!r}")
