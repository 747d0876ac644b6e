"""Robot description (URDF + robot.yaml) and forward kinematics. numpy only (no bpy, no mathutils).

Frames (see docs/robot.md): world Z up, metres, radians. The robot's root link (``base_link``,
origin on the floor at the centre of the base) moves on the floor with a planar virtual joint
``base = (x, y, yaw)``: ``world_from_base = [Rz(yaw) | (x, y, 0)]``. Every other joint value is a
URDF joint value; mimic joints (HSR: ``torso_lift_joint = 0.5 * arm_lift_joint``) are derived and
never stored in a :class:`RobotState`.
"""
from __future__ import annotations

import dataclasses
import math
import pathlib
import re
from typing import Any, Iterable, Mapping, Optional

import numpy as np

from pipeline import paths
from pipeline.parsing import SpecError, as_number, field, load_yaml, parse_dataclass
from pipeline.camera import Camera, Intrinsics
from pipeline.robot.urdf import URDF, Geometry, Joint, Mimic, RobotError, load_urdf

BASE_DOFS = ("base_x", "base_y", "base_yaw")
ROBOTS_DIR = paths.ASSETS_DIR / "robots"


# --------------------------------------------------------------------------------------------
# state
# --------------------------------------------------------------------------------------------
@dataclasses.dataclass(frozen=True)
class RobotState:
    """A robot configuration.

    base:   (x, y, yaw) of base_link in the world [m, m, rad]
    joints: joint name -> value [rad or m] for the actuated (non-mimic) joints; joints left out
            take their default (0 clipped into the limits) in :meth:`Robot.fk`.
    """

    base: tuple[float, float, float] = (0.0, 0.0, 0.0)
    joints: Mapping[str, float] = dataclasses.field(default_factory=dict)

    def __post_init__(self):
        object.__setattr__(self, "base", tuple(float(v) for v in self.base))
        object.__setattr__(self, "joints", {str(k): float(v) for k, v in dict(self.joints).items()})
        if len(self.base) != 3:
            raise RobotError(f"RobotState: base must be (x, y, yaw), got {self.base!r}")

    def with_(self, **values: float) -> "RobotState":
        """A copy with some values replaced: ``base_x``, ``base_y``, ``base_yaw`` or joint names."""
        base = list(self.base)
        joints = dict(self.joints)
        for k, v in values.items():
            if k in BASE_DOFS:
                base[BASE_DOFS.index(k)] = float(v)
            else:
                joints[k] = float(v)
        return RobotState(tuple(base), joints)

    replace = with_

    def value(self, name: str) -> float:
        """A value by name (``base_x`` / ``base_y`` / ``base_yaw`` or a joint name)."""
        if name in BASE_DOFS:
            return self.base[BASE_DOFS.index(name)]
        return self.joints[name]

    def to_dict(self) -> dict:
        return {"base": list(self.base), "joints": dict(self.joints)}

    @staticmethod
    def from_dict(d: Mapping[str, Any]) -> "RobotState":
        if not isinstance(d, Mapping) or set(d) - {"base", "joints"}:
            raise RobotError(f"RobotState.from_dict: expected keys 'base', 'joints', got {d!r}")
        return RobotState(tuple(d.get("base", (0.0, 0.0, 0.0))), dict(d.get("joints", {})))


# --------------------------------------------------------------------------------------------
# robot.yaml
# --------------------------------------------------------------------------------------------
@dataclasses.dataclass(frozen=True)
class RobotConfig:
    """robot.yaml, validated. See blend_assets/robots/hsr/robot.yaml for the meaning of each key."""

    path: pathlib.Path | None
    urdf: pathlib.Path
    camera_link: str
    camera_size: tuple[int, int]
    camera_hfov_rad: float
    lidar_link: str
    lidar_ignore_links: tuple[str, ...]
    palm_link: str
    palm_approach_axis: tuple[float, float, float]
    ft_link: str | None
    base_radius_m: float
    floor_contact_links: tuple[str, ...]
    stow: dict[str, float]
    mimic: dict[str, Mimic]
    self_collision_ignore: frozenset
    camera_lift_joint: str
    camera_pan_joint: str
    camera_tilt_joint: str
    touch_free_joints: tuple[str, ...]
    camera_arm_poses: tuple[dict, ...] = ()


# The file's layout (key checks and types: pipeline.parsing); a ``None`` default means "not
# given" (the link defaults depend on the URDF). The URDF-dependent checks (links, joints, joint
# limits, mimic) are in _parse_config.
@dataclasses.dataclass(frozen=True)
class _BaseYaml:
    link: str = field(None, doc="the URDF's root link")
    radius_m: float = field(0.225, positive=True)
    floor_contact_links: tuple[str, ...] = field(None, allow_empty=True, doc="None: the root link")


@dataclasses.dataclass(frozen=True)
class _CameraYaml:
    link: str = field("head_rgbd_sensor_link")
    width: int = field(640, positive=True)
    height: int = field(480, positive=True)
    hfov_rad: float = field(1.047, positive=True)


@dataclasses.dataclass(frozen=True)
class _LidarYaml:
    link: str = field("base_range_sensor_link")
    ignore_links: tuple[str, ...] = field(None, allow_empty=True, doc="None: the root link")


@dataclasses.dataclass(frozen=True)
class _PalmYaml:
    link: str = field("hand_palm_link")
    approach_axis: tuple[float, float, float] = field((0.0, 0.0, 1.0))


@dataclasses.dataclass(frozen=True)
class _ForceTorqueYaml:
    link: str = field(None, doc="None: no force-torque sensor")


@dataclasses.dataclass(frozen=True)
class _SensorsYaml:
    camera: _CameraYaml = field(factory=_CameraYaml)
    lidar: _LidarYaml = field(factory=_LidarYaml)
    palm: _PalmYaml = field(factory=_PalmYaml)
    force_torque: _ForceTorqueYaml = field(factory=_ForceTorqueYaml)


@dataclasses.dataclass(frozen=True)
class _IkCameraYaml:
    lift_joint: str = field("arm_lift_joint")
    pan_joint: str = field("head_pan_joint")
    tilt_joint: str = field("head_tilt_joint")
    arm_poses: Optional[tuple[dict, ...]] = field((), allow_empty=True)


@dataclasses.dataclass(frozen=True)
class _IkTouchYaml:
    free_joints: tuple[str, ...] = field(
        ("arm_lift_joint", "arm_flex_joint", "arm_roll_joint", "wrist_flex_joint", "wrist_roll_joint"), allow_empty=True
    )


@dataclasses.dataclass(frozen=True)
class _IkYaml:
    camera: _IkCameraYaml = field(factory=_IkCameraYaml)
    touch: _IkTouchYaml = field(factory=_IkTouchYaml)


@dataclasses.dataclass(frozen=True)
class _RobotYaml:
    name: Any = field(None)
    urdf: Optional[str] = field(None)
    base: _BaseYaml = field(factory=_BaseYaml)
    sensors: _SensorsYaml = field(factory=_SensorsYaml)
    stow: Optional[dict] = field(None)
    mimic: Optional[dict] = field(None)
    ik: _IkYaml = field(factory=_IkYaml)
    self_collision_ignore: Optional[tuple[tuple[str, str], ...]] = field((), allow_empty=True)


def _written(raw: Any, key: str, default: Any) -> Any:
    """The value at the key path ``a.b[2].c`` of ``raw`` as loaded from the file (``default`` if none)."""
    value = raw
    for part in re.findall(r"[^.\[\]]+|\[\d+\]", key):
        try:
            value = value[int(part[1:-1])] if part.startswith("[") else value[part]
        except (KeyError, IndexError, TypeError):
            return default
    return value


def _parse_config(raw: Any, where: pathlib.Path, urdf_override: pathlib.Path | None = None) -> tuple[RobotConfig, URDF]:
    def fail(key: str, value: Any, why: str) -> RobotError:
        return RobotError(f"{where}: key {key!r} = {value!r}: {why}")

    if not isinstance(raw, dict):
        raise fail("<top level>", raw, "expected a mapping")
    try:
        top = parse_dataclass(_RobotYaml, raw, _RobotYaml(), str(where))
    except SpecError as e:  # the value as written (the parser reports numbers as floats)
        raise fail(e.key, _written(raw, e.key, e.value), e.reason) from None
    if urdf_override is not None:
        urdf_path = urdf_override
    else:
        if top.urdf is None:
            raise fail("urdf", None, "missing or not a file name")
        urdf_path = (where.parent / top.urdf).resolve()
        if not urdf_path.is_file():
            raise fail("urdf", top.urdf, f"file not found ({urdf_path})")
    urdf = load_urdf(urdf_path)

    def link(key: str, value: Any) -> str:
        if value not in urdf.links:
            raise fail(key, value, f"not a link of {urdf_path.name}")
        return value

    def joint(key: str, value: Any, movable: bool = True) -> str:
        if value not in urdf.joints:
            raise fail(key, value, f"not a joint of {urdf_path.name}")
        if movable and not urdf.joints[value].movable:
            raise fail(key, value, "is a fixed joint")
        return value

    def number(key: str, value: Any) -> float:
        x = as_number(value)
        if x is None:
            raise fail(key, value, "expected a number")
        return x

    base, sensors, ikc = top.base, top.sensors, top.ik.camera
    cam, lid, palm, ft = sensors.camera, sensors.lidar, sensors.palm, sensors.force_torque
    if base.link is not None and base.link != urdf.root:
        raise fail("base.link", base.link, f"the URDF's root link is {urdf.root!r}")

    axis = np.asarray(palm.approach_axis, float)
    if np.linalg.norm(axis) < 1e-9:
        raise fail("sensors.palm.approach_axis", raw["sensors"]["palm"]["approach_axis"], "expected a nonzero [x, y, z]")
    axis = tuple(float(a) for a in axis / np.linalg.norm(axis))

    mimic = {j.name: j.mimic for j in urdf.joints.values() if j.mimic is not None}
    for name, spec in (top.mimic or {}).items():
        joint(f"mimic.{name}", name)
        if not isinstance(spec, dict) or set(spec) - {"joint", "multiplier", "offset"} or "joint" not in spec:
            raise fail(f"mimic.{name}", spec, "expected {joint, multiplier, offset}")
        master = joint(f"mimic.{name}.joint", spec["joint"])
        mimic[name] = Mimic(master, number(f"mimic.{name}.multiplier", spec.get("multiplier", 1.0)),
                            number(f"mimic.{name}.offset", spec.get("offset", 0.0)))
    for name, m in mimic.items():
        if m.joint in mimic:
            raise fail(f"mimic.{name}.joint", m.joint, "mimics a joint that is itself a mimic joint")

    stow = {}
    for name, v in (top.stow or {}).items():
        joint(f"stow.{name}", name)
        if name in mimic:
            raise fail(f"stow.{name}", v, "is a mimic joint (derived, not set)")
        stow[name] = number(f"stow.{name}", v)
        j = urdf.joints[name]
        if not (j.lower - 1e-9 <= stow[name] <= j.upper + 1e-9):
            raise fail(f"stow.{name}", v, f"outside the joint limits [{j.lower}, {j.upper}]")

    pairs = set()
    for i, (a, b) in enumerate(top.self_collision_ignore or ()):
        pairs.add(frozenset((link(f"self_collision_ignore[{i}]", a), link(f"self_collision_ignore[{i}]", b))))

    free = top.ik.touch.free_joints
    for f in free:
        if f not in BASE_DOFS:
            joint("ik.touch.free_joints", f)

    arm_poses = []
    for i, pose in enumerate(ikc.arm_poses or ()):
        out = {}
        for name, v in pose.items():
            key = f"ik.camera.arm_poses[{i}].{name}"
            joint(key, name)
            out[name] = number(key, v)
            j = urdf.joints[name]
            if j.lower is not None and not (j.lower - 1e-9 <= out[name] <= j.upper + 1e-9):
                raise fail(key, v, f"outside the joint limits [{j.lower}, {j.upper}]")
        arm_poses.append(out)

    root = (urdf.root,)
    cfg = RobotConfig(
        path=where,
        urdf=urdf_path,
        camera_link=link("sensors.camera.link", cam.link),
        camera_size=(cam.width, cam.height),
        camera_hfov_rad=cam.hfov_rad,
        lidar_link=link("sensors.lidar.link", lid.link),
        lidar_ignore_links=tuple(link("sensors.lidar.ignore_links", x) for x in (root if lid.ignore_links is None else lid.ignore_links)),
        palm_link=link("sensors.palm.link", palm.link),
        palm_approach_axis=axis,
        ft_link=link("sensors.force_torque.link", ft.link) if ft.link is not None else None,
        base_radius_m=base.radius_m,
        floor_contact_links=tuple(link("base.floor_contact_links", x) for x in (root if base.floor_contact_links is None else base.floor_contact_links)),
        stow=stow,
        mimic=mimic,
        self_collision_ignore=frozenset(pairs),
        camera_lift_joint=joint("ik.camera.lift_joint", ikc.lift_joint),
        camera_pan_joint=joint("ik.camera.pan_joint", ikc.pan_joint),
        camera_tilt_joint=joint("ik.camera.tilt_joint", ikc.tilt_joint),
        touch_free_joints=tuple(free),
        camera_arm_poses=tuple(arm_poses),
    )
    return cfg, urdf


# --------------------------------------------------------------------------------------------
# small batched rigid-motion helpers
# --------------------------------------------------------------------------------------------
_EYE3 = np.eye(3)
_EYE3.flags.writeable = False


def _skew(axis: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """(K, K @ K) (3, 3) of the unit ``axis`` (3,): K v = axis x v."""
    x, y, z = axis
    K = np.array([[0.0, -z, y], [z, 0.0, -x], [-y, x, 0.0]])
    return K, K @ K


def _axis_rotation(axis: np.ndarray, q: np.ndarray, skew: tuple[np.ndarray, np.ndarray] | None = None) -> np.ndarray:
    """(N, 3, 3) rotations about the unit ``axis`` (3,) by angles q (N,) (Rodrigues); ``skew``:
    ``_skew(axis)`` when the caller keeps it (the same numbers, without rebuilding it)."""
    K, KK = _skew(axis) if skew is None else skew
    s, c = np.sin(q)[:, None, None], np.cos(q)[:, None, None]
    return _EYE3 + s * K + (1.0 - c) * KK


def _planar(base: np.ndarray) -> np.ndarray:
    """(N, 4, 4) world_from_base for base (N, 3) = (x, y, yaw)."""
    n = len(base)
    T = np.zeros((n, 4, 4))
    c, s = np.cos(base[:, 2]), np.sin(base[:, 2])
    T[:, 0, 0], T[:, 0, 1], T[:, 1, 0], T[:, 1, 1] = c, -s, s, c
    T[:, 2, 2] = T[:, 3, 3] = 1.0
    T[:, 0, 3], T[:, 1, 3] = base[:, 0], base[:, 1]
    return T


# --------------------------------------------------------------------------------------------
# robot
# --------------------------------------------------------------------------------------------
class Robot:
    """A robot: URDF kinematics and primitives plus the robot.yaml metadata.

    Degrees of freedom, in the order of :attr:`dof_names`: ``base_x, base_y, base_yaw`` and then
    :attr:`joint_names` (actuated, non-mimic URDF joints in file order). Vectors ``q`` of length
    ``len(dof_names)`` are used by the batched functions.
    """

    def __init__(self, urdf: URDF, config: RobotConfig):
        self.urdf = urdf
        self.config = config
        self.name = urdf.name
        self.root = urdf.root
        mimic = config.mimic
        self.mimic: dict[str, Mimic] = dict(mimic)
        self.joint_names: tuple[str, ...] = tuple(
            j.name for j in urdf.joints.values() if j.movable and j.name not in mimic
        )
        self.dof_names: tuple[str, ...] = BASE_DOFS + self.joint_names
        self._dof_index = {n: i for i, n in enumerate(self.dof_names)}
        self.limits: dict[str, tuple[float, float]] = {n: (urdf.joints[n].lower, urdf.joints[n].upper) for n in self.joint_names}
        self.lower = np.array([-math.inf] * 3 + [self.limits[n][0] for n in self.joint_names])
        self.upper = np.array([math.inf] * 3 + [self.limits[n][1] for n in self.joint_names])
        # joints in topological order (parents first)
        by_parent: dict[str, list[Joint]] = {}
        for j in urdf.joints.values():
            by_parent.setdefault(j.parent, []).append(j)
        order: list[Joint] = []
        stack = [self.root]
        while stack:
            ln = stack.pop(0)
            for j in by_parent.get(ln, []):
                order.append(j)
                stack.append(j.child)
        self._order = order
        # per revolute joint its axis's (K, K @ K), and per set of links the joints FK needs:
        # fk_batch's per-call work that does not depend on Q (the same numbers, computed once)
        self._skews = {j.name: _skew(j.axis) for j in order if j.type not in ("fixed", "prismatic")}
        self._fk_plans: dict[tuple[str, ...], tuple[Joint, ...]] = {}
        self._parent_joint = {j.child: j for j in order}
        self.link_names: tuple[str, ...] = (self.root,) + tuple(j.child for j in order)
        self.collisions: dict[str, tuple[Geometry, ...]] = {n: urdf.links[n].collisions for n in self.link_names if urdf.links[n].collisions}
        self.visuals: dict[str, tuple[Geometry, ...]] = {n: urdf.links[n].visuals for n in self.link_names if urdf.links[n].visuals}
        self.adjacent = frozenset(frozenset((j.parent, j.child)) for j in order)
        self.self_collision_ignore = config.self_collision_ignore
        self.intrinsics = Intrinsics.from_hfov(config.camera_size[0], config.camera_size[1], config.camera_hfov_rad)
        self.approach_axis_local = np.asarray(config.palm_approach_axis, dtype=np.float64)
        self.stow: dict[str, float] = dict(config.stow)

    # ---- loading ---------------------------------------------------------------------------
    @classmethod
    def load(cls, name_or_path: str | pathlib.Path = "hsr") -> "Robot":
        """``"hsr"`` (a folder under blend_assets/robots/ with a robot.yaml), a path to a robot.yaml,
        or a path to a URDF (then the HSR's robot.yaml metadata is used with that URDF)."""
        s = str(name_or_path)
        p = pathlib.Path(s)
        urdf_override = None
        if s.endswith((".yaml", ".yml")) or p.is_file():
            yaml_path = p
            if s.endswith(".urdf") or (p.is_file() and not s.endswith((".yaml", ".yml"))):
                urdf_override = p.resolve()
                yaml_path = ROBOTS_DIR / "hsr" / "robot.yaml"
        elif p.is_dir():
            yaml_path = p / "robot.yaml"
        else:
            yaml_path = ROBOTS_DIR / s / "robot.yaml"
        if not yaml_path.is_file():
            raise RobotError(f"{yaml_path}: robot description {s!r} not found (no such robot.yaml)")
        try:
            raw = load_yaml(yaml_path)
        except ValueError as e:
            raise RobotError(str(e)) from None
        cfg, urdf = _parse_config(raw, yaml_path, urdf_override)
        return cls(urdf, cfg)

    # ---- names and states ------------------------------------------------------------------
    def resolve(self, name: str) -> str:
        """Canonical name of a dof: a joint name, the same without ``_joint``, or a base dof."""
        if name in self._dof_index:
            return name
        if name + "_joint" in self._dof_index:
            return name + "_joint"
        if name in self.mimic or name + "_joint" in self.mimic:
            raise RobotError(f"{self.config.urdf}: joint {name!r} is a mimic joint (derived from {self.mimic.get(name, self.mimic.get(name + '_joint')).joint!r}); set that one")
        raise RobotError(f"{self.config.urdf}: unknown joint {name!r} (joints: {', '.join(self.dof_names)})")

    def default_value(self, name: str) -> float:
        lo, hi = self.limits[name]
        return float(min(max(0.0, lo), hi))

    def normalize(self, state: RobotState) -> RobotState:
        """The state with canonical joint names and every actuated joint present."""
        joints = {n: self.default_value(n) for n in self.joint_names}
        for k, v in state.joints.items():
            c = self.resolve(k)
            if c in BASE_DOFS:
                raise RobotError(f"RobotState: {k!r} belongs in RobotState.base, not joints")
            if not math.isfinite(v):
                raise RobotError(f"RobotState: joint {k!r} = {v!r} is not finite")
            joints[c] = v
        return RobotState(state.base, joints)

    def state(self, base=(0.0, 0.0, 0.0), **joints: float) -> RobotState:
        """A normalised state; joint keyword names may drop the ``_joint`` suffix."""
        return self.normalize(RobotState(base, joints))

    def stow_state(self, base=(0.0, 0.0, 0.0)) -> RobotState:
        """The description's stow pose (robot.yaml ``stow``) at ``base``."""
        return self.normalize(RobotState(base, self.stow))

    def q_vector(self, state: RobotState) -> np.ndarray:
        """(3 + n_joints,) values in :attr:`dof_names` order."""
        s = self.normalize(state)
        return np.array(list(s.base) + [s.joints[n] for n in self.joint_names])

    def state_from_q(self, q: np.ndarray) -> RobotState:
        q = np.asarray(q, dtype=np.float64)
        return RobotState(tuple(q[:3]), {n: float(v) for n, v in zip(self.joint_names, q[3:])})

    def dof_index(self, name: str) -> int:
        return self._dof_index[self.resolve(name)]

    def within_limits(self, state: RobotState, tol: float = 1e-9) -> bool:
        return not self.limit_violations(state, tol)

    def limit_violations(self, state: RobotState, tol: float = 1e-9) -> list[str]:
        """Human-readable list of the joints outside their limits (mimic joints included)."""
        s = self.normalize(state)
        out = []
        vals = dict(s.joints)
        for name, m in self.mimic.items():
            vals[name] = m.multiplier * vals[m.joint] + m.offset
        for name, v in vals.items():
            j = self.urdf.joints[name]
            if v < j.lower - tol or v > j.upper + tol:
                out.append(f"{name}={v:.4f} outside [{j.lower}, {j.upper}]")
        return out

    # ---- forward kinematics ----------------------------------------------------------------
    def _ancestors(self, links: Iterable[str]) -> set[str]:
        need = set()
        for ln in links:
            if ln not in self._parent_joint and ln != self.root:
                raise RobotError(f"{self.config.urdf}: unknown link {ln!r}")
            while ln != self.root and ln not in need:
                need.add(ln)
                ln = self._parent_joint[ln].parent
        return need

    def _fk_plan(self, links: tuple[str, ...] | None) -> tuple[Joint, ...]:
        """The joints (topological order) whose child links FK needs for ``links`` (None: all)."""
        plan = self._fk_plans.get(links)
        if plan is None:
            need = None if links is None else self._ancestors(links)
            plan = tuple(j for j in self._order if need is None or j.child in need)
            self._fk_plans[links] = plan
        return plan

    def fk_batch(self, Q: np.ndarray, links: Iterable[str] | None = None, joint_frames: bool = False):
        """Batched forward kinematics.

        Q: (N, len(dof_names)) values. Returns dict link -> world_from_link (N, 4, 4) for ``links``
        (default: all links; their ancestors are computed too). With ``joint_frames=True`` also
        returns dict joint -> world_from_joint (N, 4, 4) (the joint frame before its motion; the
        joint axis in the world is ``world_from_joint[:, :3, :3] @ joint.axis``).
        """
        Q = np.atleast_2d(np.asarray(Q, dtype=np.float64))
        if links is not None:
            links = tuple(links)
        out = {self.root: _planar(Q[:, :3])}
        frames = {}
        for j in self._fk_plan(links):
            parent = out[j.parent]
            Tj = parent @ j.origin
            if joint_frames:
                frames[j.name] = Tj
            if j.type == "fixed":
                out[j.child] = Tj
                continue
            if j.name in self.mimic:
                m = self.mimic[j.name]
                q = m.multiplier * Q[:, self._dof_index[m.joint]] + m.offset
            else:
                q = Q[:, self._dof_index[j.name]]
            T = Tj.copy()
            if j.type == "prismatic":
                T[:, :3, 3] += (Tj[:, :3, :3] @ j.axis) * q[:, None]
            else:
                T[:, :3, :3] = Tj[:, :3, :3] @ _axis_rotation(j.axis, q, self._skews.get(j.name))
            out[j.child] = T
        if links is not None:
            out = {ln: out[ln] for ln in links}
        return (out, frames) if joint_frames else out

    def fk(self, state: RobotState, links: Iterable[str] | None = None) -> dict[str, np.ndarray]:
        """dict link -> world_from_link (4, 4) (all links by default), mimic joints resolved."""
        res = self.fk_batch(self.q_vector(state)[None], links)
        return {k: v[0] for k, v in res.items()}

    def world_from_link(self, state: RobotState, link: str) -> np.ndarray:
        return self.fk(state, [link])[link]

    def world_from_camera(self, state: RobotState) -> np.ndarray:
        """(4, 4) the head camera's OpenCV optical frame (x right, y down, z forward) in the world."""
        return self.world_from_link(state, self.config.camera_link)

    def camera(self, state: RobotState, intrinsics: Intrinsics | None = None) -> Camera:
        """The head camera as a :class:`pipeline.camera.Camera` (robot.yaml intrinsics unless given)."""
        return Camera(intrinsics or self.intrinsics, self.world_from_camera(state))

    @property
    def sensor_links(self) -> dict[str, str]:
        """Sensor name -> link: camera, lidar, palm and (if any) force_torque."""
        c = self.config
        out = {"camera": c.camera_link, "lidar": c.lidar_link, "palm": c.palm_link}
        if c.ft_link:
            out["force_torque"] = c.ft_link
        return out

    @property
    def hand_links(self) -> tuple[str, ...]:
        """The links that move with the palm's last joint (HSR: wrist_roll_link and its children:
        the F/T frame and hand_palm_link) -- e.g. left out of the scene for the touch ray."""
        j = self._parent_joint[self.config.palm_link]
        while not j.movable and j.parent != self.root:
            j = self._parent_joint[j.parent]
        top = j.child
        out, stack = [], [top]
        while stack:
            ln = stack.pop()
            out.append(ln)
            stack += [k.child for k in self._order if k.parent == ln]
        return tuple(out)

    def world_from_lidar(self, state: RobotState) -> np.ndarray:
        """(4, 4) the 2D LiDAR frame (beams in its x-y plane, angle 0 along its +x)."""
        return self.world_from_link(state, self.config.lidar_link)

    def world_from_palm(self, state: RobotState) -> np.ndarray:
        """(4, 4) the palm frame; its origin is the palm centre on the touch surface."""
        return self.world_from_link(state, self.config.palm_link)

    def palm_approach(self, state: RobotState) -> np.ndarray:
        """(3,) unit world direction of the palm's approach axis (out of the palm, away from the wrist)."""
        return self.world_from_palm(state)[:3, :3] @ self.approach_axis_local

    def world_from_ft_sensor(self, state: RobotState) -> np.ndarray:
        if self.config.ft_link is None:
            raise RobotError(f"{self.config.path}: no sensors.force_torque.link")
        return self.world_from_link(state, self.config.ft_link)

    def __repr__(self) -> str:
        return f"Robot({self.name!r}, {len(self.link_names)} links, joints={list(self.joint_names)})"
