"""Placing the body on its support (floor, chair seat, mattress) and sizing the furniture (numpy).

Everything here is geometry on the posed body in its body frame (+Z up, facing -Y, see
docs/conventions.md); the result is the global rotation and translation of the body and the
furniture as boxes in the world frame. The body touches its support exactly: the lowest vertex
of the supported region lies on the support surface (no floating, no sinking), and
:func:`penetration_depth` checks that nothing else sinks into the floor or the furniture.
"""
from __future__ import annotations

import dataclasses
import math

import numpy as np

from pipeline.body import skeleton

PID = skeleton.BODY_PART_IDS
SEAT_PARTS = [PID["pelvis"], PID["thigh.L"], PID["thigh.R"]]
FOOT_PARTS = [PID["foot.L"], PID["foot.R"]]
SHIN_PARTS = [PID["shin.L"], PID["shin.R"]]
BACK_PARTS = [PID["pelvis"], PID["torso"]]
SEAT_THICKNESS = 0.04
MATTRESS_THICKNESS = 0.20


class PlacementError(ValueError):
    """The body cannot rest on the requested support (message names the setting)."""


@dataclasses.dataclass(frozen=True)
class Box:
    """An axis-aligned box in a frame rotated by ``yaw_rad`` about world Z: centre (3,), size (3,) [m]."""

    name: str
    center: tuple[float, float, float]
    size: tuple[float, float, float]
    yaw_rad: float = 0.0

    def world_from_box(self) -> np.ndarray:
        c, s = math.cos(self.yaw_rad), math.sin(self.yaw_rad)
        T = np.eye(4)
        T[:3, :3] = [[c, -s, 0], [s, c, 0], [0, 0, 1]]
        T[:3, 3] = self.center
        return T

    def triangles(self) -> tuple[np.ndarray, np.ndarray]:
        """Vertices (8, 3) in the world and faces (12, 3), outward-facing."""
        corners = np.array([[x, y, z] for x in (-0.5, 0.5) for y in (-0.5, 0.5) for z in (-0.5, 0.5)])
        local = corners * np.asarray(self.size)
        T = self.world_from_box()
        verts = local @ T[:3, :3].T + T[:3, 3]
        faces = np.array(
            [[0, 1, 3], [0, 3, 2], [4, 6, 7], [4, 7, 5], [0, 4, 5], [0, 5, 1],
             [2, 3, 7], [2, 7, 6], [0, 2, 6], [0, 6, 4], [1, 5, 7], [1, 7, 3]]
        )
        return verts, faces

    def inside_depth(self, points: np.ndarray) -> np.ndarray:
        """(N,) how deep each world point lies inside the box [m] (<= 0 outside)."""
        T = self.world_from_box()
        local = (np.asarray(points) - T[:3, 3]) @ T[:3, :3]
        half = np.asarray(self.size) / 2
        return np.min(half - np.abs(local), axis=1)


@dataclasses.dataclass(frozen=True)
class Placement:
    """world_from_body rotation (3, 3) and translation (3,); furniture boxes; support surface height."""

    rotation: np.ndarray
    translation: np.ndarray
    support: str
    support_height: float
    furniture: tuple[Box, ...]
    seat_height: float | None = None

    def to_world(self, points_body: np.ndarray) -> np.ndarray:
        return np.asarray(points_body) @ self.rotation.T + self.translation


def rot_z(yaw: float) -> np.ndarray:
    c, s = math.cos(yaw), math.sin(yaw)
    return np.array([[c, -s, 0.0], [s, c, 0.0], [0.0, 0.0, 1.0]])


def rot_x(a: float) -> np.ndarray:
    c, s = math.cos(a), math.sin(a)
    return np.array([[1.0, 0.0, 0.0], [0.0, c, -s], [0.0, s, c]])


# Lying on the back: the body frame's up (+Z) goes to world +Y and its front (-Y) to world +Z.
SUPINE = rot_x(-math.pi / 2)


def _yawed(boxes: list[Box], yaw: float, offset: np.ndarray) -> tuple[Box, ...]:
    R = rot_z(yaw)
    out = []
    for b in boxes:
        c = R @ np.asarray(b.center) + offset
        out.append(Box(b.name, tuple(float(x) for x in c), b.size, yaw))
    return tuple(out)


def place_on_floor(vertices: np.ndarray, position_xy, yaw: float) -> Placement:
    R = rot_z(yaw)
    z_min = float((vertices @ R.T)[:, 2].min())
    t = np.array([position_xy[0], position_xy[1], -z_min])
    return Placement(R, t, "floor", 0.0, ())


def place_on_chair(
    vertices: np.ndarray,
    vertex_parts: np.ndarray,
    position_xy,
    yaw: float,
    seat_height: float | str = "auto",
    seat_size=(0.46, 0.46),
    backrest_height: float = 0.45,
) -> Placement:
    """Seat under the buttocks and thighs, backrest behind the back, feet on the floor when 'auto'."""
    depth, width = seat_size
    seat_v = vertices[np.isin(vertex_parts, SEAT_PARTS)]
    z_low = seat_v[:, 2].min()
    low = seat_v[seat_v[:, 2] < z_low + 0.05]
    y_back = float(low[:, 1].max())  # back of the buttocks (+Y is behind the person)
    # the seat is no wider than the thighs (hands hanging beside it stay clear) ...
    width = min(width, 2.0 * float(np.abs(low[:, 0]).max()) + 0.04)
    # ... and ends in front behind the calves that hang below it
    shins = vertices[np.isin(vertex_parts, SHIN_PARTS)]
    calves = shins[shins[:, 2] < z_low]
    y_front = y_back - depth
    if len(calves):
        y_front = max(y_front, float(calves[:, 1].max()) + 0.01)
    in_seat = (
        (np.abs(seat_v[:, 0]) <= width / 2) & (seat_v[:, 1] >= y_front) & (seat_v[:, 1] <= y_back + 0.02)
    )
    if not in_seat.any():
        raise PlacementError("chair.seat_size: no part of the pelvis or thighs lies over the seat")
    z_contact = float(seat_v[in_seat, 2].min())
    z_feet = float(vertices[np.isin(vertex_parts, FOOT_PARTS), 2].min())
    if seat_height == "auto":
        h = z_contact - z_feet
        if not 0.25 <= h <= 0.75:
            raise PlacementError(f"chair.seat_height: 'auto' gives {h:.3f} m for this pose, outside 0.25-0.75 m")
    else:
        h = float(seat_height)
        sink = (z_contact - z_feet) - h
        if sink > 0.005:
            raise PlacementError(
                f"chair.seat_height: {h} m is too low for this pose, the feet would sink {100 * sink:.1f} cm "
                "into the floor (use 'auto')"
            )
    # backrest: behind the torso between the seat and the top of the backrest
    back_v = vertices[np.isin(vertex_parts, BACK_PARTS)]
    band = back_v[(back_v[:, 2] > z_contact + 0.05) & (back_v[:, 2] < z_contact + backrest_height)]
    y_rest = max(y_back, float(band[:, 1].max()) if len(band) else y_back) + 0.01
    t_z = h - z_contact
    top = h
    th = SEAT_THICKNESS
    seat_len = y_rest - y_front
    boxes = [Box("chair_seat", (0.0, (y_front + y_rest) / 2, top - th / 2), (width, seat_len, th))]
    leg = 0.04
    for sx in (-1, 1):
        for y in (y_front + leg / 2, y_rest - leg / 2):
            boxes.append(Box("chair_leg", (sx * (width / 2 - leg / 2), y, (top - th) / 2), (leg, leg, top - th)))
    rest_th = 0.03
    boxes.append(
        Box(
            "chair_backrest",
            (0.0, y_rest + rest_th / 2, top + 0.05 + (backrest_height - 0.05) / 2),
            (width, rest_th, backrest_height - 0.05),
        )
    )
    for sx in (-1, 1):
        boxes.append(
            Box("chair_post", (sx * (width / 2 - leg / 2), y_rest + rest_th / 2, top + 0.025), (leg, rest_th, 0.05))
        )
    offset = np.array([position_xy[0], position_xy[1], 0.0])
    R = rot_z(yaw)
    t = R @ np.array([0.0, 0.0, t_z]) + offset
    return Placement(R, t, "chair", h, _yawed(boxes, yaw, offset), seat_height=h)


def place_on_bed(
    vertices: np.ndarray, position_xy, yaw: float, bed_height: float = 0.5, bed_size=(0.95, 2.05)
) -> Placement:
    """Supine on a mattress whose top is at ``bed_height``; the bed is centred under the body and
    made longer than ``bed_size`` when the body (arms above the head) would not fit."""
    width, length = bed_size
    v = vertices @ SUPINE.T
    z_min = float(v[:, 2].min())
    cx = 0.5 * (v[:, 0].min() + v[:, 0].max())
    cy = 0.5 * (v[:, 1].min() + v[:, 1].max())
    extent = v[:, 1].max() - v[:, 1].min()
    length = max(length, float(extent) + 0.10)  # the bed grows to hold e.g. arms stretched above the head
    mt = MATTRESS_THICKNESS
    frame_h = bed_height - mt
    boxes = [
        Box("bed_mattress", (cx, cy, bed_height - mt / 2), (width, length, mt)),
        Box("bed_frame", (cx, cy, frame_h / 2), (width + 0.06, length + 0.06, frame_h)),
        Box("bed_headboard", (cx, cy + length / 2 + 0.06, (bed_height + 0.45) / 2), (width + 0.06, 0.06, bed_height + 0.45)),
    ]
    R = rot_z(yaw) @ SUPINE
    # the body root goes to position_xy shifted so that the bed centre sits at position_xy
    t = rot_z(yaw) @ np.array([-cx, -cy, bed_height - z_min]) + np.array([position_xy[0], position_xy[1], 0.0])
    boxes_world = _yawed(
        [Box(b.name, (b.center[0] - cx, b.center[1] - cy, b.center[2]), b.size) for b in boxes],
        yaw,
        np.array([position_xy[0], position_xy[1], 0.0]),
    )
    return Placement(R, t, "bed", bed_height, boxes_world)


def penetration_depth(vertices_world: np.ndarray, placement: Placement) -> float:
    """Deepest intrusion of any body vertex into the floor or a furniture box [m] (0 if none)."""
    worst = max(0.0, float(-vertices_world[:, 2].min()))
    for box in placement.furniture:
        worst = max(worst, float(box.inside_depth(vertices_world).max()))
    return worst


def support_gap(vertices_world: np.ndarray, vertex_parts: np.ndarray, placement: Placement) -> float:
    """Height of the lowest supported vertex above its support surface [m] (0 = touching)."""
    if placement.support == "chair":
        v = vertices_world[np.isin(vertex_parts, SEAT_PARTS)]
        seat = next(b for b in placement.furniture if b.name == "chair_seat")
        over = seat.inside_depth(np.c_[v[:, :2], np.full(len(v), seat.center[2])]) > -1e-9
        return float(v[over, 2].min() - placement.support_height)
    return float(vertices_world[:, 2].min() - placement.support_height)
