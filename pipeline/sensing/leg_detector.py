"""Human leg detection in a planar LiDAR scan (pure numpy; runs on real scans).

Method (docs/conventions.md, "Sensors"):

1. Segment consecutive valid returns into clusters where the distance between neighbouring
   returns stays under ``jump_distance_m + jump_per_range * range`` (bridging up to
   ``max_gap_beams`` missing returns).
2. Per cluster with at least ``min_points`` returns: an algebraic circle fit (Kasa), refined by
   Gauss-Newton on the geometric residuals, and features in the cluster's bearing frame
   (u across the line of sight, w along it, away from the sensor):

   - ``width_m``: span of the returns across the line of sight. Range noise moves returns along
     their beams, i.e. mostly along w, so the width is the noise-robust size of a small round
     object (a circle of diameter D seen from outside shows a width of ~D).
   - ``diameter_m``: the geometric circle fit's diameter (biased low at high range noise).
     The size that is scored is the fit clipped to [width, 1.15 width].
   - ``extent_m``: span along the principal axis (a chord: walls and draped sheets are long).
   - ``residual_m``: RMS geometric residual of the circle fit.
   - ``linearity``: 1 - sqrt(lambda_min / lambda_max) of the 2D covariance (1 = a line).
   - ``arc_depth_m``: signed sagitta of a parabola w(u) fitted to the returns, c (width / 2)^2:
     positive when the middle of the cluster is nearer the sensor than its ends (a convex arc
     facing the sensor, like a leg), ~0 for a flat surface, negative for a concave one.
   - ``foreground``: a cluster with nearer returns right beside both of its ends is background
     seen through a gap (e.g. a strip of wall between two legs), scored ``occluded_score``.

3. ``confidence`` = product of smooth logistic scores in [0, 1], each 0.5 at its limit; a cluster
   is a leg when the confidence is at least ``confidence_threshold``.
4. The robot's map (optional, ``map_ranges``): the range at which each beam would hit the mapped
   static surroundings (furniture, walls; :func:`map_ranges` casts the beams against the map's
   meshes). A cluster most of whose returns lie on the mapped surface (no nearer than
   ``map_tolerance_m``) is a known obstacle (a chair leg, a bed leg), scored ``map_score``; a leg in
   front of a chair leg returns nearer than the map and is kept. A cluster with fewer map returns
   than that (a leg that wraps around a chair leg in front of it, or a leg in front of a mapped
   post, segmented together) is a leg candidate made of its other returns only: the map's returns
   are dropped from it before its features, so neither its shape nor the points the loop fuses
   carry the known obstacle.
"""
from __future__ import annotations

import dataclasses
import math

import numpy as np

from pipeline.sensing.measurements import LidarScan


@dataclasses.dataclass(frozen=True)
class LegDetectorParams:
    """Limits of the leg detector; lengths in metres. Defaults: an adult's lower leg cut ~0.18 m
    above the floor (trousers included), seen by a LiDAR with ~0.02 m range noise."""

    jump_distance_m: float = 0.10  # a new cluster starts where neighbouring returns are further apart
    jump_per_range: float = 0.03  # ... plus this much per metre of range (beam spacing, noise grow)
    max_gap_beams: int = 1  # missing returns bridged inside a cluster
    min_points: int = 5  # fewer returns: not fitted, confidence 0
    min_diameter_m: float = 0.058  # an adult lower leg at 0.18 m is >= ~0.065 m across (Anny neutral: 6.8 cm); chair legs (3-4 cm boxes, face-on) are narrower
    max_diameter_m: float = 0.25
    diameter_softness_m: float = 0.003
    max_extent_m: float = 0.30  # chord of the cluster
    extent_softness_m: float = 0.02
    max_residual_m: float = 0.05  # RMS of the circle fit
    residual_softness_m: float = 0.007
    max_linearity: float = 0.90
    linearity_softness: float = 0.02
    max_size_over_width: float = 1.15  # the scored size: the circle fit clipped to [1, this] x width
    min_arc_depth_m: float = -0.01  # signed sagitta facing the sensor; at 0.02 m range noise a leg's
    # sagitta (~0.035 m) is only ~2 standard errors from flat, so only clear concavity is rejected
    arc_depth_softness_m: float = 0.008
    occluded_score: float = 0.1  # score when both ends of the cluster are occluded (nearer returns
    # right beside both ends: a strip of background seen through a gap, not an object in front)
    confidence_threshold: float = 0.5
    gauss_newton_steps: int = 8
    map_tolerance_m: float = 0.04  # a return no nearer than the mapped surface minus this is the map's
    map_fraction: float = 0.5  # a cluster with at least this fraction of map returns is a known obstacle
    map_score: float = 0.0


@dataclasses.dataclass
class LegCluster:
    """One segment of the scan and its leg features.

    indices:     (k,) beam indices of the scan
    center_xy:   (2,) leg centre in the sensor's x-y plane [m] (circle of the scored size fitted)
    center_world:(3,) the same in the world (at the sensor's height)
    diameter_m:  free geometric circle fit's diameter (inf when degenerate)
    size_m:      the scored diameter: diameter_m clipped to [width_m, max_size_over_width * width_m]
    scores:      each feature's score in [0, 1]; confidence is their product
    """

    indices: np.ndarray
    center_xy: np.ndarray
    center_world: np.ndarray
    diameter_m: float
    size_m: float
    width_m: float
    residual_m: float
    extent_m: float
    linearity: float
    arc_depth_m: float
    confidence: float
    accepted: bool
    scores: dict

    @property
    def num_points(self) -> int:
        return int(len(self.indices))

    def summary(self) -> dict:
        return {
            "n": self.num_points, "center_xy": [round(float(x), 4) for x in self.center_xy],
            "diameter_m": round(float(self.diameter_m), 4), "size_m": round(float(self.size_m), 4),
            "width_m": round(float(self.width_m), 4), "extent_m": round(float(self.extent_m), 4),
            "residual_m": round(float(self.residual_m), 4), "linearity": round(float(self.linearity), 3),
            "arc_depth_m": round(float(self.arc_depth_m), 4), "confidence": round(float(self.confidence), 3),
            "accepted": bool(self.accepted),
        }


@dataclasses.dataclass
class LegDetection:
    """All clusters of a scan (accepted or not) and ``leg_mask`` (N,): beams of accepted clusters."""

    clusters: list[LegCluster]
    leg_mask: np.ndarray

    @property
    def legs(self) -> list[LegCluster]:
        return [c for c in self.clusters if c.accepted]


# ----------------------------------------------------------------------------------------------
# geometry


def segment_scan(scan: LidarScan, params: LegDetectorParams = LegDetectorParams()) -> list[np.ndarray]:
    """Clusters of consecutive valid beams (index arrays), split at range jumps."""
    idx = np.flatnonzero(np.asarray(scan.valid, bool) & np.isfinite(scan.ranges))
    if len(idx) == 0:
        return []
    xy = scan.points_sensor_xy[idx]
    r = np.asarray(scan.ranges)[idx]
    step = np.linalg.norm(np.diff(xy, axis=0), axis=1)
    limit = params.jump_distance_m + params.jump_per_range * np.minimum(r[1:], r[:-1])
    split = (np.diff(idx) > params.max_gap_beams + 1) | (step > limit)
    cuts = np.flatnonzero(split) + 1
    return [idx[s] for s in np.split(np.arange(len(idx)), cuts)]


def fit_circle(xy: np.ndarray, steps: int = 8) -> tuple[np.ndarray, float, float]:
    """Circle through 2D points: Kasa's algebraic fit, then Gauss-Newton on the geometric
    distances. Returns centre (2,), radius, RMS geometric residual; radius inf when degenerate."""
    p = np.asarray(xy, dtype=np.float64)
    m = p.mean(0)
    q = p - m  # centred for conditioning
    A = np.c_[q, np.ones(len(q))]
    y = -(q**2).sum(1)
    sol, _, rank, _ = np.linalg.lstsq(A, y, rcond=None)
    c = -0.5 * sol[:2]
    r2 = c @ c - sol[2]
    if rank < 3 or not np.isfinite(r2) or r2 <= 0 or r2 > 1e4:  # collinear (or fewer than 3 points)
        return m.copy(), math.inf, _line_rms(q)
    x = np.r_[c, math.sqrt(r2)]
    for _ in range(steps):
        d = q - x[:2]
        rho = np.linalg.norm(d, axis=1)
        if np.any(rho < 1e-12):
            break
        res = rho - x[2]
        J = np.c_[-d / rho[:, None], -np.ones(len(q))]
        dx, *_ = np.linalg.lstsq(J, -res, rcond=None)
        x = x + dx
        if not np.all(np.isfinite(x)) or abs(x[2]) > 1e2:
            return m.copy(), math.inf, _line_rms(q)
        if np.abs(dx).max() < 1e-9:
            break
    R = abs(float(x[2]))
    rms = float(np.sqrt(np.mean((np.linalg.norm(q - x[:2], axis=1) - R) ** 2)))
    return x[:2] + m, R, rms


def fit_circle_fixed_radius(xy: np.ndarray, radius: float, start: np.ndarray, steps: int = 8) -> np.ndarray:
    """Centre (2,) of the circle of the given radius nearest (geometrically) to the points."""
    p = np.asarray(xy, dtype=np.float64)
    c = np.asarray(start, dtype=np.float64).copy()
    for _ in range(steps):
        d = p - c
        rho = np.linalg.norm(d, axis=1)
        if np.any(rho < 1e-12):
            break
        res = rho - radius
        J = -d / rho[:, None]
        dc, *_ = np.linalg.lstsq(J, -res, rcond=None)
        c = c + dc
        if np.abs(dc).max() < 1e-9:
            break
    return c


def _line_rms(q: np.ndarray) -> float:
    w = np.linalg.eigvalsh(np.cov(q.T)) if len(q) > 2 else np.zeros(2)
    return float(math.sqrt(max(w[0], 0.0)))


def _sig(x: float) -> float:
    return 1.0 / (1.0 + math.exp(-max(min(x, 60.0), -60.0)))


# ----------------------------------------------------------------------------------------------
# detection


def _end_occluded(scan: LidarScan, idx: np.ndarray, end: int, params: LegDetectorParams) -> bool:
    """The valid return just beyond this end of the cluster (within max_gap_beams + 1 beams) lies
    nearer the sensor than the end by more than the jump distance."""
    i = int(idx[0] if end == 0 else idx[-1])
    step = -1 if end == 0 else 1
    r_end = float(scan.ranges[i])
    for k in range(1, params.max_gap_beams + 2):
        j = i + step * k
        if j < 0 or j >= scan.num_beams:
            return False
        if scan.valid[j] and np.isfinite(scan.ranges[j]):
            return float(scan.ranges[j]) < r_end - (params.jump_distance_m + params.jump_per_range * scan.ranges[j])
    return False


def map_ranges(scan: LidarScan, meshes) -> np.ndarray:
    """(N,) range [m] at which each beam of ``scan`` first hits ``meshes`` (a list of (vertices (Vi, 3),
    faces (Fi, 3)): the robot's map), inf where it hits none."""
    from pipeline.visibility.raycast import RayCaster

    meshes = list(meshes)
    if not meshes:
        return np.full(scan.num_beams, np.inf)
    T = np.asarray(scan.world_from_sensor, dtype=np.float64)
    a = np.asarray(scan.angles, dtype=np.float64)
    d = np.stack([np.cos(a), np.sin(a), np.zeros_like(a)], 1) @ T[:3, :3].T
    return RayCaster(meshes).cast(T[:3, 3], d).t


def _map_explained(scan: LidarScan, idx: np.ndarray, ranges_map: np.ndarray, params: LegDetectorParams) -> np.ndarray:
    """(len(idx),) bool: the return lies on the mapped surface (no nearer than it minus the tolerance)."""
    return np.asarray(scan.ranges)[idx] >= np.asarray(ranges_map)[idx] - params.map_tolerance_m


def _on_map(scan: LidarScan, idx: np.ndarray, ranges_map: np.ndarray | None, params: LegDetectorParams) -> bool:
    if ranges_map is None:
        return False
    return bool(_map_explained(scan, idx, ranges_map, params).mean() >= params.map_fraction)


def _without_map_returns(scan: LidarScan, idx: np.ndarray, ranges_map: np.ndarray | None,
                         params: LegDetectorParams) -> np.ndarray:
    """``idx`` without the returns the map explains, for a cluster that is not itself on the map
    (fewer than ``map_fraction`` of its returns on it); ``idx`` unchanged otherwise."""
    if ranges_map is None:
        return idx
    explained = _map_explained(scan, idx, ranges_map, params)
    if explained.mean() >= params.map_fraction or not explained.any():
        return idx
    return idx[~explained]


def _cluster_features(scan: LidarScan, idx: np.ndarray, params: LegDetectorParams,
                      ranges_map: np.ndarray | None = None) -> LegCluster:
    xy = scan.points_sensor_xy[idx]
    centroid = xy.mean(0)
    bearing = centroid / max(np.linalg.norm(centroid), 1e-12)
    across = np.array([-bearing[1], bearing[0]])
    u = (xy - centroid) @ across
    w = (xy - centroid) @ bearing
    # each edge return lies up to one beam spacing inside the object's silhouette
    spacing = float(np.median(np.abs(np.diff(scan.angles)))) if scan.num_beams > 1 else 0.0
    width = float(u.max() - u.min()) + float(np.linalg.norm(centroid)) * spacing
    cov = np.cov((xy - centroid).T)
    lam, vec = np.linalg.eigh(cov)
    lam = np.clip(lam, 0.0, None)
    major = (xy - centroid) @ vec[:, 1]
    extent = float(major.max() - major.min())
    linearity = float(1.0 - math.sqrt(lam[0] / lam[1])) if lam[1] > 0 else 1.0
    if len(idx) >= 3 and width > 0:
        coef = np.polyfit(u / max(width, 1e-9), w, 2)  # scaled u: well conditioned
        arc_depth = float(coef[0] * 0.25)  # c' (1/2)^2 in scaled units = c (width/2)^2
    else:
        arc_depth = 0.0
    p = params
    center, R, rms = fit_circle(xy, params.gauss_newton_steps)
    diameter = 2.0 * R
    size = float(np.clip(diameter, width, p.max_size_over_width * width)) if np.isfinite(diameter) else p.max_size_over_width * width
    # centre: the circle of the scored size, started behind the returns
    start = centroid + bearing * (0.5 * size)
    center = fit_circle_fixed_radius(xy, 0.5 * size, start, params.gauss_newton_steps)
    if not np.all(np.isfinite(center)) or np.linalg.norm(center - start) > size:
        center = start
    scores = {
        "size": _sig((size - p.min_diameter_m) / p.diameter_softness_m)
        * _sig((p.max_diameter_m - size) / p.diameter_softness_m),
        "extent": _sig((p.max_extent_m - extent) / p.extent_softness_m),
        "residual": _sig((p.max_residual_m - rms) / p.residual_softness_m),
        "linearity": _sig((p.max_linearity - linearity) / p.linearity_softness),
        "arc": _sig((arc_depth - p.min_arc_depth_m) / p.arc_depth_softness_m),
        "foreground": p.occluded_score if (_end_occluded(scan, idx, 0, p) and _end_occluded(scan, idx, 1, p)) else 1.0,
    }
    if ranges_map is not None:
        scores["map"] = p.map_score if _on_map(scan, idx, ranges_map, p) else 1.0
    conf = float(np.prod(list(scores.values())))
    if len(idx) < p.min_points:
        conf = 0.0
    return LegCluster(
        indices=np.asarray(idx, dtype=np.int64), center_xy=center, center_world=scan.sensor_xy_to_world(center)[0],
        diameter_m=float(diameter), size_m=size, width_m=width, residual_m=rms, extent_m=extent,
        linearity=linearity, arc_depth_m=arc_depth, confidence=conf,
        accepted=conf >= p.confidence_threshold, scores=scores,
    )


def detect_legs(scan: LidarScan, params: LegDetectorParams = LegDetectorParams(),
                map_ranges: np.ndarray | None = None) -> LegDetection:
    """Every cluster of the scan with its features and confidence; accepted ones are legs.

    map_ranges: optional (N,) ranges of the robot's map along the scan's beams (:func:`map_ranges`):
    clusters on the mapped surroundings are known obstacles, not legs; the map's returns inside any
    other cluster are dropped from it."""
    if map_ranges is not None:
        map_ranges = np.asarray(map_ranges, dtype=np.float64).reshape(-1)
        if map_ranges.shape[0] != scan.num_beams:
            raise ValueError(f"detect_legs: map_ranges has {map_ranges.shape[0]} values for {scan.num_beams} beams")
    clusters = []
    mask = np.zeros(scan.num_beams, dtype=bool)
    for idx in segment_scan(scan, params):
        idx = _without_map_returns(scan, idx, map_ranges, params)
        if len(idx) < 3:
            continue  # too few for any feature; never a leg (min_points >= 3 in practice)
        c = _cluster_features(scan, idx, params, map_ranges)
        clusters.append(c)
        if c.accepted:
            mask[idx] = True
    return LegDetection(clusters, mask)
