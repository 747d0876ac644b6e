"""From a scene spec and its seed to concrete things: body parameters, placement, geometry, cameras.

Nothing here touches Blender: the studio builds its scene from :class:`ResolvedScene`, and the
ground-truth ray caster uses the very same triangles (``ResolvedScene.meshes``).
"""
from __future__ import annotations

import dataclasses
import math

import numpy as np
import torch

from pipeline.scene import placement as plc
from pipeline.body import skeleton
from pipeline.body.model import PHENOTYPE_NAMES, BodyModel, BodyOutput, BodyParams
from pipeline.camera import Camera, Intrinsics, look_at
from pipeline.visibility.ground_truth import INSTANCE_IDS
from pipeline.rotations import matrix_to_axis_angle
from pipeline.scene.spec import SceneSpec, SpecError, ViewSpec

SUPPORT_GROUP = {"floor": "standing", "chair": "sitting", "bed": "lying"}
# seed streams: one independent generator per random choice, so adding one never shifts another
_STREAM_POSE, _STREAM_PHENOTYPE = 1, 2


@dataclasses.dataclass(frozen=True)
class SceneMesh:
    """One rigid piece of the scene in world coordinates.

    vertices (N, 3) [m], faces (M, 3); ``kind`` is a key of ``INSTANCE_IDS``; ``color`` the albedo
    of furniture/room pieces (the human is coloured per body part by the studio).
    """

    name: str
    vertices: np.ndarray
    faces: np.ndarray
    kind: str
    color: tuple[float, float, float] = (0.8, 0.8, 0.8)
    smooth: bool = False

    @property
    def instance_id(self) -> int:
        return INSTANCE_IDS[self.kind]


@dataclasses.dataclass
class ResolvedScene:
    """A scene with every random choice made.

    spec:       the resolved spec (explicit pose angles and phenotype), written as scene.yaml
    pose_name:  library pose name, or "random" / "custom"
    params:     the body's parameters (batch of one), world placement included
    body:       the posed body in the world
    placement:  support, furniture boxes
    meshes:     the static scene geometry; ``meshes[human_index]`` is the human
    cameras:    view name -> Camera (the robot's head camera when the scene has a robot)
    robot:      the robot (``pipeline.robot.Robot``) or None; see ``pipeline.scene.robot_views``
    robot_states: view name -> the robot's state (``RobotState``) when it takes that view
    extras:     reports of the steps that built the scene (e.g. "blanket": penetration statistics)
    """

    spec: SceneSpec
    pose_name: str
    params: BodyParams
    body: BodyOutput
    placement: plc.Placement
    meshes: list[SceneMesh]
    human_index: int
    cameras: dict[str, Camera]
    robot: object | None = None
    robot_states: dict = dataclasses.field(default_factory=dict)
    extras: dict = dataclasses.field(default_factory=dict)

    @property
    def human_vertices(self) -> np.ndarray:
        return self.meshes[self.human_index].vertices


RANDOM_POSES = ("random", "random-test")  # around every library pose of the group / its held-out test poses

def _resolve_pose(spec: SceneSpec, rng: np.random.Generator, src: str) -> tuple[str, torch.Tensor]:
    from pipeline.body import pose_library

    human = spec.human
    group = SUPPORT_GROUP[human.support]
    if isinstance(human.pose, dict):
        return "custom", _custom_pose(human.pose, src)
    if human.pose in RANDOM_POSES:
        from pipeline.body import samplers

        library = None
        if human.pose == "random-test":  # around the held-out test poses only (blend_assets/pose_split.yaml)
            full = pose_library.load_pose_library()
            library = {k: full[k] for k in pose_library.held_out_poses()}
        pose = samplers.sample_pose(rng, group, 1, library=library)[0]
        return human.pose, torch.as_tensor(pose, dtype=torch.float32)
    try:
        entry = pose_library.get_pose(human.pose)
    except KeyError as e:
        msg = e.args[0] if e.args else "unknown pose"
        raise SpecError(f"{src}: human.pose: {msg} (got {human.pose!r})") from None
    if entry.group != group:
        raise SpecError(
            f"{src}: human.pose: {human.pose!r} is a {entry.group} pose but human.support is "
            f"{human.support} (needs a {group} pose) (got {human.pose!r})"
        )
    return human.pose, torch.as_tensor(entry.angles, dtype=torch.float32)


def _custom_pose(joints: dict, src: str) -> torch.Tensor:
    """A pose given in the scene file: joint name -> [x, y, z] degrees, within the joint limits."""
    from pipeline.body.joint_limits import default_joint_limits

    angles = torch.zeros(skeleton.NUM_POSE_JOINTS, 3, dtype=torch.float64)
    for name, value in joints.items():
        key = f"human.pose.{name}"
        if name not in skeleton.POSE_JOINTS:
            raise SpecError(
                f"{src}: {key}: unknown joint; expected one of {', '.join(skeleton.POSE_JOINT_NAMES)} (got {value!r})"
            )
        ok = isinstance(value, (list, tuple)) and len(value) == 3 and all(
            isinstance(a, (int, float)) and not isinstance(a, bool) and math.isfinite(a) for a in value
        )
        if not ok:
            raise SpecError(f"{src}: {key}: must be a list of 3 angles in degrees (got {value!r})")
        angles[skeleton.POSE_JOINT_NAMES.index(name)] = torch.tensor([math.radians(a) for a in value])
    bad = default_joint_limits().violations(angles)
    if bad:
        v = bad[0]
        raise SpecError(
            f"{src}: human.pose.{v.joint}: {v.axis} angle outside the joint limits "
            f"[{v.lower_deg:.1f}, {v.upper_deg:.1f}] deg (got {v.value_deg:.1f})"
        )
    return angles.float()


def _resolve_phenotype(spec: SceneSpec, rng: np.random.Generator, src: str) -> torch.Tensor:
    from pipeline.body import samplers

    ph = spec.human.phenotype
    if isinstance(ph, dict):
        values = []
        for key in ph:
            if key not in PHENOTYPE_NAMES:
                raise SpecError(
                    f"{src}: human.phenotype.{key}: unknown phenotype; expected one of {', '.join(PHENOTYPE_NAMES)} (got {ph[key]!r})"
                )
        for name in PHENOTYPE_NAMES:
            v = ph.get(name, 0.5)
            if isinstance(v, bool) or not isinstance(v, (int, float)) or not 0.0 <= float(v) <= 1.0:
                raise SpecError(f"{src}: human.phenotype.{name}: must be a number in [0, 1] (got {v!r})")
            values.append(float(v))
        return torch.tensor([values], dtype=torch.float32)
    if ph == "neutral":
        return torch.full((1, len(PHENOTYPE_NAMES)), 0.5)
    if ph == "paper":
        return torch.as_tensor(np.asarray(samplers.sample_phenotype(rng, 1)), dtype=torch.float32).reshape(1, -1)
    raise SpecError(f"{src}: human.phenotype: must be 'paper', 'neutral' or a mapping (got {ph!r})")


def _room_meshes(spec: SceneSpec, center_xy) -> list[SceneMesh]:
    sx, sy = spec.room.size
    h = spec.room.wall_height
    cx, cy = center_xy
    th = 0.05
    pieces = [
        ("floor", (cx, cy, -th / 2), (sx, sy, th), spec.room.floor_color),
        ("wall_north", (cx, cy + sy / 2 + th / 2, h / 2), (sx + 2 * th, th, h), spec.room.wall_color),
        ("wall_south", (cx, cy - sy / 2 - th / 2, h / 2), (sx + 2 * th, th, h), spec.room.wall_color),
        ("wall_east", (cx + sx / 2 + th / 2, cy, h / 2), (th, sy, h), spec.room.wall_color),
        ("wall_west", (cx - sx / 2 - th / 2, cy, h / 2), (th, sy, h), spec.room.wall_color),
    ]
    out = []
    for name, c, s, color in pieces:
        v, f = plc.Box(name, c, s).triangles()
        out.append(SceneMesh(name, v, f, "background", color))
    return out


def occluder_box(occ, spec: SceneSpec, root_world: np.ndarray) -> plc.Box:
    """The box of an :class:`~pipeline.scene.spec.OccluderSpec` in the world: on the floor, its
    centre ``distance_m`` from the body root along the view convention's azimuth, ``lateral_m`` to
    the left as seen from the person, its width across that direction."""
    az = math.radians(spec.human.yaw_deg + occ.azimuth_deg)
    radial = np.array([math.sin(az), -math.cos(az)])
    left = np.array([-radial[1], radial[0]])  # radial turned +90° about Z
    c = np.asarray(root_world[:2], dtype=np.float64) + occ.distance_m * radial + occ.lateral_m * left
    w, d, hgt = occ.size
    return plc.Box(f"occluder_{occ.name}", (float(c[0]), float(c[1]), hgt / 2.0), (w, d, hgt), float(az))


def _occluder_meshes(spec: SceneSpec, root_world: np.ndarray, body_vertices: np.ndarray, src: str) -> list[SceneMesh]:
    """The scene's occluder boxes (kind "furniture": the robot's map has them); one that overlaps
    the person (any body vertex inside it, 1 cm margin) or another piece raises SpecError."""
    out = []
    names = [o.name for o in spec.occluders]
    for i, occ in enumerate(spec.occluders):
        if names.index(occ.name) != i:
            raise SpecError(f"{src}: occluders[{i}].name: duplicate occluder name (got {occ.name!r})")
        box = occluder_box(occ, spec, root_world)
        T = box.world_from_box()
        local = (np.asarray(body_vertices, dtype=np.float64) - T[:3, 3]) @ T[:3, :3]
        inside = (np.abs(local) <= np.asarray(box.size) / 2 + 0.01).all(axis=1)
        if inside.any():
            raise SpecError(f"{src}: occluders[{i}]: the box overlaps the person ({int(inside.sum())} body vertices "
                            f"within 1 cm of it); move it (distance_m, lateral_m) or make it smaller (got "
                            f"distance_m={occ.distance_m:g}, lateral_m={occ.lateral_m:g}, size={list(occ.size)})")
        v, f = box.triangles()
        out.append(SceneMesh(box.name, v, f, "furniture", occ.color))
    return out


def view_eye_target(view: ViewSpec, spec: SceneSpec, root_world: np.ndarray, joints: dict[str, np.ndarray], src: str = "scene") -> tuple[np.ndarray, np.ndarray]:
    """A view's optical centre (3,) and look-at target (3,): on a circle of radius distance_m
    about the body root, at height_m above the floor."""
    yaw = math.radians(spec.human.yaw_deg)
    az = yaw + math.radians(view.azimuth_deg)
    direction = np.array([math.sin(az), -math.cos(az), 0.0])  # az = 0: the person's front (-Y at yaw 0)
    eye = np.array([root_world[0], root_world[1], 0.0]) + view.distance_m * direction
    eye[2] = view.height_m
    if isinstance(view.look_at, str):
        if view.look_at not in joints:
            raise SpecError(
                f"{src}: views[{view.name}].look_at: unknown joint; expected one of {', '.join(joints)} "
                f"or [x, y, z] (got {view.look_at!r})"
            )
        target = np.asarray(joints[view.look_at], dtype=np.float64)
    else:
        target = np.asarray(view.look_at, dtype=np.float64)
    return eye, target


def view_camera(view: ViewSpec, spec: SceneSpec, root_world: np.ndarray, joints: dict[str, np.ndarray], src: str = "scene") -> Camera:
    """A free camera (no robot) at the view's eye, looking at its target without roll."""
    intr = Intrinsics.from_hfov(spec.camera.image_size[0], spec.camera.image_size[1], spec.camera.hfov_rad)
    eye, target = view_eye_target(view, spec, root_world, joints, src)
    return Camera(intr, look_at(eye, target))


def resolve_scene(spec: SceneSpec, body_model: BodyModel | None = None, source: str = "scene") -> ResolvedScene:
    """Make every choice of ``spec`` (seeded), pose and place the body, build geometry and cameras.

    Errors are :class:`SpecError` naming ``source`` (the scene file), the key and the value."""
    src = source
    model = body_model or BodyModel()
    rng_pose = np.random.default_rng([spec.seed, _STREAM_POSE])
    rng_phen = np.random.default_rng([spec.seed, _STREAM_PHENOTYPE])
    pose_name, angles = _resolve_pose(spec, rng_pose, src)
    phenotype = _resolve_phenotype(spec, rng_phen, src)

    local = BodyParams(
        pose=angles.reshape(1, skeleton.NUM_POSE_JOINTS, 3),
        global_orient=torch.zeros(1, 3),
        transl=torch.zeros(1, 3),
        phenotype=phenotype,
    )
    with torch.no_grad():
        v_local = model(local).vertices[0].double().numpy()

    h = spec.human
    yaw = math.radians(h.yaw_deg)
    try:
        if h.support == "floor":
            placement = plc.place_on_floor(v_local, h.position, yaw)
        elif h.support == "chair":
            placement = plc.place_on_chair(
                v_local, model.vertex_parts, h.position, yaw,
                seat_height=spec.chair.seat_height, seat_size=spec.chair.seat_size,
                backrest_height=spec.chair.backrest_height,
            )
        else:
            placement = plc.place_on_bed(v_local, h.position, yaw, spec.bed.height, spec.bed.size)
    except plc.PlacementError as e:
        raise SpecError(f"{src}: {e}") from None

    params = BodyParams(
        pose=local.pose,
        global_orient=matrix_to_axis_angle(torch.as_tensor(placement.rotation))[None].float(),
        transl=torch.as_tensor(placement.translation)[None].float(),
        phenotype=phenotype,
    )
    with torch.no_grad():
        body = model(params.to(torch.float64) if model.dtype == torch.float64 else params)
    # the world vertices come straight from the exact placement (float64), not the round trip
    # through the axis-angle; the two agree to ~1e-6 m
    v_world = placement.to_world(v_local)

    meshes: list[SceneMesh] = [SceneMesh("human", v_world, model.faces, "human")]
    for box in placement.furniture:
        v, f = box.triangles()
        c = spec.chair.color if box.name.startswith("chair") else (
            spec.bed.mattress_color if box.name == "bed_mattress" else spec.bed.frame_color
        )
        meshes.append(SceneMesh(box.name, v, f, "furniture", c))
    meshes.extend(_occluder_meshes(spec, placement.translation, v_world, src))
    meshes.extend(_room_meshes(spec, h.position))

    joints = skeleton.joints_by_name(body.joints[0])
    root = placement.translation
    cameras = {v.name: view_camera(v, spec, root, joints, src) for v in spec.views}

    resolved_human = dataclasses.replace(
        h,
        pose=pose_name if pose_name not in (*RANDOM_POSES, "custom") else _angles_to_spec(angles),
        phenotype={n: round(float(phenotype[0, i]), 6) for i, n in enumerate(PHENOTYPE_NAMES)},
    )
    resolved_chair = spec.chair
    if h.support == "chair":
        resolved_chair = dataclasses.replace(spec.chair, seat_height=round(float(placement.seat_height), 6))
    resolved = dataclasses.replace(spec, human=resolved_human, chair=resolved_chair)
    return ResolvedScene(resolved, pose_name, params, body, placement, meshes, 0, cameras)


def _angles_to_spec(angles: torch.Tensor) -> dict:
    a = np.degrees(angles.reshape(-1, 3).double().numpy())
    return {n: [round(float(x), 4) for x in a[i]] for i, n in enumerate(skeleton.POSE_JOINT_NAMES) if np.any(a[i] != 0)}
