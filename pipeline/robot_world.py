"""What the closed loop needs from a world with a robot in it: the typed boundary between the
pipeline's active measurement and whatever executes it (``studio.world.BlenderWorld`` here, a real
HSR driver later). Nothing here imports Blender.

The loop only ever sees what a real robot would: images with the camera they were taken with,
LiDAR scans, touch contacts, its own kinematics, and its map of the static surroundings (furniture,
walls, a blanket it can see). Ground truth (``Observation.gt`` etc.) is used only for scoring.
"""
from __future__ import annotations

from typing import Protocol

import numpy as np

from pipeline.measurements import LidarScan, TouchContact
from pipeline.observation import Observation


class RobotWorld(Protocol):
    """A world the loop can act in.

    robot:        ``pipeline.robot.Robot`` (description + kinematics)
    robot_state:  the robot's current ``RobotState``
    """

    robot: object
    robot_state: object

    def plan_view(self, eye: np.ndarray, target: np.ndarray):
        """Camera IK for a viewpoint (eye (3,), target (3,)) against the robot's map: ``IKResult``."""

    def capture(self, state) -> Observation:
        """Move the robot to ``state`` and take an image with its head camera."""

    def scan(self, rng: np.random.Generator, state=None) -> LidarScan:
        """A 2D LiDAR scan from the base at ``state`` (default: the current state)."""

    def touch(self, point: np.ndarray, approach: np.ndarray, rng: np.random.Generator, state=None,
              free_joints=None) -> tuple[TouchContact, object]:
        """Drive the palm to ``point`` along ``approach``; (contact, IKResult)."""

    def map_meshes(self) -> list[tuple[str, np.ndarray, np.ndarray]]:
        """The robot's map of the static surroundings (name, vertices, faces): no person in it."""
