"""The ``generate`` config: the distributions a dataset is drawn from (typed dataclasses, no bpy).

A config file is a YAML mapping merged over the defaults below (so ``generate --num 10`` needs no
file); duplicated keys, unknown keys, wrong types and bad values raise
:class:`pipeline.parsing.SpecError` with one line naming the file, the key path and the value,
exactly as scene files do (the same parser, :mod:`pipeline.parsing`). Ranges are
``[min, max]`` lists drawn uniformly. Lengths in metres, angles in degrees where the key says so
(``*_deg``), radians otherwise (``hfov_rad``, the robot's joint values).

The config and the seed define the dataset: sample ``i`` depends on ``(seed, i)`` and the config
alone (:mod:`studio.generate.sample`), never on the engine, the worker count or the shard.
"""
from __future__ import annotations

import dataclasses
import hashlib
import json
import math
import pathlib
from typing import Any

import yaml

from pipeline.parsing import SpecError, fail, field, parse_dataclass, parse_yaml, read_text
from pipeline.scene.spec import (CAMERA_CLEARANCE_M, IMAGE_SIZE_RANGE, ROBOT_BASE_CLEARANCE_M, LidarSpec, RenderSpec,
                                 TouchSpec, load_scene, preset_names, to_dict)
from pipeline.body.skeleton import EVAL_JOINT_NAMES

CONFIG_FORMAT = 1
RANGE = tuple[float, float]


@dataclasses.dataclass(frozen=True)
class SubjectsConfig:
    """Who is in the scene. ``phenotype``: "paper" draws adults whose stature and mass fall in the
    ranges (``pipeline.body.samplers.sample_phenotype``, rejection sampling with Anny), "neutral" is
    Anny's average body. ``clothing``: "random" draws skin, top and bottom colours from palettes,
    "preset" keeps the scene preset's colours."""

    phenotype: str = field("paper", choices=("paper", "neutral"))
    height_range_m: RANGE = field((1.63, 1.87), lo=1.0, hi=2.2)
    mass_range_kg: RANGE = field((60.0, 110.0), lo=30.0, hi=200.0)
    age_range_years: RANGE = field((20.0, 65.0), lo=18.0, hi=110.0)
    clothing: str = field("random", choices=("random", "preset"))


@dataclasses.dataclass(frozen=True)
class PosesConfig:
    """How poses are drawn, within the pose group of the scene's support (floor: standing, chair:
    sitting, bed: lying). "sampler": a library pose of the group plus Gaussian noise of
    ``noise_scale`` x the sampler's default per-joint scale, clamped to the joint limits
    (``pipeline.body.samplers.sample_pose``); "library": a library pose of the group as it is.
    ``split``: which library poses are drawn from: "all", "training" (not the suites' held-out test
    poses of ``blend_assets/pose_split.yaml``: data to train or fit anything on) or "test" (only them)."""

    source: str = field("sampler", choices=("sampler", "library"))
    noise_scale: float = field(1.0, lo=0.0, hi=4.0)
    split: str = field("all", choices=("all", "training", "test"))


@dataclasses.dataclass(frozen=True)
class CameraConfig:
    """The robot's head camera: a view drawn around the body root (``ViewSpec`` semantics:
    azimuth 0 = in front of the person, horizontal distance from the body root, optical centre
    height above the floor), looking at one of ``look_at`` plus a uniform jitter of
    ``look_at_jitter_m`` per axis. The HSR head camera reaches heights 0.97-1.31 m; views the
    robot cannot take (or that see less than ``min_visible_fraction`` of the image as the
    person) are drawn again, up to ``view_draws`` times. ``views_per_scene``: consecutive samples
    ``[g k, (g + 1) k)`` share one scene (person, pose, subject, furniture, side table, blanket, all
    drawn for index ``g k``), each seen from its own drawn view; 1 (the default): a scene per sample.
    Shared scenes are built once per worker, and a blanket's cloth is simulated once per scene."""

    distance_m: RANGE = field((0.4, 1.5), lo=0.1, hi=5.0)
    height_m: RANGE = field((0.97, 1.31), lo=0.1, hi=3.0)
    azimuth_deg: RANGE = field((-180.0, 180.0), lo=-360.0, hi=360.0)
    look_at: tuple[str, ...] = field(("Spine", "Pelvis", "Thorax", "Neck", "L Knee", "R Knee"), choices=tuple(EVAL_JOINT_NAMES))
    look_at_jitter_m: float = field(0.05, lo=0.0, hi=0.5)
    image_size: tuple[int, int] = field((640, 480), lo=IMAGE_SIZE_RANGE[0], hi=IMAGE_SIZE_RANGE[1])
    hfov_rad: float = field(1.047, lo=0.05, hi=3.0)
    view_draws: int = field(12, lo=1, hi=1000)
    min_visible_fraction: float = field(0.02, lo=0.0, hi=1.0, doc="of the image's pixels showing the person")
    views_per_scene: int = field(1, lo=1, hi=10000, doc="consecutive samples sharing one scene")


@dataclasses.dataclass(frozen=True)
class LightingConfig:
    """Uniform ranges of the scene lights (``LightSpec``)."""

    sun_strength: RANGE = field((0.5, 2.0), lo=0.0, hi=100.0)
    sun_elevation_deg: RANGE = field((25.0, 80.0), lo=0.0, hi=90.0)
    sun_azimuth_deg: RANGE = field((0.0, 360.0), lo=-360.0, hi=360.0)
    ceiling_power: RANGE = field((40.0, 220.0), lo=0.0, hi=10000.0)
    world_strength: RANGE = field((0.05, 0.3), lo=0.0, hi=10.0)


@dataclasses.dataclass(frozen=True)
class BlanketOccluder:
    """A cloth-simulated blanket (``studio.blanket``) over a person on a support in ``supports``,
    with this probability (a preset that has a blanket always keeps it); ``cover`` drawn from
    the list."""

    probability: float = field(0.35, lo=0.0, hi=1.0)
    supports: tuple[str, ...] = field(("bed", "chair"), choices=("chair", "bed"))
    cover: tuple[str, ...] = field(("legs", "lower_body", "full"), choices=("legs", "lower_body", "full"))
    resolution: int = field(40, lo=4, hi=400, doc="grid vertices per side")
    frames: int = field(40, lo=1, hi=1000)
    quality: int = field(5, lo=1, hi=80)


@dataclasses.dataclass(frozen=True)
class FurnitureOccluder:
    """A side table (a box) beside the person with this probability, in a drawn direction from the
    body root, ``gap_m`` beyond the nearest position clear of the body and the furniture; the
    camera is then drawn within ``view_spread_deg`` of the table's direction and beyond it, so
    the table stands between the robot and the person."""

    probability: float = field(0.3, lo=0.0, hi=1.0)
    size_m: RANGE = field((0.35, 0.6), lo=0.05, hi=2.0, doc="side lengths [m]")
    height_m: RANGE = field((0.45, 0.8), lo=0.05, hi=2.0)
    gap_m: RANGE = field((0.02, 0.2), lo=0.0, hi=2.0, doc="clearance to the body and furniture [m]")
    view_spread_deg: float = field(40.0, lo=0.0, hi=180.0)
    color: tuple[float, float, float] = field((0.55, 0.42, 0.30), lo=0.0, hi=1.0)


@dataclasses.dataclass(frozen=True)
class ArmOccluder:
    """The robot's own arm raised in front of its head camera with this probability: the upper arm
    tilted forward by ``arm_flex_rad`` (HSR ``arm_flex_joint``), the wrist by ``wrist_flex_rad``."""

    probability: float = field(0.2, lo=0.0, hi=1.0)
    arm_flex_rad: RANGE = field((-1.0, -0.4), lo=-2.62, hi=0.0)
    wrist_flex_rad: RANGE = field((-1.57, 0.0), lo=-1.92, hi=1.22)


@dataclasses.dataclass(frozen=True)
class OccludersConfig:
    blanket: BlanketOccluder = field(factory=BlanketOccluder)
    furniture: FurnitureOccluder = field(factory=FurnitureOccluder)
    arm: ArmOccluder = field(factory=ArmOccluder)


# generate's Cycles default: 4 samples + OpenImageDenoise with its fast prefilter, 41.4 dB PSNR against a
# 256-sample reference at about a fifth of the CPU time of the scene files' 16 samples with the accurate
# prefilter (47.8 dB): benchmarks/render_quality.py, docs/generate.md "Speed"
DEFAULT_RENDER = RenderSpec(samples=4, denoise_prefilter="fast")


@dataclasses.dataclass(frozen=True)
class SensorsConfig:
    """The renderer and the robot's sensors (``RenderSpec``, ``LidarSpec``, ``TouchSpec`` of scene
    files). ``touch_contacts`` touches per sample at random body points (0: none). ``rgb``: false makes
    a render-free dataset (every ground-truth file but no ``rgb.png``; Blender only for a blanket's cloth)."""

    rgb: bool = field(True)
    render: RenderSpec = field(factory=lambda: DEFAULT_RENDER)
    lidar: LidarSpec = field(factory=LidarSpec)
    touch: TouchSpec = field(factory=TouchSpec)
    touch_contacts: int = field(0, lo=0, hi=20)


@dataclasses.dataclass(frozen=True)
class RetriesConfig:
    """A sample whose draw fails (a view the robot cannot take, an exploding cloth, a placement
    error) is drawn again from ``[seed, index, attempt]`` up to ``attempts`` times, then recorded
    in failures.json. A worker process that dies on a sample is retried ``crash_retries`` times."""

    attempts: int = field(3, lo=1, hi=100)
    crash_retries: int = field(2, lo=0, hi=10)


@dataclasses.dataclass(frozen=True)
class GenerateConfig:
    """A dataset's distributions. ``scenes``: scene preset name -> relative weight (the preset
    gives the support, furniture and room; pose, subject, view, lights and occluders are drawn)."""

    name: str = field("hmr-studio-occlusion", name="label")
    scenes: dict = field(factory=lambda: {"standing": 1.0, "sitting": 1.0, "lying": 1.0})
    subjects: SubjectsConfig = field(factory=SubjectsConfig)
    poses: PosesConfig = field(factory=PosesConfig)
    camera: CameraConfig = field(factory=CameraConfig)
    lighting: LightingConfig = field(factory=LightingConfig)
    occluders: OccludersConfig = field(factory=OccludersConfig)
    sensors: SensorsConfig = field(factory=SensorsConfig)
    retries: RetriesConfig = field(factory=RetriesConfig)


_RANGE_KEYS = {
    "subjects": ("height_range_m", "mass_range_kg", "age_range_years"),
    "camera": ("distance_m", "height_m", "azimuth_deg"),
    "lighting": tuple(f.name for f in dataclasses.fields(LightingConfig)),
    "occluders.furniture": ("size_m", "height_m", "gap_m"),
    "occluders.arm": ("arm_flex_rad", "wrist_flex_rad"),
}


def _get(obj: Any, dotted: str) -> Any:
    for part in dotted.split("."):
        obj = getattr(obj, part)
    return obj


def _check(cfg: GenerateConfig, source: str) -> GenerateConfig:
    """Cross-field rules the dataclass parser cannot express."""
    presets = preset_names()
    if not cfg.scenes:
        raise fail(source, "scenes", "must name at least one scene preset", cfg.scenes)
    for name, w in cfg.scenes.items():
        if name not in presets:
            raise fail(source, f"scenes.{name}", f"unknown scene preset; expected one of {', '.join(presets)}", w)
        if isinstance(w, bool) or not isinstance(w, (int, float)) or not 0 <= float(w) < float("inf"):
            raise fail(source, f"scenes.{name}", "weight must be a number >= 0", w)
    total = sum(float(w) for w in cfg.scenes.values())
    if not total > 0:
        raise fail(source, "scenes", "at least one weight must be > 0", cfg.scenes)
    if not math.isfinite(total):
        raise fail(source, "scenes", "the weights must have a finite sum (they are relative: use small numbers)",
                   cfg.scenes)
    for section, keys in _RANGE_KEYS.items():
        for k in keys:
            lo, hi = getattr(_get(cfg, section), k)
            if lo > hi:
                raise fail(source, f"{section}.{k}", "min must be <= max", [lo, hi])
    # the drawn views stay inside every drawn preset's room, with room for the robot's base, and under its ceiling
    rooms = [load_scene(name).room for name, w in cfg.scenes.items() if float(w) > 0]
    far = min(min(r.size) / 2 - ROBOT_BASE_CLEARANCE_M for r in rooms)
    if cfg.camera.distance_m[1] > far:
        raise fail(source, "camera.distance_m", f"max must be <= {far:g} (inside the smallest room of the scenes, "
                                                f"with room for the robot's base)", list(cfg.camera.distance_m))
    high = min(r.wall_height for r in rooms) - CAMERA_CLEARANCE_M
    if cfg.camera.height_m[1] > high:
        raise fail(source, "camera.height_m", f"max must be <= {high:g} (under the lowest ceiling of the scenes)",
                   list(cfg.camera.height_m))
    return dataclasses.replace(cfg, scenes={k: float(v) for k, v in sorted(cfg.scenes.items())})


def parse_config(data: Any, source: str = "<config>") -> GenerateConfig:
    """Validate a mapping (as loaded from YAML) into a :class:`GenerateConfig`."""
    if data is None:
        data = {}
    if not isinstance(data, dict):
        raise fail(source, "<top>", "a generate config must be a mapping", data)
    cfg = parse_dataclass(GenerateConfig, data, GenerateConfig(), source, "")  # a given `scenes` replaces the default
    return _check(cfg, source)


def load_config(path: str | None) -> GenerateConfig:
    """The config file at ``path`` merged over the defaults (``None``: the defaults)."""
    if path is None:
        return parse_config({}, "<defaults>")
    p = pathlib.Path(path)
    if p.is_dir():
        raise SpecError(f"--config: is a folder, not a YAML file (got {str(path)!r})")
    if not p.is_file():
        raise SpecError(f"--config: no such file (got {str(path)!r})")
    text = read_text(p)  # bounded; not UTF-8: one line
    return parse_config(parse_yaml(text, str(p)), str(p))  # strict: a duplicated key is an error


def config_dict(cfg: GenerateConfig) -> dict:
    """Plain YAML/JSON data of the config (every default spelled out)."""
    return to_dict(cfg)


def dump_config(cfg: GenerateConfig) -> str:
    return yaml.safe_dump(config_dict(cfg), sort_keys=False, default_flow_style=None)


def config_digest(cfg: GenerateConfig, seed: int) -> str:
    """sha256 of the config (all defaults spelled out), the seed and the format version: the
    identity of a dataset, checked when a run resumes into an existing folder."""
    data = config_dict(cfg)
    if data["sensors"].get("rgb") is True:  # the default: the digests of datasets made before the key stay
        del data["sensors"]["rgb"]
    if data["camera"].get("views_per_scene") == 1:  # the default: likewise
        del data["camera"]["views_per_scene"]
    if data["poses"].get("split") == "all":  # the default: likewise
        del data["poses"]["split"]
    render = data["sensors"]["render"]
    for f in dataclasses.fields(RenderSpec):  # the denoiser keys at RenderSpec's (Blender's) defaults:
        key, blender_default = f.name, f.default  # datasets made before the keys existed stay
        if key in ("denoise_quality", "denoise_prefilter") and render.get(key) == blender_default:
            del render[key]
    blob = json.dumps({"format": CONFIG_FORMAT, "seed": int(seed), "config": data}, sort_keys=True)
    return hashlib.sha256(blob.encode()).hexdigest()
