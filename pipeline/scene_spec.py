"""The scene spec: typed dataclasses, loaded from YAML and validated.

A scene file is a mapping merged over the defaults below; unknown keys, wrong types and bad values
raise :class:`SpecError` whose message is one line naming the file, the key path and the value.
Presets are the files in ``blend_assets/scenes/`` (``standing``, ``sitting``, ``lying``).
"""
from __future__ import annotations

import dataclasses
import math
import pathlib
import types
import typing
from typing import Any, Union

import yaml

from pipeline.paths import ASSETS_DIR

SCENES_DIR = ASSETS_DIR / "scenes"
RGB = tuple[float, float, float]


class SpecError(ValueError):
    """A bad scene spec: the message names the file, the key and the value."""


def _field(default=dataclasses.MISSING, *, factory=None, lo=None, hi=None, choices=None, positive=False, doc=""):
    meta = {"lo": lo, "hi": hi, "choices": choices, "positive": positive, "doc": doc}
    if factory is not None:
        return dataclasses.field(default_factory=factory, metadata=meta)
    return dataclasses.field(default=default, metadata=meta)


@dataclasses.dataclass(frozen=True)
class AppearanceSpec:
    """Linear-RGB albedo colours in [0, 1] by clothing region (see ``studio.materials``)."""

    skin: RGB = _field((0.80, 0.58, 0.46), lo=0.0, hi=1.0)
    top: RGB = _field((0.12, 0.30, 0.62), lo=0.0, hi=1.0)
    bottom: RGB = _field((0.16, 0.16, 0.20), lo=0.0, hi=1.0)
    shoes: RGB = _field((0.05, 0.05, 0.05), lo=0.0, hi=1.0)
    hair: RGB = _field((0.06, 0.04, 0.03), lo=0.0, hi=1.0)


@dataclasses.dataclass(frozen=True)
class HumanSpec:
    """The person. ``pose``: a library name "group/name", "random" (sampled around the support's
    pose group with the scene seed) or a mapping joint -> [x, y, z] degrees. ``phenotype``:
    "paper" (sampled adult, 163-187 cm, 60-110 kg), "neutral" (all 0.5) or a mapping name -> value."""

    pose: Union[str, dict] = _field("standing/neutral")
    phenotype: Union[str, dict] = _field("neutral")
    support: str = _field("floor", choices=("floor", "chair", "bed"))
    position: tuple[float, float] = _field((0.0, 0.0), doc="world xy of the body root [m]")
    yaw_deg: float = _field(0.0, doc="heading; 0 = the person faces world -Y")
    appearance: AppearanceSpec = _field(factory=AppearanceSpec)


@dataclasses.dataclass(frozen=True)
class RoomSpec:
    size: tuple[float, float] = _field((6.0, 6.0), positive=True)
    wall_height: float = _field(2.6, positive=True)
    floor_color: RGB = _field((0.45, 0.36, 0.27), lo=0.0, hi=1.0)
    wall_color: RGB = _field((0.78, 0.78, 0.74), lo=0.0, hi=1.0)


@dataclasses.dataclass(frozen=True)
class ChairSpec:
    seat_height: Union[str, float] = _field("auto", doc="'auto' puts the feet on the floor, or metres")
    seat_size: tuple[float, float] = _field((0.46, 0.46), positive=True, doc="depth, width [m]")
    backrest_height: float = _field(0.45, lo=0.0)
    color: RGB = _field((0.35, 0.22, 0.12), lo=0.0, hi=1.0)


@dataclasses.dataclass(frozen=True)
class BedSpec:
    height: float = _field(0.5, positive=True, doc="mattress top above the floor [m]")
    size: tuple[float, float] = _field((0.95, 2.05), positive=True, doc="width, length [m]")
    mattress_color: RGB = _field((0.85, 0.85, 0.88), lo=0.0, hi=1.0)
    frame_color: RGB = _field((0.40, 0.28, 0.18), lo=0.0, hi=1.0)


@dataclasses.dataclass(frozen=True)
class LightSpec:
    sun_strength: float = _field(1.2, lo=0.0, doc="W/m^2")
    sun_elevation_deg: float = _field(55.0, lo=0.0, hi=90.0)
    sun_azimuth_deg: float = _field(30.0)
    ceiling_power: float = _field(120.0, lo=0.0, doc="area light under the ceiling [W]")
    world_strength: float = _field(0.15, lo=0.0, doc="uniform ambient")


@dataclasses.dataclass(frozen=True)
class CameraSpec:
    """Default camera: the HSR head RGB-D sensor (640 x 480, 1.047 rad horizontal FoV)."""

    image_size: tuple[int, int] = _field((640, 480), positive=True)
    hfov_rad: float = _field(1.047, lo=0.05, hi=3.0)


@dataclasses.dataclass(frozen=True)
class ViewSpec:
    """A camera placement around the person: ``azimuth_deg`` about the vertical axis through the
    body root (0 = in front of a person with the scene's heading, 90 = at the person's left),
    ``height_m`` of the optical centre above the floor, horizontal ``distance_m`` from the body
    root, looking at ``look_at`` (an evaluation joint name or world [x, y, z])."""

    name: str = _field("front")
    azimuth_deg: float = _field(0.0)
    height_m: float = _field(1.1, positive=True)
    distance_m: float = _field(0.7, positive=True)
    look_at: Union[str, tuple[float, float, float]] = _field("Spine")


@dataclasses.dataclass(frozen=True)
class RenderSpec:
    engine: str = _field("cycles", choices=("cycles", "workbench"))
    samples: int = _field(16, lo=1, hi=4096)
    denoise: bool = _field(True)


@dataclasses.dataclass(frozen=True)
class RobotSpec:
    """The robot (the HSR by default). When enabled, every view's camera is the robot's head camera,
    placed by the camera IK (``pipeline.robot.ik``); a view the robot cannot reach is an error.
    ``arm``: the arm's joint values while the camera looks ("stow" = the description's stow pose,
    or a mapping joint name -> value in radians / metres)."""

    enabled: bool = _field(False)
    description: str = _field("hsr", doc="a name under blend_assets/robots/ or a URDF path")
    arm: Union[str, dict] = _field("stow")
    color: RGB = _field((0.92, 0.92, 0.92), lo=0.0, hi=1.0)
    accent_color: RGB = _field((0.10, 0.10, 0.12), lo=0.0, hi=1.0)


@dataclasses.dataclass(frozen=True)
class LidarSpec:
    """The robot's 2D LiDAR (base_range_sensor_link): a fan of beams in the sensor's x-y plane."""

    num_beams: int = _field(721, lo=2, hi=100000)
    fov_rad: tuple[float, float] = _field((-2.1, 2.1), doc="first and last beam angle [rad]")
    range_m: tuple[float, float] = _field((0.05, 20.0), lo=0.0, doc="min, max range [m]")
    noise_sigma_m: float = _field(0.02, lo=0.0, doc="Gaussian range noise [m] (the paper's figure)")
    dropout: float = _field(0.0, lo=0.0, hi=1.0, doc="probability that a beam returns nothing")


@dataclasses.dataclass(frozen=True)
class TouchSpec:
    """The touch sensor (wrist force sensor, palm surface)."""

    noise_sigma_m: float = _field(0.02, lo=0.0, doc="Gaussian contact-position noise [m] (HSR hand accuracy)")
    standoff_m: float = _field(0.10, positive=True, doc="palm starts this far before the target [m]")
    max_travel_m: float = _field(0.20, positive=True, doc="furthest the palm moves along the approach [m]")


@dataclasses.dataclass(frozen=True)
class BlanketSpec:
    """A blanket dropped by Blender cloth simulation onto the person, then baked to a static mesh.

    ``cover`` picks the body span it is centred on (along the body's long axis): "legs" (knees to
    ankles), "lower_body" (pelvis to ankles) or "full" (neck to ankles). ``size`` is (across the
    body, along the body) [m]."""

    enabled: bool = _field(False)
    cover: str = _field("lower_body", choices=("legs", "lower_body", "full"))
    size: tuple[float, float] = _field((1.6, 1.3), positive=True, doc="across, along the body [m]")
    thickness: float = _field(0.004, positive=True, doc="cloth collision thickness [m]")
    mass_kg_per_m2: float = _field(0.4, positive=True)
    tension_stiffness: float = _field(15.0, positive=True)
    bending_stiffness: float = _field(0.5, positive=True)
    drop_height: float = _field(0.12, positive=True, doc="above the body's highest point [m]")
    resolution: int = _field(60, lo=4, hi=400, doc="grid vertices per side")
    frames: int = _field(40, lo=1, hi=1000)
    quality: int = _field(5, lo=1, hi=80, doc="cloth solver steps per frame")
    wrinkle: float = _field(0.01, lo=0.0, doc="seeded initial height jitter [m]")
    color: RGB = _field((0.55, 0.16, 0.14), lo=0.0, hi=1.0)


@dataclasses.dataclass(frozen=True)
class AssistSpec:
    """Standing aid: the robot's palm follows a lifting trajectory, so a touch can only be placed
    where that trajectory meets the person. The trajectory is a straight line of ``num_waypoints``
    palm positions from ``start`` to ``end``, offsets [m] in the person's frame (x = the person's
    left, y = their back, z = up) from the evaluation joint ``anchor``; at each waypoint the palm
    moves along ``approach`` (same frame) until it touches."""

    enabled: bool = _field(False)
    anchor: str = _field("Pelvis")
    start: tuple[float, float, float] = _field((-0.12, -0.35, 0.15))
    end: tuple[float, float, float] = _field((-0.12, -0.35, 0.45))
    num_waypoints: int = _field(9, lo=2, hi=1000)
    approach: tuple[float, float, float] = _field((0.0, 1.0, 0.0))


@dataclasses.dataclass(frozen=True)
class SceneSpec:
    name: str = _field("scene")
    seed: int = _field(0, lo=0)
    human: HumanSpec = _field(factory=HumanSpec)
    room: RoomSpec = _field(factory=RoomSpec)
    chair: ChairSpec = _field(factory=ChairSpec)
    bed: BedSpec = _field(factory=BedSpec)
    lights: LightSpec = _field(factory=LightSpec)
    camera: CameraSpec = _field(factory=CameraSpec)
    views: tuple[ViewSpec, ...] = _field(factory=lambda: (ViewSpec(),))
    render: RenderSpec = _field(factory=RenderSpec)
    robot: RobotSpec = _field(factory=RobotSpec)
    lidar: LidarSpec = _field(factory=LidarSpec)
    touch: TouchSpec = _field(factory=TouchSpec)
    blanket: BlanketSpec = _field(factory=BlanketSpec)
    assist: AssistSpec = _field(factory=AssistSpec)


# ----------------------------------------------------------------------------------------------
# parsing


def _fail(source: str, path: str, msg: str, value: Any) -> SpecError:
    return SpecError(f"{source}: {path}: {msg} (got {value!r})")


def _is_number(v: Any) -> bool:
    return isinstance(v, (int, float)) and not isinstance(v, bool) and math.isfinite(float(v))


def _check_range(v: float, meta: dict, source: str, path: str) -> None:
    if meta.get("positive") and not v > 0:
        raise _fail(source, path, "must be > 0", v)
    if meta.get("lo") is not None and v < meta["lo"]:
        raise _fail(source, path, f"must be >= {meta['lo']}", v)
    if meta.get("hi") is not None and v > meta["hi"]:
        raise _fail(source, path, f"must be <= {meta['hi']}", v)


def _parse_value(tp: Any, value: Any, default: Any, meta: dict, source: str, path: str) -> Any:
    origin = typing.get_origin(tp)
    if dataclasses.is_dataclass(tp):
        if not isinstance(value, dict):
            raise _fail(source, path, "must be a mapping", value)
        return _parse_dataclass(tp, value, default, source, path)
    if origin in (Union, types.UnionType):
        errors = []
        for option in typing.get_args(tp):
            try:
                return _parse_value(option, value, default, meta, source, path)
            except SpecError as e:
                errors.append(e)
        names = " or ".join(_type_name(o) for o in typing.get_args(tp))
        raise _fail(source, path, f"must be {names}", value)
    if origin is tuple:
        args = typing.get_args(tp)
        if len(args) == 2 and args[1] is Ellipsis:  # variable-length tuple of dataclasses (views)
            if not isinstance(value, list) or not value:
                raise _fail(source, path, "must be a non-empty list", value)
            item_default = args[0]()
            items = tuple(
                _parse_value(args[0], v, item_default, meta, source, f"{path}[{i}]") for i, v in enumerate(value)
            )
            return items
        if not isinstance(value, (list, tuple)) or len(value) != len(args):
            raise _fail(source, path, f"must be a list of {len(args)} numbers", value)
        return tuple(_parse_value(a, v, None, meta, source, f"{path}[{i}]") for i, (a, v) in enumerate(zip(args, value)))
    if tp is float:
        if not _is_number(value):
            raise _fail(source, path, "must be a number", value)
        _check_range(float(value), meta, source, path)
        return float(value)
    if tp is int:
        if not (isinstance(value, int) and not isinstance(value, bool)):
            raise _fail(source, path, "must be an integer", value)
        _check_range(value, meta, source, path)
        return value
    if tp is bool:
        if not isinstance(value, bool):
            raise _fail(source, path, "must be true or false", value)
        return value
    if tp is str:
        if not isinstance(value, str):
            raise _fail(source, path, "must be a string", value)
        if meta.get("choices") and value not in meta["choices"]:
            raise _fail(source, path, f"must be one of {', '.join(meta['choices'])}", value)
        return value
    if tp is dict:
        if not isinstance(value, dict):
            raise _fail(source, path, "must be a mapping", value)
        return dict(value)
    raise TypeError(f"unsupported spec type {tp!r}")


def _type_name(tp: Any) -> str:
    if typing.get_origin(tp) is tuple:
        return f"a list of {len(typing.get_args(tp))} numbers"
    return {str: "a string", float: "a number", int: "an integer", dict: "a mapping"}.get(tp, str(tp))


def _parse_dataclass(cls: type, data: dict, default: Any, source: str, path: str) -> Any:
    hints = typing.get_type_hints(cls)
    fields = {f.name: f for f in dataclasses.fields(cls)}
    for key in data:
        if key not in fields:
            where = f"{path}.{key}" if path else str(key)
            raise _fail(source, where, f"unknown key; expected one of {', '.join(fields)}", data[key])
    values = {}
    for name, f in fields.items():
        base = getattr(default, name)
        if name in data:
            where = f"{path}.{name}" if path else name
            values[name] = _parse_value(hints[name], data[name], base, dict(f.metadata), source, where)
        else:
            values[name] = base
    return cls(**values)


def parse_scene(data: Any, source: str = "<scene>") -> SceneSpec:
    """Validate a mapping (as loaded from YAML) into a :class:`SceneSpec`."""
    if data is None:
        data = {}
    if not isinstance(data, dict):
        raise _fail(source, "<top>", "a scene file must be a mapping", data)
    spec = _parse_dataclass(SceneSpec, data, SceneSpec(), source, "")
    names = [v.name for v in spec.views]
    for i, n in enumerate(names):
        if not n or "/" in n or n in (".", ".."):
            raise _fail(source, f"views[{i}].name", "must be a plain folder name", n)
        if names.index(n) != i:
            raise _fail(source, f"views[{i}].name", "duplicate view name", n)
    return spec


def preset_names() -> list[str]:
    return sorted(p.stem for p in SCENES_DIR.glob("*.yaml"))


def load_scene(name_or_path: str) -> SceneSpec:
    """Load a preset by name or a scene file by path (validated)."""
    path = pathlib.Path(name_or_path)
    if not path.suffix and not path.exists():
        candidate = SCENES_DIR / f"{name_or_path}.yaml"
        if not candidate.exists():
            raise SpecError(
                f"--scene: no preset or file named {name_or_path!r} (presets: {', '.join(preset_names())})"
            )
        path = candidate
    if not path.is_file():
        raise SpecError(f"{path}: scene file not found")
    try:
        data = yaml.safe_load(path.read_text())
    except yaml.YAMLError as e:
        line = getattr(getattr(e, "problem_mark", None), "line", None)
        where = f"line {line + 1}" if line is not None else "?"
        raise SpecError(f"{path}: not valid YAML at {where}: {getattr(e, 'problem', e)}") from None
    return parse_scene(data, str(path))


def to_dict(spec: Any) -> Any:
    """Plain YAML/JSON-ready data of a spec (tuples become lists)."""
    if dataclasses.is_dataclass(spec):
        return {f.name: to_dict(getattr(spec, f.name)) for f in dataclasses.fields(spec)}
    if isinstance(spec, (list, tuple)):
        return [to_dict(v) for v in spec]
    if isinstance(spec, dict):
        return {k: to_dict(v) for k, v in spec.items()}
    return spec


def dump_scene(spec: SceneSpec) -> str:
    return yaml.safe_dump(to_dict(spec), sort_keys=False, default_flow_style=None)
