"""The robot in a resolved scene: per-view robot states from the camera IK, and the scene geometry
with the robot posed (numpy; no Blender).

The static scene (human, furniture, room, blanket) is ``ResolvedScene.meshes``; the robot moves, so
its triangles are made per :class:`~pipeline.robot.RobotState` by :func:`scene_with_robot`.
"""
from __future__ import annotations

import collections
import dataclasses
import math

import numpy as np

from pipeline.body import skeleton
from pipeline.camera import Camera, Intrinsics
from pipeline.visibility.ground_truth import INSTANCE_IDS
from pipeline.visibility.raycast import RayCaster
from pipeline.scene.resolve import ResolvedScene, SceneMesh, view_eye_target
from pipeline.scene.spec import SpecError


@dataclasses.dataclass
class SceneGeometry:
    """Everything a ray can hit for one robot state: static meshes then robot links.

    caster:       Embree scene over ``meshes`` (same order)
    meshes:       the SceneMesh list (robot links have kind "robot" and name "robot/<link>")
    instance_ids: (len(meshes),) instance id of each mesh
    """

    caster: RayCaster
    meshes: list[SceneMesh]
    instance_ids: list[int]

    def mesh_index(self, name: str) -> int:
        return [m.name for m in self.meshes].index(name)


def robot_scene_meshes(robot, state, color=(0.92, 0.92, 0.92), accent=(0.1, 0.1, 0.12), exclude_links=()) -> list[SceneMesh]:
    """The robot's links posed at ``state`` as world-frame SceneMesh pieces (kind "robot")."""
    from pipeline.robot.geometry import robot_meshes

    out = []
    for rm in robot_meshes(robot, state):
        if rm.link in exclude_links:
            continue
        c = accent if "dark" in (rm.material or "") else color
        out.append(SceneMesh(f"robot/{rm.link}", rm.vertices, rm.faces, "robot", tuple(c)))
    return out


def scene_with_robot(resolved: ResolvedScene, state=None, exclude_links=(), include_static=True) -> SceneGeometry:
    """A caster over the static scene plus the robot at ``state`` (default: none, or the first view's).

    exclude_links: robot links left out (e.g. ``base_link`` for the LiDAR, which sits in a notch of
    the base; the hand links for the touch ray)."""
    meshes = list(resolved.meshes) if include_static else []
    if resolved.robot is not None and state is not None:
        r = resolved.spec.robot
        meshes += robot_scene_meshes(resolved.robot, state, r.color, r.accent_color, exclude_links)
    caster = RayCaster([(m.vertices, m.faces) for m in meshes])
    return SceneGeometry(caster, meshes, [m.instance_id for m in meshes])


def static_first_hits(resolved: ResolvedScene, camera: Camera) -> np.ndarray:
    """(H * W,) ray parameter of the first static surface (``resolved.meshes``: no robot) through
    every pixel centre of ``camera`` (inf where none): what :func:`robot_pixel_fraction` compares
    the robot's links against, computed once for a camera that does not move."""
    origin, dirs = camera.pixel_rays()
    return scene_with_robot(resolved, None).caster.cast(origin, dirs).t


def robot_pixel_fraction(resolved: ResolvedScene, state, camera: Camera, static_t: np.ndarray) -> float:
    """The share of ``camera``'s pixels whose first surface is one of the robot's links at
    ``state``: exactly the share of instance "robot" in the ground truth of
    ``scene_with_robot(resolved, state)`` from ``camera`` (ray for ray: the first hit of the whole
    scene is the robot's where the robot's own first hit is nearer than the static one,
    ``static_t`` from :func:`static_first_hits`), with the links cast only through the pixels that
    can see them (:func:`pipeline.visibility.frustum.pixel_mask`) and no scene rebuilt."""
    from pipeline.visibility.frustum import pixel_mask

    r = resolved.spec.robot
    links = robot_scene_meshes(resolved.robot, state, r.color, r.accent_color)
    caster = RayCaster([(m.vertices, m.faces) for m in links])
    origin, dirs = camera.pixel_rays()
    mask = pixel_mask(camera, caster.triangles())
    sel = np.arange(len(static_t)) if mask is None else np.flatnonzero(mask.ravel())
    if len(sel) == 0:
        return 0.0
    hits = caster.cast(origin, np.asarray(dirs)[sel])
    return float(np.count_nonzero(hits.hit & (hits.t < static_t[sel])) / len(static_t))


# obstacles_for's cache: the assembled sets by all their meshes' keys (the same scene asked again gets
# the same object); each mesh's sampled points and k-d tree are kept by ``Obstacles.from_meshes(cached=True)``
_OBSTACLE_SPACING_M = 0.02  # Obstacles.from_meshes' default sampling spacing
_SETS: collections.OrderedDict = collections.OrderedDict()
_SETS_SIZE = 2


def _cached(cache: collections.OrderedDict, key, size: int, make):
    hit = cache.get(key)
    if hit is not None:
        cache.move_to_end(key)
        return hit
    value = cache[key] = make()
    while len(cache) > size:
        cache.popitem(last=False)
    return value


def obstacles_for(resolved: ResolvedScene):
    """Collision obstacles for the IK: the human, furniture, blanket, floor and walls.

    Exactly ``Obstacles.from_meshes`` of the scene's meshes (equal names merged, the mesh named
    "floor" as the plane at its highest vertex), with each mesh's sampled points cached by its
    content, so the static collision set is not sampled again for every drawn view, touch or scene
    of the same room; the same scene asked again gets the same (read-only) object."""
    from pipeline.robot.collision import Obstacles, mesh_key

    keys = [mesh_key(m.name, m.vertices, m.faces) for m in resolved.meshes]
    meshes = [(m.name, m.vertices, m.faces) for m in resolved.meshes]
    return _cached(_SETS, tuple(keys), _SETS_SIZE,
                   lambda: Obstacles.from_meshes(meshes, spacing=_OBSTACLE_SPACING_M, cached=True))


def arm_state(robot, spec_arm, source: str):
    """The arm's joint values while the camera looks (``robot.arm`` in the scene file)."""
    stow = dict(robot.stow_state().joints)
    if spec_arm == "stow":
        return stow
    if not isinstance(spec_arm, dict):
        raise SpecError(f"{source}: robot.arm: must be 'stow' or a mapping joint -> value (got {spec_arm!r})")
    for k, v in spec_arm.items():
        if k not in robot.joint_names:
            raise SpecError(f"{source}: robot.arm.{k}: unknown joint; expected one of {', '.join(robot.joint_names)} (got {v!r})")
        if isinstance(v, bool) or not isinstance(v, (int, float)) or not math.isfinite(v):
            raise SpecError(f"{source}: robot.arm.{k}: must be a number (got {v!r})")
        lo, hi = robot.limits[k]
        if not lo - 1e-9 <= v <= hi + 1e-9:
            raise SpecError(f"{source}: robot.arm.{k}: outside the joint limits [{lo}, {hi}] (got {v!r})")
        stow[k] = float(v)
    return stow


# an arm pose for the camera step is taken when the robot covers at most this fraction of the image
MAX_ARM_VIEW_FRACTION = 0.02


# robot_view_fraction's Embree scene of the static meshes, by the identity of the mesh objects (held)
_STATIC_CASTERS: collections.OrderedDict = collections.OrderedDict()


def static_caster(resolved: ResolvedScene) -> RayCaster:
    """An Embree scene over ``resolved.meshes`` (the static scene, no robot), built once per list of
    mesh objects (a mesh appended, e.g. a blanket or a side table, gives a new one)."""
    meshes = list(resolved.meshes)
    key = tuple(id(m) for m in meshes)
    return _cached(_STATIC_CASTERS, key, 2, lambda: (meshes, RayCaster([(m.vertices, m.faces) for m in meshes])))[1]


def robot_view_fraction(resolved: ResolvedScene, robot, state, intrinsics: Intrinsics, step: int = 8) -> float:
    """Fraction of the head camera's image (sampled every ``step`` pixels) that sees the robot itself.

    The rays are cast against the static scene (built once, :func:`static_caster`) and against the
    robot's links at ``state`` alone; a ray sees the robot where the robot's hit is the nearer one
    (the first hit of the combined scene, without rebuilding the static scene for every pose)."""

    cam = robot.camera(state, intrinsics)
    origin, dirs = cam.pixel_rays()
    h, w = intrinsics.height, intrinsics.width
    dirs = dirs.reshape(h, w, 3)[::step, ::step].reshape(-1, 3)
    links = [] if resolved.robot is None or state is None else robot_scene_meshes(
        resolved.robot, state, resolved.spec.robot.color, resolved.spec.robot.accent_color)
    if not links:
        return 0.0
    on_robot = RayCaster([(m.vertices, m.faces) for m in links]).cast(origin, dirs)
    static = static_caster(resolved).cast(origin, dirs)
    return float(np.mean(on_robot.hit & (on_robot.t < static.t)))


def camera_arms(robot, arm: dict, allow_fallbacks: bool = True) -> list[dict]:
    """The arm poses the camera step may hold: ``arm``, then the description's other camera arm poses."""
    return [arm] + ([{**arm, **a} for a in robot.config.camera_arm_poses] if allow_fallbacks else [])


def solve_view(resolved: ResolvedScene, robot, eye, target, obstacles, arms: list[dict], intrinsics: Intrinsics):
    """Camera IK with the first arm pose that is collision-free and keeps the arm (nearly) out of
    the image; if every pose shows the arm, the one that shows least (the arm in view is
    realistic). Returns the ``IKResult`` (a failure's reason is the last pose's)."""
    from pipeline.robot.ik import camera_ik

    best, best_frac, res = None, math.inf, None
    for a in arms:
        res = camera_ik(robot, np.asarray(eye, float), np.asarray(target, float), obstacles=obstacles, arm=a)
        if not res.success:
            continue
        frac = robot_view_fraction(resolved, robot, res.state, intrinsics)
        if frac < best_frac:
            best, best_frac = res, frac
        if frac <= MAX_ARM_VIEW_FRACTION:
            break
    return best or res


def attach_robot(resolved: ResolvedScene, source: str = "scene", robot=None) -> ResolvedScene:
    """Solve the camera IK of every view: the robot's state per view, the view cameras from its FK.

    A view the robot cannot reach (height, collision with the person or furniture) is a
    :class:`SpecError` naming the view and the reason. Returns ``resolved`` (modified in place)."""
    spec = resolved.spec
    if not spec.robot.enabled:
        return resolved
    from pipeline.robot import Robot, RobotError

    if robot is None:
        try:
            robot = Robot.load(spec.robot.description)
        except RobotError as e:
            raise SpecError(f"{source}: robot.description: {e} (got {spec.robot.description!r})") from None
    arm = arm_state(robot, spec.robot.arm, source)
    # "stow" lets the IK fall back on the description's other camera arm poses, in order
    arms = camera_arms(robot, arm, spec.robot.arm == "stow")
    obstacles = obstacles_for(resolved)
    joints = skeleton.joints_by_name(resolved.body.joints[0])
    intr = Intrinsics.from_hfov(spec.camera.image_size[0], spec.camera.image_size[1], spec.camera.hfov_rad)
    resolved.robot = robot
    for view in spec.views:
        eye, target = view_eye_target(view, spec, resolved.placement.translation, joints, source)
        res = solve_view(resolved, robot, eye, target, obstacles, arms, intr)
        if not res.success:
            raise SpecError(
                f"{source}: views[{view.name}]: the robot cannot take this view: {res.reason} "
                f"(got azimuth_deg={view.azimuth_deg}, height_m={view.height_m}, distance_m={view.distance_m})"
            )
        resolved.robot_states[view.name] = res.state
        resolved.cameras[view.name] = robot.camera(res.state, intr)
    return resolved


def assist_trajectory(resolved: ResolvedScene) -> tuple[np.ndarray, np.ndarray]:
    """The standing-aid lifting trajectory in the world: waypoints (N, 3) and the approach (3,)."""
    a = resolved.spec.assist
    names = list(skeleton.EVAL_JOINT_NAMES)
    if a.anchor not in names:
        raise SpecError(f"scene: assist.anchor: unknown joint; expected one of {', '.join(names)} (got {a.anchor!r})")
    anchor = resolved.body.joints[0, names.index(a.anchor)].double().numpy()
    yaw = math.radians(resolved.spec.human.yaw_deg)
    c, s = math.cos(yaw), math.sin(yaw)
    R = np.array([[c, -s, 0.0], [s, c, 0.0], [0.0, 0.0, 1.0]])  # the person's horizontal frame
    t = np.linspace(0.0, 1.0, a.num_waypoints)[:, None]
    offsets = (1 - t) * np.asarray(a.start) + t * np.asarray(a.end)
    approach = R @ np.asarray(a.approach, dtype=np.float64)
    n = np.linalg.norm(approach)
    if n < 1e-9:
        raise SpecError(f"scene: assist.approach: must not be zero (got {list(a.approach)!r})")
    return anchor + offsets @ R.T, approach / n


def robot_record(resolved: ResolvedScene, view_name: str) -> dict:
    """JSON-ready: joint values, base pose and sensor frames of the robot in a view."""
    robot = resolved.robot
    state = resolved.robot_states[view_name]
    fk = robot.fk(state)
    frames = {name: fk[link].tolist() for name, link in robot.sensor_links.items() if link in fk}
    return {
        "description": resolved.spec.robot.description,
        "base": {"x": state.base[0], "y": state.base[1], "yaw": state.base[2]},
        "joints": dict(state.joints),
        "world_from_sensor": frames,
        "world_from_camera": resolved.cameras[view_name].world_from_camera.tolist(),
        "units": "metres, radians; world Z-up; camera frame OpenCV",
    }


INSTANCE_ROBOT = INSTANCE_IDS["robot"]
