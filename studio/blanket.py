"""The blanket: a Blender cloth simulation dropped onto the person, baked to a static mesh (imports bpy).

:func:`simulate_blanket` builds a square grid of cloth above the body (see :func:`blanket_frame`
for where), lets Blender's cloth solver drop it for ``spec.frames`` frames onto the body (a
decimated collision proxy) and the furniture, reads the evaluated mesh of the last frame, and
removes everything it made from Blender. The result is then checked against the *full* body mesh:
blanket vertices inside the body are pushed out to the surface plus the cloth thickness, and the
penetration statistics before and after that fix are reported in ``BlanketResult.stats``.

:func:`cached_blanket` memoises it on disk (``$HMR_STUDIO_CACHE/blankets/``, default
``~/.cache/hmr-studio/blankets/``), keyed by a sha256 over every input and the Blender version.
"""
from __future__ import annotations

import dataclasses
import hashlib
import json
import pathlib
import time

import numpy as np

from pipeline import files
from pipeline.scene.spec import BlanketSpec

# cover -> (joints at the head-side end of the span, joints at the foot-side end)
COVER_SPANS: dict[str, tuple[tuple[str, ...], tuple[str, ...]]] = {
    "legs": (("L Knee", "R Knee"), ("L Ankle", "R Ankle")),
    "lower_body": (("Pelvis",), ("L Ankle", "R Ankle")),
    "full": (("Neck",), ("L Ankle", "R Ankle")),
}
# body decimation for the collision proxy (fraction of the faces kept); the reported penetration
# is measured against the full mesh and fixed there
PROXY_RATIO = 0.12
# the blanket keeps this far (horizontally) from the body above its span (a sitting person's
# torso and head) and this much higher than the span's joints counts as "above"
UPPER_BODY_MARGIN = 0.03
UPPER_BODY_RISE = 0.25
# full-resolution collision near these joints (radius [m]): feet with toes, hands with fingers
DETAIL_JOINTS = {"L Ankle": 0.26, "R Ankle": 0.26, "L Wrist": 0.22, "R Wrist": 0.22}
# Blender collider "cloth_friction" (0-80, default 5): a blanket hanging off a sitting person's
# knees slides off at the default
BODY_FRICTION = 40.0
FURNITURE_FRICTION = 10.0
COLLISION_QUALITY = 3
_JITTER_STREAM = 7
JITTER_CELLS = 8  # lattice of the smooth height jitter across the blanket (~20 cm apart)
_KEY_VERSION = 1


@dataclasses.dataclass
class BlanketResult:
    """The settled blanket: world vertices (V, 3) float64, triangles (F, 3) int64 and ``stats``
    (penetration before/after the push-out, clearance, timings; see :func:`penetration_stats`)."""

    vertices: np.ndarray
    faces: np.ndarray
    stats: dict

    def to_npz(self, path) -> None:
        np.savez(
            path,
            vertices=np.asarray(self.vertices, np.float64),
            faces=np.asarray(self.faces, np.int64),
            stats=np.array(json.dumps(self.stats, sort_keys=True)),
        )

    @classmethod
    def from_npz(cls, path) -> "BlanketResult":
        with np.load(path, allow_pickle=False) as z:
            return cls(z["vertices"].astype(np.float64), z["faces"].astype(np.int64), json.loads(str(z["stats"])))


@dataclasses.dataclass(frozen=True)
class BlanketFrame:
    """Where the flat blanket starts: centre (3,) world (z = the drop height), unit ``along``
    (toward the feet) and ``across`` (horizontal) axes."""

    center: np.ndarray
    along: np.ndarray
    across: np.ndarray


def _horizontal(v) -> np.ndarray:
    v = np.array(v, dtype=np.float64)
    v[2] = 0.0
    return v


def blanket_frame(spec: BlanketSpec, body_vertices: np.ndarray, joints: dict) -> BlanketFrame:
    """The blanket's start: centred over the ``spec.cover`` span, long side along the body.

    The long axis is the floor projection of neck -> mid-ankles (toward the feet); when that is
    short (a standing body) it is the horizontal perpendicular to the hips. The centre is the
    midpoint of the span's ends projected on the floor; if the blanket would then reach over body
    parts on the head side of the span that rise more than ``UPPER_BODY_RISE`` above its joints (a
    sitting person's chest and head), it slides toward the feet until it is clear of them. Height: ``drop_height`` above the highest body vertex under it."""
    j = {k: np.asarray(v, dtype=np.float64) for k, v in joints.items()}
    head_names, foot_names = COVER_SPANS[spec.cover]
    start = np.mean([j[n] for n in head_names], axis=0)
    end = np.mean([j[n] for n in foot_names], axis=0)
    ankles = (j["L Ankle"] + j["R Ankle"]) / 2
    along = _horizontal(ankles - j["Neck"])
    if np.linalg.norm(along) < 0.2:
        hips = _horizontal(j["L Hip"] - j["R Hip"])
        along = np.array([hips[1], -hips[0], 0.0])  # the person's front for an upright body
    along /= np.linalg.norm(along)
    across = np.array([-along[1], along[0], 0.0])
    w, length = spec.size
    center = _horizontal((start + end) / 2)
    v = np.asarray(body_vertices, dtype=np.float64)
    s = (v - center) @ along  # along-axis coordinate of every body vertex
    c = (v - center) @ across
    # body parts on the head side of the span that rise well above it (a sitting person's chest
    # and head, within the blanket's width): the blanket stays clear of them
    top = max(float(start[2]), float(end[2])) + UPPER_BODY_RISE
    s_start = float((start - center) @ along)
    upper = (v[:, 2] > top) & (s < s_start) & (np.abs(c) <= w / 2)
    if upper.any():
        limit = float(s[upper].max()) + UPPER_BODY_MARGIN  # the head-side edge may not be before this
        shift = max(0.0, limit - (-length / 2))
        center = center + shift * along
        s = s - shift
    under = (np.abs(s) <= length / 2) & (np.abs(c) <= w / 2)
    z_top = float(v[under, 2].max()) if under.any() else float(v[:, 2].max())
    center[2] = z_top + spec.drop_height
    return BlanketFrame(center, along, across)


def blanket_grid(spec: BlanketSpec, frame: BlanketFrame, seed: int) -> tuple[np.ndarray, np.ndarray]:
    """The flat starting grid: vertices (R*R, 3) world with a seeded height jitter, quads (.., 4).

    Vertex ``i * R + k`` is row i along the body (toward the feet), column k across."""
    n = spec.resolution
    w, length = spec.size
    a = np.linspace(-length / 2, length / 2, n)
    b = np.linspace(-w / 2, w / 2, n)
    A, B = np.meshgrid(a, b, indexing="ij")
    verts = frame.center + A.reshape(-1, 1) * frame.along + B.reshape(-1, 1) * frame.across
    verts[:, 2] += spec.wrinkle * smooth_jitter(n, seed)
    idx = np.arange(n * n).reshape(n, n)
    quads = np.stack([idx[:-1, :-1], idx[1:, :-1], idx[1:, 1:], idx[:-1, 1:]], axis=-1).reshape(-1, 4)
    return verts, quads


def smooth_jitter(n: int, seed: int, cells: int = JITTER_CELLS) -> np.ndarray:
    """(n * n,) a smooth seeded field in [-1, 1]: uniform random values on a ``cells`` x ``cells``
    lattice (``numpy.random.default_rng([seed, 7])``), bicubically (Catmull-Rom) interpolated.

    Smooth rather than per-vertex noise: Blender's cloth takes its rest lengths and bending angles
    from the starting mesh, so white noise would be baked in as a permanent crumple."""
    rng = np.random.default_rng([int(seed), _JITTER_STREAM])
    lattice = rng.uniform(-1.0, 1.0, (cells + 3, cells + 3))  # one ghost node on each side (+1 spare)
    x = np.linspace(0.0, cells - 1.0, n) + 1.0
    i = np.minimum(np.floor(x).astype(int), cells - 1)
    t = x - i

    def weights(t):
        t2, t3 = t * t, t * t * t
        return np.stack([-0.5 * t3 + t2 - 0.5 * t, 1.5 * t3 - 2.5 * t2 + 1.0, -1.5 * t3 + 2.0 * t2 + 0.5 * t,
                         0.5 * t3 - 0.5 * t2], axis=-1)

    w = weights(t)  # (n, 4)
    idx = i[:, None] + np.arange(-1, 3)[None, :]  # (n, 4)
    patch = lattice[idx[:, None, :, None], idx[None, :, None, :]]  # (n, n, 4, 4)
    field = np.einsum("ia,jb,ijab->ij", w, w, patch)
    return np.clip(field, -1.0, 1.0).ravel()


def triangulate(quads: np.ndarray) -> np.ndarray:
    q = np.asarray(quads)
    return np.concatenate([q[:, [0, 1, 2]], q[:, [0, 2, 3]]]).astype(np.int64)


# ----------------------------------------------------------------------------------------------
# penetration against the full body (Embree ray parity + exact nearest points on KD-tree candidates)


def inside_mask(points: np.ndarray, vertices: np.ndarray, faces: np.ndarray, caster=None) -> np.ndarray:
    """(N,) True where a point lies inside the closed mesh: majority vote of the crossing parity
    along three fixed directions (robust to the odd hole of a nearly watertight mesh)."""
    from pipeline.visibility.raycast import RayCaster

    caster = caster or RayCaster([(vertices, faces)])
    pts = np.asarray(points, dtype=np.float64)
    dirs = np.array([[0.0, 0.0, 1.0], [0.57735, 0.57735, -0.57735], [-0.70711, 0.0, -0.70711]])
    votes = np.zeros(len(pts), dtype=np.int64)
    for d in dirs:
        count = np.zeros(len(pts), dtype=np.int64)
        origin = pts.copy()
        active = np.arange(len(pts))
        for _ in range(64):
            if not len(active):
                break
            hits = caster.cast(origin[active], np.broadcast_to(d, (len(active), 3)))
            h = hits.hit
            count[active[h]] += 1
            origin[active[h]] = origin[active[h]] + (hits.t[h] + 1e-5)[:, None] * d
            active = active[h]
        votes += count % 2
    return votes >= 2


class BodySurface:
    """The closed body mesh for queries: Embree ray caster, KD-tree over the vertices, face normals."""

    def __init__(self, vertices: np.ndarray, faces: np.ndarray):
        from scipy.spatial import cKDTree

        from pipeline.visibility.raycast import RayCaster

        self.vertices = np.asarray(vertices, dtype=np.float64)
        self.faces = np.asarray(faces, dtype=np.int64)
        self.caster = RayCaster([(self.vertices, self.faces)])
        self.tree = cKDTree(self.vertices)
        tri = self.vertices[self.faces]
        n = np.cross(tri[:, 1] - tri[:, 0], tri[:, 2] - tri[:, 0])
        self.face_normals = n / np.maximum(np.linalg.norm(n, axis=1, keepdims=True), 1e-20)
        # vertex -> incident faces, padded with -1
        order = np.argsort(self.faces.ravel(), kind="stable")
        vert_of = self.faces.ravel()[order]
        counts = np.bincount(vert_of, minlength=len(self.vertices))
        width = int(counts.max())
        starts = np.concatenate([[0], np.cumsum(counts)[:-1]])
        rank = np.arange(len(order)) - starts[vert_of]
        self.vertex_faces = np.full((len(self.vertices), width), -1, dtype=np.int64)
        self.vertex_faces[vert_of, rank] = order // 3
        area_n = np.cross(tri[:, 1] - tri[:, 0], tri[:, 2] - tri[:, 0])
        vn = np.zeros_like(self.vertices)
        for k in range(3):
            np.add.at(vn, self.faces[:, k], area_n)
        self.vertex_normals = vn / np.maximum(np.linalg.norm(vn, axis=1, keepdims=True), 1e-20)
        e = np.sort(self.faces[:, [0, 1, 1, 2, 2, 0]].reshape(-1, 2), axis=1)
        self.edges = np.unique(e, axis=0)

    def inside(self, points: np.ndarray) -> np.ndarray:
        return inside_mask(points, self.vertices, self.faces, self.caster)

    def closest(self, points: np.ndarray, k: int = 8) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
        """Nearest surface points (N, 3), distances (N,), face ids (N,) among the faces around the
        ``k`` nearest vertices (exact for a mesh this fine at the distances that matter)."""
        pts = np.asarray(points, dtype=np.float64)
        _, nv = self.tree.query(pts, k=k)
        cand = self.vertex_faces[nv].reshape(len(pts), -1)  # (N, k * width)
        valid = cand >= 0
        cand_safe = np.where(valid, cand, 0)
        tri = self.vertices[self.faces[cand_safe]]  # (N, C, 3, 3)
        q = _closest_on_triangles(np.broadcast_to(pts[:, None], cand.shape + (3,)), tri)
        d2 = np.where(valid, np.sum((q - pts[:, None]) ** 2, axis=-1), np.inf)
        best = np.argmin(d2, axis=1)
        rows = np.arange(len(pts))
        return q[rows, best], np.sqrt(d2[rows, best]), cand[rows, best]


def _closest_on_triangles(p: np.ndarray, tri: np.ndarray) -> np.ndarray:
    """Closest points on triangles (..., 3, 3) to points (..., 3) (Ericson, Real-Time Collision
    Detection 5.1.5, vectorised)."""
    a, b, c = tri[..., 0, :], tri[..., 1, :], tri[..., 2, :]
    ab, ac, ap = b - a, c - a, p - a
    d1, d2 = np.sum(ab * ap, -1), np.sum(ac * ap, -1)
    bp = p - b
    d3, d4 = np.sum(ab * bp, -1), np.sum(ac * bp, -1)
    cp = p - c
    d5, d6 = np.sum(ab * cp, -1), np.sum(ac * cp, -1)
    va = d3 * d6 - d5 * d4
    vb = d5 * d2 - d1 * d6
    vc = d1 * d4 - d3 * d2
    with np.errstate(divide="ignore", invalid="ignore"):
        denom = va + vb + vc
        v = np.where(denom != 0, vb / denom, 0.0)
        w = np.where(denom != 0, vc / denom, 0.0)
        out = a + ab * v[..., None] + ac * w[..., None]  # interior
        # edges
        t_ab = np.where(d1 - d3 != 0, d1 / (d1 - d3), 0.0)
        t_ac = np.where(d2 - d6 != 0, d2 / (d2 - d6), 0.0)
        t_bc = np.where((d4 - d3) + (d5 - d6) != 0, (d4 - d3) / ((d4 - d3) + (d5 - d6)), 0.0)
    e_bc = (va <= 0) & (d4 - d3 >= 0) & (d5 - d6 >= 0)
    out = np.where(e_bc[..., None], b + (c - b) * t_bc[..., None], out)
    e_ac = (vb <= 0) & (d2 >= 0) & (d6 <= 0)
    out = np.where(e_ac[..., None], a + ac * t_ac[..., None], out)
    e_ab = (vc <= 0) & (d1 >= 0) & (d3 <= 0)
    out = np.where(e_ab[..., None], a + ab * t_ab[..., None], out)
    # vertices
    out = np.where(((d6 >= 0) & (d5 <= d6))[..., None], c, out)
    out = np.where(((d3 >= 0) & (d4 <= d3))[..., None], b, out)
    out = np.where(((d1 <= 0) & (d2 <= 0))[..., None], a, out)
    return out


def penetration_stats(points: np.ndarray, body: "BodySurface", faces: np.ndarray | None = None) -> dict:
    """Blanket vertices against the closed body mesh.

    max_penetration_m: deepest blanket vertex inside the body (0 if none); inside_count /
    inside_fraction; min_clearance_m: smallest signed distance to the body surface (negative
    inside); median_clearance_over_body_m: median distance to the body of the vertices that lie
    over it (a vertical ray down from them meets the body first); lowest_z_m: the blanket's lowest point."""
    pts = np.asarray(points, dtype=np.float64)
    inside = body.inside(pts)
    _, dist, _ = body.closest(pts)
    signed = np.where(inside, -dist, dist)
    down = body.caster.cast(pts, np.broadcast_to([0.0, 0.0, -1.0], pts.shape)).hit
    over = down & ~inside
    return {
        "max_penetration_m": float(dist[inside].max()) if inside.any() else 0.0,
        "inside_count": int(inside.sum()),
        "inside_fraction": float(inside.mean()),
        "min_clearance_m": float(signed.min()),
        "median_clearance_over_body_m": float(np.median(dist[over])) if over.any() else float("nan"),
        "over_body_count": int(over.sum()),
        "lowest_z_m": float(pts[:, 2].min()),
        "body_vertices_through": -1 if faces is None else int(len(body_edges_through(pts, faces, body))),
    }


def body_edges_through(blanket_vertices: np.ndarray, blanket_faces: np.ndarray, body: "BodySurface") -> np.ndarray:
    """(K,) indices of the body's vertices whose edges pass through the blanket surface (the body
    pokes through between blanket vertices, which the vertex test cannot see)."""
    from pipeline.visibility.raycast import RayCaster

    e = body.edges
    a, b = body.vertices[e[:, 0]], body.vertices[e[:, 1]]
    hits = RayCaster([(blanket_vertices, blanket_faces)]).cast(a, b - a)
    crossing = hits.hit & (hits.t <= 1.0)
    return np.unique(e[crossing].ravel())


def push_out(points: np.ndarray, body: "BodySurface", offset: float, rounds: int = 4) -> np.ndarray:
    """Move every point inside the body to its nearest body surface point plus ``offset`` along
    that face's outward normal (repeated, with a growing offset, while any point is still inside)."""
    pts = np.array(points, dtype=np.float64)
    for r in range(rounds):
        inside = np.flatnonzero(body.inside(pts))
        if not len(inside):
            break
        closest, _, tri = body.closest(pts[inside])
        pts[inside] = closest + body.face_normals[tri] * offset * (r + 1)
    return pts


def _out_of_colliders(points: np.ndarray, colliders: list, offset: float) -> tuple[np.ndarray, int, int]:
    """Push blanket vertices that ended inside a collider (a fast-falling fold can tunnel into the
    floor) out through its nearest face that does not face down, plus ``offset``; returns the
    points and the counts inside before and after."""
    pts = np.array(points, dtype=np.float64)
    before = after = 0
    for _, v, f in colliders:
        if len(f) == 0:
            continue
        surf = BodySurface(v, f)
        ins = np.flatnonzero(surf.inside(pts))
        before += len(ins)
        if len(ins):
            up = np.flatnonzero(surf.face_normals[:, 2] > -0.5)
            tri = v[f[up]]
            q = _closest_on_triangles(np.broadcast_to(pts[ins][:, None], (len(ins), len(up), 3)), tri)
            best = np.argmin(np.sum((q - pts[ins][:, None]) ** 2, axis=-1), axis=1)
            rows = np.arange(len(ins))
            pts[ins] = q[rows, best] + surf.face_normals[up[best]] * offset
            after += int(surf.inside(pts).sum())
    return pts, before, after


# ----------------------------------------------------------------------------------------------
# the Blender simulation


def detail_faces(body_vertices: np.ndarray, body_faces: np.ndarray, joints: dict) -> np.ndarray:
    """The body's faces near the ankles and wrists (feet, toes, hands, fingers): thin parts that
    the decimated proxy loses, so they collide at full resolution as well."""
    v = np.asarray(body_vertices, dtype=np.float64)
    near = np.zeros(len(v), dtype=bool)
    for name, radius in DETAIL_JOINTS.items():
        near |= np.linalg.norm(v - np.asarray(joints[name], dtype=np.float64), axis=1) < radius
    f = np.asarray(body_faces, dtype=np.int64)
    return f[near[f].all(axis=1)]


def _bpy_mesh_object(bpy, scene, name: str, vertices: np.ndarray, polys: np.ndarray, made: list):
    mesh = bpy.data.meshes.new(name)
    made.append(("meshes", mesh))
    n_v = len(vertices)
    polys = np.asarray(polys, dtype=np.int32)
    k = polys.shape[1]
    mesh.vertices.add(n_v)
    mesh.vertices.foreach_set("co", np.asarray(vertices, dtype=np.float32).ravel())
    mesh.loops.add(k * len(polys))
    mesh.loops.foreach_set("vertex_index", polys.ravel())
    mesh.polygons.add(len(polys))
    mesh.polygons.foreach_set("loop_start", np.arange(0, k * len(polys), k, dtype=np.int32))
    mesh.polygons.foreach_set("loop_total", np.full(len(polys), k, dtype=np.int32))
    mesh.update()
    mesh.validate(verbose=False)
    obj = bpy.data.objects.new(name, mesh)
    made.append(("objects", obj))
    scene.collection.objects.link(obj)
    return obj


def _add_collision(obj, thickness: float, friction: float) -> None:
    obj.modifiers.new("collision", "COLLISION")
    col = obj.collision
    col.thickness_outer = thickness
    col.thickness_inner = 0.2
    col.damping = 0.5
    col.cloth_friction = friction
    col.use_culling = False
    col.use_normal = False


def _run_cloth(spec: BlanketSpec, grid: np.ndarray, quads: np.ndarray, body_vertices, body_faces, colliders,
               proxy_ratio: float, detail_faces: np.ndarray | None = None) -> np.ndarray:
    """Blender cloth in a scene of its own (so the caller's scene, frame and objects are untouched);
    returns the last frame's world vertices. Everything created is removed again."""
    import bpy
    from mathutils import Matrix

    made: list = []
    scene = bpy.data.scenes.new("hmr_blanket_sim")
    made.append(("scenes", scene))
    try:
        scene.render.fps = 24
        scene.frame_start = 1
        scene.frame_end = spec.frames + 1
        scene.use_gravity = True
        scene.gravity = (0.0, 0.0, -9.81)
        body = _bpy_mesh_object(bpy, scene, "hmr_blanket_body", body_vertices, body_faces, made)
        if proxy_ratio < 1.0:
            dec = body.modifiers.new("decimate", "DECIMATE")
            dec.decimate_type = "COLLAPSE"
            dec.ratio = proxy_ratio
            if detail_faces is not None and len(detail_faces):
                used, inverse = np.unique(detail_faces, return_inverse=True)
                detail = _bpy_mesh_object(bpy, scene, "hmr_blanket_detail", body_vertices[used],
                                          inverse.reshape(-1, 3), made)
                _add_collision(detail, max(spec.thickness, 0.002), BODY_FRICTION)
        _add_collision(body, max(spec.thickness, 0.002), BODY_FRICTION)
        for i, (name, v, f) in enumerate(colliders):
            obj = _bpy_mesh_object(bpy, scene, f"hmr_blanket_col{i}_{name}", v, f, made)
            _add_collision(obj, max(spec.thickness, 0.002), FURNITURE_FRICTION)
        cloth = _bpy_mesh_object(bpy, scene, "hmr_blanket_cloth", grid, quads, made)
        cloth.matrix_world = Matrix.Identity(4)
        mod = cloth.modifiers.new("cloth", "CLOTH")
        st = mod.settings
        # Blender's "vertex mass" is not a physical per-vertex mass: its presets (0.15-1 kg) are used
        # at any resolution and air drag acts per vertex, so a true per-vertex mass (~0.2 g here)
        # falls like a feather. The areal density is used as the vertex mass instead.
        st.mass = float(spec.mass_kg_per_m2)
        st.quality = spec.quality
        st.tension_stiffness = spec.tension_stiffness
        st.compression_stiffness = spec.tension_stiffness
        st.shear_stiffness = spec.tension_stiffness
        st.bending_stiffness = spec.bending_stiffness
        st.air_damping = 1.0
        cs = mod.collision_settings
        cs.use_collision = True
        cs.use_self_collision = False
        cs.distance_min = spec.thickness
        cs.collision_quality = COLLISION_QUALITY
        cs.friction = 5.0
        mod.point_cache.frame_start = 1
        mod.point_cache.frame_end = spec.frames + 1
        for frame in range(1, spec.frames + 2):
            scene.frame_set(frame)
        depsgraph = scene.view_layers[0].depsgraph
        ev = cloth.evaluated_get(depsgraph)
        me = ev.to_mesh()
        try:
            co = np.empty(len(me.vertices) * 3, dtype=np.float32)
            me.vertices.foreach_get("co", co)
        finally:
            ev.to_mesh_clear()
        M = np.array(ev.matrix_world)
        co = co.reshape(-1, 3).astype(np.float64)
        return co @ M[:3, :3].T + M[:3, 3]
    finally:
        for kind, block in reversed(made):
            coll = getattr(bpy.data, kind)
            if block.name in coll and coll[block.name] == block:
                coll.remove(block, do_unlink=True)


def simulate_blanket(
    spec: BlanketSpec,
    body_vertices: np.ndarray,
    body_faces: np.ndarray,
    joints: dict,
    colliders: list,
    seed: int,
    proxy_ratio: float = PROXY_RATIO,
) -> BlanketResult:
    """Drop the blanket of ``spec`` onto the body (world (N, 3), faces (M, 3)) and the ``colliders``
    ([(name, vertices, faces)], world), ``spec.frames`` frames of Blender cloth; bake the last frame.

    ``joints``: evaluation joint name -> world (3,). The same inputs and seed give the same blanket.
    Leaves Blender's data as it found it."""
    t0 = time.perf_counter()
    body_v = np.asarray(body_vertices, dtype=np.float64)
    body_f = np.asarray(body_faces, dtype=np.int64)
    frame = blanket_frame(spec, body_v, joints)
    grid, quads = blanket_grid(spec, frame, seed)
    cols = [(str(n), np.asarray(v, np.float64), np.asarray(f, np.int64)) for n, v, f in colliders]
    t1 = time.perf_counter()
    settled = _run_cloth(spec, grid, quads, body_v, body_f, cols, proxy_ratio, detail_faces(body_v, body_f, joints))
    t2 = time.perf_counter()

    body = BodySurface(body_v, body_f)
    tris = triangulate(quads)
    before = penetration_stats(settled, body, tris)
    fixed = settled
    if before["inside_count"] or before["body_vertices_through"]:
        fixed = push_out(fixed, body, spec.thickness)
    fixed, col_before, col_after = _out_of_colliders(fixed, cols, spec.thickness)
    after = penetration_stats(fixed, body, tris)
    t3 = time.perf_counter()
    stats = {
        "before_fix": before,
        "after_fix": after,
        "pushed_out": int(before["inside_count"]),
        "inside_colliders_before_fix": col_before,
        "inside_colliders_after_fix": col_after,
        "start_z_m": float(frame.center[2]),
        "frames": int(spec.frames),
        "proxy_ratio": float(proxy_ratio),
        "seconds": {"setup": t1 - t0, "simulate": t2 - t1, "check": t3 - t2, "total": t3 - t0},
    }
    return BlanketResult(fixed, tris, stats)


# ----------------------------------------------------------------------------------------------
# on-disk cache


def cache_dir() -> pathlib.Path:
    """``$HMR_STUDIO_CACHE/blankets`` (``pipeline.files.cache_dir``)."""
    return files.cache_dir("blankets")


def cache_key(spec: BlanketSpec, body_vertices, body_faces, joints: dict, colliders: list, seed: int,
              proxy_ratio: float = PROXY_RATIO) -> str:
    """sha256 over every input: spec fields, seed, array bytes (dtype and shape included), bpy version."""
    import bpy

    h = hashlib.sha256()

    def put(tag: str, data: bytes) -> None:
        h.update(tag.encode() + b"\0" + len(data).to_bytes(8, "little") + data)

    def arr(tag: str, a, dtype) -> None:
        a = np.ascontiguousarray(a, dtype=dtype)
        put(tag, f"{a.dtype.str}{a.shape}".encode() + a.tobytes())

    put("version", str(_KEY_VERSION).encode())
    put("bpy", bpy.app.version_string.encode())
    put("spec", json.dumps(dataclasses.asdict(spec), sort_keys=True).encode())
    put("seed", str(int(seed)).encode())
    put("proxy_ratio", repr(float(proxy_ratio)).encode())
    arr("body_vertices", body_vertices, np.float64)
    arr("body_faces", body_faces, np.int64)
    for name in sorted(joints):
        arr(f"joint:{name}", joints[name], np.float64)
    for i, (name, v, f) in enumerate(colliders):
        put(f"collider{i}", str(name).encode())
        arr(f"collider{i}:v", v, np.float64)
        arr(f"collider{i}:f", f, np.int64)
    return h.hexdigest()


def cached_blanket(spec: BlanketSpec, body_vertices, body_faces, joints: dict, colliders: list, seed: int,
                   proxy_ratio: float = PROXY_RATIO) -> BlanketResult:
    """:func:`simulate_blanket`, memoised as ``<cache_dir>/<sha256>.npz`` (written atomically)."""
    key = cache_key(spec, body_vertices, body_faces, joints, colliders, seed, proxy_ratio)
    path = cache_dir() / f"{key}.npz"
    if path.is_file():
        try:
            result = BlanketResult.from_npz(path)
            result.stats["cached"] = True
            return result
        except (OSError, ValueError, KeyError):
            pass  # a damaged entry: simulate again and overwrite it
    result = simulate_blanket(spec, body_vertices, body_faces, joints, colliders, seed, proxy_ratio)
    path.parent.mkdir(parents=True, exist_ok=True)
    files.atomic_write_with(path, result.to_npz)
    result.stats["cached"] = False
    return result
