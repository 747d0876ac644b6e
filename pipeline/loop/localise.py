"""Where is the person when the camera finds nobody? What a robot does first: look with what works.

At 0.7 m a real detector often finds no person in the start view (docs/detectors.md); the
estimate is then the prior's, placed in front of the camera at a default depth, often more than a
metre off, and the active camera searches around the wrong place. ``localise_person`` uses what
does work without the camera: the base LiDAR's legs (``detect_legs`` with the robot's map, so chair
and bed legs are not taken for legs), else the mapped furniture a person sits or lies on (a seat or a
mattress in the map within reach). ``placed_body`` turns the place into an initial body for the
estimator (neutral pose, root above the place, facing the robot). Nothing here reads ground truth.
"""
from __future__ import annotations

import dataclasses
import math

import numpy as np
import torch

from pipeline.body.model import BodyParams
from pipeline.sensing.leg_detector import detect_legs, map_ranges

SEAT_NAMES = ("seat", "mattress")  # mapped furniture a person may sit or lie on (by mesh name)
ROOT_HEIGHT_M = {"legs": 0.95, "seat": 0.55, "mattress": 0.75}  # initial root height above the floor


def static_map(world) -> list[tuple[np.ndarray, np.ndarray]]:
    """The robot's map of static surroundings for the leg detector: ``world.map_meshes()`` without
    any blanket (cloth moves with the person; a map does not hold it). (vertices, faces) pairs."""
    return [(v, f) for name, v, f in world.map_meshes() if "blanket" not in str(name).lower()]


@dataclasses.dataclass(frozen=True)
class Localisation:
    """Where the person probably is.

    xy:      (2,) world position [m] of the person's root
    source:  "legs" (the LiDAR's accepted leg clusters) or "seat" / "mattress" (a mapped surface)
    detail:  what was used (the leg centres, or the furniture mesh's name)
    """

    xy: np.ndarray
    source: str
    detail: dict


def localise_person(world, state, rng: np.random.Generator, max_range_m: float = 2.5) -> Localisation | None:
    """Localise the person from ``world``'s LiDAR scan at robot ``state`` and its map; None if
    neither the legs nor a mapped seat within ``max_range_m`` of the robot give a place."""
    meshes = static_map(world)
    scan = world.scan(rng, state=state)
    legs = detect_legs(scan, map_ranges=map_ranges(scan, meshes)).legs
    robot_xy = np.asarray(scan.world_from_sensor, dtype=np.float64)[:2, 3]
    legs = [c for c in legs if np.linalg.norm(c.center_world[:2] - robot_xy) <= max_range_m]
    if legs:
        best = sorted(legs, key=lambda c: -c.confidence)[:2]
        xy = np.mean([c.center_world[:2] for c in best], axis=0)
        return Localisation(xy, "legs", {"centres": [c.center_world[:2].round(3).tolist() for c in best]})
    seats = []
    for name, v, _ in world.map_meshes():
        kind = next((k for k in SEAT_NAMES if k in str(name).lower()), None)
        if kind is None:
            continue
        c = np.asarray(v, dtype=np.float64)[:, :2].mean(0)
        d = float(np.linalg.norm(c - robot_xy))
        if d <= max_range_m:
            seats.append((d, kind, str(name), c))
    if seats:
        d, kind, name, c = min(seats, key=lambda s: s[0])
        return Localisation(c, kind, {"mesh": name, "distance_m": round(d, 3)})
    return None


def placed_body(loc: Localisation, robot_xy: np.ndarray, dtype=torch.float32) -> BodyParams:
    """(batch 1) a neutral body with its root at ``loc.xy`` (``ROOT_HEIGHT_M`` of the source above the
    floor), facing the robot at ``robot_xy`` (2,): the estimator's initialisation."""
    to_robot = np.asarray(robot_xy, dtype=np.float64) - loc.xy
    # a body at yaw 0 faces world -Y (docs/conventions.md): rotate -Y onto the direction to the robot
    yaw = math.atan2(to_robot[0], -to_robot[1]) if np.linalg.norm(to_robot) > 1e-6 else 0.0
    p = BodyParams.neutral(1, dtype)
    p.global_orient = torch.tensor([[0.0, 0.0, yaw]], dtype=dtype)
    p.transl = torch.tensor([[loc.xy[0], loc.xy[1], ROOT_HEIGHT_M[loc.source]]], dtype=dtype)
    return p
