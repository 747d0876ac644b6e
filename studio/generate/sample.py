"""Drawing sample ``(seed, index)``: every random choice of one dataset sample (numpy; no bpy).

Each choice has its own generator ``numpy.random.default_rng([seed, index, attempt, stream])``
(streams below), so a sample never depends on which worker made it, in which order, or on any
other sample; ``attempt`` counts the redraws of a sample whose draw failed (0 first). Adding a
stream never shifts another.

:func:`draw_sample` gives the scene spec (preset layout, pose, subject, clothing, lights,
blanket, robot arm, sensors); the parts that need the posed body are drawn afterwards from their
own streams: the side table (:func:`place_table`) and the camera views (:func:`draw_view`).
"""
from __future__ import annotations

import dataclasses
import functools
import math

import numpy as np

from pipeline.body import skeleton
from pipeline.scene.placement import Box
from pipeline.scene.resolve import SUPPORT_GROUP
from pipeline.scene.spec import (
    AppearanceSpec, AssistSpec, BlanketSpec, CameraSpec, LightSpec, RobotSpec, SceneSpec, ViewSpec, load_scene,
)
from studio.generate.config import GenerateConfig

# seed streams of one sample (with [seed, index, attempt] in front)
STREAM_PRESET, STREAM_POSE, STREAM_PHENOTYPE, STREAM_CLOTHING, STREAM_LIGHTS = 1, 2, 3, 4, 5
STREAM_BLANKET, STREAM_ARM, STREAM_TABLE, STREAM_VIEW, STREAM_LIDAR, STREAM_TOUCH, STREAM_SCENE = 6, 7, 8, 9, 10, 11, 12

PHENOTYPE_BATCH = 16  # candidates per rejection round of sample_phenotype (part of the sample's definition)
HSR_BASE_RADIUS_M = 0.225

# linear-RGB albedo palettes for "clothing: random"
SKIN = ((0.80, 0.58, 0.46), (0.68, 0.47, 0.36), (0.52, 0.34, 0.24), (0.36, 0.22, 0.15), (0.22, 0.13, 0.09),
        (0.87, 0.67, 0.56))
TOPS = ((0.12, 0.30, 0.62), (0.62, 0.10, 0.10), (0.10, 0.45, 0.20), (0.80, 0.80, 0.78), (0.08, 0.08, 0.09),
        (0.75, 0.55, 0.10), (0.45, 0.20, 0.50), (0.35, 0.55, 0.75), (0.90, 0.45, 0.55))
BOTTOMS = ((0.16, 0.16, 0.20), (0.10, 0.15, 0.35), (0.30, 0.25, 0.18), (0.05, 0.05, 0.06), (0.55, 0.50, 0.42),
           (0.25, 0.30, 0.25))
HAIR = ((0.06, 0.04, 0.03), (0.25, 0.15, 0.07), (0.55, 0.40, 0.20), (0.30, 0.30, 0.30), (0.02, 0.02, 0.02))


def sample_rng(seed: int, index: int, attempt: int, stream: int) -> np.random.Generator:
    """The generator of one random choice of sample ``index`` (attempt ``attempt``)."""
    return np.random.default_rng([int(seed), int(index), int(attempt), int(stream)])


def _uniform(rng: np.random.Generator, lo_hi) -> float:
    lo, hi = lo_hi
    return float(lo + (hi - lo) * rng.random())


@dataclasses.dataclass(frozen=True)
class SampleDraw:
    """The choices of one sample attempt that do not need the posed body.

    spec:       the scene spec to resolve (explicit pose in degrees, explicit phenotype; its one
                view is a placeholder until :func:`draw_view`); ``spec.seed`` seeds the renderer
                and the blanket's wrinkles
    preset:     scene preset name; pose_base: the library pose the pose was drawn from
    table:      whether a side table is placed (:func:`place_table`); arm_raised: the robot's arm
                is raised in front of its camera (``spec.robot.arm``)
    """

    seed: int
    index: int
    attempt: int
    preset: str
    pose_base: str
    spec: SceneSpec
    table: bool
    arm_raised: bool

    def rng(self, stream: int) -> np.random.Generator:
        return sample_rng(self.seed, self.index, self.attempt, stream)


@functools.lru_cache(maxsize=None)
def _pose_library():
    from pipeline.body.pose_library import load_pose_library

    return load_pose_library()


@functools.lru_cache(maxsize=None)
def _preset(name: str) -> SceneSpec:
    return load_scene(name)


@functools.lru_cache(maxsize=None)
def _split_library(split: str) -> dict:
    """The library poses of ``split`` ("all", "training" or "test": ``PosesConfig.split``)."""
    from pipeline.body.pose_library import held_out_poses

    lib = _pose_library()
    if split == "all":
        return lib
    held = set(held_out_poses())
    return {k: e for k, e in lib.items() if (k in held) == (split == "test")}


def _pose(cfg: GenerateConfig, group: str, rng: np.random.Generator) -> tuple[dict, str]:
    """A pose of ``group`` as the scene file's mapping joint -> [x, y, z] degrees, and its base pose."""
    import torch

    from pipeline.body import samplers

    lib = _split_library(cfg.poses.split)
    if cfg.poses.source == "library":
        keys = [k for k, e in lib.items() if e.group == group]
        key = keys[int(rng.integers(len(keys)))]
        angles = lib[key].angles.double()
    else:
        frac = {k: v * cfg.poses.noise_scale for k, v in samplers.DEFAULT_NOISE_FRAC.items()}
        poses, bases = samplers.sample_pose(rng, group, 1, noise_frac=frac, library=lib, return_base=True)
        angles, key = poses[0].double(), bases[0]
    deg = torch.rad2deg(angles).numpy()
    return {n: [float(a) for a in deg[i]] for i, n in enumerate(skeleton.POSE_JOINT_NAMES)}, key


def _phenotype(cfg: GenerateConfig, rng: np.random.Generator):
    from pipeline.body import samplers
    from pipeline.body.model import PHENOTYPE_NAMES

    s = cfg.subjects
    if s.phenotype == "neutral":
        return "neutral"
    ph = samplers.sample_phenotype(rng, 1, tuple(s.height_range_m), tuple(s.mass_range_kg),
                                   age_range_years=tuple(s.age_range_years), batch_size=PHENOTYPE_BATCH)
    return {n: float(ph[0, i]) for i, n in enumerate(PHENOTYPE_NAMES)}


def _pick(rng: np.random.Generator, items):
    return items[int(rng.integers(len(items)))]


def draw_sample(cfg: GenerateConfig, seed: int, index: int, attempt: int = 0) -> SampleDraw:
    """The spec-level choices of sample ``index`` of the dataset ``(cfg, seed)``."""
    def rng(stream: int) -> np.random.Generator:
        return sample_rng(seed, index, attempt, stream)

    names = sorted(cfg.scenes)
    w = np.array([cfg.scenes[n] for n in names], dtype=np.float64)
    preset = names[int(rng(STREAM_PRESET).choice(len(names), p=w / w.sum()))]
    base = _preset(preset)
    group = SUPPORT_GROUP[base.human.support]
    pose, pose_base = _pose(cfg, group, rng(STREAM_POSE))

    appearance = base.human.appearance
    if cfg.subjects.clothing == "random":
        r = rng(STREAM_CLOTHING)
        appearance = AppearanceSpec(skin=_pick(r, SKIN), top=_pick(r, TOPS), bottom=_pick(r, BOTTOMS),
                                    shoes=appearance.shoes, hair=_pick(r, HAIR))
    human = dataclasses.replace(base.human, pose=pose, phenotype=_phenotype(cfg, rng(STREAM_PHENOTYPE)),
                                appearance=appearance)

    r = rng(STREAM_LIGHTS)
    L = cfg.lighting
    lights = LightSpec(sun_strength=_uniform(r, L.sun_strength), sun_elevation_deg=_uniform(r, L.sun_elevation_deg),
                       sun_azimuth_deg=_uniform(r, L.sun_azimuth_deg), ceiling_power=_uniform(r, L.ceiling_power),
                       world_strength=_uniform(r, L.world_strength))

    b = cfg.occluders.blanket
    r = rng(STREAM_BLANKET)
    draw_blanket = base.human.support in b.supports and r.random() < b.probability
    cover = _pick(r, b.cover)
    if base.blanket.enabled:  # the preset's own blanket (its size and cover), at the config's cost settings
        blanket = dataclasses.replace(base.blanket, resolution=b.resolution, frames=b.frames, quality=b.quality)
    elif draw_blanket:
        blanket = BlanketSpec(enabled=True, cover=cover, resolution=b.resolution, frames=b.frames, quality=b.quality)
    else:
        blanket = BlanketSpec(enabled=False)

    a = cfg.occluders.arm
    r = rng(STREAM_ARM)
    arm_raised = bool(r.random() < a.probability)
    flex, wrist = _uniform(r, a.arm_flex_rad), _uniform(r, a.wrist_flex_rad)
    arm = {"arm_flex_joint": flex, "arm_roll_joint": 1.57, "wrist_flex_joint": wrist, "wrist_roll_joint": 0.0} \
        if arm_raised else "stow"
    table = bool(rng(STREAM_TABLE).random() < cfg.occluders.furniture.probability)

    scene_seed = int(rng(STREAM_SCENE).integers(0, 2**31 - 1))
    s = cfg.sensors
    spec = dataclasses.replace(
        base, name=f"{cfg.name}/{index:08d}", seed=scene_seed, human=human, lights=lights,
        camera=CameraSpec(image_size=tuple(cfg.camera.image_size), hfov_rad=cfg.camera.hfov_rad),
        views=(ViewSpec(name="view"),), render=s.render, lidar=s.lidar, touch=s.touch, blanket=blanket,
        assist=AssistSpec(enabled=False),
        robot=RobotSpec(enabled=True, description=base.robot.description, arm=arm,
                        color=base.robot.color, accent_color=base.robot.accent_color),
    )
    return SampleDraw(int(seed), int(index), int(attempt), preset, pose_base, spec, table, arm_raised)


# ------------------------------------------------------------------------------------- body-dependent


def _direction(yaw_rad: float, azimuth_deg: float) -> np.ndarray:
    """The horizontal unit vector of a view azimuth (0 = the person's front), as ``view_eye_target``."""
    az = yaw_rad + math.radians(azimuth_deg)
    return np.array([math.sin(az), -math.cos(az), 0.0])


@dataclasses.dataclass(frozen=True)
class TablePlacement:
    """The side table: its box, the azimuth [deg] of its direction from the body root (view
    azimuth convention) and the horizontal distance [m] of its far edge from the body root."""

    box: Box
    azimuth_deg: float
    far_m: float


def place_table(draw: SampleDraw, cfg: GenerateConfig, body_vertices: np.ndarray, root: np.ndarray,
                furniture: list[Box]) -> TablePlacement | None:
    """The side table of ``draw`` (None if it has none, or no clear position within 2.5 m).

    The table (size, height, direction drawn from ``STREAM_TABLE``) is moved out from the body
    root along its direction in 2 cm steps to the first position clear of the body (vertices (N,
    3) [m] below its top + 5 cm) and of the ``furniture`` boxes, then ``gap_m`` further."""
    if not draw.table:
        return None
    f = cfg.occluders.furniture
    r = draw.rng(STREAM_TABLE)
    r.random()  # the presence draw
    sx, sy, h = _uniform(r, f.size_m), _uniform(r, f.size_m), _uniform(r, f.height_m)
    az = _uniform(r, (-180.0, 180.0))
    gap = _uniform(r, f.gap_m)
    yaw = math.radians(draw.spec.human.yaw_deg)
    u = _direction(yaw, az)
    table_yaw = yaw + math.radians(az)
    low = body_vertices[body_vertices[:, 2] < h + 0.05]
    gx, gy, gz = np.meshgrid(np.linspace(-0.5, 0.5, 6), np.linspace(-0.5, 0.5, 6), np.linspace(0.05, 0.95, 3))
    probe = np.stack([gx.ravel() * sx, gy.ravel() * sy, gz.ravel() * h], 1)
    margin = 0.02
    for t in np.arange(0.0, 2.5, 0.02):
        c = np.array([root[0], root[1], 0.0]) + t * u
        box = Box("side_table", (float(c[0]), float(c[1]), h / 2), (sx, sy, h), table_yaw)
        grown = Box("probe", box.center, (sx + 2 * margin, sy + 2 * margin, h + 2 * margin), table_yaw)
        if len(low) and np.any(grown.inside_depth(low) > 0):
            continue
        pts = probe @ box.world_from_box()[:3, :3].T + np.array([c[0], c[1], 0.0])
        corners = [b.triangles()[0] for b in furniture]
        if any(np.any(b.inside_depth(pts) > -margin) for b in furniture) or any(
                np.any(grown.inside_depth(v) > 0) for v in corners):
            continue
        c = c + gap * u
        box = Box("side_table", (float(c[0]), float(c[1]), h / 2), (sx, sy, h), table_yaw)
        return TablePlacement(box, az, float(t + gap + math.hypot(sx, sy) / 2))
    return None


def draw_view(cfg: GenerateConfig, spec: SceneSpec, rng: np.random.Generator, joints: dict[str, np.ndarray],
              table: TablePlacement | None) -> tuple[ViewSpec, str]:
    """The next view draw of a sample (``rng``: its ``STREAM_VIEW`` generator, drawn in order) and
    the joint it looks at.

    Azimuth, distance and height uniform in the config's ranges (with a table: azimuth within
    ``view_spread_deg`` of the table's, distance beyond its far edge plus the robot's base), the
    target a listed joint plus a uniform jitter; the target is given as world xyz [m]."""
    c = cfg.camera
    if table is not None:
        spread = cfg.occluders.furniture.view_spread_deg
        az = table.azimuth_deg + _uniform(rng, (-spread, spread))
        lo = min(max(c.distance_m[0], table.far_m + HSR_BASE_RADIUS_M), c.distance_m[1])
        dist = _uniform(rng, (lo, c.distance_m[1]))
    else:
        az = _uniform(rng, c.azimuth_deg)
        dist = _uniform(rng, c.distance_m)
    height = _uniform(rng, c.height_m)
    joint = _pick(rng, c.look_at)
    jitter = (rng.random(3) * 2.0 - 1.0) * c.look_at_jitter_m
    target = np.asarray(joints[joint], dtype=np.float64) + jitter
    az = (az + 180.0) % 360.0 - 180.0
    view = ViewSpec(name="view", azimuth_deg=az, height_m=height, distance_m=dist, look_at=tuple(float(x) for x in target))
    return view, joint
