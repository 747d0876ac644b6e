"""Active measurement (paper Sec. "Active Measurement", eq. 6-10): where to look, where to touch,
and what the LiDAR will see, all from the per-vertex uncertainty sigma_mesh.

numpy / scipy only (never bpy or mathutils): this runs on the robot. See docs/active_measurement.md.

* **Camera viewpoint** (eq. 6): among a predefined set of views (:func:`candidate_views`: 8
  directions x 3 heights about the person's root), the one maximising ``sum_i sigma_i f_visible_i``
  on the maximum-likelihood mesh (:func:`score_views`, :func:`choose_view`); f_visible is
  :func:`pipeline.visibility.zbuffer.visible_vertices`. Reachability (the robot's camera IK) is the caller's.
* **Touch** (eq. 8-10): ``i* = argmax_i sigma_i Suc_i`` with Suc_i from a caller-supplied batched IK
  (:func:`touch_reachable_fn` wraps ``pipeline.robot.touch_reachability``). Evaluated lazily in
  decreasing sigma order, in batches: the first feasible vertex is the exact argmax, and only a
  vertex for which the IK said success is ever returned (:func:`choose_touch_target`).
* **LiDAR**: it cannot aim; it senses the plane z = its height from wherever the base is.
  :func:`lidar_expected_gain` says which vertices it will hit (and their sigma sum); with a movable
  base :func:`choose_lidar_pose` picks the best of a few base poses (:func:`lidar_base_candidates`).
* Baseline **RM** (the paper's random measurement): :func:`random_measured_vertices`.
"""
from __future__ import annotations

import dataclasses
import math
import time
from typing import Callable, Optional, Sequence

import numpy as np

from pipeline.camera import HSR_HFOV_RAD, HSR_IMAGE_SIZE, Camera, Intrinsics, look_at as _look_at
from pipeline.visibility.zbuffer import DEFAULT_SCALE, DEFAULT_TOLERANCE_M, visible_vertices

DEFAULT_HEIGHTS_M = (1.0, 1.15, 1.3)
DEFAULT_NUM_DIRECTIONS = 8
DEFAULT_DISTANCE_M = 0.7
TOUCH_BATCH = 64
TOUCH_MAX_EVALUATIONS = 4096
TOUCH_EXCLUDE_RADIUS_M = 0.05
ARM_JOINTS = ("arm_lift_joint", "arm_flex_joint", "arm_roll_joint", "wrist_flex_joint", "wrist_roll_joint")
HSR_LIDAR_FOV_RAD = (-2.1, 2.1)
HSR_LIDAR_BEAMS = 721


# ----------------------------------------------------------------------------------------------
# camera viewpoint (eq. 6-7)


@dataclasses.dataclass(frozen=True)
class ViewCandidate:
    """A candidate camera view: optical centre ``eye`` (3,) looking at ``target`` (3,) without roll.

    azimuth_deg: about the person's root, 0 = in front of the person (along their heading), 90 at
    their left, 180 behind (docs/conventions.md "Views"); height_m: the eye above the floor."""

    name: str
    azimuth_deg: float
    height_m: float
    eye: np.ndarray
    target: np.ndarray

    def camera(self, intrinsics: Intrinsics | None = None) -> Camera:
        """A free camera at this view (no robot); the robot's own comes from its camera IK + FK."""
        return Camera(intrinsics or default_intrinsics(), _look_at(self.eye, self.target))


def default_intrinsics() -> Intrinsics:
    """The HSR head camera: 640 x 480, horizontal field of view 1.047 rad."""
    return Intrinsics.from_hfov(HSR_IMAGE_SIZE[0], HSR_IMAGE_SIZE[1], HSR_HFOV_RAD)


def view_direction(azimuth_rad: float, heading_rad: float = 0.0) -> np.ndarray:
    """(2,) unit horizontal direction from the person's root to a view at ``azimuth_rad``.

    The same as pipeline.scene.resolve.view_eye_target: a person with yaw 0 faces -Y, so azimuth
    0 (their front) is (0, -1); ``heading_rad`` is the person's yaw (``human.yaw_deg``)."""
    a = heading_rad + azimuth_rad
    return np.array([math.sin(a), -math.cos(a)])


def candidate_views(
    center_xy: Sequence[float],
    heights: Sequence[float] = DEFAULT_HEIGHTS_M,
    num_directions: int = DEFAULT_NUM_DIRECTIONS,
    distance_m: float = DEFAULT_DISTANCE_M,
    look_at: Optional[Sequence[float]] = None,
    heading_rad: float = 0.0,
) -> list[ViewCandidate]:
    """``num_directions`` azimuths (360/num_directions apart, from 0 = the person's front) x
    ``heights``, on the circle of radius ``distance_m`` about ``center_xy`` (the estimated root),
    all looking at ``look_at`` (3,) (default: the root's xy at 0.9 m). Order: height-major, then
    azimuth; names ``az045_h115`` (azimuth in degrees, height in cm)."""
    c = np.asarray(center_xy, dtype=np.float64).reshape(-1)[:2]
    target = np.array([c[0], c[1], 0.9]) if look_at is None else np.asarray(look_at, dtype=np.float64).reshape(3)
    if num_directions < 1 or distance_m <= 0:
        raise ValueError(f"candidate_views: need num_directions >= 1 and distance_m > 0 (got {num_directions}, {distance_m})")
    out = []
    for h in heights:
        for k in range(num_directions):
            az = 360.0 * k / num_directions
            d = view_direction(math.radians(az), heading_rad)
            eye = np.array([c[0] + distance_m * d[0], c[1] + distance_m * d[1], float(h)])
            out.append(ViewCandidate(f"az{int(round(az)):03d}_h{int(round(100 * h)):03d}", az, float(h), eye, target.copy()))
    return out


def candidate_cameras(views: Sequence[ViewCandidate], intrinsics: Intrinsics | None = None) -> list[Camera]:
    """Free cameras of ``views`` (look-at, no roll); pass the robot's FK cameras instead where solved."""
    return [v.camera(intrinsics) for v in views]


def score_views(
    ml_vertices: np.ndarray,
    faces: np.ndarray,
    sigma: np.ndarray,
    cameras: Sequence[Camera],
    scale: int = DEFAULT_SCALE,
    tolerance_m: float = DEFAULT_TOLERANCE_M,
    return_visibility: bool = False,
):
    """Paper eq. 6: ``score_n = sum_i sigma_i f_visible_i(camera_n)`` on the ML mesh (V, 3).

    Returns scores (N,) [the units of sigma, m^2 for sigma_mesh], and the (N, V) visibility too
    with ``return_visibility``."""
    sigma = np.asarray(sigma, dtype=np.float64).reshape(-1)
    if sigma.shape[0] != len(ml_vertices):
        raise ValueError(f"score_views: sigma has {sigma.shape[0]} values for {len(ml_vertices)} vertices")
    vis = visible_vertices(ml_vertices, faces, cameras, scale, tolerance_m)
    scores = vis.astype(np.float64) @ sigma
    return (scores, vis) if return_visibility else scores


@dataclasses.dataclass
class ViewChoice:
    """index: the chosen candidate; scores (N,) eq. 6 (-inf where unreachable); visible (N, V);
    elapsed_s: the time of scoring and choosing."""

    index: int
    scores: np.ndarray
    visible: np.ndarray
    elapsed_s: float


def choose_view(
    ml_vertices: np.ndarray,
    faces: np.ndarray,
    sigma: np.ndarray,
    cameras: Sequence[Camera],
    reachable: Optional[Sequence[bool]] = None,
    scale: int = DEFAULT_SCALE,
    tolerance_m: float = DEFAULT_TOLERANCE_M,
) -> ViewChoice:
    """The best of ``cameras`` by eq. 6 among the ``reachable`` ones (bool per camera, from the
    caller's camera IK; default all). Ties go to the lower index. Raises ValueError if none is
    reachable."""
    t0 = time.perf_counter()
    n = len(cameras)
    ok = np.ones(n, bool) if reachable is None else np.asarray(reachable, dtype=bool).reshape(-1)
    if ok.shape[0] != n:
        raise ValueError(f"choose_view: {ok.shape[0]} reachability flags for {n} cameras")
    if not ok.any():
        raise ValueError("choose_view: no candidate view is reachable")
    scores, vis = score_views(ml_vertices, faces, sigma, cameras, scale, tolerance_m, return_visibility=True)
    ranked = np.where(ok, scores, -np.inf)
    return ViewChoice(int(np.argmax(ranked)), ranked, vis, time.perf_counter() - t0)


# ----------------------------------------------------------------------------------------------
# touch (eq. 8-10)


@dataclasses.dataclass
class TouchChoice:
    """The touch target: ``vertex`` index (-1 if none), its ``point`` (3,), the requested
    ``approach`` (3,) (= minus the vertex normal), ``score`` = sigma of it, ``state`` the IK's
    solution (if the reachability function returned states), ``evaluated`` how many vertices the
    IK was asked about, ``elapsed_s``, and ``reason`` (why this one / why none)."""

    vertex: int
    point: np.ndarray
    approach: np.ndarray
    score: float
    reason: str
    evaluated: int = 0
    state: object = None
    elapsed_s: float = 0.0

    @property
    def success(self) -> bool:
        return self.vertex >= 0


ReachableFn = Callable[[np.ndarray, np.ndarray], object]

# the guarded move (docs/robot.md "Touch"): margin beyond the samples' 95 % depth interval and the
# safety caps on the palm's start before the target and on its travel [m]
GUARD_MARGIN_M = 0.05
GUARD_MAX_STANDOFF_M = 0.25
GUARD_MAX_TRAVEL_M = 0.35


def guarded_move(sample_points: np.ndarray, point: np.ndarray, approach: np.ndarray, standoff_m: float,
                 travel_m: float, margin_m: float = GUARD_MARGIN_M, max_standoff_m: float = GUARD_MAX_STANDOFF_M,
                 max_travel_m: float = GUARD_MAX_TRAVEL_M) -> tuple[float, float]:
    """(standoff, travel) [m] of a touch at ``point`` (3,) along the unit ``approach`` (3,) that
    covers where the S samples put the surface: ``sample_points`` (S, 3) (the samples' positions of
    the target vertex) projected on the approach line give depths (positive = beyond ``point``);
    with [lo, hi] their 2.5-97.5 % interval the palm starts ``max(standoff_m, -lo + margin_m)``
    before the point (at most ``max_standoff_m``) and travels ``max(travel_m + standoff - standoff_m,
    standoff + hi + margin_m)`` (at most ``max_travel_m``): never less than the defaults, and a
    longer standoff does not shorten the reach past the point."""
    sp = np.asarray(sample_points, dtype=np.float64).reshape(-1, 3)
    a = np.asarray(approach, dtype=np.float64).reshape(3)
    a = a / np.linalg.norm(a)
    if not len(sp) or not np.isfinite(sp).all():
        return float(standoff_m), float(travel_m)
    depth = (sp - np.asarray(point, dtype=np.float64).reshape(3)) @ a
    lo, hi = np.percentile(depth, [2.5, 97.5])
    standoff = float(min(max(standoff_m, -lo + margin_m), max(standoff_m, max_standoff_m)))
    travel = float(min(max(travel_m + (standoff - standoff_m), standoff + hi + margin_m), max(travel_m, max_travel_m)))
    return standoff, travel


def touch_reachable_fn(
    robot,
    start,
    obstacles=None,
    free_joints: Sequence[str] = ARM_JOINTS,
    standoff_m: float = 0.10,
    approach_cone_rad: Optional[float] = None,
) -> ReachableFn:
    """Suc_i of eq. 8 for :func:`choose_touch_target`: the robot's batched touch IK
    (``pipeline.robot.touch_reachability``) from ``start`` (the state after the camera step; the
    sensors already placed stay: by default only the arm moves) against ``obstacles``.
    Returns ``fn(points (K, 3), approaches (K, 3)) -> (success (K,), states)``."""
    from pipeline.robot.ik import APPROACH_CONE_RAD, touch_reachability

    cone = APPROACH_CONE_RAD if approach_cone_rad is None else approach_cone_rad

    def fn(points: np.ndarray, approaches: np.ndarray):
        return touch_reachability(robot, start, points, approaches, obstacles, standoff_m, list(free_joints),
                                  approach_cone_rad=cone)

    return fn


def _as_mask(sel, n: int, what: str) -> np.ndarray:
    a = np.asarray(sel)
    if a.dtype == bool:
        if a.shape != (n,):
            raise ValueError(f"{what}: a bool mask must have shape ({n},), got {a.shape}")
        return a.copy()
    m = np.zeros(n, bool)
    idx = a.astype(np.int64).reshape(-1)
    if idx.size and (idx.min() < 0 or idx.max() >= n):
        raise ValueError(f"{what}: vertex indices must lie in [0, {n})")
    m[idx] = True
    return m


def exclusion_mask(vertices: np.ndarray, measured_points: Optional[np.ndarray], radius_m: float = TOUCH_EXCLUDE_RADIUS_M) -> np.ndarray:
    """(V,) bool: vertices within ``radius_m`` of any already measured point (K, 3)."""
    v = np.asarray(vertices, dtype=np.float64)
    if measured_points is None or len(measured_points) == 0:
        return np.zeros(len(v), bool)
    from scipy.spatial import cKDTree

    d, _ = cKDTree(np.asarray(measured_points, dtype=np.float64).reshape(-1, 3)).query(v, k=1)
    return d <= radius_m


def touch_candidates(vertices: np.ndarray, spacing_m: float = 0.02) -> np.ndarray:
    """(K,) a deterministic down-sampled candidate set: the lowest vertex index per ``spacing_m``
    voxel (about 4,000 of Anny's 13,718 vertices at 2 cm). Optional for :func:`choose_touch_target`."""
    from pipeline.robot.collision import first_of_each_row

    v = np.asarray(vertices, dtype=np.float64)
    cell = np.floor((v - v.min(0)) / spacing_m).astype(np.int64)
    return first_of_each_row(cell)


def choose_touch_target(
    sigma: np.ndarray,
    vertices: np.ndarray,
    normals: np.ndarray,
    reachable_fn: ReachableFn,
    exclude=None,
    candidates=None,
    measured_points: Optional[np.ndarray] = None,
    exclude_radius_m: float = TOUCH_EXCLUDE_RADIUS_M,
    batch_size: int = TOUCH_BATCH,
    max_evaluations: int = TOUCH_MAX_EVALUATIONS,
) -> TouchChoice:
    """Paper eq. 8-9: ``i* = argmax_i sigma_i Suc_i`` over the candidate vertices.

    sigma (V,), vertices (V, 3) (the ML mesh), normals (V, 3) outward: the approach is ``-normal``.
    ``reachable_fn(points (K, 3), approaches (K, 3))`` returns success (K,) bool, or
    ``(success, states)`` (e.g. :func:`touch_reachable_fn`). ``candidates``: vertex indices or a
    mask (default all); ``exclude``: indices or a mask left out; ``measured_points`` (K, 3): vertices
    within ``exclude_radius_m`` of them are left out too (already measured).

    Lazy and exact: the candidates are sorted by decreasing sigma (ties by index) and the IK is
    asked about ``batch_size`` of them at a time; the first batch with a success yields the
    highest-sigma feasible candidate, which is the argmax of eq. 9 because every candidate before it
    was infeasible and every one after it has no larger sigma. Only a vertex the IK reported
    feasible is returned. After ``max_evaluations`` failures (or none left) it gives up: vertex -1.
    """
    t0 = time.perf_counter()
    sigma = np.asarray(sigma, dtype=np.float64).reshape(-1)
    vertices = np.asarray(vertices, dtype=np.float64)
    normals = np.asarray(normals, dtype=np.float64)
    n = len(sigma)
    if vertices.shape != (n, 3) or normals.shape != (n, 3):
        raise ValueError(f"choose_touch_target: sigma ({n},), vertices {vertices.shape}, normals {normals.shape} disagree")
    allowed = np.ones(n, bool) if candidates is None else _as_mask(candidates, n, "candidates")
    if exclude is not None:
        allowed &= ~_as_mask(exclude, n, "exclude")
    allowed &= ~exclusion_mask(vertices, measured_points, exclude_radius_m)
    allowed &= np.isfinite(sigma) & np.isfinite(vertices).all(1) & (np.linalg.norm(normals, axis=1) > 0)
    idx = np.flatnonzero(allowed)
    order = idx[np.lexsort((idx, -sigma[idx]))]  # decreasing sigma, ties by vertex index
    nrm = normals / np.maximum(np.linalg.norm(normals, axis=1, keepdims=True), 1e-12)
    evaluated = 0
    for start in range(0, min(len(order), max_evaluations), batch_size):
        batch = order[start : min(start + batch_size, max_evaluations)]
        res = reachable_fn(vertices[batch], -nrm[batch])
        if isinstance(res, tuple):
            success, states = np.asarray(res[0], dtype=bool).reshape(-1), res[1]
        else:
            success, states = np.asarray(res, dtype=bool).reshape(-1), None
        if success.shape[0] != len(batch):
            raise ValueError(f"choose_touch_target: reachable_fn returned {success.shape[0]} flags for {len(batch)} targets")
        evaluated += len(batch)
        hit = np.flatnonzero(success)
        if len(hit):
            k = int(hit[0])
            i = int(batch[k])
            return TouchChoice(
                i, vertices[i].copy(), -nrm[i], float(sigma[i]),
                f"highest-sigma feasible vertex (rank {start + k + 1} of {len(order)} candidates by sigma)",
                evaluated, None if states is None else states[k], time.perf_counter() - t0,
            )
    why = "no candidate vertex" if len(order) == 0 else (
        f"none of the top {evaluated} of {len(order)} candidates by sigma is reachable")
    nan = np.full(3, np.nan)
    return TouchChoice(-1, nan, nan.copy(), 0.0, why, evaluated, None, time.perf_counter() - t0)


# ----------------------------------------------------------------------------------------------
# LiDAR


@dataclasses.dataclass
class LidarGain:
    """score: sum of sigma over ``mask`` (V,), the vertices the scan is expected to hit."""

    score: float
    mask: np.ndarray


def lidar_expected_gain(
    sigma: np.ndarray,
    vertices: np.ndarray,
    world_from_lidar: np.ndarray,
    fov: tuple[float, float] = HSR_LIDAR_FOV_RAD,
    band_m: float = 0.02,
    normals: Optional[np.ndarray] = None,
    num_beams: int = HSR_LIDAR_BEAMS,
    range_m: tuple[float, float] = (0.05, 10.0),
    depth_tolerance_m: float = 0.03,
    bin_beams: int = 2,
) -> tuple[float, np.ndarray]:
    """What a planar LiDAR at ``world_from_lidar`` (4, 4; beams in its x-y plane) will hit.

    A vertex counts when it lies within ``band_m`` of the scan plane, inside the fan ``fov``
    [rad] and ``range_m``, faces the sensor (if ``normals`` are given: its in-plane normal points
    towards the sensor) and is the nearest band vertex along its beam: the fan is cut into bins of
    ``bin_beams`` beams, and a vertex further than ``depth_tolerance_m`` behind its bin's nearest one
    is hidden (2D visibility in the plane; the far side of a leg is >= 8 cm behind its front).
    Only the body occludes here (not furniture or a blanket).

    Returns (score = sum of sigma over the mask, mask (V,) bool)."""
    sigma = np.asarray(sigma, dtype=np.float64).reshape(-1)
    v = np.asarray(vertices, dtype=np.float64)
    T = np.asarray(world_from_lidar, dtype=np.float64)
    p = v @ T[:3, :3] - T[:3, 3] @ T[:3, :3]  # lidar_from_world: R^T (v - t)
    r = np.hypot(p[:, 0], p[:, 1])
    ang = np.arctan2(p[:, 1], p[:, 0])
    cand = (np.abs(p[:, 2]) <= band_m) & (ang >= fov[0]) & (ang <= fov[1]) & (r >= range_m[0]) & (r <= range_m[1])
    if normals is not None:
        n_l = np.asarray(normals, dtype=np.float64) @ T[:3, :3]
        cand &= (n_l[:, 0] * -p[:, 0] + n_l[:, 1] * -p[:, 1]) > 0
    mask = np.zeros(len(v), bool)
    idx = np.flatnonzero(cand)
    if len(idx):
        step = (fov[1] - fov[0]) / max(num_beams - 1, 1) * max(bin_beams, 1)
        b = np.floor((ang[idx] - fov[0]) / step + 0.5).astype(np.int64)
        nearest = np.full(int(b.max()) + 1, np.inf)
        np.minimum.at(nearest, b, r[idx])
        mask[idx[r[idx] <= nearest[b] + depth_tolerance_m]] = True
    return float(sigma[mask].sum()), mask


def lidar_base_candidates(
    center_xy: Sequence[float],
    distance_m: float,
    num_directions: int = DEFAULT_NUM_DIRECTIONS,
    heading_rad: float = 0.0,
) -> list[tuple[float, float, float]]:
    """Base poses (x, y, yaw) on the circle of radius ``distance_m`` about ``center_xy``, facing it,
    at the azimuths of :func:`candidate_views` (0 = the person's front)."""
    c = np.asarray(center_xy, dtype=np.float64).reshape(-1)[:2]
    out = []
    for k in range(num_directions):
        d = view_direction(2 * math.pi * k / num_directions, heading_rad)
        x, y = c + distance_m * d
        out.append((float(x), float(y), math.atan2(-d[1], -d[0])))
    return out


@dataclasses.dataclass
class LidarChoice:
    """index: the chosen pose (-1: none allowed); scores (N,) (-inf where not allowed); masks (N, V)."""

    index: int
    scores: np.ndarray
    masks: np.ndarray


def choose_lidar_pose(
    sigma: np.ndarray,
    vertices: np.ndarray,
    world_from_lidars: Sequence[np.ndarray],
    allowed: Optional[Sequence[bool]] = None,
    **gain_kwargs,
) -> LidarChoice:
    """With a movable base: the LiDAR pose (one of ``world_from_lidars``, e.g. the robot's
    ``world_from_lidar`` at each of :func:`lidar_base_candidates`) with the largest expected gain,
    among the ``allowed`` ones (the caller checks collisions). With the base fixed there is nothing
    to choose: the LiDAR step is "scan from here" (:func:`lidar_expected_gain` of the current pose)."""
    n = len(world_from_lidars)
    ok = np.ones(n, bool) if allowed is None else np.asarray(allowed, dtype=bool).reshape(-1)
    scores = np.full(n, -np.inf)
    masks = np.zeros((n, len(vertices)), bool)
    for k, T in enumerate(world_from_lidars):
        s, m = lidar_expected_gain(sigma, vertices, T, **gain_kwargs)
        masks[k] = m
        if ok[k]:
            scores[k] = s
    return LidarChoice(int(np.argmax(scores)) if ok.any() else -1, scores, masks)


def lidar_poses_for_bases(robot, state, bases: Sequence[tuple[float, float, float]]) -> list[np.ndarray]:
    """``robot.world_from_lidar`` with the base moved to each of ``bases`` (the LiDAR is rigid on the
    base, so the joints do not matter)."""
    from pipeline.robot import RobotState

    return [robot.world_from_lidar(RobotState(base=b, joints=state.joints)) for b in bases]


# ----------------------------------------------------------------------------------------------
# baseline RM


def random_measured_vertices(rng: np.random.Generator, candidates, n: int, num_vertices: Optional[int] = None) -> np.ndarray:
    """The paper's RM baseline: ``n`` distinct vertices drawn uniformly from ``candidates`` (a bool
    mask (V,), e.g. the IK-reachable ones, or an index array), in draw order. Raises ValueError if
    fewer than ``n`` are available."""
    c = np.asarray(candidates)
    idx = np.flatnonzero(c) if c.dtype == bool else np.unique(c.astype(np.int64).reshape(-1))
    if num_vertices is not None and idx.size and idx.max() >= num_vertices:
        raise ValueError(f"random_measured_vertices: indices must lie in [0, {num_vertices})")
    if n > len(idx):
        raise ValueError(f"random_measured_vertices: {n} requested from {len(idx)} candidates")
    return idx[rng.choice(len(idx), size=n, replace=False)]
