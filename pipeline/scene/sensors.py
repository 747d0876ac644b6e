"""The studio's simulated robot sensors: a planar LiDAR and a touch (palm + wrist force) sensor.

Pure numpy + Embree (``pipeline.visibility.raycast.RayCaster``) over the scene's triangles, no Blender. The
outputs are the pipeline's measurement types (``pipeline.sensing.measurements``), so the same pipeline
code runs on these and on a real robot's data. Conventions: docs/conventions.md ("Sensors").
"""
from __future__ import annotations

import math
from typing import Optional, Sequence

import numpy as np

from pipeline.sensing.measurements import LidarScan, SurfacePoints, TouchContact, surface_points
from pipeline.visibility.raycast import RayCaster
from pipeline.scene.spec import LidarSpec, TouchSpec


def sensor_pose(position: Sequence[float], yaw_rad: float) -> np.ndarray:
    """world_from_sensor (4, 4) of a level sensor at ``position`` whose +x points at ``yaw_rad``
    (counter-clockwise from world +X, seen from above)."""
    c, s = math.cos(yaw_rad), math.sin(yaw_rad)
    T = np.eye(4)
    T[:3, :3] = [[c, -s, 0.0], [s, c, 0.0], [0.0, 0.0, 1.0]]
    T[:3, 3] = np.asarray(position, dtype=np.float64)
    return T


def beam_angles(spec: LidarSpec) -> np.ndarray:
    """(num_beams,) evenly spaced from ``fov_rad[0]`` to ``fov_rad[1]`` inclusive."""
    return np.linspace(spec.fov_rad[0], spec.fov_rad[1], spec.num_beams)


def _ids_of(mesh_instance_ids: Sequence[int], mesh: np.ndarray) -> np.ndarray:
    ids = np.asarray(list(mesh_instance_ids), dtype=np.int64)
    out = np.full(mesh.shape, -1, dtype=np.int64)
    hit = mesh >= 0
    out[hit] = ids[mesh[hit]]
    return out


def simulate_scan(
    caster: RayCaster,
    mesh_instance_ids: Sequence[int],
    world_from_sensor: np.ndarray,
    spec: LidarSpec,
    rng: np.random.Generator,
) -> LidarScan:
    """One LiDAR sweep: ``spec.num_beams`` rays evenly over ``spec.fov_rad`` in the sensor's x-y
    plane, the first hit against everything in ``caster`` (the caller decides what is in it: the
    human, blanket, furniture, room, the robot's own links).

    Measured range = true range + N(0, noise_sigma_m²) along the beam; a beam is invalid (nan) when
    it hits nothing, when its measured range lies outside ``spec.range_m``, or when it drops out
    (probability ``spec.dropout``). ``mesh_instance_ids[i]`` is the ``INSTANCE_IDS`` value of the
    caster's mesh i (ground truth ``hit_instance``). Deterministic given ``rng``: exactly N normal
    draws, then N uniform draws, whatever is hit."""
    if len(mesh_instance_ids) != caster.num_meshes:
        raise ValueError(f"mesh_instance_ids has {len(mesh_instance_ids)} entries, the caster {caster.num_meshes} meshes")
    T = np.asarray(world_from_sensor, dtype=np.float64)
    angles = beam_angles(spec)
    n = len(angles)
    d_sensor = np.stack([np.cos(angles), np.sin(angles), np.zeros(n)], 1)
    d_world = d_sensor @ T[:3, :3].T
    d_world /= np.linalg.norm(d_world, axis=1, keepdims=True)
    hits = caster.cast(T[:3, 3], d_world)
    noise = rng.normal(0.0, 1.0, n) * spec.noise_sigma_m
    dropped = rng.random(n) < spec.dropout
    with np.errstate(invalid="ignore"):
        measured = np.where(hits.hit, hits.t + noise, np.nan)
    valid = hits.hit & ~dropped
    return LidarScan.from_ranges(
        angles, measured, T, range_limits=tuple(spec.range_m), valid=valid,
        hit_instance=_ids_of(mesh_instance_ids, hits.mesh),
    )


def _triangle_normal(caster: RayCaster, mesh: int, tri: int) -> np.ndarray:
    a, b, c = caster.triangle(mesh, tri)  # the very triangle Embree hit
    n = np.cross(b - a, c - a)
    return n / np.linalg.norm(n)


PALM_RADIUS_M = 0.04   # half the HSR palm's width (~8 cm across)
PALM_RAYS = 6          # rays on the palm's rim, beside the centre ray


def palm_offsets(approach: np.ndarray, radius_m: float = PALM_RADIUS_M, rim_rays: int = PALM_RAYS) -> np.ndarray:
    """(1 + rim_rays, 3) offsets from the palm centre over its disc, perpendicular to the unit
    ``approach``: the centre, then ``rim_rays`` evenly on the circle of ``radius_m`` (the first
    along ``approach`` x world Z, or x world X where the approach is vertical). Deterministic."""
    a = np.asarray(approach, dtype=np.float64).reshape(3)
    ref = np.array([0.0, 0.0, 1.0]) if abs(a[2]) < 0.9 else np.array([1.0, 0.0, 0.0])
    e1 = np.cross(a, ref)
    e1 /= np.linalg.norm(e1)
    e2 = np.cross(a, e1)
    ang = 2.0 * np.pi * np.arange(rim_rays) / max(rim_rays, 1)
    rim = radius_m * (np.cos(ang)[:, None] * e1 + np.sin(ang)[:, None] * e2)
    return np.concatenate([np.zeros((1, 3)), rim]) if radius_m > 0 and rim_rays > 0 else np.zeros((1, 3))


def simulate_touch(
    caster: RayCaster,
    mesh_instance_ids: Sequence[int],
    palm_start: np.ndarray,
    approach: np.ndarray,
    spec: TouchSpec,
    rng: np.random.Generator,
    max_travel_m: float | None = None,
    palm_radius_m: float = PALM_RADIUS_M,
) -> TouchContact:
    """Move the palm, a disc of ``palm_radius_m`` perpendicular to the unit ``approach``, from
    ``palm_start`` (its centre) along ``approach`` for at most ``max_travel_m`` (default
    ``spec.max_travel_m``); the first surface any part of the disc meets is what the hand feels
    (through a blanket it feels the blanket, not the skin). The disc is cast as its centre plus
    ``PALM_RAYS`` parallel rays on its rim (:func:`palm_offsets`); the contact is where the first
    of them met the surface. ``palm_radius_m`` 0: one ray from the centre. The caller passes a
    caster without the robot's own hand.

    Contact: the point measured with isotropic Gaussian noise ``spec.noise_sigma_m`` (the exact point
    kept as ``point_true``), the hit triangle's unit normal turned to face the palm, ``travel_m``
    how far the palm moved. When nothing lies within reach: ``success=False`` with the reason; no
    random draws are made then."""
    if len(mesh_instance_ids) != caster.num_meshes:
        raise ValueError(f"mesh_instance_ids has {len(mesh_instance_ids)} entries, the caster {caster.num_meshes} meshes")
    travel = float(spec.max_travel_m if max_travel_m is None else max_travel_m)
    if not (np.isfinite(travel) and travel > 0):
        raise ValueError(f"max_travel_m must be a positive number of metres (got {max_travel_m!r})")
    if not (np.isfinite(palm_radius_m) and palm_radius_m >= 0):
        raise ValueError(f"palm_radius_m must be >= 0 (got {palm_radius_m!r})")
    p0 = np.asarray(palm_start, dtype=np.float64).reshape(3)
    a = np.asarray(approach, dtype=np.float64).reshape(3)
    norm = np.linalg.norm(a)
    if not norm > 0:
        raise ValueError(f"approach must be a non-zero vector (got {a.tolist()})")
    a = a / norm
    origins = p0[None] + palm_offsets(a, palm_radius_m)
    hits = caster.cast(origins, np.repeat(a[None], len(origins), 0))
    t_all = np.where(hits.hit, hits.t, np.inf)
    k = int(np.argmin(t_all))  # the first ray to meet a surface (ties: the centre first)
    t = float(t_all[k])
    if not np.isfinite(t) or t > travel:
        nan3 = np.full(3, np.nan)
        return TouchContact(
            success=False,
            reason=f"nothing within reach along the approach ({travel:.2f} m)",
            point=nan3, normal=nan3.copy(), approach=a, travel_m=travel,
            point_true=None, hit_instance=-1,
        )
    mesh, tri = int(hits.mesh[k]), int(hits.triangle[k])
    p_true = origins[k] + t * a
    n = _triangle_normal(caster, mesh, tri)
    if n @ a > 0:
        n = -n
    p = p_true + rng.normal(0.0, 1.0, 3) * spec.noise_sigma_m
    return TouchContact(
        success=True, reason="contact", point=p, normal=n, approach=a, travel_m=t,
        point_true=p_true, hit_instance=int(mesh_instance_ids[mesh]),
    )


def sensor_measurements(
    scan: Optional[LidarScan],
    legs,
    contacts: Sequence[TouchContact] = (),
    lidar_sigma_m: float = LidarSpec().noise_sigma_m,
    touch_sigma_m: float = TouchSpec().noise_sigma_m,
) -> SurfacePoints:
    """Surface points for fusion: the LiDAR returns of accepted leg clusters (``legs``: a
    ``pipeline.sensing.leg_detector.LegDetection`` of ``scan``, or None) and the successful touches."""
    mask = None if legs is None else legs.leg_mask
    return surface_points(scan, mask, list(contacts), lidar_sigma_m, touch_sigma_m)
