"""One episode set-up for every caller (``hmr-studio demo``, the evaluation suites, a user's
script): the robot's start view, the loop's settings, the support hint, and the detector and
estimator chosen by name (:mod:`pipeline.loop.registry`).

An episode's scene has the robot's start view as ``spec.views[0]`` (:func:`episode_spec` puts it
there; the suites' cases are made that way), so the start state is the camera IK solution the scene
resolution already checked: a start the robot cannot take is a one-line ``SpecError`` naming it.
"""
from __future__ import annotations

import dataclasses

from pipeline.loop.closed_loop import ClosedLoop, Episode, LoopConfig
from pipeline.loop.registry import DEFAULT_ESTIMATOR, DETECTORS, ESTIMATORS
from pipeline.scene.spec import SceneSpec, SpecError, ViewSpec

NUM_START_POSITIONS = 8          # the paper's start positions, 45° apart around the person
START_HEIGHT_M = 1.0             # camera height of the start view [m]
START_DISTANCE_M = 0.7           # horizontal distance of the start view [m]


def start_view(start: int, height_m: float = START_HEIGHT_M, distance_m: float = START_DISTANCE_M) -> ViewSpec:
    """The robot's start position ``start`` (0..7): azimuth 45° × start around the person."""
    if not 0 <= start < NUM_START_POSITIONS:
        raise SpecError(f"start: must be 0..{NUM_START_POSITIONS - 1} (one of the {NUM_START_POSITIONS} positions "
                        f"at {360 // NUM_START_POSITIONS} deg) (got {start})")
    return ViewSpec(name=f"start{start}", azimuth_deg=45.0 * start, height_m=height_m, distance_m=distance_m,
                    look_at="Spine")


def episode_spec(spec: SceneSpec, start: int, height_m: float = START_HEIGHT_M,
                 distance_m: float = START_DISTANCE_M) -> SceneSpec:
    """``spec`` with the robot enabled and the start view first (its own views follow)."""
    view = start_view(start, height_m, distance_m)
    if any(v.name == view.name for v in spec.views):
        raise SpecError(f"views: the name {view.name!r} is the episode's start view; rename the scene's view "
                        f"(got {view.name!r})")
    robot = spec.robot if spec.robot.enabled else dataclasses.replace(spec.robot, enabled=True)
    return dataclasses.replace(spec, robot=robot, views=(view,) + tuple(spec.views))


SUPPORT_MODES = ("map", "floor")


def support_hint(spec: SceneSpec, furniture=None, mode: str = "map"):
    """What the robot's map tells the estimator about the person's support.

    "floor" when the person stands on the floor; with ``mode="map"`` and the map's ``furniture``
    (the placement's boxes), a sitting person gets ``Support("chair", top of the seat)`` and a lying
    one ``Support("bed", top of the mattress)``: the heights only, not where the furniture stands.
    ``mode="floor"`` (or no furniture) is the rule of the runs before session 8: nothing but the
    floor."""
    from pipeline.sensing.detections import Support

    if mode not in SUPPORT_MODES:
        raise ValueError(f"support mode must be one of {SUPPORT_MODES}, got {mode!r}")
    kind = spec.human.support
    if kind == "floor":
        return "floor"
    if mode == "floor" or furniture is None:
        return None
    box = {"chair": "chair_seat", "bed": "bed_mattress"}.get(kind)
    tops = [float(b.center[2] + 0.5 * b.size[2]) for b in furniture if b.name == box]
    if not tops:
        raise SpecError(f"human.support: {kind!r}, but the map has no {box!r}")
    return Support(kind, max(tops))


@dataclasses.dataclass(frozen=True)
class EpisodeOptions:
    """What a caller chooses for an episode (the rest follows from the scene).

    detector, estimator: registry names (``pipeline.loop.registry``)
    num_samples:         pose samples S; touches: touches per episode
    touch_base:          "free" (the base may drive for a touch once the images are taken) or "fixed"
    lidar_only_stage:    also fuse the LiDAR's points alone (the robot tables' "+ LiDAR" row)
    support:             "map" (the seat's or mattress's height from the map, :func:`support_hint`)
                         or "floor" (only a standing person's floor: the runs before session 8)
    am_rule:             the active-measurement rule, one of ``pipeline.loop.am_rules.AM_RULES``
                         (docs/active_measurement.md)
    torch_device:        where the estimator and fusion compute: "cpu", "cuda[:N]" or "auto"
                         (``pipeline.body.device.torch_device``); the rest of the loop stays on the CPU
    """

    detector: str = "simulated"
    estimator: str = DEFAULT_ESTIMATOR
    num_samples: int = 64
    touches: int = 3
    touch_base: str = "free"
    lidar_only_stage: bool = False
    am_rule: str = "information"
    support: str = "map"
    torch_device: str = "cpu"

    def __post_init__(self):
        from pipeline.body.device import DeviceError, torch_device
        from pipeline.loop.am_rules import AM_RULES

        try:
            torch_device(self.torch_device)
        except DeviceError as e:
            raise SpecError(f"torch_device: {e}") from None

        if self.support not in SUPPORT_MODES:
            raise SpecError(f"support: must be one of {', '.join(SUPPORT_MODES)} (got {self.support!r})")
        if self.am_rule not in AM_RULES:
            raise SpecError(f"am_rule: must be one of {', '.join(AM_RULES)} (got {self.am_rule!r})")
        if self.num_samples < 2:
            raise SpecError(f"num_samples: must be >= 2 (got {self.num_samples})")
        if self.touches < 0:
            raise SpecError(f"touches: must be >= 0 (got {self.touches})")
        if self.touch_base not in ("free", "fixed"):
            raise SpecError(f"touch_base: must be 'free' or 'fixed' (got {self.touch_base!r})")


def make_detector(name: str, seed: int, cache: dict | None = None):
    """The detector ``name`` for a scene of seed ``seed``; a shared one is taken from ``cache``."""
    entry = DETECTORS.entry(name)
    if entry.shared and cache is not None:
        key = ("detector", name)
        if key not in cache:
            cache[key] = entry.factory(seed=seed)
        return cache[key]
    return entry.factory(seed=seed)


def make_estimator(name: str, model, support: str, cache: dict | None = None):
    """The estimator ``name`` for a person on ``support``; a shared one is taken from ``cache``."""
    entry = ESTIMATORS.entry(name)
    if entry.shared and cache is not None:
        key = ("estimator", name, support, str(getattr(model, "device", "cpu")))
        if key not in cache:
            cache[key] = entry.factory(model=model, support=support)
        return cache[key]
    return entry.factory(model=model, support=support)


@dataclasses.dataclass
class EpisodeSetup:
    """Everything one episode needs besides the world: ``run(world)``."""

    loop: ClosedLoop
    detector: object
    start_state: object
    touch_path: tuple | None = None

    def run(self, world) -> Episode:
        return self.loop.run(world, self.detector, self.start_state, touch_path=self.touch_path)


def set_up_episode(resolved, model, options: EpisodeOptions = EpisodeOptions(), cache: dict | None = None,
                   progress=None) -> EpisodeSetup:
    """The episode of ``resolved`` (a ``ResolvedScene`` whose ``spec.views[0]`` is the start view):
    the loop with its config, the detector and estimator by name, the start state, and (standing
    aid) the task trajectory the touches follow."""
    from pipeline.scene.robot_views import assist_trajectory

    spec = resolved.spec
    if resolved.robot is None:
        raise SpecError("robot.enabled: an episode needs the robot (got false)")
    cfg = LoopConfig(num_samples=options.num_samples, num_touches=options.touches, touch_base=options.touch_base,
                     support_hint=support_hint(spec, resolved.placement.furniture, options.support), seed=spec.seed, lidar_only_stage=options.lidar_only_stage,
                     am_rule=options.am_rule)
    from pipeline.body.device import torch_device

    detector = make_detector(options.detector, spec.seed, cache)
    compute = model.on(torch_device(options.torch_device))  # the estimator's and fusion's device
    estimator = make_estimator(options.estimator, compute, spec.human.support, cache)
    path = assist_trajectory(resolved) if spec.assist.enabled else None
    return EpisodeSetup(ClosedLoop(model, estimator, cfg, progress=progress, fusion_model=compute), detector,
                        resolved.robot_states[spec.views[0].name], path)
