"""Vectorised ray casting against triangle meshes (Embree through ``embreex``), numpy in and out.

Used for the exact ground-truth passes (depth, instance and part ids: one ray through each pixel
centre, no anti-aliasing) and for per-vertex visibility. Geometry is float32 inside Embree.
"""
from __future__ import annotations

import dataclasses

import numpy as np
from embreex import rtcore_scene
from embreex.mesh_construction import TriangleMesh


@dataclasses.dataclass
class RayHits:
    """First hits of N rays.

    t:        (N,) ray parameter of the hit (in units of the direction's length), inf if none
    mesh:     (N,) index of the mesh hit (order given to :class:`RayCaster`), -1 if none
    triangle: (N,) triangle index within that mesh, -1 if none
    """

    t: np.ndarray
    mesh: np.ndarray
    triangle: np.ndarray

    @property
    def hit(self) -> np.ndarray:
        return self.mesh >= 0


class RayCaster:
    """A static scene of triangle meshes: ``meshes`` is a list of (vertices (Vi, 3), faces (Fi, 3))."""

    def __init__(self, meshes: list[tuple[np.ndarray, np.ndarray]]):
        self._scene = rtcore_scene.EmbreeScene()
        self._keep = []
        self.num_meshes = len(meshes)
        for vertices, faces in meshes:
            v = np.ascontiguousarray(vertices, dtype=np.float32)
            f = np.ascontiguousarray(faces, dtype=np.int32)
            if len(f) == 0:
                # keep mesh indices aligned with geomIDs: a degenerate placeholder far away
                v = np.full((3, 3), 1e9, dtype=np.float32)
                f = np.array([[0, 1, 2]], dtype=np.int32)
            self._keep.append((v, f))
            TriangleMesh(self._scene, v, f)

    def triangle(self, mesh: int, tri: int) -> np.ndarray:
        """(3, 3) float64 corners of triangle ``tri`` of mesh ``mesh``, as Embree holds them."""
        v, f = self._keep[mesh]
        return v[f[tri]].astype(np.float64)

    def triangles(self) -> np.ndarray:
        """(T, 3, 3) float64 corners of every triangle of every mesh, as Embree holds them (the
        far placeholders of empty meshes included)."""
        return np.concatenate([v[f].astype(np.float64) for v, f in self._keep], 0)

    def cast(self, origins: np.ndarray, directions: np.ndarray, t_min: float = 0.0) -> RayHits:
        """First hits of rays ``origin + t * direction`` with ``t > t_min``. origins (N, 3) or (3,)."""
        directions = np.ascontiguousarray(directions, dtype=np.float32)
        origins = np.ascontiguousarray(np.broadcast_to(origins, directions.shape), dtype=np.float32)
        if t_min > 0:
            origins = np.ascontiguousarray(origins + t_min * directions, dtype=np.float32)
        out = self._scene.run(origins, directions, output=1)
        mesh = out["geomID"].astype(np.int64)
        tri = out["primID"].astype(np.int64)
        t = out["tfar"].astype(np.float64) + t_min
        miss = mesh < 0
        t[miss] = np.inf
        tri[miss] = -1
        return RayHits(t=t, mesh=mesh, triangle=tri)


def blocked_sight_lines(caster: RayCaster, origin: np.ndarray, targets: np.ndarray, margin_m: float = 0.02) -> np.ndarray:
    """(N,) bool: whether the straight segment from ``origin`` (3,) to each of ``targets`` (N, 3)
    meets ``caster``'s geometry more than ``margin_m`` before the target (a target lying on a
    surface, a seated thigh on its seat, is not hidden by it). Targets closer than ``margin_m``
    are never blocked."""
    targets = np.asarray(targets, dtype=np.float64).reshape(-1, 3)
    if len(targets) == 0:
        return np.zeros(0, bool)
    d = targets - np.asarray(origin, dtype=np.float64).reshape(1, 3)
    length = np.linalg.norm(d, axis=1)
    hits = caster.cast(origin, d)  # t in units of the segment: the target at t = 1
    with np.errstate(divide="ignore", invalid="ignore"):
        return hits.t < 1.0 - margin_m / length
