"""Collision checks of the robot's collision primitives against sampled scene surfaces. numpy/scipy.

Scene obstacles are triangle meshes sampled into points (~2 cm apart) kept per obstacle name; a
collision is an obstacle point inside a robot primitive grown by ``margin`` (oriented box,
cylinder, sphere). Self-collision: surface samples of one link inside another link's primitives,
for link pairs that are neither parent and child nor listed in robot.yaml
``self_collision_ignore``. Everything is vectorised over robot states (batched checks used by the
reachability scoring) and pruned with bounding spheres and a k-d tree.

``depth`` of a collision is how deep the point lies inside the GROWN primitive [m], i.e. the
penetration of the actual geometry plus ``margin`` (always > 0).
"""
from __future__ import annotations

import collections
import dataclasses
import hashlib
import math
from typing import Iterable, Mapping, NamedTuple

import numpy as np
from scipy.spatial import cKDTree

from pipeline.robot.geometry import sample_surface

FLOOR_CONTACT_Z = 0.005  # obstacle points below this height are ignored for the floor-contact links
SELF_SAMPLE_SPACING = 0.015


class Collision(NamedTuple):
    """link: robot link; other: obstacle name, or ``"self:<link>"`` for a self-collision; depth [m]."""

    link: str
    other: str
    depth: float


def _sample_triangles(vertices: np.ndarray, faces: np.ndarray, spacing: float) -> np.ndarray:
    """Points on a triangle mesh: the vertices plus, per triangle, a grid along the two edges that
    meet at its largest angle with at most ``spacing`` between neighbours along each edge."""
    v = np.asarray(vertices, dtype=np.float64).reshape(-1, 3)
    f = np.asarray(faces, dtype=np.int64).reshape(-1, 3)
    if len(f) == 0:
        return v.copy()
    tri = v[f]  # (T, 3, 3)
    opp = np.linalg.norm(np.roll(tri, -1, axis=1) - np.roll(tri, 1, axis=1), axis=2)  # edge opposite each corner
    k = np.argmax(opp, axis=1)  # corner with the largest angle
    ar = np.arange(len(f))
    v0, v1, v2 = tri[ar, k], tri[ar, (k + 1) % 3], tri[ar, (k + 2) % 3]
    e1, e2 = v1 - v0, v2 - v0
    n1 = np.maximum(1, np.ceil(np.linalg.norm(e1, axis=1) / spacing).astype(np.int64))
    n2 = np.maximum(1, np.ceil(np.linalg.norm(e2, axis=1) / spacing).astype(np.int64))
    big = (n1 > 1) | (n2 > 1)
    out = [v]
    if big.any():
        keys = n1[big] * 1_000_003 + n2[big]
        idx_big = np.nonzero(big)[0]
        for key in np.unique(keys):
            sel = idx_big[keys == key]
            a_n, b_n = int(n1[sel[0]]), int(n2[sel[0]])
            i, j = np.meshgrid(np.arange(a_n + 1) / a_n, np.arange(b_n + 1) / b_n, indexing="ij")
            keep = (i + j) <= 1 + 1e-9
            i, j = i[keep], j[keep]
            pts = v0[sel, None, :] + i[None, :, None] * e1[sel, None, :] + j[None, :, None] * e2[sel, None, :]
            out.append(pts.reshape(-1, 3))
            # the far edge (v1 -> v2) is not on the grid when a_n != b_n: sample it too
            t = np.linspace(0, 1, max(a_n, b_n) + 1)
            out.append((v1[sel, None, :] + t[None, :, None] * (v2 - v1)[sel, None, :]).reshape(-1, 3))
    pts = np.concatenate(out)
    return pts[first_of_each_row(np.round(pts / 1e-6).astype(np.int64))]


def first_of_each_row(keys: np.ndarray) -> np.ndarray:
    """(U,) sorted indices of the first occurrence of each distinct row of ``keys`` (N, C) int:
    ``np.sort(np.unique(keys, axis=0, return_index=True)[1])``, by a stable lexsort of the
    columns instead of numpy's row-as-record sort (several times faster; the same indices)."""
    keys = np.asarray(keys)
    if len(keys) == 0:
        return np.zeros(0, np.intp)
    order = np.lexsort(keys.T[::-1])  # stable: equal rows keep their original order
    k = keys[order]
    new_row = np.ones(len(k), bool)
    new_row[1:] = (k[1:] != k[:-1]).any(1)
    return np.sort(order[new_row])


@dataclasses.dataclass
class Obstacles:
    """Sampled obstacle surfaces.

    names:  obstacle names (index = label)
    points: (P, 3) world points [m]
    labels: (P,) int index into ``names``
    """

    names: tuple[str, ...]
    points: np.ndarray
    labels: np.ndarray
    floor_z: float | None = None  # the floor as an exact plane (top at this height), not sampled

    def __post_init__(self):
        self.points = np.asarray(self.points, dtype=np.float64).reshape(-1, 3)
        self.labels = np.asarray(self.labels, dtype=np.int64)
        self._tree: cKDTree | None | bool = False  # built on first use (False: not yet)
        self._parts: tuple[tuple[int, "Obstacles"], ...] | None = None  # (offset, set) of a union

    @classmethod
    def union(cls, sets: Iterable["Obstacles"], floor_z: float | None = None,
              floor_name: str | None = None) -> "Obstacles":
        """One set over the points of ``sets`` in order (equal names merged, in order of first
        appearance; ``floor_name`` appended where ``floor_z`` is given): the same names, points and
        labels as one set built over all of them, but each set keeps its own k-d tree, so a union
        of the same map with another person builds only the person's tree (the map's ~0.3 million
        wall points are not indexed again for every scene, view or touch).

        Queries (:meth:`pairs_within`, :meth:`indices_within`, :meth:`nearest_distance`) give the
        same sets and distances as over one tree, in a canonical order (sorted by index)."""
        names: list[str] = []
        pts, labels, parts, offset = [], [], [], 0
        for o in sets:
            for n in o.names:
                if n not in names:
                    names.append(n)
            remap = np.array([names.index(n) for n in o.names], dtype=np.int64)
            if len(o.points):
                pts.append(o.points)
                labels.append(remap[o.labels])
                parts.extend((offset + off, leaf) for off, leaf in o._leaves() if len(leaf.points))
                offset += len(o.points)
        if floor_name is not None and floor_z is not None and floor_name not in names:
            names.append(floor_name)
        out = cls(tuple(names), np.concatenate(pts) if pts else np.zeros((0, 3)),
                  np.concatenate(labels) if labels else np.zeros(0, np.int64), floor_z)
        out._parts = tuple(parts)
        return out

    def _leaves(self) -> tuple[tuple[int, "Obstacles"], ...]:
        """(offset, set) of the sets whose trees answer this one's queries (itself if not a union)."""
        parts = getattr(self, "_parts", None)  # (None also for a set pickled before unions)
        return parts if parts is not None else ((0, self),)

    def _bounds(self) -> np.ndarray:
        b = getattr(self, "_box", None)
        if b is None:
            b = self._box = np.stack([self.points.min(0), self.points.max(0)])
        return b

    def _near_leaves(self, lo: np.ndarray, hi: np.ndarray, radius: float):
        """The leaves with points that may lie within ``radius`` of the box [lo, hi]."""
        for off, o in self._leaves():
            if not len(o.points):
                continue
            b = o._bounds()
            gap = np.maximum(0.0, np.maximum(b[0] - hi, lo - b[1]))
            if float(np.sqrt(gap @ gap)) <= radius * (1 + 1e-9) + 1e-12:
                yield off, o

    def pairs_within(self, centres: np.ndarray, radius: float) -> tuple[np.ndarray, np.ndarray]:
        """(i, j): every pair of ``centres[i]`` (n, 3) and ``points[j]`` at most ``radius`` apart
        (``cKDTree.sparse_distance_matrix``'s pairs), sorted by (i, j)."""
        centres = np.asarray(centres, dtype=np.float64).reshape(-1, 3)
        ii, jj = [], []
        if len(centres) and len(self.points):
            ctree = None
            for off, o in self._near_leaves(centres.min(0), centres.max(0), radius):
                ctree = ctree if ctree is not None else cKDTree(centres)
                pr = ctree.sparse_distance_matrix(o.tree, radius, output_type="ndarray")
                if len(pr):
                    ii.append(pr["i"].astype(np.int64))
                    jj.append(pr["j"].astype(np.int64) + off)
        if not ii:
            return np.zeros(0, np.int64), np.zeros(0, np.int64)
        i, j = np.concatenate(ii), np.concatenate(jj)
        order = np.lexsort((j, i))
        return i[order], j[order]

    def indices_within(self, point: np.ndarray, radius: float) -> np.ndarray:
        """(k,) sorted indices of the points at most ``radius`` from ``point`` (3,)."""
        point = np.asarray(point, dtype=np.float64).reshape(3)
        out = [np.asarray(o.tree.query_ball_point(point, radius), dtype=np.int64) + off
               for off, o in self._near_leaves(point, point, radius)]
        return np.sort(np.concatenate(out)) if out else np.zeros(0, np.int64)

    def nearest_distance(self, points: np.ndarray, upper: float = np.inf) -> np.ndarray:
        """(n,) distance from each of ``points`` (n, 3) to the nearest obstacle point; inf where
        none lies within ``upper`` (``cKDTree.query(k=1, distance_upper_bound=upper)``)."""
        points = np.asarray(points, dtype=np.float64).reshape(-1, 3)
        d = np.full(len(points), np.inf)
        for _, o in self._leaves():
            if len(o.points) and len(points):
                d = np.minimum(d, o.tree.query(points, k=1, distance_upper_bound=upper)[0])
        return d

    @property
    def tree(self) -> cKDTree | None:
        """The points' k-d tree (None without points), built the first time it is asked for: a set
        made only to be merged into another (the loop's estimated person) never builds one."""
        if getattr(self, "_tree", False) is False:  # (False also for a set pickled before the lazy tree)
            self._tree = cKDTree(self.points) if len(self.points) else None
        return self._tree

    @classmethod
    def from_meshes(
        cls, meshes: Iterable[tuple[str, np.ndarray, np.ndarray]], spacing: float = 0.02, floor_name: str | None = "floor",
        cached: bool = False,
    ) -> "Obstacles":
        """``meshes``: (name, vertices (N, 3), faces (M, 3)) triples; equal names are merged.
        Each surface is sampled so that no triangle is left with gaps wider than ``spacing`` [m].
        The mesh named ``floor_name`` is not sampled: it becomes the plane z = (its highest vertex),
        checked exactly against every primitive except the floor-contact links (base_link).

        ``cached``: each mesh's sampled points and their k-d tree are kept per process by the mesh's
        content (name, spacing, exact vertex and face bytes; an LRU of ``MESH_CACHE_SIZE``) and the
        result is their :meth:`union`: the same names, points and labels, and a room's walls,
        furniture and map are sampled and indexed once for every scene, view and episode."""
        if cached:
            return cls._from_meshes_cached(meshes, spacing, floor_name)
        names: list[str] = []
        pts, labels = [], []
        floor_z = None
        for name, v, f in meshes:
            if floor_name is not None and name == floor_name:
                vz = float(np.asarray(v)[:, 2].max())
                floor_z = vz if floor_z is None else max(floor_z, vz)
                continue
            if name not in names:
                names.append(name)
            p = _sample_triangles(v, f, spacing)
            pts.append(p)
            labels.append(np.full(len(p), names.index(name)))
        if floor_z is not None:
            names.append(floor_name)
        if not pts:
            return cls(tuple(names), np.zeros((0, 3)), np.zeros(0, np.int64), floor_z)
        return cls(tuple(names), np.concatenate(pts), np.concatenate(labels), floor_z)

    @classmethod
    def _from_meshes_cached(cls, meshes, spacing: float, floor_name: str | None) -> "Obstacles":
        leaves, floor_z = [], None
        for name, v, f in meshes:
            if floor_name is not None and name == floor_name:
                vz = float(np.asarray(v)[:, 2].max())
                floor_z = vz if floor_z is None else max(floor_z, vz)
                continue
            leaves.append(_mesh_set(name, v, f, spacing))
        return cls.union(leaves, floor_z=floor_z, floor_name=floor_name)

    @classmethod
    def from_points(cls, named: Iterable[tuple[str, np.ndarray]]) -> "Obstacles":
        return cls.from_meshes(((n, p, np.zeros((0, 3), np.int64)) for n, p in named))

    def without(self, names: Iterable[str]) -> "Obstacles":
        drop = {self.names.index(n) for n in names if n in self.names}
        keep = ~np.isin(self.labels, list(drop))
        floor_z = None if (self.floor_z is not None and "floor" in set(names)) else self.floor_z
        return Obstacles(self.names, self.points[keep], self.labels[keep], floor_z)

    def __len__(self) -> int:
        return len(self.points)


MESH_CACHE_SIZE = 64
_MESH_SETS: collections.OrderedDict = collections.OrderedDict()


def mesh_key(name: str, vertices, faces) -> tuple:
    """What a mesh's sampled points depend on besides the spacing: its name and the exact bytes of
    its arrays (float64 vertices, int64 faces)."""
    v = np.ascontiguousarray(vertices, dtype=np.float64)
    f = np.ascontiguousarray(faces, dtype=np.int64)
    return (name, v.shape, f.shape, hashlib.sha1(v.tobytes()).digest(), hashlib.sha1(f.tobytes()).digest())


def _mesh_set(name: str, vertices, faces, spacing: float) -> Obstacles:
    """The one-mesh set ``Obstacles.from_meshes([(name, vertices, faces)], spacing, floor_name=None)``,
    kept by content (its points read-only; its k-d tree built on first use, then kept with it)."""
    v = np.ascontiguousarray(vertices, dtype=np.float64)
    f = np.ascontiguousarray(faces, dtype=np.int64)
    key = (float(spacing),) + mesh_key(name, v, f)
    hit = _MESH_SETS.get(key)
    if hit is not None:
        _MESH_SETS.move_to_end(key)
        return hit
    pts = _sample_triangles(v, f, spacing)
    pts.flags.writeable = False
    out = _MESH_SETS[key] = Obstacles((name,), pts, np.zeros(len(pts), np.int64))
    while len(_MESH_SETS) > MESH_CACHE_SIZE:
        _MESH_SETS.popitem(last=False)
    return out


# --------------------------------------------------------------------------------------------
# the robot's collision model (cached on the robot)
# --------------------------------------------------------------------------------------------
@dataclasses.dataclass
class _Prim:
    link: str
    kind: str
    origin: np.ndarray  # link_from_prim (4, 4)
    half: np.ndarray  # box half sizes; cylinder (r, r, h/2); sphere (r, r, r)
    bound: float  # bounding radius about the prim origin
    samples: np.ndarray  # (S, 3) surface samples in the LINK frame


@dataclasses.dataclass
class _Model:
    prims: list[_Prim]
    links: list[str]
    self_pairs: list[tuple[int, int]]  # prim index pairs to test (fewer samples first)


def collision_model(robot) -> _Model:
    """The robot's collision primitives with surface samples and the self-collision pair list
    (cached on the robot)."""
    m = getattr(robot, "_collision_model", None)
    if m is not None:
        return m
    prims = []
    for link, geoms in robot.collisions.items():
        for g in geoms:
            prims.append(_Prim(link, g.kind, g.origin, g.half_extents(), g.bounding_radius(), sample_surface(g, SELF_SAMPLE_SPACING)))
    pairs = []
    for i, a in enumerate(prims):
        for j in range(i + 1, len(prims)):
            b = prims[j]
            pr = frozenset((a.link, b.link))
            if a.link == b.link or pr in robot.adjacent or pr in robot.self_collision_ignore:
                continue
            pairs.append((i, j) if len(a.samples) <= len(b.samples) else (j, i))
    m = _Model(prims, list(robot.collisions), pairs)
    robot._collision_model = m
    return m


def _inside_depth(kind: str, half: np.ndarray, local: np.ndarray, margin: float) -> np.ndarray:
    """(K,) depth of local points inside the primitive grown by margin (> 0 inside)."""
    if kind == "box":
        return np.min(half + margin - np.abs(local), axis=1)
    if kind == "cylinder":
        rho = np.hypot(local[:, 0], local[:, 1])
        return np.minimum(half[0] + margin - rho, half[2] + margin - np.abs(local[:, 2]))
    return half[0] + margin - np.linalg.norm(local, axis=1)


def check_batch(
    robot,
    Q: np.ndarray,
    obstacles: Obstacles | None = None,
    margin: float = 0.01,
    ignore: Mapping[str, Iterable[str]] | None = None,
    self_collision: bool = True,
    self_margin: float = 0.0,
    details: bool = False,
):
    """Collisions of N robot configurations ``Q`` (N, len(robot.dof_names)).

    Returns ``collides`` (N,) bool; with ``details=True`` also a list of
    (state index, :class:`Collision`) with the deepest point per (state, link, other).
    ``ignore``: {link: obstacle names} to skip; the key ``"*"`` applies to every link.
    """
    Q = np.atleast_2d(np.asarray(Q, dtype=np.float64))
    N = len(Q)
    model = collision_model(robot)
    T = robot.fk_batch(Q, model.links)
    collides = np.zeros(N, bool)
    found: dict[tuple[int, str, str], float] = {}
    ignore = {k: set(v) for k, v in (ignore or {}).items()}
    floor_links = set(robot.config.floor_contact_links)

    def record(states, depths, link, others):
        collides[states] = True
        if details:
            for s, d, o in zip(states.tolist(), depths.tolist(), others):
                key = (s, link, o)
                if d > found.get(key, -math.inf):
                    found[key] = d

    if obstacles is not None and obstacles.floor_z is not None:
        fz = obstacles.floor_z
        for p in model.prims:
            if p.link in floor_links or "floor" in ignore.get(p.link, set()) | ignore.get("*", set()):
                continue
            W = T[p.link] @ p.origin
            R = W[:, :3, :3]
            if p.kind == "box":
                drop = np.abs(R[:, 2, :]) @ p.half
            elif p.kind == "cylinder":
                c = np.abs(R[:, 2, 2])
                drop = c * p.half[2] + p.half[0] * np.sqrt(np.maximum(0.0, 1 - c * c))
            else:
                drop = np.full(N, p.half[0])
            d = fz + margin - (W[:, 2, 3] - drop)
            hit = d > 0
            if hit.any():
                record(np.nonzero(hit)[0], d[hit], p.link, ["floor"] * int(hit.sum()))

    if obstacles is not None and len(obstacles):
        for p in model.prims:
            # without details, a state that already collides needs no further test
            todo = np.arange(N) if details else np.nonzero(~collides)[0]
            if len(todo) == 0:
                break
            skip = ignore.get(p.link, set()) | ignore.get("*", set())
            skip_ids = [obstacles.names.index(n) for n in skip if n in obstacles.names]
            W = T[p.link][todo] @ p.origin  # (n, 4, 4)
            lid, pid = obstacles.pairs_within(W[:, :3, 3], p.bound + margin)
            if len(pid) == 0:
                continue
            sid = todo[lid]
            pts = obstacles.points[pid]
            keep = np.ones(len(pid), bool)
            if skip_ids:
                keep &= ~np.isin(obstacles.labels[pid], skip_ids)
            if p.link in floor_links:
                keep &= pts[:, 2] >= FLOOR_CONTACT_Z
            if not keep.any():
                continue
            sid, lid, pid, pts = sid[keep], lid[keep], pid[keep], pts[keep]
            R, t = W[lid, :3, :3], W[lid, :3, 3]
            local = np.einsum("kji,kj->ki", R, pts - t)
            d = _inside_depth(p.kind, p.half, local, margin)
            hit = d > 0
            if hit.any():
                record(sid[hit], d[hit], p.link, [obstacles.names[i] for i in obstacles.labels[pid[hit]]])

    if self_collision:
        W = [T[p.link] @ p.origin for p in model.prims]  # world_from_prim (N, 4, 4)
        for i, j in model.self_pairs:
            src, dst = model.prims[i], model.prims[j]
            dist = np.linalg.norm(W[i][:, :3, 3] - W[j][:, :3, 3], axis=1)
            near = np.nonzero((dist < src.bound + dst.bound + self_margin) & (True if details else ~collides))[0]
            if len(near) == 0:
                continue
            # every sample of the smaller primitive, plus the larger one's centre (containment),
            # expressed in the other primitive's frame: dst_from_link(src) = inv(W_dst) T_src
            Td, Ts = W[j][near], T[src.link][near]
            Rds = np.einsum("nji,njk->nik", Td[:, :3, :3], Ts[:, :3, :3])
            tds = np.einsum("nji,nj->ni", Td[:, :3, :3], Ts[:, :3, 3] - Td[:, :3, 3])
            P = np.einsum("nij,sj->nsi", Rds, src.samples) + tds[:, None, :]
            d = _inside_depth(dst.kind, dst.half, P.reshape(-1, 3), self_margin).reshape(len(near), -1).max(1)
            Ws = W[i][near]
            c = np.einsum("nji,nj->ni", Ws[:, :3, :3], Td[:, :3, 3] - Ws[:, :3, 3])  # dst centre in src frame
            d = np.maximum(d, _inside_depth(src.kind, src.half, c, self_margin))
            hit = d > 0
            if hit.any():
                record(near[hit], d[hit], src.link, [f"self:{dst.link}"] * int(hit.sum()))
    if details:
        det = sorted(((s, Collision(l, o, d)) for (s, l, o), d in found.items()), key=lambda x: (x[0], -x[1].depth))
        return collides, det
    return collides


def check(
    robot,
    state,
    obstacles: Obstacles | None = None,
    margin: float = 0.01,
    ignore: Mapping[str, Iterable[str]] | None = None,
    self_collision: bool = True,
) -> list[Collision]:
    """Collisions of one :class:`RobotState`: a list of (link, other, depth), deepest first; empty
    when the state is free. ``other`` is an obstacle name or ``"self:<link>"``."""
    _, det = check_batch(robot, robot.q_vector(state)[None], obstacles, margin, ignore, self_collision, details=True)
    return [c for _, c in det]
