"""The world boundary: everything the closed loop may ask of a world, and what it gets back.

A world is anything that implements :class:`World`: the simulated world
(:class:`pipeline.scene.SimWorld`, ray casts only), the Blender world
(:class:`studio.world.BlenderWorld`, adds rendered RGB) and, later, a driver for a real HSR. The
loop reads nothing else from a world: a real robot's driver implements exactly this protocol
(``tests/pipeline/loop/test_world_protocol.py`` runs an episode through a world restricted to it).

What crosses the boundary is only what a robot has: images with the camera they were taken with,
LiDAR scans, touch contacts, its own kinematics, and its map of the static surroundings (furniture,
walls, a blanket it can see). The ground-truth fields of :class:`Observation` are ``None`` on a real
robot; in simulation they are used for scoring and by the simulated detector and segmenter.
Frames and units: docs/conventions.md.
"""
from __future__ import annotations

import dataclasses
from typing import Protocol, runtime_checkable

import numpy as np

from pipeline.camera import Camera
from pipeline.robot import IKResult, Obstacles, Robot, RobotState
from pipeline.sensing.measurements import LidarScan, TouchContact
from pipeline.visibility.ground_truth import GroundTruthImages, PointFlags


@dataclasses.dataclass
class Observation:
    """One camera view.

    rgb:               (H, W, 3) uint8 sRGB image (black where a world renders no pixels)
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


@runtime_checkable
class World(Protocol):
    """A world with a robot in it, as the closed loop sees it.

    robot:            the robot's description and kinematics (FK, cameras, limits, touch joints)
    robot_state:      where the robot is now
    touch_standoff_m: the palm starts its guarded move this far before a touch target [m] (default)
    touch_travel_m:   and moves at most this far along its approach [m] (default; a touch may ask
                      for its own standoff and travel)
    """

    robot: Robot
    robot_state: RobotState
    touch_standoff_m: float
    touch_travel_m: float

    def plan_view(self, eye: np.ndarray, target: np.ndarray) -> IKResult:
        """Camera IK for a viewpoint (eye (3,), target (3,), world) against the robot's map."""

    def capture(self, state: RobotState) -> Observation:
        """Move the robot to ``state`` and take an image with its head camera."""

    def scan(self, rng: np.random.Generator, state: RobotState | None = None) -> LidarScan:
        """A 2D LiDAR scan from the base at ``state`` (default: the current state)."""

    def touch(self, point: np.ndarray, approach: np.ndarray, rng: np.random.Generator,
              state: RobotState | None = None, free_joints: tuple[str, ...] | None = None,
              standoff_m: float | None = None, travel_m: float | None = None,
              ) -> tuple[TouchContact, IKResult]:
        """Drive the palm to ``point`` (3,) along the unit ``approach`` (3,) from ``state``, moving only
        ``free_joints`` (default: the arm): the palm goes to ``standoff_m`` [m] before the point
        (default ``touch_standoff_m``), then a guarded move of at most ``travel_m`` [m] (default
        ``touch_travel_m``) along its approach axis; the contact felt and the IK result."""

    def obstacles(self) -> Obstacles:
        """The IK's collision obstacles: the map and the person as the world knows them."""

    def map_meshes(self) -> list[tuple[str, np.ndarray, np.ndarray]]:
        """The robot's map of the static surroundings as (name, vertices (N, 3), faces (M, 3)):
        furniture, floor, walls, a blanket; never the person."""


def protocol_members(protocol: type = World) -> frozenset[str]:
    """The attribute and method names a protocol declares (what a world must provide)."""
    names = set(getattr(protocol, "__annotations__", {}))
    names |= {n for n, v in vars(protocol).items() if callable(v) and not n.startswith("_")}
    return frozenset(names)
