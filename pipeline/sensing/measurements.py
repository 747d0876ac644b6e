"""Sensor measurements at the boundary between the world and the pipeline (numpy, no simulation).

The same types come from the studio's simulated sensors (``pipeline.scene.sensors``) and from a real robot.
Ground-truth fields (``hit_instance``, ``point_true``) are optional: a real robot leaves them None.
Frames and units: docs/conventions.md ("Sensors").
"""
from __future__ import annotations

import dataclasses
import math
from typing import Optional

import numpy as np

# codes of SurfacePoints.source
SOURCE_CODES: dict[str, int] = {"touch": 0, "lidar": 1}


def _f64(a) -> np.ndarray:
    return np.asarray(a, dtype=np.float64)


@dataclasses.dataclass
class LidarScan:
    """One sweep of a planar (2D) LiDAR.

    angles:            (N,) beam angles [rad] in the sensor frame (x forward, y left, z up;
                       0 = +x, counter-clockwise positive), increasing
    ranges:            (N,) measured range along the beam [m], nan where there is no return
    valid:             (N,) bool, a return within the sensor's range limits
    world_from_sensor: (4, 4) the sensor frame in the world
    points_world:      (N, 3) the returns in the world [m], nan where invalid
    hit_instance:      optional ground truth (N,) int: ``INSTANCE_IDS`` of the first surface on each
                       beam's ray (whether or not the return was kept), -1 where the ray hit nothing
    """

    angles: np.ndarray
    ranges: np.ndarray
    valid: np.ndarray
    world_from_sensor: np.ndarray
    points_world: np.ndarray
    hit_instance: Optional[np.ndarray] = None

    @staticmethod
    def from_ranges(
        angles: np.ndarray,
        ranges: np.ndarray,
        world_from_sensor: np.ndarray = np.eye(4),
        range_limits: tuple[float, float] = (0.0, math.inf),
        valid: Optional[np.ndarray] = None,
        hit_instance: Optional[np.ndarray] = None,
    ) -> "LidarScan":
        """A scan from raw ranges (a real driver's message): invalid where not finite, outside
        ``range_limits`` or where ``valid`` is False; the world points follow from the pose."""
        angles = _f64(angles).reshape(-1)
        ranges = _f64(ranges).reshape(-1).copy()
        if ranges.shape != angles.shape:
            raise ValueError(f"angles {angles.shape} and ranges {ranges.shape} differ")
        with np.errstate(invalid="ignore"):
            ok = np.isfinite(ranges) & (ranges >= range_limits[0]) & (ranges <= range_limits[1])
        if valid is not None:
            ok &= np.asarray(valid, dtype=bool).reshape(-1)
        ranges[~ok] = np.nan
        T = _f64(world_from_sensor)
        d_sensor = np.stack([np.cos(angles), np.sin(angles), np.zeros_like(angles)], 1)
        pts = T[:3, 3] + (ranges[:, None] * d_sensor) @ T[:3, :3].T
        pts[~ok] = np.nan
        hi = None if hit_instance is None else np.asarray(hit_instance, dtype=np.int64).reshape(-1)
        return LidarScan(angles, ranges, ok, T.copy(), pts, hi)

    @property
    def num_beams(self) -> int:
        return int(self.angles.shape[0])

    @property
    def sensor_position(self) -> np.ndarray:
        return np.asarray(self.world_from_sensor)[:3, 3].copy()

    @property
    def points_sensor_xy(self) -> np.ndarray:
        """(N, 2) returns in the sensor's x-y plane [m], nan where invalid."""
        r = np.where(self.valid, self.ranges, np.nan)
        return np.stack([r * np.cos(self.angles), r * np.sin(self.angles)], 1)

    def sensor_xy_to_world(self, xy: np.ndarray) -> np.ndarray:
        """(K, 2) points of the sensor plane -> (K, 3) world points."""
        xy = _f64(xy).reshape(-1, 2)
        T = _f64(self.world_from_sensor)
        p = np.concatenate([xy, np.zeros((len(xy), 1))], 1)
        return p @ T[:3, :3].T + T[:3, 3]

    def to_npz_dict(self) -> dict[str, np.ndarray]:
        d = {
            "angles": np.asarray(self.angles, np.float64),
            "ranges": np.asarray(self.ranges, np.float64),
            "valid": np.asarray(self.valid, bool),
            "world_from_sensor": np.asarray(self.world_from_sensor, np.float64),
            "points_world": np.asarray(self.points_world, np.float64),
        }
        if self.hit_instance is not None:
            d["hit_instance"] = np.asarray(self.hit_instance, np.int64)
        return d

    @staticmethod
    def from_npz_dict(d) -> "LidarScan":
        """Inverse of :meth:`to_npz_dict` (a dict or an opened ``np.load`` archive)."""
        keys = set(d.keys()) if hasattr(d, "keys") else set(d.files)
        return LidarScan(
            angles=np.asarray(d["angles"], np.float64),
            ranges=np.asarray(d["ranges"], np.float64),
            valid=np.asarray(d["valid"], bool),
            world_from_sensor=np.asarray(d["world_from_sensor"], np.float64),
            points_world=np.asarray(d["points_world"], np.float64),
            hit_instance=np.asarray(d["hit_instance"], np.int64) if "hit_instance" in keys else None,
        )


def _json_vec(v) -> Optional[list]:
    if v is None:
        return None
    a = np.asarray(v, dtype=np.float64).reshape(-1)
    return [None if not math.isfinite(x) else float(x) for x in a]


@dataclasses.dataclass
class TouchContact:
    """The result of one touch: the palm moved along ``approach`` until the wrist force sensor felt
    a surface, or until it ran out of travel.

    success:      a surface was felt
    reason:       "contact", or why there was none (one line, e.g. "nothing within reach along the
                  approach (0.20 m)")
    point:        (3,) measured (noisy) world contact point [m], nan on failure
    normal:       (3,) unit outward normal of the felt surface, facing the palm (against the
                  approach), nan on failure
    approach:     (3,) unit direction the palm moved
    travel_m:     how far the palm moved [m] (to the contact, or the full travel on failure)
    point_true:   optional ground truth (3,): the noise-free contact point
    hit_instance: optional ground truth: ``INSTANCE_IDS`` of what was felt (-1 none)
    """

    success: bool
    reason: str
    point: np.ndarray
    normal: np.ndarray
    approach: np.ndarray
    travel_m: float
    point_true: Optional[np.ndarray] = None
    hit_instance: Optional[int] = None

    def to_dict(self) -> dict:
        """JSON-ready (nan -> None)."""
        return {
            "success": bool(self.success),
            "reason": str(self.reason),
            "point": _json_vec(self.point),
            "normal": _json_vec(self.normal),
            "approach": _json_vec(self.approach),
            "travel_m": float(self.travel_m),
            "point_true": _json_vec(self.point_true),
            "hit_instance": None if self.hit_instance is None else int(self.hit_instance),
        }

    @staticmethod
    def from_dict(d: dict) -> "TouchContact":
        def vec(x):
            return None if x is None else np.array([np.nan if v is None else v for v in x], dtype=np.float64)

        return TouchContact(
            success=bool(d["success"]), reason=str(d["reason"]), point=vec(d["point"]),
            normal=vec(d["normal"]), approach=vec(d["approach"]), travel_m=float(d["travel_m"]),
            point_true=vec(d.get("point_true")), hit_instance=d.get("hit_instance"),
        )


@dataclasses.dataclass
class SurfacePoints:
    """Measured points on the (clothed / covered) body surface, passed on for fusion.

    points:  (K, 3) world [m]
    source:  (K,) str, "touch" or "lidar" (``codes`` gives ``SOURCE_CODES``)
    sigma_m: (K,) isotropic position uncertainty (1 sigma) of each point [m]
    """

    points: np.ndarray
    source: np.ndarray
    sigma_m: np.ndarray

    def __post_init__(self):
        self.points = _f64(self.points).reshape(-1, 3)
        self.source = np.asarray(self.source, dtype="<U8").reshape(-1)
        self.sigma_m = _f64(self.sigma_m).reshape(-1)
        if not (len(self.points) == len(self.source) == len(self.sigma_m)):
            raise ValueError("points, source and sigma_m must have the same length")
        bad = set(self.source.tolist()) - set(SOURCE_CODES)
        if bad:
            raise ValueError(f"unknown source(s) {sorted(bad)}; expected one of {', '.join(SOURCE_CODES)}")

    def __len__(self) -> int:
        return len(self.points)

    @property
    def codes(self) -> np.ndarray:
        return np.array([SOURCE_CODES[s] for s in self.source], dtype=np.int64)

    def of(self, source: str) -> "SurfacePoints":
        m = self.source == source
        return SurfacePoints(self.points[m], self.source[m], self.sigma_m[m])

    def to_npz_dict(self) -> dict[str, np.ndarray]:
        return {"points": self.points, "source_code": self.codes, "sigma_m": self.sigma_m}

    @staticmethod
    def from_npz_dict(d) -> "SurfacePoints":
        names = {v: k for k, v in SOURCE_CODES.items()}
        src = [names[int(c)] for c in np.asarray(d["source_code"]).reshape(-1)]
        return SurfacePoints(np.asarray(d["points"]), np.array(src, dtype="<U8"), np.asarray(d["sigma_m"]))


def surface_points(
    scan: Optional[LidarScan],
    leg_mask: Optional[np.ndarray],
    contacts: list[TouchContact] = (),
    lidar_sigma_m: float = 0.02,
    touch_sigma_m: float = 0.02,
) -> SurfacePoints:
    """Accepted LiDAR leg returns (``scan.points_world[leg_mask & scan.valid]``) and the measured
    points of successful touches, with their 1-sigma position uncertainties."""
    pts, src, sig = [], [], []
    if scan is not None and leg_mask is not None:
        m = np.asarray(leg_mask, bool) & np.asarray(scan.valid, bool)
        p = np.asarray(scan.points_world)[m]
        pts.append(p)
        src += ["lidar"] * len(p)
        sig.append(np.full(len(p), float(lidar_sigma_m)))
    for c in contacts:
        if c.success:
            pts.append(np.asarray(c.point, np.float64).reshape(1, 3))
            src.append("touch")
            sig.append(np.array([float(touch_sigma_m)]))
    if not pts:
        return SurfacePoints(np.zeros((0, 3)), np.zeros(0, "<U8"), np.zeros(0))
    return SurfacePoints(np.concatenate(pts), np.array(src, dtype="<U8"), np.concatenate(sig))


@dataclasses.dataclass(frozen=True)
class FreeSpaceCapsule:
    """A swept volume known to be free of the person (a touch that met nothing: the palm's path).

    start, end: (3,) world points [m], the axis of the sweep (start may equal end: a sphere)
    radius:     [m] > 0, half the swept width (the HSR palm ~0.04)

    Fusion (``pipeline.estimation.fusion.fuse(..., free_space=[...])``) penalises sample surfaces
    that cross it.
    """

    start: np.ndarray
    end: np.ndarray
    radius: float

    def __post_init__(self):
        for name in ("start", "end"):
            v = _f64(getattr(self, name))
            if v.shape != (3,) or not np.isfinite(v).all():
                raise ValueError(f"FreeSpaceCapsule.{name}: expected a finite (3,) point [m] (got {getattr(self, name)!r})")
            object.__setattr__(self, name, v)
        r = float(self.radius)
        if not (math.isfinite(r) and r > 0):
            raise ValueError(f"FreeSpaceCapsule.radius: expected a finite radius > 0 [m] (got {self.radius!r})")
        object.__setattr__(self, "radius", r)

    def distance(self, points: np.ndarray) -> np.ndarray:
        """(N,) signed distance [m] of points (N, 3) to the capsule's surface (< 0 inside)."""
        p = _f64(points).reshape(-1, 3)
        ab = self.end - self.start
        L2 = float(ab @ ab)
        t = np.zeros(len(p)) if L2 == 0 else np.clip((p - self.start) @ ab / L2, 0.0, 1.0)
        return np.linalg.norm(p - (self.start + t[:, None] * ab), axis=-1) - self.radius
