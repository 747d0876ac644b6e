"""Where is the person when the camera finds nobody? What a robot does first: look with what works.

At 0.7 m a real detector often finds no person in the start view (docs/detectors.md); the
estimate is then the prior's, placed in front of the camera at a default depth, often more than a
metre off, and the active camera searches around the wrong place. ``localise_person`` uses what
does work without the camera: the base LiDAR's legs (``detect_legs`` with the robot's map, so chair
and bed legs are not taken for legs), else the mapped furniture a person sits or lies on (a seat or a
mattress in the map within reach). Where the map says the person sits on a chair (the support the
estimator is told), the chair's seat is the place, not the legs: a seated person's legs are the shins
in front of the seat, ~0.4 m from the pelvis; the seat nearest the legs (or the robot) is taken, and
the person faces away from its backrest. ``placed_body`` turns the place into an initial body for the
estimator (neutral pose, root above the place, facing the robot or the chair's front; the estimator
then settles its priors' body there, ``CameraEstimator.fit`` with ``init`` and no image evidence).
Nothing here reads ground truth: only the scan and the map (in the studio the chair is built around
the seated body, so its seat tells where the pelvis is a little better than a real chair would:
docs/robot.md).
"""
from __future__ import annotations

import dataclasses
import math

import numpy as np
import torch

from pipeline.body.model import BodyParams
from pipeline.sensing.detections import as_support
from pipeline.sensing.leg_detector import detect_legs, map_ranges

SEAT_NAMES = ("seat", "mattress")  # mapped furniture a person may sit or lie on (by mesh name)
BACKREST_NAME = "backrest"  # a chair's backrest (by mesh name): the seated person faces away from it
BACKREST_MAX_M = 0.8  # a backrest belongs to the seat whose centre is nearest, within this [m]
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
    facing:  (2,) unit world direction the person faces (a chair's front: away from its backrest),
             or None (unknown: ``placed_body`` turns the body to the robot)
    """

    xy: np.ndarray
    source: str
    detail: dict
    facing: np.ndarray | None = None


def localise_person(world, state, rng: np.random.Generator, max_range_m: float = 2.5,
                    support=None) -> Localisation | None:
    """Localise the person from ``world``'s LiDAR scan at robot ``state`` and its map; None if
    neither the legs nor a mapped seat within ``max_range_m`` of the robot give a place.

    support: what the map says the person rests on (``Support``, "floor" or None, as the estimator's
    ``support_hint``). On a chair: the mapped seat nearest the accepted legs (none: nearest the
    robot) within range, facing away from its backrest; else (and when no seat is mapped) the legs,
    then any mapped seat or mattress."""
    meshes = static_map(world)
    scan = world.scan(rng, state=state)
    legs = detect_legs(scan, map_ranges=map_ranges(scan, meshes)).legs
    robot_xy = np.asarray(scan.world_from_sensor, dtype=np.float64)[:2, 3]
    legs = [c for c in legs if np.linalg.norm(c.center_world[:2] - robot_xy) <= max_range_m]
    best = sorted(legs, key=lambda c: -c.confidence)[:2]
    legs_xy = np.mean([c.center_world[:2] for c in best], axis=0) if best else None
    centres = [c.center_world[:2].round(3).tolist() for c in best]
    seats = _mapped(world, robot_xy, max_range_m)
    sup = as_support(support)
    chairs = [s for s in seats if s[1] == "seat"]
    if sup is not None and sup.kind == "chair" and chairs:
        ref = robot_xy if legs_xy is None else legs_xy
        d, kind, name, c = min(chairs, key=lambda s: float(np.linalg.norm(s[3] - ref)))
        detail = {"mesh": name, "distance_m": round(d, 3)}
        if centres:
            detail["legs"] = centres
        return Localisation(c, kind, detail, _chair_facing(world, c))
    if legs_xy is not None:
        return Localisation(legs_xy, "legs", {"centres": centres})
    if seats:
        d, kind, name, c = min(seats, key=lambda s: s[0])
        return Localisation(c, kind, {"mesh": name, "distance_m": round(d, 3)})
    return None


def _mapped(world, robot_xy: np.ndarray, max_range_m: float) -> list[tuple[float, str, str, np.ndarray]]:
    """(distance from the robot, kind, mesh name, (2,) centre) of each mapped seat or mattress in range."""
    seats = []
    for name, v, _ in world.map_meshes():
        kind = next((k for k in SEAT_NAMES if k in str(name).lower()), None)
        if kind is None:
            continue
        c = np.asarray(v, dtype=np.float64)[:, :2].mean(0)
        d = float(np.linalg.norm(c - robot_xy))
        if d <= max_range_m:
            seats.append((d, kind, str(name), c))
    return seats


def _chair_facing(world, seat_xy: np.ndarray) -> np.ndarray | None:
    """(2,) unit direction from the nearest mapped backrest (within ``BACKREST_MAX_M``) to the seat's
    centre: the way a person on the seat faces; None without one."""
    rests = [np.asarray(v, dtype=np.float64)[:, :2].mean(0) for name, v, _ in world.map_meshes()
             if BACKREST_NAME in str(name).lower()]
    rests = [r for r in rests if np.linalg.norm(seat_xy - r) <= BACKREST_MAX_M]
    if not rests:
        return None
    r = min(rests, key=lambda r: float(np.linalg.norm(seat_xy - r)))
    f = seat_xy - r
    n = float(np.linalg.norm(f))
    return f / n if n > 1e-6 else None


def placed_body(loc: Localisation, robot_xy: np.ndarray, dtype=torch.float32) -> BodyParams:
    """(batch 1) a neutral body with its root at ``loc.xy`` (``ROOT_HEIGHT_M`` of the source above the
    floor), facing ``loc.facing`` where known, else the robot at ``robot_xy`` (2,): the estimator's
    initialisation."""
    to_robot = np.asarray(robot_xy, dtype=np.float64) - loc.xy
    f = to_robot if loc.facing is None else np.asarray(loc.facing, dtype=np.float64)
    # a body at yaw 0 faces world -Y (docs/conventions.md): rotate -Y onto the direction it faces
    yaw = math.atan2(f[0], -f[1]) if np.linalg.norm(f) > 1e-6 else 0.0
    p = BodyParams.neutral(1, dtype)
    p.global_orient = torch.tensor([[0.0, 0.0, yaw]], dtype=dtype)
    p.transl = torch.tensor([[loc.xy[0], loc.xy[1], ROOT_HEIGHT_M[loc.source]]], dtype=dtype)
    return p
