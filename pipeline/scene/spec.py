"""The scene spec: typed dataclasses, loaded from YAML and validated.

A scene file is a mapping merged over the defaults below; duplicated keys, unknown keys, wrong
types and bad values raise :class:`SpecError` (``pipeline.parsing``'s, re-exported here) whose
message is one line naming the file, the key path and the value.
Presets are the files in ``blend_assets/scenes/`` (``standing``, ``sitting``, ``lying``).

Every number has physical bounds and every name is checked as the file name it becomes
(:func:`check_scene`: views inside the room and under its ceiling, with room for the robot's base;
image sizes within :data:`IMAGE_SIZE_RANGE`, the caps ``generate`` uses; view names plain file
names), so ``validate`` refuses a scene that cannot be made before anything is written.
"""
from __future__ import annotations

import dataclasses
import math
import pathlib
from typing import Any, Union

import yaml

from pipeline.body.skeleton import EVAL_JOINT_NAMES
from pipeline.parsing import (  # SpecError: re-exported
    SpecError, check_name, fail, field, parse_dataclass, parse_yaml, read_text)
from pipeline.paths import ASSETS_DIR

SCENES_DIR = ASSETS_DIR / "scenes"
RGB = tuple[float, float, float]

IMAGE_SIZE_RANGE = (16, 8192)     # pixels per side (scene files and generate configs)
MAX_SEED = 2**63 - 1
MAX_COORD_M = 100.0               # world coordinates [m]: float32 ground truth stays sub-millimetre
ROBOT_BASE_CLEARANCE_M = 0.5      # a view's optical centre stays this far inside the walls (the robot's base)
CAMERA_CLEARANCE_M = 0.05         # ... and this far under the ceiling and inside the walls without a robot


@dataclasses.dataclass(frozen=True)
class AppearanceSpec:
    """Linear-RGB albedo colours in [0, 1] by clothing region (see ``studio.materials``)."""

    skin: RGB = field((0.80, 0.58, 0.46), lo=0.0, hi=1.0)
    top: RGB = field((0.12, 0.30, 0.62), lo=0.0, hi=1.0)
    bottom: RGB = field((0.16, 0.16, 0.20), lo=0.0, hi=1.0)
    shoes: RGB = field((0.05, 0.05, 0.05), lo=0.0, hi=1.0)
    hair: RGB = field((0.06, 0.04, 0.03), lo=0.0, hi=1.0)


@dataclasses.dataclass(frozen=True)
class HumanSpec:
    """The person. ``pose``: a library name "group/name", "random" (sampled around the support's
    pose group with the scene seed), "random-test" (the same around the group's held-out test poses
    only, ``blend_assets/pose_split.yaml``) or a mapping joint -> [x, y, z] degrees. ``phenotype``:
    "paper" (sampled adult, 163-187 cm, 60-110 kg), "neutral" (all 0.5) or a mapping name -> value."""

    pose: Union[str, dict] = field("standing/neutral")
    phenotype: Union[str, dict] = field("neutral")
    support: str = field("floor", choices=("floor", "chair", "bed"))
    position: tuple[float, float] = field((0.0, 0.0), lo=-MAX_COORD_M, hi=MAX_COORD_M, doc="world xy of the body root [m]")
    yaw_deg: float = field(0.0, lo=-720.0, hi=720.0, doc="heading; 0 = the person faces world -Y")
    appearance: AppearanceSpec = field(factory=AppearanceSpec)


@dataclasses.dataclass(frozen=True)
class RoomSpec:
    size: tuple[float, float] = field((6.0, 6.0), lo=2.0, hi=50.0, doc="x, y [m], centred on the person")
    wall_height: float = field(2.6, lo=1.5, hi=10.0)
    floor_color: RGB = field((0.45, 0.36, 0.27), lo=0.0, hi=1.0)
    wall_color: RGB = field((0.78, 0.78, 0.74), lo=0.0, hi=1.0)


@dataclasses.dataclass(frozen=True)
class ChairSpec:
    seat_height: Union[str, float] = field("auto", lo=0.05, hi=1.5, choices=("auto",),
                                           doc="'auto' puts the feet on the floor, or metres")
    seat_size: tuple[float, float] = field((0.46, 0.46), positive=True, hi=2.0, doc="depth, width [m]")
    backrest_height: float = field(0.45, lo=0.0, hi=2.0)
    color: RGB = field((0.35, 0.22, 0.12), lo=0.0, hi=1.0)


@dataclasses.dataclass(frozen=True)
class BedSpec:
    height: float = field(0.5, positive=True, hi=1.5, doc="mattress top above the floor [m]")
    size: tuple[float, float] = field((0.95, 2.05), positive=True, hi=4.0, doc="width, length [m]")
    mattress_color: RGB = field((0.85, 0.85, 0.88), lo=0.0, hi=1.0)
    frame_color: RGB = field((0.40, 0.28, 0.18), lo=0.0, hi=1.0)


@dataclasses.dataclass(frozen=True)
class LightSpec:
    sun_strength: float = field(1.2, lo=0.0, hi=100.0, doc="W/m^2")
    sun_elevation_deg: float = field(55.0, lo=0.0, hi=90.0)
    sun_azimuth_deg: float = field(30.0, lo=-360.0, hi=360.0)
    ceiling_power: float = field(120.0, lo=0.0, hi=10000.0, doc="area light under the ceiling [W]")
    world_strength: float = field(0.15, lo=0.0, hi=10.0, doc="uniform ambient")


@dataclasses.dataclass(frozen=True)
class CameraSpec:
    """Default camera: the HSR head RGB-D sensor (640 x 480, 1.047 rad horizontal FoV)."""

    image_size: tuple[int, int] = field((640, 480), lo=IMAGE_SIZE_RANGE[0], hi=IMAGE_SIZE_RANGE[1], doc="W, H [px]")
    hfov_rad: float = field(1.047, lo=0.05, hi=3.0)


@dataclasses.dataclass(frozen=True)
class ViewSpec:
    """A camera placement around the person: ``azimuth_deg`` about the vertical axis through the
    body root (0 = in front of a person with the scene's heading, 90 = at the person's left),
    ``height_m`` of the optical centre above the floor, horizontal ``distance_m`` from the body
    root, looking at ``look_at`` (an evaluation joint name or world [x, y, z]). ``name`` is the view's
    folder name (a plain file name). Heights and distances are bounded by the room
    (:func:`check_scene`)."""

    name: str = field("front", name="file")
    azimuth_deg: float = field(0.0, lo=-720.0, hi=720.0)
    height_m: float = field(1.1, positive=True, hi=10.0)
    distance_m: float = field(0.7, positive=True, hi=25.0)
    look_at: Union[str, tuple[float, float, float]] = field("Spine", lo=-MAX_COORD_M, hi=MAX_COORD_M)


@dataclasses.dataclass(frozen=True)
class OccluderSpec:
    """A box standing on the floor near the person (an object occluder, e.g. a counter or a
    cabinet): its centre ``distance_m`` from the body root along ``azimuth_deg`` (the views'
    convention: 0 = in front of the person), shifted ``lateral_m`` to the left of that direction as
    seen from the person; ``size`` = (width across the direction, depth along it, height) [m]; it
    faces the person. It is mapped furniture for the robot (``pipeline.sensing.segmentation``'s
    known occluders) and may not overlap the person (:func:`pipeline.scene.resolve.resolve_scene`)."""

    name: str = field("box", name="file")
    azimuth_deg: float = field(0.0, lo=-720.0, hi=720.0)
    distance_m: float = field(1.0, positive=True, hi=25.0)
    lateral_m: float = field(0.0, lo=-10.0, hi=10.0)
    size: tuple[float, float, float] = field((0.8, 0.4, 0.9), positive=True, hi=5.0, doc="width, depth, height [m]")
    color: RGB = field((0.55, 0.50, 0.42), lo=0.0, hi=1.0)


@dataclasses.dataclass(frozen=True)
class RenderSpec:
    """Cycles (path tracing) or Workbench (rasterised, flat) settings of the RGB render.

    device: "cpu"; "gpu" (Cycles on OptiX, else CUDA, else HIP, else oneAPI: an error if none is
    present); "auto" (a GPU where Cycles finds one, else the CPU; the device used is reported).
    The same seed gives the same bytes on one device; CPU and GPU renders differ by noise.
    adaptive_threshold: Cycles' adaptive sampling noise threshold (0: off, every pixel gets
    ``samples``). light_tree: Cycles' light tree (many-light sampling; Blender's default on).
    denoise_quality / denoise_prefilter: OpenImageDenoise's quality ("high", "balanced", "fast") and
    how it prefilters its albedo and normal guides ("accurate", "fast", "none"); Blender's defaults
    are high / accurate (``benchmarks/render_quality.py`` measures the others' cost and PSNR)."""

    engine: str = field("cycles", choices=("cycles", "workbench"))
    samples: int = field(16, lo=1, hi=4096)
    denoise: bool = field(True)
    device: str = field("cpu", choices=("cpu", "gpu", "auto"))
    adaptive_threshold: float = field(0.0, lo=0.0, hi=1.0)
    light_tree: bool = field(True)
    denoise_quality: str = field("high", choices=("high", "balanced", "fast"))
    denoise_prefilter: str = field("accurate", choices=("accurate", "fast", "none"))


@dataclasses.dataclass(frozen=True)
class RobotSpec:
    """The robot (the HSR by default). When enabled, every view's camera is the robot's head camera,
    placed by the camera IK (``pipeline.robot.ik``); a view the robot cannot reach is an error.
    ``arm``: the arm's joint values while the camera looks ("stow" = the description's stow pose,
    or a mapping joint name -> value in radians / metres)."""

    enabled: bool = field(False)
    description: str = field("hsr", doc="a name under blend_assets/robots/ or a URDF path")
    arm: Union[str, dict] = field("stow")
    color: RGB = field((0.92, 0.92, 0.92), lo=0.0, hi=1.0)
    accent_color: RGB = field((0.10, 0.10, 0.12), lo=0.0, hi=1.0)


@dataclasses.dataclass(frozen=True)
class LidarSpec:
    """The robot's 2D LiDAR (base_range_sensor_link): a fan of beams in the sensor's x-y plane."""

    num_beams: int = field(721, lo=2, hi=100000)
    fov_rad: tuple[float, float] = field((-2.1, 2.1), lo=-math.pi, hi=math.pi, increasing=True,
                                         doc="first and last beam angle [rad] (counter-clockwise: first < last)")
    range_m: tuple[float, float] = field((0.05, 20.0), lo=0.0, hi=100.0, increasing=True, doc="min, max range [m]")
    noise_sigma_m: float = field(0.02, lo=0.0, hi=1.0, doc="Gaussian range noise [m] (the paper's figure)")
    dropout: float = field(0.0, lo=0.0, hi=1.0, doc="probability that a beam returns nothing")


@dataclasses.dataclass(frozen=True)
class TouchSpec:
    """The touch sensor (wrist force sensor, palm surface)."""

    noise_sigma_m: float = field(0.02, lo=0.0, hi=1.0, doc="Gaussian contact-position noise [m] (HSR hand accuracy)")
    standoff_m: float = field(0.10, positive=True, hi=1.0, doc="palm starts this far before the target [m]")
    max_travel_m: float = field(0.20, positive=True, hi=2.0, doc="furthest the palm moves along the approach [m]")


@dataclasses.dataclass(frozen=True)
class BlanketSpec:
    """A blanket dropped by Blender cloth simulation onto the person, then baked to a static mesh.

    ``cover`` picks the body span it is centred on (along the body's long axis): "legs" (knees to
    ankles), "lower_body" (pelvis to ankles) or "full" (neck to ankles). ``size`` is (across the
    body, along the body) [m]."""

    enabled: bool = field(False)
    cover: str = field("lower_body", choices=("legs", "lower_body", "full"))
    size: tuple[float, float] = field((1.6, 1.3), positive=True, hi=5.0, doc="across, along the body [m]")
    thickness: float = field(0.004, positive=True, hi=0.1, doc="cloth collision thickness [m]")
    mass_kg_per_m2: float = field(0.4, positive=True, hi=20.0)
    tension_stiffness: float = field(15.0, positive=True, hi=10000.0)
    bending_stiffness: float = field(0.5, positive=True, hi=10000.0)
    drop_height: float = field(0.12, positive=True, hi=2.0, doc="above the body's highest point [m]")
    resolution: int = field(60, lo=4, hi=400, doc="grid vertices per side")
    frames: int = field(40, lo=1, hi=1000)
    quality: int = field(5, lo=1, hi=80, doc="cloth solver steps per frame")
    wrinkle: float = field(0.01, lo=0.0, hi=0.5, doc="seeded initial height jitter [m]")
    color: RGB = field((0.55, 0.16, 0.14), lo=0.0, hi=1.0)


@dataclasses.dataclass(frozen=True)
class AssistSpec:
    """Standing aid: the robot's palm follows a lifting trajectory, so a touch can only be placed
    where that trajectory meets the person. The trajectory is a straight line of ``num_waypoints``
    palm positions from ``start`` to ``end``, offsets [m] in the person's frame (x = the person's
    left, y = their back, z = up) from the evaluation joint ``anchor``; at each waypoint the palm
    moves along ``approach`` (same frame) until it touches."""

    enabled: bool = field(False)
    anchor: str = field("Pelvis", choices=tuple(EVAL_JOINT_NAMES))
    start: tuple[float, float, float] = field((-0.12, -0.35, 0.15), lo=-3.0, hi=3.0)
    end: tuple[float, float, float] = field((-0.12, -0.35, 0.45), lo=-3.0, hi=3.0)
    num_waypoints: int = field(9, lo=2, hi=1000)
    approach: tuple[float, float, float] = field((0.0, 1.0, 0.0), lo=-1.0, hi=1.0, doc="a direction (normalised)")


@dataclasses.dataclass(frozen=True)
class SceneSpec:
    name: str = field("scene", name="label")
    seed: int = field(0, lo=0, hi=MAX_SEED)
    human: HumanSpec = field(factory=HumanSpec)
    room: RoomSpec = field(factory=RoomSpec)
    chair: ChairSpec = field(factory=ChairSpec)
    bed: BedSpec = field(factory=BedSpec)
    lights: LightSpec = field(factory=LightSpec)
    camera: CameraSpec = field(factory=CameraSpec)
    views: tuple[ViewSpec, ...] = field(factory=lambda: (ViewSpec(),))
    occluders: tuple[OccluderSpec, ...] = field(factory=tuple, allow_empty=True, doc="object occluders (boxes)")
    render: RenderSpec = field(factory=RenderSpec)
    robot: RobotSpec = field(factory=RobotSpec)
    lidar: LidarSpec = field(factory=LidarSpec)
    touch: TouchSpec = field(factory=TouchSpec)
    blanket: BlanketSpec = field(factory=BlanketSpec)
    assist: AssistSpec = field(factory=AssistSpec)


# ----------------------------------------------------------------------------------------------
# parsing (the checks are pipeline.parsing's)


def parse_scene(data: Any, source: str = "<scene>") -> SceneSpec:
    """Validate a mapping (as loaded from YAML) into a :class:`SceneSpec` (:func:`check_scene` included)."""
    if data is None:
        data = {}
    if not isinstance(data, dict):
        raise fail(source, "<top>", "a scene file must be a mapping", data)
    spec = parse_dataclass(SceneSpec, data, SceneSpec(), source, "")
    return check_scene(spec, source)


def check_scene(spec: SceneSpec, source: str = "<scene>", first_view: int = 0) -> SceneSpec:
    """The cross-field rules of a scene (raises :class:`SpecError`, one line): view names are unique
    plain file names; a view's ``look_at`` is an evaluation joint or a point in the room; its optical
    centre lies inside the room (``ROBOT_BASE_CLEARANCE_M`` inside the walls with the robot, whose
    base stands about there; ``CAMERA_CLEARANCE_M`` without) and under the ceiling; the standing aid's
    approach is not zero. ``first_view``: only the views from this index on are checked (the
    others were, with their own source). Returns ``spec``."""
    sx, sy = spec.room.size
    px, py = spec.human.position
    wall = spec.room.wall_height
    margin = ROBOT_BASE_CLEARANCE_M if spec.robot.enabled else CAMERA_CLEARANCE_M
    names = [v.name for v in spec.views]
    for i, v in enumerate(spec.views):
        if i < first_view:
            continue
        why = check_name(v.name, "file")
        if why:
            raise fail(source, f"views[{i}].name", why, v.name)
        if names.index(v.name) != i:
            raise fail(source, f"views[{i}].name", "duplicate view name", v.name)
        if isinstance(v.look_at, str):
            if v.look_at not in EVAL_JOINT_NAMES:
                raise fail(source, f"views[{i}].look_at", f"unknown joint; expected one of {', '.join(EVAL_JOINT_NAMES)} "
                                                         f"or [x, y, z]", v.look_at)
        else:
            x, y, z = v.look_at
            if not (abs(x - px) <= sx / 2 and abs(y - py) <= sy / 2 and 0.0 <= z <= wall):
                raise fail(source, f"views[{i}].look_at", f"must lie inside the {sx:g} x {sy:g} x {wall:g} m room "
                                                         f"centred on human.position", list(v.look_at))
        if v.height_m > wall - CAMERA_CLEARANCE_M:
            raise fail(source, f"views[{i}].height_m", f"must be <= {wall - CAMERA_CLEARANCE_M:g} (under the "
                                                      f"{wall:g} m ceiling)", v.height_m)
        az = math.radians(spec.human.yaw_deg + v.azimuth_deg)
        ex, ey = v.distance_m * math.sin(az), -v.distance_m * math.cos(az)  # offset from the body root
        if abs(ex) > sx / 2 - margin or abs(ey) > sy / 2 - margin:
            what = "with room for the robot's base" if spec.robot.enabled else "inside the walls"
            raise fail(source, f"views[{i}].distance_m", f"puts the camera outside the {sx:g} x {sy:g} m room "
                                                        f"({what}: at most {sx / 2 - margin:g} m from the person "
                                                        f"along x, {sy / 2 - margin:g} m along y)", v.distance_m)
    if spec.assist.enabled and not any(abs(c) > 1e-9 for c in spec.assist.approach):
        raise fail(source, "assist.approach", "must not be zero", list(spec.assist.approach))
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
    data = parse_yaml(read_text(path), str(path))  # bounded, UTF-8, strict: a duplicated key is an error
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
