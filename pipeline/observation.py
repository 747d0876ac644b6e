"""What a world returns when the pipeline looks: the typed boundary between studio/ and pipeline/.

A world is anything that implements :class:`World` (the Blender studio here; a real robot later).
"""
from __future__ import annotations

import dataclasses
from typing import Protocol

import numpy as np

from pipeline.camera import Camera
from pipeline.ground_truth import GroundTruthImages, PointFlags


@dataclasses.dataclass
class Observation:
    """One camera view.

    rgb:               (H, W, 3) uint8 sRGB image
    camera:            the camera it was taken with (K, world_from_camera)
    gt:                exact per-pixel passes (depth, instance, parts); None on a real robot
    vertex_visibility: (V,) bool, ground truth; None on a real robot
    joints, keypoints: projections and flags of the evaluation joints / COCO keypoints (ground truth)
    timings:           seconds spent, by stage (e.g. "rgb", "gt")
    """

    rgb: np.ndarray
    camera: Camera
    gt: GroundTruthImages | None = None
    vertex_visibility: np.ndarray | None = None
    joints: PointFlags | None = None
    keypoints: PointFlags | None = None
    timings: dict[str, float] = dataclasses.field(default_factory=dict)


class World(Protocol):
    """The pipeline's view of a world: it can be looked at from a camera."""

    def observe(self, camera: Camera) -> Observation: ...
