"""Triangle meshes of the robot's primitives (box / cylinder / sphere), numpy only.

Every mesh is closed with outward-facing (counter-clockwise seen from outside) triangles.
"""
from __future__ import annotations

import dataclasses
import functools
import math

import numpy as np

from pipeline.robot.urdf import Geometry

CYLINDER_SEGMENTS = 24
SPHERE_RINGS = 12


@dataclasses.dataclass(frozen=True)
class RobotMesh:
    """One primitive of one link, in the world.

    link:     link name
    vertices: (N, 3) float64 world coordinates [m]
    faces:    (M, 3) int64 vertex indices, outward-facing
    material: material name (e.g. "hsr_white", "hsr_dark") or None
    name:     the URDF element's name ("" if none)
    """

    link: str
    vertices: np.ndarray
    faces: np.ndarray
    material: str | None
    name: str = ""


_BOX_FACES = np.array(
    [[0, 1, 3], [0, 3, 2], [4, 6, 7], [4, 7, 5], [0, 4, 5], [0, 5, 1],
     [2, 3, 7], [2, 7, 6], [0, 2, 6], [0, 6, 4], [1, 5, 7], [1, 7, 3]]
)


def box_mesh(size) -> tuple[np.ndarray, np.ndarray]:
    """Vertices (8, 3) and faces (12, 3) of a centred box with edge lengths ``size``."""
    corners = np.array([[x, y, z] for x in (-0.5, 0.5) for y in (-0.5, 0.5) for z in (-0.5, 0.5)])
    return corners * np.asarray(size, dtype=np.float64), _BOX_FACES.copy()


def cylinder_mesh(radius: float, length: float, segments: int = CYLINDER_SEGMENTS) -> tuple[np.ndarray, np.ndarray]:
    """A centred cylinder along z: vertices (2 * segments + 2, 3), faces (4 * segments, 3)."""
    a = 2 * math.pi * np.arange(segments) / segments
    ring = np.stack([radius * np.cos(a), radius * np.sin(a)], 1)
    h = length / 2
    v = np.concatenate([np.c_[ring, np.full(segments, -h)], np.c_[ring, np.full(segments, h)], [[0, 0, -h], [0, 0, h]]])
    i = np.arange(segments)
    j = (i + 1) % segments
    bc, tc = 2 * segments, 2 * segments + 1
    sides = np.concatenate([np.stack([i, j, j + segments], 1), np.stack([i, j + segments, i + segments], 1)])
    bottom = np.stack([np.full(segments, bc), j, i], 1)
    top = np.stack([np.full(segments, tc), i + segments, j + segments], 1)
    return v, np.concatenate([sides, bottom, top])


def sphere_mesh(radius: float, rings: int = SPHERE_RINGS, segments: int = CYLINDER_SEGMENTS) -> tuple[np.ndarray, np.ndarray]:
    """A UV sphere: two poles plus (rings - 1) rings of ``segments`` vertices."""
    th = math.pi * np.arange(1, rings) / rings
    ph = 2 * math.pi * np.arange(segments) / segments
    st, ct = np.sin(th)[:, None], np.cos(th)[:, None]
    ring = np.stack([st * np.cos(ph), st * np.sin(ph), np.broadcast_to(ct, (rings - 1, segments))], -1).reshape(-1, 3)
    v = radius * np.concatenate([ring, [[0, 0, 1], [0, 0, -1]]])
    north, south = len(v) - 2, len(v) - 1
    faces = []
    for s in range(segments):
        t = (s + 1) % segments
        faces.append([north, s, t])
        for r in range(rings - 2):
            a, b = r * segments + s, r * segments + t
            c, d = a + segments, b + segments
            faces += [[a, c, d], [a, d, b]]
        last = (rings - 2) * segments
        faces.append([south, last + t, last + s])
    return v, np.array(faces)


def primitive_mesh(g: Geometry) -> tuple[np.ndarray, np.ndarray]:
    """Vertices (N, 3) in the LINK frame (the geometry's origin applied) and faces (M, 3)."""
    if g.kind == "box":
        v, f = box_mesh(g.size)
    elif g.kind == "cylinder":
        v, f = cylinder_mesh(g.radius, g.length)
    else:
        v, f = sphere_mesh(g.radius)
    return v @ g.origin[:3, :3].T + g.origin[:3, 3], f


def sample_surface(g: Geometry, spacing: float) -> np.ndarray:
    """Points (P, 3) on the primitive's surface about ``spacing`` apart, in the LINK frame."""
    if g.kind == "box":
        half = np.asarray(g.size) / 2
        pts = []
        for ax in range(3):
            o1, o2 = [k for k in range(3) if k != ax]
            n1 = max(2, int(math.ceil(2 * half[o1] / spacing)) + 1)
            n2 = max(2, int(math.ceil(2 * half[o2] / spacing)) + 1)
            u, w = np.meshgrid(np.linspace(-half[o1], half[o1], n1), np.linspace(-half[o2], half[o2], n2))
            for sgn in (-1, 1):
                p = np.zeros((u.size, 3))
                p[:, ax], p[:, o1], p[:, o2] = sgn * half[ax], u.ravel(), w.ravel()
                pts.append(p)
        p = np.concatenate(pts)
    elif g.kind == "cylinder":
        r, h = g.radius, g.length / 2
        na = max(8, int(math.ceil(2 * math.pi * r / spacing)))
        nz = max(2, int(math.ceil(2 * h / spacing)) + 1)
        a = 2 * math.pi * np.arange(na) / na
        z = np.linspace(-h, h, nz)
        A, Z = np.meshgrid(a, z)
        side = np.stack([r * np.cos(A).ravel(), r * np.sin(A).ravel(), Z.ravel()], 1)
        caps = []
        for rr in np.arange(spacing, r, spacing)[::-1]:
            n = max(6, int(math.ceil(2 * math.pi * rr / spacing)))
            b = 2 * math.pi * np.arange(n) / n
            caps.append(np.stack([rr * np.cos(b), rr * np.sin(b)], 1))
        caps.append(np.zeros((1, 2)))
        c = np.concatenate(caps)
        p = np.concatenate([side, np.c_[c, np.full(len(c), -h)], np.c_[c, np.full(len(c), h)]])
    else:
        n = max(12, int(math.ceil(4 * math.pi * g.radius**2 / spacing**2)))
        k = np.arange(n) + 0.5
        phi = np.arccos(1 - 2 * k / n)
        th = math.pi * (1 + 5**0.5) * k
        p = g.radius * np.stack([np.cos(th) * np.sin(phi), np.sin(th) * np.sin(phi), np.cos(phi)], 1)
    return p @ g.origin[:3, :3].T + g.origin[:3, 3]


@functools.lru_cache(maxsize=None)
def _local_meshes(robot, kind: str):
    out = []
    table = robot.visuals if kind == "visual" else robot.collisions
    for link, geoms in table.items():
        for g in geoms:
            v, f = primitive_mesh(g)
            out.append((link, v, f, g.material, g.name))
    return out


def robot_meshes(robot, state, kind: str = "visual") -> list[RobotMesh]:
    """The robot's ``kind`` ("visual" or "collision") primitives as world-space triangle meshes.

    Cylinders have 24 segments; every mesh is closed and outward-facing. Collision meshes have
    ``material`` None.
    """
    if kind not in ("visual", "collision"):
        raise ValueError(f"robot_meshes: kind must be 'visual' or 'collision', got {kind!r}")
    local = _local_meshes(robot, kind)
    T = robot.fk(state, sorted({m[0] for m in local}))
    out = []
    for link, v, f, mat, name in local:
        W = T[link]
        out.append(RobotMesh(link, v @ W[:3, :3].T + W[:3, 3], f.copy(), mat, name))
    return out
