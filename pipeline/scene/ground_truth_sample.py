"""The ray-cast ground truth of one generated sample, with what its views share built once (numpy; no bpy).

:class:`StaticScene` holds Embree scenes over a sample's static meshes and over the person alone;
a robot pose adds only its links (:class:`MergedCaster`), so the drawn views, the LiDAR scan and
the views of a shared scene (``camera.views_per_scene``) do not rebuild the whole scene's BVH.
:func:`observe` and :func:`scan` give what ``SimWorld.ground_truth`` and ``SimWorld.scan`` give.

:func:`amodal_person_mask` gives the person's amodal mask (the pixels whose ray hits the person
when every other object is removed) from the visible mask of the full scene's pass plus rays
through only the pixels that can still be amodal: those inside the bounding box of the person's
projected vertices that are not already the visible person. The result equals a full-image pass
against the person alone, pixel for pixel:

* a pixel whose first hit in the full scene is a person triangle hits that same triangle (the
  same float32 ray and vertices) against the person alone;
* a ray through a pixel centre hits a triangle lying in front of the camera only inside the
  triangle's projection, hence inside the box of the projected vertices (a 2-pixel margin covers
  Embree's edge tolerance); if any vertex lies within 1 cm of the camera plane or behind it, the
  projection is unbounded and every non-visible pixel is cast.
"""
from __future__ import annotations

import dataclasses

import numpy as np

from pipeline.camera import Camera
from pipeline.scene.resolve import ResolvedScene
from pipeline.scene.robot_views import robot_scene_meshes, static_caster
from pipeline.scene.sensors import simulate_scan
from pipeline.scene.sim_world import ground_truth_observation
from pipeline.sensing.measurements import LidarScan
from pipeline.sensing.world import Observation
from pipeline.visibility.frustum import pixel_mask
from pipeline.visibility.raycast import RayCaster, RayHits

BOX_MARGIN_PX = 2
MIN_DEPTH_M = 0.01


def amodal_person_mask(camera: Camera, person: RayCaster, vertices: np.ndarray, visible: np.ndarray) -> np.ndarray:
    """(H, W) bool: the pixels whose ray through the pixel centre hits ``person`` (a caster of the
    person's mesh alone, mesh 0).

    vertices: (V, 3) world metres, the person's mesh vertices (those of ``person``);
    visible: (H, W) bool, the pixels whose first hit in the full scene is the person.
    """
    w, h = camera.intrinsics.width, camera.intrinsics.height
    visible = np.asarray(visible, dtype=bool)
    if visible.shape != (h, w):
        raise ValueError(f"amodal_person_mask: visible mask has shape {visible.shape}, expected {(h, w)}")
    out = visible.copy()
    uv, z = camera.project(vertices)
    if len(z) and np.all(z > MIN_DEPTH_M):
        u0 = max(int(np.floor(uv[:, 0].min())) - BOX_MARGIN_PX, 0)
        u1 = min(int(np.ceil(uv[:, 0].max())) + BOX_MARGIN_PX, w - 1)
        v0 = max(int(np.floor(uv[:, 1].min())) - BOX_MARGIN_PX, 0)
        v1 = min(int(np.ceil(uv[:, 1].max())) + BOX_MARGIN_PX, h - 1)
        if u0 > u1 or v0 > v1:
            return out  # the person projects outside the image
    else:
        u0, u1, v0, v1 = 0, w - 1, 0, h - 1
    todo = ~visible[v0:v1 + 1, u0:u1 + 1]
    if todo.any():
        origin, dirs = _box_rays(camera, u0, u1, v0, v1)
        sel = todo.ravel()
        hit = np.zeros(sel.shape, dtype=bool)
        hit[sel] = person.cast(origin, dirs[sel]).hit
        out[v0:v1 + 1, u0:u1 + 1] |= hit.reshape(todo.shape)
    return out


def _box_rays(camera: Camera, u0: int, u1: int, v0: int, v1: int) -> tuple[np.ndarray, np.ndarray]:
    """:meth:`Camera.pixel_rays` restricted to the pixels u0..u1 x v0..v1 (row-major), by the same
    arithmetic element by element."""
    i = camera.intrinsics
    u, v = np.meshgrid(np.arange(u0, u1 + 1, dtype=np.float64), np.arange(v0, v1 + 1, dtype=np.float64))
    d_cam = np.stack([(u - i.cx) / i.fx, (v - i.cy) / i.fy, np.ones_like(u)], -1).reshape(-1, 3)
    return camera.position, d_cam @ camera.world_from_camera[:3, :3].T


class MergedCaster:
    """The first hits of a static scene and a moving part (the robot's links) cast separately,
    without building one Embree scene over both for every robot pose.

    Mesh indices are those of one caster over ``static``'s meshes followed by ``moving``'s (as
    :func:`pipeline.scene.robot_views.scene_with_robot` orders them). A ray takes the moving
    part's hit where it is strictly nearer, else the static one's; each triangle's hit parameter
    is Embree's for that ray and triangle either way, so the result equals the combined scene's
    except where a static and a moving triangle are hit at exactly the same parameter.
    """

    def __init__(self, static: RayCaster, moving: RayCaster | None):
        self.static, self.moving = static, moving
        self.num_meshes = static.num_meshes + (moving.num_meshes if moving is not None else 0)

    def cast(self, origins: np.ndarray, directions: np.ndarray, t_min: float = 0.0) -> RayHits:
        """First hits of rays ``origin + t * direction``, t > t_min (:meth:`RayCaster.cast`)."""
        a = self.static.cast(origins, directions, t_min)
        if self.moving is None:
            return a
        b = self.moving.cast(origins, directions, t_min)
        take = b.t < a.t
        return RayHits(t=np.where(take, b.t, a.t), mesh=np.where(take, b.mesh + self.static.num_meshes, a.mesh),
                       triangle=np.where(take, b.triangle, a.triangle))

    def cast_image(self, camera: Camera, origin: np.ndarray, directions: np.ndarray) -> RayHits:
        """:meth:`cast` of the rays through every pixel centre of ``camera`` (``camera.pixel_rays()``,
        given): the moving part is cast only through the pixels that can see one of its triangles
        (:func:`pipeline.visibility.frustum.pixel_mask`; every pixel where that is not bounded), so
        the hits equal :meth:`cast`'s, ray for ray, at a fraction of the cost (the robot's links
        cover a few pixels of its own head camera's image, or none)."""
        if self.moving is None:
            return self.cast(origin, directions)
        mask = pixel_mask(camera, self.moving.triangles())
        if mask is None:
            return self.cast(origin, directions)
        a = self.static.cast(origin, directions)
        sel = np.flatnonzero(mask.ravel())
        if len(sel) == 0:
            return a
        b = self.moving.cast(origin, np.asarray(directions)[sel])
        take = b.t < a.t[sel]
        t, mesh, tri = a.t.copy(), a.mesh.copy(), a.triangle.copy()
        idx = sel[take]
        t[idx], mesh[idx], tri[idx] = b.t[take], b.mesh[take] + self.static.num_meshes, b.triangle[take]
        return RayHits(t=t, mesh=mesh, triangle=tri)

    def triangle(self, mesh: int, tri: int) -> np.ndarray:
        """(3, 3) float64 corners of triangle ``tri`` of mesh ``mesh`` (merged numbering)."""
        n = self.static.num_meshes
        return self.static.triangle(mesh, tri) if mesh < n else self.moving.triangle(mesh - n, tri)


@dataclasses.dataclass
class StaticScene:
    """What a generated sample's ray casts share across its drawn views (and across the views of a
    shared scene): Embree scenes over the static meshes (person, furniture, room, side table,
    blanket; ``resolved.meshes`` in order) and over the person alone.

    caster: the static meshes; instance_ids: (len(meshes),) their instance ids; human_only: the
    person's mesh alone (mesh 0); num_meshes: len(resolved.meshes) when it was built.
    """

    caster: RayCaster
    instance_ids: list[int]
    human_only: RayCaster
    num_meshes: int

    @classmethod
    def build(cls, resolved: ResolvedScene, faces: np.ndarray) -> "StaticScene":
        meshes = list(resolved.meshes)
        # the same Embree scene the robot's view checks use (robot_views.static_caster: one per list
        # of mesh objects), so a scene's static BVH is built once, not twice
        return cls(static_caster(resolved), [m.instance_id for m in meshes],
                   RayCaster([(resolved.human_vertices, faces)]), len(meshes))

    def with_robot(self, resolved: ResolvedScene, state, exclude_links=()) -> tuple[MergedCaster, list[int]]:
        """The static scene plus the robot's links at ``state`` (less ``exclude_links``): a caster
        and the instance id of each of its meshes, in ``scene_with_robot``'s order."""
        if len(resolved.meshes) != self.num_meshes:
            raise ValueError(f"StaticScene: built over {self.num_meshes} meshes, the scene now has {len(resolved.meshes)}")
        links = []
        if resolved.robot is not None and state is not None:
            r = resolved.spec.robot
            links = robot_scene_meshes(resolved.robot, state, r.color, r.accent_color, exclude_links)
        moving = RayCaster([(m.vertices, m.faces) for m in links]) if links else None
        return MergedCaster(self.caster, moving), self.instance_ids + [m.instance_id for m in links]


def observe(resolved: ResolvedScene, static: StaticScene, state, camera: Camera, face_parts: np.ndarray) -> Observation:
    """The exact ground truth of ``camera`` with the robot at ``state``: what
    :meth:`pipeline.scene.sim_world.SimWorld.ground_truth` gives, cast through :class:`MergedCaster`."""
    caster, ids = static.with_robot(resolved, state)
    return ground_truth_observation(resolved, camera, caster, ids, face_parts)


def scan(resolved: ResolvedScene, static: StaticScene, state, rng: np.random.Generator) -> LidarScan:
    """The base LiDAR's scan at ``state`` (:meth:`SimWorld.scan`: every surface but the base link)."""
    caster, ids = static.with_robot(resolved, state, exclude_links=("base_link",))
    return simulate_scan(caster, ids, resolved.robot.world_from_lidar(state), resolved.spec.lidar, rng)
