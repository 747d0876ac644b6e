"""The closed loop of the seed paper, run against a :class:`pipeline.sensing.World`.

One episode (the paper's order, one placement at a time):

1. **initial**: the robot looks from its start pose; the detector and the camera estimator give
   p(θ, β | I) as S samples; σ_mesh (eq. 4–5) on the samples. The LiDAR's legs or the mapped
   seat localise the person first (``pipeline.loop.localise``): nobody found, the estimator starts
   there; a detection whose fit lands farther than ``detection_gate_m`` (a seat: ``seat_gate_m``)
   from that place is refitted from it and, still off, dropped (a confident wrong detection; the
   chosen view's likewise). With ``place_sigma_m`` set, that place also enters every fit of the
   episode as a soft prior on the root's horizontal position (``Support.place_xy``; off by default).
2. **camera**: score the candidate viewpoints (8 directions × 3 heights at 0.7 m around the
   estimated person, each reachable by the camera IK) by Σ σ_i f_visible_i on the ML mesh (eq. 6),
   take the best, capture it, re-estimate from both images (initialised at the previous ML; the
   paper re-ran its estimator on the new image alone, which here loses what only the first view
   saw: measured 24 -> 57 mm all-joint error on the standing demo).
3. **touch** ×k: i* = argmax σ_i Suc_i (eq. 8–9) with Suc_i from the robot's batched touch IK,
   touch it in the world, fuse all measurements so far (eq. 11–14), update σ_mesh, repeat.
4. **lidar**: the LiDAR senses its plane from where the base is (it cannot aim): scan, keep the
   leg detector's accepted points, fuse.
5. **final**: the ML pose after all fusions.

Baselines (``method``): AM (active measurement, above) or RM (random reachable vertices for the
touches); SF (sensor fusion) or CS (choose the sample closest to the measurements).

Nothing here imports Blender: the world executes; the pipeline decides. Ground truth is only used
by the caller for scoring (``gt_joints``).
"""
from __future__ import annotations

import dataclasses
import math
import time
from typing import Callable

import numpy as np
import torch

from pipeline.body import skeleton
from pipeline.body.device import to_cpu
from pipeline.body.model import BodyModel, BodyParams
from pipeline.body.surface import vertex_normals
from pipeline.estimation import fusion
from pipeline.estimation.distribution import PoseDistribution
from pipeline.estimation.uncertainty import forward_samples, positional_variance
from pipeline.loop import active_measurement as am
from pipeline.loop import am_rules
from pipeline.loop import information as info
from pipeline.robot import BASE_DOFS
from pipeline.robot.collision import Obstacles
from pipeline.robot.ik import touch_reachability
from pipeline.loop.localise import ROOT_HEIGHT_M, localise_person, placed_body, static_map
from pipeline.sensing.detections import Detection2D, Evidence, as_support
from pipeline.sensing.leg_detector import detect_legs, map_ranges
from pipeline.sensing.measurements import FreeSpaceCapsule, SurfacePoints
from pipeline.sensing.simulated_detector import observation_evidence
from pipeline.sensing.world import World
from pipeline.visibility.ground_truth import JOINT_OCCLUSION_MARGIN_M, nearest_vertex_distance
from pipeline.visibility.zbuffer import point_visibility_from_raster, rasterize, vertex_visibility_from_raster


# touch candidates must lie this far from the robot's map (floor, furniture) [m]
MAP_CLEARANCE_M = 0.04
# a contact this close to the map felt the floor or furniture, not the person: it is not fused [m]
MAP_CONTACT_M = 0.03
# the information rule's view observation: visible vertices one per this voxel of the ML mesh [m],
# each seen at its image position with this noise [px]
VIEW_SPACING_M = 0.05
VIEW_PIXEL_NOISE = 10.0
VIEW_MAP_OCCLUSION = ("never", "unseen", "always")
VIEW_POINTS = ("vertices", "keypoints")
STEP_BACK = ("unseen", "always")
KEYPOINT_PIXEL_NOISE = 10.0  # [px] a keypoint's image position in the information rule's view score
# the localisations that place the pelvis within ~0.2 m, against which a detection is checked (a
# mattress is 2 m long: a lying person's pelvis may lie anywhere along it)
GATED_SOURCES = ("legs", "seat")
TOUCH_NOISE_M = 0.02


@dataclasses.dataclass(frozen=True)
class LoopConfig:
    """Settings of one episode (defaults: the paper's)."""

    num_samples: int = 64
    view_heights: tuple[float, ...] = (1.0, 1.15, 1.3)
    view_directions: int = 8
    view_distance_m: float = 0.7
    # nobody found in the start view: the candidate views also stand on these circles [m] about the
    # localised person (stepping back, where the robot can reach it), so that a detector which finds no
    # one at 0.7 m can see the whole person (BlazePose found 0 of 9 views with the keypoints nearer
    # than 0.8 m, 21 of 30 at 1.0-1.3 m: docs/detectors.md); () off
    unseen_view_distances_m: tuple[float, ...] = (1.4, 2.0)
    # the candidate views' visible vertices (eq. 6, the information rule) also leave out those the
    # robot's map (furniture, walls, a blanket; not the floor) hides from the candidate's camera:
    # "never" (the body's own z-buffer only, the paper's), "unseen" (only where nobody was found in
    # the start view: the step back's far circles look past furniture), or "always". Session 27,
    # "unseen" on the simulated detector's 21 nobody-start episodes: no chosen view changed (the
    # chair hides little from 2 m); "always" is not measured
    view_map_occlusion: str = "never"
    # what the information rule's view score counts (a person found at the start): "vertices" (the
    # image positions of the ML mesh's visible vertices, sessions 16-27) or "keypoints" (the
    # default since session 28): the COCO keypoints visible on the ML body (the ground-truth rule
    # of ``point_flags`` on the z-buffer, and past the robot's map), which is what the detector
    # reports and the estimator fits, times the probability that the detector finds the person in
    # that view (:func:`pipeline.loop.am_rules.found_probability`); docs/robot.md "The view score
    # on the keypoints"
    view_points: str = "keypoints"
    # when the ``unseen_view_distances_m`` circles are candidates too: "unseen" (nobody found at the
    # start, and the retry of a chosen view that shows nobody; sessions 26-27) or "always" (the
    # default since session 28: the view score weighs a step back against the 0.7 m circle; a
    # farther view sees more of the body, each keypoint over fewer pixels)
    step_back: str = "always"
    # nobody found in the start view: every later fit (the chosen view's) keeps the localised place
    # (legs, seat) as the root's horizontal prior with this std [m], as the settled body's fit has
    # (``settled_place_sigma_m``); None: a fit with a detection drops it (before session 27). Session
    # 27: a view from 2 m fits the pose better but misplaces it (the simulated detector's 21 such
    # episodes: final -15.7 mm; BlazePose's 32: -1.4; docs/robot.md "Nobody seen: the place kept")
    unseen_place_sigma_m: float | None = 0.1
    # a person found at the start whom the chosen view shows nobody (the information rule chose a
    # view behind or above the person where the detector finds no one; BlazePose loses a person at
    # 0.7 m): that view adds nothing; choose again among the ``unseen_view_distances_m`` circles
    # (eq. 6 on the start's estimate, as when nobody is seen at the start) and capture that one
    # instead (session 27, docs/robot.md "A chosen view that shows nobody": 14 simulated-detector
    # episodes final -83.4 mm, 7 BlazePose ones -73.8); False: keep the empty view
    retry_unseen_view: bool = True
    # a person found at the start and placed by one of these localisation sources ("seat": the
    # mapped seat, which gives the place and the facing; "legs": the LiDAR's legs, the place only,
    # the heading a guess, facing the robot): the start view is fitted from two starts, the
    # estimator's own (the flow's mode) and the localised body (``placed_body``), and the fit with the
    # lower objective (``diagnostics["loss"]``: the same evidence, priors and support) is kept, a
    # multi-start MAP. Why: a fit to one to four keypoints of a truncated view places and poses the
    # body worse than the map does (session 24). Session 29 (docs/robot.md "Two starts for the start
    # view"), the simulated robot suite: with ("legs", "seat") start -4.8 mm, final -0.0 [-7.7, +7.5];
    # seated -5.0 [-9.9, -1.4], standing +4.9 [-11.3, +19.7] (a start facing the robot sends the view
    # choice astray where the legs leave the heading open), so the seat only. () : off
    placed_start: tuple[str, ...] = ("seat",)
    active_camera: bool = True
    num_touches: int = 3
    use_lidar: bool = True
    touch_base: str = "fixed"          # "fixed": the camera step fixed the base; "free": it may drive
    touch_candidates: int = 512        # at most this many vertices' touch IK is tried (in σ order)
    selection: str = "am"              # "am" (active) or "rm" (random reachable vertices)
    fusion: str = "sf"                 # "sf" (sensor fusion) or "cs" (closest sample)
    support_hint: object = None        # "floor" for a standing person, or a Support from the map (chair, bed)
    lidar_only_stage: bool = False     # also fuse the LiDAR points alone (the tables' "+ LiDAR" row)
    touch_path_clearance: bool = False # only targets whose palm path past them stays clear of the map
    localise: bool = True              # nobody in the start view: localise the person by LiDAR legs / the map first
    # a detection whose fit puts the pelvis farther than this [m] (horizontally) from where the LiDAR
    # legs or the mapped seat place the person is rejected (a confident wrong detection: docs/robot.md
    # "A detection the map contradicts"); None: every detection is trusted
    detection_gate_m: float | None = 0.4
    # the same on a mapped seat [m] (a seated pelvis lies 3-10 cm from the seat's centre; session 23:
    # set after seeing seated fits 0.25-0.4 m off the seat, results/README.md)
    seat_gate_m: float = 0.25
    # ... and a fit whose pelvis lies more than this [m] above the localisation's root height
    # (``localise.ROOT_HEIGHT_M``: 0.95 m over the legs, 0.55 m on a seat; a standing adult's pelvis
    # is at 0.8-1.05 m) is contradicted too: no one's pelvis floats, while a person may crouch or
    # slump, so only above (session 24: a BlazePose chosen view's 17 keypoints lifted a standing
    # fit's pelvis to 1.42 m, 0.37 m from the legs; results/README.md); None: off
    height_gate_m: float | None = 0.3
    # a number: the legs' or seat's place enters every fit as a Gaussian prior on the root's
    # horizontal position with this std [m] per axis (``Support.place_xy``; needs a ``support_hint``).
    # None (the default): off. Measured in session 24 with 0.1 m on 32 robot episodes: no gain (start
    # +4.7 mm [-7.4, +19.1], final +0.0; docs/robot.md "The place as a prior", results/README.md)
    place_sigma_m: float | None = None
    # a fit with no detection in any of its views (the priors' body settled at the localised place:
    # docs/robot.md "Nobody seen") gets the legs' or seat's place as the root's horizontal prior with
    # this std [m]: its posterior then spreads the body over the localisation's uncertainty, not
    # over the 1 m translation prior (with which one touch slid a seated body 16 cm); None: off
    settled_place_sigma_m: float | None = 0.1
    # ... and, where the map tells which way the person faces (a chair's front, away from its
    # backrest: ``Localisation.facing``), the body's heading prior with this scale [rad] (20 deg: a
    # seated person may turn on the seat; with the 180 deg orientation prior alone one touch turned a
    # settled seated body ~50 deg about its pelvis); None: off
    settled_facing_sigma_rad: float | None = 0.35
    miss_free_space: bool = True       # a touch that met nothing: its swept palm path is free space in fusion
    # fusion holds every candidate to the map's support (``support_hint``: the feet on the floor, a
    # seat under the pelvis and thighs, a mattress under the body; ``fusion.support_cost``) as the
    # fit does; False: the image density alone (before session 25), which holds a soft-min support
    # along one direction only (fusion could lift the feet off the floor to meet a point)
    fusion_support: bool = True
    palm_radius_m: float = 0.04        # half the HSR palm's width: the radius of that swept volume
    guarded_move: bool = True          # each touch's standoff and travel cover its samples' depth interval
    back_off: bool = True              # a pre-touch pose the world's IK refuses: once more from the longest standoff
    # the touch's P(contact) and guarded move read the samples' spread about the ML times this: the
    # learned estimator's Laplace is ~6x too narrow along the surface normals (training-pose views:
    # median e²/σ² 40.2, sqrt 6.3; docs/robot.md); 1: the samples as they are
    touch_spread_scale: float = 6.0
    # the guarded move's cap on the palm's travel [m] (docs/robot.md "Caps")
    touch_max_travel_m: float = am.GUARD_MAX_TRAVEL_M
    # a touch whose pre-touch pose the world's IK refuses (after the back-off) did not move: up to
    # this many next-best targets in the same slot (0: the slot is spent)
    touch_ik_retries: int = 0
    am_rule: str = "argmax"            # with selection "am": "argmax" (eq. 6, 8-9), "information", "paper-code"
    seed: int = 0

    def __post_init__(self):
        if any(isinstance(d, bool) or not isinstance(d, (int, float)) or not (math.isfinite(d) and d > 0)
               for d in self.unseen_view_distances_m):
            raise ValueError(f"LoopConfig.unseen_view_distances_m: must be positive numbers (got "
                             f"{self.unseen_view_distances_m!r})")
        for name in ("touch_spread_scale", "touch_max_travel_m"):
            v = getattr(self, name)
            if not (isinstance(v, (int, float)) and math.isfinite(v) and v > 0):
                raise ValueError(f"LoopConfig.{name}: must be a positive number (got {v!r})")
        if self.step_back not in STEP_BACK:
            raise ValueError(f"LoopConfig.step_back: must be one of {', '.join(STEP_BACK)} (got {self.step_back!r})")
        if self.view_points not in VIEW_POINTS:
            raise ValueError(f"LoopConfig.view_points: must be one of {', '.join(VIEW_POINTS)} "
                             f"(got {self.view_points!r})")
        if self.view_map_occlusion not in VIEW_MAP_OCCLUSION:
            raise ValueError(f"LoopConfig.view_map_occlusion: must be one of {', '.join(VIEW_MAP_OCCLUSION)} "
                             f"(got {self.view_map_occlusion!r})")
        for name in ("height_gate_m", "place_sigma_m", "settled_place_sigma_m", "settled_facing_sigma_rad",
                     "unseen_place_sigma_m"):
            v = getattr(self, name)
            if v is not None and (isinstance(v, bool) or not isinstance(v, (int, float)) or not (math.isfinite(v) and v > 0)):
                raise ValueError(f"LoopConfig.{name}: must be None or a positive number (got {v!r})")
        if not isinstance(self.placed_start, tuple) or any(v not in GATED_SOURCES for v in self.placed_start):
            raise ValueError(f"LoopConfig.placed_start: must be a tuple of {', '.join(GATED_SOURCES)} (got "
                             f"{self.placed_start!r})")
        r = self.touch_ik_retries
        if not (isinstance(r, int) and not isinstance(r, bool) and r >= 0):
            raise ValueError(f"LoopConfig.touch_ik_retries: must be an integer >= 0 (got {r!r})")

    def to_record(self) -> dict:
        """Every field as plain JSON values (tuples as lists, a ``Support`` hint as its fields): what an
        episode record stores as ``loop.config``, so a record says which settings made it."""
        def plain(v):
            if dataclasses.is_dataclass(v) and not isinstance(v, type):
                return {f.name: plain(getattr(v, f.name)) for f in dataclasses.fields(v)}
            if isinstance(v, (tuple, list)):
                return [plain(x) for x in v]
            if isinstance(v, np.generic):
                return v.item()
            return v

        return {f.name: plain(getattr(self, f.name)) for f in dataclasses.fields(self)}


@dataclasses.dataclass
class Stage:
    """The estimate after one step of the loop.

    ml:       BodyParams (batch 1), the maximum-likelihood pose
    joints:   (17, 3) evaluation joints of ``ml`` [m], world
    vertices: (V, 3) ML mesh; sigma: (V,) σ_mesh [m²] of the current samples
    info:     what the step did (chosen view, scores, contacts, scan, timings)
    sample_joints (S, 17, 3), sample_vertices (S, V, 3) float32 [m]: the current samples' bodies
              (the forward σ_mesh is computed from; the evaluation's calibration reads them)"""

    name: str
    ml: BodyParams
    joints: np.ndarray
    vertices: np.ndarray
    sigma: np.ndarray
    info: dict = dataclasses.field(default_factory=dict)
    seconds: float = 0.0
    sample_joints: np.ndarray | None = None
    sample_vertices: np.ndarray | None = None


@dataclasses.dataclass
class Episode:
    stages: list[Stage]
    observations: dict            # name -> Observation ("initial", "camera")
    detections: dict              # name -> Detection2D
    measurements: SurfacePoints
    contacts: list
    scan: object | None = None
    legs: object | None = None
    view_candidates: list = dataclasses.field(default_factory=list)
    view_scores: np.ndarray | None = None
    view_reachable: np.ndarray | None = None
    view_chosen: int | None = None
    timings: dict = dataclasses.field(default_factory=dict)
    free_space: list = dataclasses.field(default_factory=list)  # FreeSpaceCapsules of the touches that missed
    view_keypoints: dict | None = None  # view_points "keypoints": per candidate, keypoints seen and P(found)

    def stage(self, name: str) -> Stage:
        return stage_by(self.stages, name)


def _forward(model: BodyModel, params: BodyParams):
    with torch.no_grad():
        return model(params.to(model.dtype) if hasattr(params, "to") else params)


_FORWARDS: list = []  # (model, dist, ml output, samples output) of the last two distributions run


def _sample_forward(model, dist):
    """(ML BodyOutput, samples BodyOutput) of ``dist``: one forward per distribution, shared by a
    stage's σ_mesh and the rules' ``SampleMeshes`` (the same calls as ``SampleMeshes.from_distribution``)."""
    for m, d, out, samples in _FORWARDS:
        if m is model and d is dist:
            return out, samples
    out, samples = _forward(model, dist.ml), forward_samples(model, dist.samples)
    _FORWARDS.append((model, dist, out, samples))
    del _FORWARDS[:-2]
    return out, samples


def _stage(name, model, dist, info, t0) -> Stage:
    out, samples = _sample_forward(model, dist)  # one forward: σ_mesh and the samples' bodies
    return Stage(
        name=name, ml=dist.ml,
        joints=out.joints[0].double().numpy(), vertices=out.vertices[0].double().numpy(),
        sigma=np.asarray(positional_variance(samples.vertices), dtype=np.float64), info=info,
        seconds=time.perf_counter() - t0,
        sample_joints=samples.joints.float().numpy(), sample_vertices=samples.vertices.float().numpy(),
    )


def _moved_to(ml: BodyParams, joints: np.ndarray, xy: np.ndarray) -> BodyParams:
    """``ml`` (batch 1) translated horizontally so that its pelvis (of ``joints``, (J, 3)) is over ``xy`` (2,)."""
    shift = np.asarray(xy, dtype=np.float64) - joints[skeleton.EVAL_JOINT_NAMES.index("Pelvis")][:2]
    transl = ml.transl.clone()
    transl[:, :2] += torch.as_tensor(shift, dtype=transl.dtype)
    return dataclasses.replace(ml, transl=transl)


def _with_place(hint, loc, sigma_m):
    """The support hint ``hint`` with the localisation ``loc``'s place as ``Support.place_xy`` of std
    ``sigma_m``; ``hint`` itself (the same object) where ``sigma_m`` is None, no support is given, or
    neither the legs nor a seat placed the person (``GATED_SOURCES``)."""
    sup = as_support(hint)
    if sigma_m is None or sup is None or loc is None or loc.source not in GATED_SOURCES:
        return hint
    return dataclasses.replace(sup, place_xy=(float(loc.xy[0]), float(loc.xy[1])), place_sigma_m=sigma_m)


def _heading(ml_joints: np.ndarray) -> float:
    """The estimated person's yaw (0 = facing world −Y), from the hip line (left − right)."""
    names = skeleton.EVAL_JOINT_NAMES
    lr = ml_joints[names.index("L Hip")] - ml_joints[names.index("R Hip")]
    return math.atan2(lr[1], lr[0])  # the left hip is at +X for a person facing −Y


def _ray_hits(vertices: np.ndarray, origin: np.ndarray, direction: np.ndarray, max_travel: float,
              radius_m: float = 0.03) -> int:
    """The first vertex (index) of ``vertices`` within ``radius_m`` of the ray origin + t·direction,
    0 <= t <= max_travel, or -1."""
    d = vertices - origin
    t = d @ direction
    perp = np.linalg.norm(d - t[:, None] * direction, axis=1)
    ok = (t >= 0) & (t <= max_travel) & (perp < radius_m)
    if not ok.any():
        return -1
    idx = np.flatnonzero(ok)
    return int(idx[np.argmin(t[idx])])


@dataclasses.dataclass
class _EpisodeState:
    """What one episode has so far (the stages read and extend it in order)."""

    world: World
    detector: object
    touch_path: tuple | None
    rng: np.random.Generator
    camera_state: object = None
    dist: PoseDistribution | None = None         # the current posterior
    image_dist: PoseDistribution | None = None   # the images' posterior (what every fusion starts from)
    evidence: list = dataclasses.field(default_factory=list)
    stages: list = dataclasses.field(default_factory=list)
    observations: dict = dataclasses.field(default_factory=dict)
    detections: dict = dataclasses.field(default_factory=dict)
    measurements: SurfacePoints = dataclasses.field(default_factory=lambda: SurfacePoints(
        np.zeros((0, 3)), np.zeros(0, dtype="<U5"), np.zeros(0)))
    contacts: list = dataclasses.field(default_factory=list)
    tried: np.ndarray = dataclasses.field(default_factory=lambda: np.zeros((0, 3)))  # touched or tried targets
    free_space: list = dataclasses.field(default_factory=list)  # FreeSpaceCapsules of the touches that missed
    scan: object = None
    legs: object = None
    view_candidates: list = dataclasses.field(default_factory=list)
    view_scores: np.ndarray | None = None
    view_reachable: np.ndarray | None = None
    view_chosen: int | None = None
    view_keypoints: dict | None = None
    localisation: object = None                  # localise_person's answer at the start (None: none)
    support: object = None                       # the support hint the fits get (with the place prior)
    timings: dict = dataclasses.field(default_factory=lambda: {
        "active_camera_ms": [], "active_touch_ms": [], "fusion_ms": [], "fit_s": []})



class ClosedLoop:
    """Runs episodes against a world: ``run(world, detector, start_state)``."""

    def __init__(self, model: BodyModel, estimator, config: LoopConfig = LoopConfig(),
                 progress: Callable[[str], None] | None = None, fusion_model: BodyModel | None = None):
        self.model = model
        # fusion computes on this model's device (``model`` itself by default; pipeline/body/device.py)
        self.fusion_model = model if fusion_model is None else fusion_model
        self.estimator = estimator
        self.config = config
        self.progress = progress or (lambda msg: None)
        self.faces = np.asarray(model.faces)

    def _fit(self, evidence, init=None, seed_offset=0, support=None):
        cfg = self.config
        # CPU data back whatever the estimator computed on (a plug-in's too; the same object where it is)
        return to_cpu(self.estimator.fit(evidence, init=init, support_hint=cfg.support_hint if support is None else support,
                                         num_samples=cfg.num_samples, seed=cfg.seed * 1000 + seed_offset))

    def _timed_fit(self, ep: _EpisodeState, evidence, init=None, seed_offset=0) -> PoseDistribution:
        tf = time.perf_counter()
        dist = self._fit(evidence, init=init, seed_offset=seed_offset, support=self._fit_support(ep, evidence))
        ep.timings["fit_s"].append(time.perf_counter() - tf)
        return dist

    # -- the episode -------------------------------------------------------------------------
    def run(self, world: World, detector, start_state, touch_path=None) -> Episode:
        """One episode from ``start_state``. ``touch_path``: None (touch anywhere reachable), or
        (waypoints (N, 3), approach (3,)) of a task trajectory (standing aid): each touch then
        starts the palm at a waypoint and moves it along ``approach``; the loop only chooses which
        waypoint (argmax σ of the estimated body point the palm would meet), the base may drive."""
        ep = _EpisodeState(world, detector, touch_path, np.random.default_rng([self.config.seed, 21]))
        self._initial(ep, start_state)
        self._active_camera(ep)
        self._touches(ep)
        self._lidar(ep)
        self._final(ep)
        return Episode(ep.stages, ep.observations, ep.detections, ep.measurements, ep.contacts, ep.scan, ep.legs,
                       ep.view_candidates, ep.view_scores, ep.view_reachable, ep.view_chosen, ep.timings,
                       ep.free_space, ep.view_keypoints)

    def _initial(self, ep: _EpisodeState, start_state) -> None:
        """1. The start view: capture, detect, fit."""
        t0 = time.perf_counter()
        self.progress("initial view: rendering")
        obs = ep.world.capture(start_state)
        ep.observations["initial"] = obs
        ev = observation_evidence(obs, ep.detector)
        det = ev.detection
        ep.evidence.append(ev)
        ep.detections["initial"] = det
        self.progress(f"initial view: {det.detector} found {int((det.confidence > 0).sum())} keypoints"
                      + ("" if det.person_found else f" ({det.message})") + "; fitting")
        init, info = None, {"person_found": det.person_found, "message": det.message}
        cfg = self.config
        robot_xy = obs.camera.world_from_camera[:2, 3]  # where the localised body is turned to (no facing known)
        loc = None
        if cfg.localise and (not det.person_found or cfg.detection_gate_m is not None or cfg.place_sigma_m is not None):
            loc = localise_person(ep.world, start_state, np.random.default_rng([cfg.seed, 23]),
                                  support=cfg.support_hint)
        ep.localisation = loc
        ep.support = self._support_with_place(loc)
        if loc is not None:
            info["localised"] = {"source": loc.source, "xy": loc.xy.round(3).tolist(), **loc.detail}
            if loc.facing is not None:
                info["localised"]["facing"] = loc.facing.round(3).tolist()
            if ep.support is not None and getattr(ep.support, "place_xy", None) is not None:
                info["localised"]["place_sigma_m"] = ep.support.place_sigma_m
        if not det.person_found and loc is not None:
            init = placed_body(loc, robot_xy)
            self.progress(f"initial view: nobody found; the person localised by {loc.source} at "
                          f"({loc.xy[0]:.2f}, {loc.xy[1]:.2f}) m")
        ep.dist = self._timed_fit(ep, ev, init=init, seed_offset=1)
        if det.person_found and loc is not None and loc.source in cfg.placed_start:
            ep.dist = self._placed_start(ep, ev, loc, robot_xy, info)
        stage = _stage("initial", self.model, ep.dist, info, t0)
        if self._contradicted(ep, stage, info, "initial", reject=False):
            # 1. the same detection, the fit started where the person is (its pose and heading,
            # moved onto the place): a depth the keypoints left ambiguous settles near the place
            ep.dist = self._timed_fit(ep, ev, init=_moved_to(ep.dist.ml, stage.joints, loc.xy), seed_offset=1)
            stage = _stage("initial", self.model, ep.dist, info, t0)
            # 2. still elsewhere: the keypoints are not the person's there (a confident wrong
            # detection): the localised prior's body instead
            if self._contradicted(ep, stage, info, "initial", again=True):
                init = placed_body(loc, robot_xy)
                ep.dist = self._timed_fit(ep, ep.evidence[-1], init=init, seed_offset=1)
                stage = _stage("initial", self.model, ep.dist, info, t0)
        ep.stages.append(stage)
        ep.camera_state = start_state

    def _placed_start(self, ep: _EpisodeState, ev: Evidence, loc, robot_xy, info: dict) -> PoseDistribution:
        """The start view's detection fitted once more from the localised body (at ``loc``'s place,
        facing the robot or the chair's front); of the two fits (``ep.dist``, the estimator's own
        start) the one with the lower objective is returned. An estimator whose distributions carry no
        ``diagnostics["loss"]`` keeps its own fit. Recorded in ``info["placed_start"]``."""
        own = ep.dist
        alt = self._timed_fit(ep, ev, init=placed_body(loc, robot_xy), seed_offset=1)
        la, lb = _fit_loss(own), _fit_loss(alt)
        keep = la is not None and lb is not None and lb < la
        info["placed_start"] = {"loss": la, "loss_placed": lb, "kept": "placed" if keep else "estimator"}
        shown = ["n/a" if v is None else f"{v:.1f}" for v in (lb, la)]
        self.progress(f"initial view: the fit from the {loc.source}'s place: objective {shown[0]} against "
                      f"{shown[1]} ({'kept' if keep else 'not kept'})")
        return alt if keep else own

    def _fit_support(self, ep: _EpisodeState, evidence):
        """The support hint of one fit: ``ep.support``; where no view of ``evidence`` has a
        detection (the estimate is the priors' body settled at the localised place), with the place
        as the root's horizontal prior of ``settled_place_sigma_m`` (the posterior's spread in
        position is then the localisation's, not the estimator's 1 m translation prior) and, where
        the map gives the facing (a chair's backrest) and ``settled_facing_sigma_rad`` is set, that
        facing as the heading's prior."""
        cfg, loc = self.config, ep.localisation
        evs = [evidence] if isinstance(evidence, Evidence) else list(evidence)
        if any(ev.detection.person_found for ev in evs):
            start = ep.detections.get("initial")
            if cfg.unseen_place_sigma_m is not None and start is not None and not start.person_found:
                return _with_place(ep.support, loc, cfg.unseen_place_sigma_m)
            return ep.support
        out = _with_place(ep.support, loc, cfg.settled_place_sigma_m)
        if out is not ep.support and loc.facing is not None and cfg.settled_facing_sigma_rad is not None:
            out = dataclasses.replace(out, facing_xy=(float(loc.facing[0]), float(loc.facing[1])),
                                      facing_sigma_rad=cfg.settled_facing_sigma_rad)
        return out

    def _support_with_place(self, loc):
        """The support hint every fit of the episode gets: ``support_hint`` with the localisation's
        place as ``Support.place_xy`` of ``place_sigma_m`` (:func:`_with_place`)."""
        return _with_place(self.config.support_hint, loc, self.config.place_sigma_m)

    def _contradicted(self, ep: _EpisodeState, stage: Stage, info: dict, view: str, reject: bool = True,
                      again: bool = False) -> bool:
        """Whether the detection of ``view`` (the last evidence) is contradicted by the start's
        localisation: its fit (``stage``) puts the pelvis more than the gate (``detection_gate_m``;
        from a seat at most ``seat_gate_m``) from the place (horizontally; only where the legs or a
        seat placed the person, ``GATED_SOURCES``), or more than ``height_gate_m`` above the
        height a pelvis has there (``ROOT_HEIGHT_M``; below is left alone: a person may crouch).
        The distance goes into ``info["detection_check"][view]`` (``again``: as the refit's,
        "distance_refit_m"). With ``reject``, a contradicted detection is dropped: the evidence and
        ``ep.detections[view]`` become "nobody found"."""
        cfg, loc = self.config, ep.localisation
        det = ep.detections[view]
        if cfg.detection_gate_m is None or loc is None or not det.person_found or loc.source not in GATED_SOURCES:
            return False
        pelvis = stage.joints[skeleton.EVAL_JOINT_NAMES.index("Pelvis")]
        d = float(np.linalg.norm(pelvis[:2] - loc.xy))
        gate = min(cfg.detection_gate_m, cfg.seat_gate_m) if loc.source == "seat" else cfg.detection_gate_m
        dz = float(pelvis[2] - ROOT_HEIGHT_M[loc.source])
        high = cfg.height_gate_m is not None and dz > cfg.height_gate_m
        off = d > gate or high
        check = info.setdefault("detection_check", {}).setdefault(view, {})
        check.update({"distance_refit_m" if again else "distance_m": round(d, 3),
                      "height_offset_refit_m" if again else "height_offset_m": round(dz, 3), "source": loc.source,
                      "keypoints": int(det.detected.sum()), "rejected": off and reject})
        if not (off and reject):
            return off
        where = (f"{d:.2f} m from the {loc.source} (gate {gate:.2f} m)" if d > gate else
                 f"{dz:.2f} m above the height a person has there ({ROOT_HEIGHT_M[loc.source]:.2f} m; gate "
                 f"{cfg.height_gate_m:.2f} m)")
        msg = f"rejected: {int(det.detected.sum())} keypoints whose fit puts the pelvis {where}"
        self.progress(f"{view} view: detection {msg}")
        empty = Detection2D.empty(det.detector, det.image_size, msg)
        ep.evidence[-1] = dataclasses.replace(ep.evidence[-1], detection=empty, silhouette=None, occluders=None)
        ep.detections[view] = empty
        return True

    def _active_camera(self, ep: _EpisodeState) -> None:
        """2. Score the candidate views on the ML mesh (eq. 6), capture the best reachable one and
        refit both images."""
        cfg, world = self.config, ep.world
        t0 = time.perf_counter()
        reachable, cam_check, retried = None, None, None
        if cfg.active_camera:
            cur = ep.stages[-1]
            far = tuple(d for d in cfg.unseen_view_distances_m if d != cfg.view_distance_m)
            unseen = not self._person_found(ep)
            # nobody found: step back too (a person too close to be detected); "always": step back
            # where the view score says it pays
            back = unseen or cfg.step_back == "always"
            cand, plans, reachable, cams = self._view_candidates(ep, cur, (cfg.view_distance_m,) + (far if back else ()))
            ta = time.perf_counter()
            ep.view_scores = self._score_views(ep, cur, cams, reachable, unseen)
            ep.timings["active_camera_ms"].append(1000 * (time.perf_counter() - ta))
            ep.view_candidates, ep.view_reachable = cand, reachable
            if reachable.any():
                chosen = int(np.argmax(np.where(reachable, ep.view_scores, -np.inf)))
                self.progress(f"active camera: {int(reachable.sum())}/{len(cand)} views reachable; "
                              f"chose {cand[chosen].name}; rendering")
                ev2 = self._capture_view(ep, chosen, plans[chosen].state)
                if cfg.retry_unseen_view and far and not unseen and not ev2.detection.person_found:
                    # the chosen view shows nobody (the detector lost the person found at the start):
                    # it adds nothing; step back as when nobody is seen at the start and look again
                    c2, p2, r2, cams2 = self._view_candidates(ep, cur, far)
                    r2 = r2 & np.array([c.name != cand[chosen].name for c in c2], bool)  # not the view just tried
                    ta = time.perf_counter()
                    s2 = self._score_views(ep, cur, cams2, r2, True)
                    ep.timings["active_camera_ms"].append(1000 * (time.perf_counter() - ta))
                    retried = {"view": cand[chosen].name, "reachable": int(r2.sum())}
                    ep.view_candidates = cand + c2
                    ep.view_reachable = reachable = np.concatenate([reachable, r2])
                    ep.view_scores = np.concatenate([ep.view_scores, s2])
                    if r2.any():
                        k = int(np.argmax(np.where(r2, s2, -np.inf)))
                        self.progress(f"active camera: {cand[chosen].name} shows nobody; {int(r2.sum())}/"
                                      f"{len(c2)} farther views reachable; chose {c2[k].name}; rendering")
                        ep.evidence.pop()
                        ev2 = self._capture_view(ep, len(cand) + k, p2[k].state)
                # both images: the chosen view adds evidence, it does not replace the first view's
                prev = ep.dist
                ep.dist = self._timed_fit(ep, list(ep.evidence), init=prev.ml, seed_offset=2)
                check = {}
                if self._contradicted(ep, _stage("camera", self.model, ep.dist, check, t0), check, "camera"):
                    # the chosen view's keypoints put the person where the map says nobody is: the
                    # start's estimate stands (its view is the only evidence left)
                    ep.dist = prev
                cam_check = check.get("detection_check")
            else:
                self.progress("active camera: no candidate view is reachable; keeping the start view")
        ep.stages.append(_stage("camera", self.model, ep.dist, {
            "chosen": None if ep.view_chosen is None else ep.view_candidates[ep.view_chosen].name,
            "reachable": None if reachable is None else int(reachable.sum()),
            **({"detection_check": cam_check} if cam_check else {}),
            **({"retried": retried} if retried else {}),
            **({"keypoints_seen": ep.view_keypoints["visible"][ep.view_chosen],
                "found_probability": ep.view_keypoints["found_probability"][ep.view_chosen]}
               if ep.view_keypoints and ep.view_chosen is not None and ep.view_chosen < len(ep.view_keypoints["visible"])
               else {}),
        }, t0))

    def _view_candidates(self, ep: _EpisodeState, cur: Stage, distances):
        """The candidate views on circles of ``distances`` [m] about ``cur``'s pelvis (8 directions
        relative to its heading x ``view_heights``; off the default circle named by their distance,
        ``az045_h115_d140``), each planned with the world's camera IK: (candidates, plans, reachable
        (N,) bool, cameras: the IK's camera where reachable, else the free one)."""
        cfg, world = self.config, ep.world
        names = skeleton.EVAL_JOINT_NAMES
        root = cur.joints[names.index("Pelvis")]
        cand = []
        for d in distances:
            ring = am.candidate_views(
                center_xy=root[:2], heights=cfg.view_heights, num_directions=cfg.view_directions,
                distance_m=d, look_at=cur.joints[names.index("Spine")], heading_rad=_heading(cur.joints),
            )
            if d != cfg.view_distance_m:  # the name says the circle: az045_h115_d140 at 1.4 m
                ring = [dataclasses.replace(c, name=f"{c.name}_d{int(round(100 * d)):03d}") for c in ring]
            cand += ring
        plans = [world.plan_view(c.eye, c.target) for c in cand]
        reachable = np.array([p is not None and p.success for p in plans])
        intrinsics = ep.observations["initial"].camera.intrinsics
        free_cams = am.candidate_cameras(cand, intrinsics)
        cams = [world.robot.camera(p.state, intrinsics) if ok else fc
                for fc, p, ok in zip(free_cams, plans, reachable)]
        return cand, plans, reachable, cams

    def _score_views(self, ep: _EpisodeState, cur: Stage, cams, reachable: np.ndarray, unseen: bool) -> np.ndarray:
        """(N,) the candidate cameras' scores: the information rule where a person was seen and the
        rule is chosen, else eq. 6 (Σ σ_i f_visible_i on the ML mesh); the visible vertices also
        past the robot's map where ``view_map_occlusion`` says so."""
        cfg = self.config
        raster = rasterize(cur.vertices, self.faces, cams)  # am.score_views's z-buffer, kept for the keypoints
        vis = vertex_visibility_from_raster(raster)
        sigma = np.asarray(cur.sigma, dtype=np.float64).reshape(-1)
        mode = cfg.view_map_occlusion
        if mode == "always" or (mode == "unseen" and unseen):
            vis = vis & ~self._map_hides(ep.world, cams, cur.vertices, vis & reachable[:, None])
        scores = vis.astype(np.float64) @ sigma
        if cfg.selection == "am" and cfg.am_rule == "information" and not unseen:
            if cfg.view_points == "keypoints":
                kp = self._keypoint_view_information(ep, cur, cams, reachable, raster)
                if np.any(kp[reachable] > 0):
                    return kp
                # no reachable view shows a keypoint the detector would find: the vertices' rule
            return self._view_information(ep, cur, cams, reachable, vis)
        return scores

    def _capture_view(self, ep: _EpisodeState, index: int, state) -> Evidence:
        """Capture candidate ``index`` from robot ``state``: the observation, detection and
        evidence (appended) of the "camera" view."""
        ep.view_chosen, ep.camera_state = index, state
        obs2 = ep.world.capture(state)
        ep.observations["camera"] = obs2
        ev2 = observation_evidence(obs2, ep.detector)
        ep.detections["camera"] = ev2.detection
        ep.evidence.append(ev2)
        return ev2

    def _person_found(self, ep: _EpisodeState) -> bool:
        return any(d.person_found for d in ep.detections.values())

    def _meshes(self, dist: PoseDistribution) -> am_rules.SampleMeshes:
        """One forward of ``dist``'s samples (cached for the last two distributions asked about)."""
        cache = self.__dict__.setdefault("_meshes_cache", [])
        for d, m in cache:
            if d is dist:
                return m
        out, samples = _sample_forward(self.model, dist)  # the stage's forward when it ran on dist
        v_ml = out.vertices[0].double().numpy()
        m = am_rules.SampleMeshes(samples.vertices.double().numpy(), samples.joints.double().numpy(), v_ml,
                                  vertex_normals(v_ml, self.faces), self.faces)
        cache.append((dist, m))
        del cache[:-2]
        return m

    def _map_hides(self, world, cams, vertices: np.ndarray, ask: np.ndarray) -> np.ndarray:
        """(N, V) bool: of the (camera, vertex) pairs ``ask`` (N, V), those whose sight line from the
        camera to the vertex (``vertices`` (V, 3)) the robot's map (not the floor) blocks."""
        key = id(world)
        if getattr(self, "_sight_key", None) != key:
            from pipeline.visibility.raycast import RayCaster

            meshes = [(v, f) for name, v, f in world.map_meshes() if name != "floor"]
            self._sight_cache = RayCaster(meshes) if meshes else None
            self._sight_key = key
        out = np.zeros(ask.shape, bool)
        if self._sight_cache is None:
            return out
        from pipeline.visibility.raycast import blocked_sight_lines

        for k, cam in enumerate(cams):
            idx = np.flatnonzero(ask[k])
            if len(idx):
                out[k, idx] = blocked_sight_lines(self._sight_cache, cam.position, vertices[idx])
        return out

    def _view_information(self, ep: _EpisodeState, cur: Stage, cams, reachable, vis: np.ndarray) -> np.ndarray:
        """(N,) the information rule's view scores [m^2]: the expected reduction of the
        pelvis-relative joints' variance by the image positions of the vertices visible (``vis``
        (N, V), on the ML mesh) in each reachable camera (-inf where unreachable)."""
        meshes = self._meshes(ep.dist)
        state = info.joint_state(meshes.joints)
        sub = np.zeros(len(cur.vertices), bool)
        sub[am.touch_candidates(cur.vertices, VIEW_SPACING_M)] = True
        S = len(meshes.vertices)
        scores = np.full(len(cams), -np.inf)
        for k, cam in enumerate(cams):
            if not reachable[k]:
                continue
            idx = np.flatnonzero(vis[k] & sub)
            uv, z = cam.project(meshes.vertices[:, idx].reshape(-1, 3))
            uv = np.where((z > 0)[:, None], uv, 0.0).reshape(S, -1)
            scores[k] = info.view_gain(state, uv, VIEW_PIXEL_NOISE)
        return scores

    def _keypoint_view_information(self, ep: _EpisodeState, cur: Stage, cams, reachable, raster) -> np.ndarray:
        """(N,) the view scores of ``view_points = "keypoints"`` [m^2]: the expected reduction of the
        pelvis-relative joints' variance by the image positions of the COCO keypoints visible on
        the ML body in each reachable camera (``raster``: its z-buffer; the robot's map hides too),
        times the probability that the detector finds the person there (-inf where unreachable).
        The keypoints' visibility, flags and depths go to ``ep.view_keypoints`` for the record."""
        out, samples = _sample_forward(self.model, ep.dist)
        kp_ml = out.keypoints[0].double().numpy()
        kp_s = samples.keypoints.double().numpy()
        under = nearest_vertex_distance(kp_ml, cur.vertices)
        in_frame, vis, depth = point_visibility_from_raster(raster, cams, kp_ml, under, JOINT_OCCLUSION_MARGIN_M)
        vis &= ~self._map_hides(ep.world, cams, kp_ml, vis & reachable[:, None])
        p_found = am_rules.found_probability(ep.detector, in_frame, vis, depth)
        state = info.joint_state(samples.joints.double().numpy())
        S = len(kp_s)
        scores = np.full(len(cams), -np.inf)
        for k, cam in enumerate(cams):
            if not reachable[k]:
                continue
            idx = np.flatnonzero(vis[k])
            uv, z = cam.project(kp_s[:, idx].reshape(-1, 3))
            uv = np.where((z > 0)[:, None], uv, 0.0).reshape(S, -1)
            scores[k] = info.view_gain(state, uv, KEYPOINT_PIXEL_NOISE) * float(p_found[k])
        ep.view_keypoints = {"visible": vis.sum(1).tolist(), "found_probability": np.round(p_found, 4).tolist()}
        return scores

    def _touch_keys(self, ep: _EpisodeState, cur: Stage, rng) -> np.ndarray:
        """(V,) the ranking keys of the touch search (larger first), by the selection and the rule:
        RM random; argmax sigma; information: the expected joint-variance reduction on the images'
        samples conditioned on the touches tried so far, times P(contact) on the current samples
        (:func:`am_rules.contact_probability`) (a farthest-point spread from the points
        tried when no person was detected); paper-code: the released code's softmax cost plus
        Gumbel noise (sorting by it draws from the softmax without replacement)."""
        cfg = self.config
        if cfg.selection != "am":
            return rng.random(len(cur.sigma))
        if cfg.am_rule == "argmax":
            return cur.sigma
        meshes = self._meshes(ep.image_dist)
        V = len(cur.sigma)
        if cfg.am_rule == "information":
            if not self._person_found(ep):
                v = cur.vertices
                if len(ep.tried):
                    from scipy.spatial import cKDTree

                    return cKDTree(ep.tried).query(v, k=1)[0]
                return -np.linalg.norm(v - v.mean(0), axis=1)
            # conditioned on every vertex tried so far: the fused ones were measured; a failed try
            # (IK, miss, the map) is conditioned on as well, so that the next pick turns to what it
            # would not have seen instead of the same region
            sel = meshes.selector(np.arange(V), TOUCH_NOISE_M)
            for c in ep.contacts:
                if int(c["vertex"]) >= 0:
                    sel.condition(int(c["vertex"]))
            # x P(contact): the share of the current samples whose surface the palm's path meets
            p = am_rules.contact_probability(self._touch_samples(cur, self._meshes(ep.dist).vertices), cur.vertices,
                                             vertex_normals(cur.vertices, self.faces), ep.world.touch_standoff_m,
                                             ep.world.touch_travel_m)
            return sel.gains() * (p + 1e-3)  # (+ 1e-3: where no sample is met, the gain still ranks)
        cost = getattr(self, "_paper_cost_of", (None, None))
        if cost[0] is not ep.image_dist:
            self._paper_cost_of = cost = (ep.image_dist, meshes.paper_code_cost())
        d = np.zeros(V)
        for t in ep.tried:
            d += np.linalg.norm(cur.vertices - t, axis=1)
        return cost[1] + d + rng.gumbel(size=V)

    def _touches(self, ep: _EpisodeState) -> None:
        """3. k touches: choose (eq. 8-9 or along the task path), touch, fuse all points so far."""
        cfg, world = self.config, ep.world
        ep.image_dist = ep.dist
        t0 = time.perf_counter()
        arm = tuple(world.robot.config.touch_free_joints)
        free = arm if cfg.touch_base == "fixed" else BASE_DOFS + arm
        for k in range(cfg.num_touches):
            cur = _stage("tmp", self.model, ep.dist, {}, time.perf_counter())
            normals = vertex_normals(cur.vertices, self.faces)
            for retry in range(1 + cfg.touch_ik_retries):  # a plan the world's IK refuses: the next target
                choice, contact, standoff = self._touch_once(ep, k, cur, normals, free, arm, retry)
                if choice is None or not str(contact.reason).startswith("IK"):
                    break
            if choice is None:
                self.progress(f"touch {k + 1}: no reachable vertex")
                break
            on_map = ep.contacts[-1]["on_map"]
            if not contact.success:
                capsule = self._miss_capsule(world, choice, contact, standoff)
                if capsule is not None:  # the palm moved and met nothing: the estimate must not lie there
                    ep.free_space.append(capsule)
                    ep.dist = self._fuse(ep.image_dist, ep.measurements, ep.timings, ep.free_space)
                continue
            if on_map:
                continue
            ep.measurements = _append(ep.measurements, contact.point[None], "touch", 0.02)
            ep.dist = self._fuse(ep.image_dist, ep.measurements, ep.timings, ep.free_space)
        n = int(sum(c["contact"].success and not c["on_map"] for c in ep.contacts))
        ep.stages.append(_stage("touch", self.model, ep.dist, {"num_contacts": n}, t0))

    def _touch_once(self, ep: _EpisodeState, k: int, cur: Stage, normals, free, arm, retry: int = 0):
        """One touch of slot k: choose a target, the guarded move, the world's touch (once more from
        the longest standoff where its IK refused the pre-touch pose), recorded in ``ep.contacts``.
        -> (choice or None where no vertex is reachable, contact, standoff)."""
        cfg, world = self.config, ep.world
        ta = time.perf_counter()
        if ep.touch_path is None:
            choice = self._choose_touch(world, cur, normals, ep.camera_state, free, ep.tried, ep.rng, ep)
        else:
            choice = self._choose_on_path(world, cur, ep.touch_path, ep.tried, ep.camera_state, BASE_DOFS + arm)
        ep.timings["active_touch_ms"].append(1000 * (time.perf_counter() - ta))
        if choice is None:
            return None, None, None
        touch_free = free if ep.touch_path is None else BASE_DOFS + arm
        standoff, travel, state = self._guarded_move(world, cur, choice, ep.camera_state, touch_free)
        # the IK starts from the pose the choice solved (the same solution where the world
        # agrees with the plan), else from the camera step's pose
        start = state if state is not None else ep.camera_state
        contact, ik = world.touch(choice.point, choice.approach, ep.rng, state=start,
                                  free_joints=touch_free, standoff_m=standoff, travel_m=travel)
        backed_off = None
        if str(contact.reason).startswith("IK") and cfg.back_off and standoff < am.GUARD_MAX_STANDOFF_M - 1e-9:
            # the pre-touch pose was refused: back off along the approach to the longest standoff
            # (if the choice's IK reaches it) and try the same target once more
            s2 = am.GUARD_MAX_STANDOFF_M
            ok, states = touch_reachability(world.robot, ep.camera_state, choice.point[None],
                                            np.asarray(choice.approach, dtype=np.float64)[None],
                                            self._touch_obstacles(world, cur), s2, touch_free)
            if ok[0]:
                backed_off = str(contact.reason)
                standoff, travel = s2, min(travel + s2 - standoff, max(travel, cfg.touch_max_travel_m))
                contact, ik = world.touch(choice.point, choice.approach, ep.rng, state=states[0],
                                          free_joints=touch_free, standoff_m=standoff, travel_m=travel)
        ep.tried = np.concatenate([ep.tried, choice.point[None]])
        on_map = bool(contact.success) and self._on_map(world, contact.point)
        ep.contacts.append({"vertex": int(choice.vertex), "target": choice.point.tolist(), "contact": contact,
                            "on_map": on_map, "standoff_m": standoff, "travel_m": travel, "backed_off": backed_off,
                            "retry": retry})
        self.progress(f"touch {k + 1}" + (f" (retry {retry})" if retry else "") + f": vertex {choice.vertex}: "
                      f"{contact.reason}" + (" on the map (floor or furniture): not the person, not fused" if on_map else ""))
        return choice, contact, standoff

    def _lidar(self, ep: _EpisodeState) -> None:
        """4. The LiDAR from the camera step's base (it cannot aim): scan, keep the leg detector's
        accepted points, fuse; optionally the LiDAR's points alone (the tables' "+ LiDAR" row)."""
        cfg = self.config
        t0 = time.perf_counter()
        if cfg.use_lidar:
            ep.scan = ep.world.scan(ep.rng, state=ep.camera_state)
            ep.legs = detect_legs(ep.scan, map_ranges=map_ranges(ep.scan, static_map(ep.world)))
            pts = ep.scan.points_world[ep.legs.leg_mask]
            self.progress(f"lidar: {len(ep.legs.clusters)} clusters, {sum(c.accepted for c in ep.legs.clusters)} legs, "
                          f"{len(pts)} points")
            if len(pts):
                ep.measurements = _append(ep.measurements, pts, "lidar", 0.02)
                ep.dist = self._fuse(ep.image_dist, ep.measurements, ep.timings, ep.free_space)
        ep.stages.append(_stage("lidar", self.model, ep.dist,
                                {"leg_points": 0 if ep.legs is None else int(ep.legs.leg_mask.sum())}, t0))
        if cfg.lidar_only_stage:
            t0 = time.perf_counter()
            m = ep.measurements
            lid = SurfacePoints(m.points[m.source == "lidar"], m.source[m.source == "lidar"], m.sigma_m[m.source == "lidar"])
            d_l = self._fuse(ep.image_dist, lid, ep.timings) if len(lid) else ep.image_dist
            ep.stages.append(_stage("lidar_only", self.model, d_l, {"leg_points": len(lid)}, t0))

    def _final(self, ep: _EpisodeState) -> None:
        """5. The ML pose after all fusions."""
        final = dataclasses.replace(stage_by(ep.stages, "lidar"), name="final",
                                    info={"num_measurements": len(ep.measurements.points)})
        ep.stages.append(final)

    def _choose_touch(self, world, cur: Stage, normals, start_state, free, tried: np.ndarray, rng, ep=None):
        cfg = self.config
        _, clear_obs = self._map_obstacles(world)
        obstacles = self._touch_obstacles(world, cur)
        # a body point lying on the floor or on furniture cannot be told apart by touch (the hand
        # would feel the support): only vertices clear of the map are candidates
        clear = np.ones(len(cur.vertices), dtype=bool)
        if clear_obs.floor_z is not None:
            clear &= cur.vertices[:, 2] > clear_obs.floor_z + MAP_CLEARANCE_M
        if len(clear_obs):
            clear &= clear_obs.nearest_distance(cur.vertices, MAP_CLEARANCE_M) > MAP_CLEARANCE_M
        # one candidate per 2 cm voxel (~3,700 of 13,718 vertices): neighbours share their IK
        sub = np.zeros(len(cur.vertices), dtype=bool)
        sub[am.touch_candidates(cur.vertices, 0.02)] = True
        clear &= sub
        if cfg.touch_path_clearance:
            clear &= self._path_clear(world, cur.vertices, normals, clear_obs)

        def reachable_fn(points: np.ndarray, approaches: np.ndarray):
            return touch_reachability(world.robot, start_state, points, approaches, obstacles, 0.10, free)

        measured = tried if len(tried) else None
        # AM: argmax sigma_i Suc_i; RM: the same lazy search over random keys = a uniformly random
        # reachable vertex (the paper's RM baseline draws among the kinematically possible ones)
        if ep is None or (cfg.selection == "am" and cfg.am_rule == "argmax"):
            keys = cur.sigma if cfg.selection == "am" else rng.random(len(cur.sigma))
        else:
            keys = self._touch_keys(ep, cur, rng)
        choice = am.choose_touch_target(keys, cur.vertices, normals, reachable_fn, candidates=clear,
                                        measured_points=measured, max_evaluations=cfg.touch_candidates)
        return None if choice.vertex < 0 else choice

    def _touch_samples(self, cur: Stage, vertices: np.ndarray, vertex: int | None = None) -> np.ndarray:
        """(S, V, 3) the samples' vertices as the touch plans with them: ``cur.vertices`` (the ML)
        plus ``touch_spread_scale`` times each sample's offset from it (1: the samples as they are);
        with ``vertex``, only that vertex's (S, 3)."""
        if vertex is not None:
            vertices, ml = vertices[:, vertex], cur.vertices[vertex][None]
        else:
            ml = cur.vertices[None]
        k = float(self.config.touch_spread_scale)
        if k == 1.0:
            return vertices
        return ml + k * (np.asarray(vertices, dtype=np.float64) - ml)

    def _touch_obstacles(self, world, cur: Stage) -> Obstacles:
        """The touch IK's obstacles in the choice: the robot's map and the person as the robot
        believes it is (the ML mesh). Built once per (world, stage): the choice, the guarded move and
        the back-off of one touch ask for the same set."""
        cached = self.__dict__.get("_touch_obstacles_cache")
        if cached is not None and cached[0] is world and cached[1] is cur:
            return cached[2]
        map_obs, _ = self._map_obstacles(world)
        person = Obstacles.from_meshes([("person_estimate", cur.vertices, self.faces)], floor_name=None)
        obs = Obstacles.union([map_obs, person], floor_z=map_obs.floor_z)  # the map's tree is kept
        self._touch_obstacles_cache = (world, cur, obs)
        return obs

    def _choose_on_path(self, world, cur: Stage, touch_path, tried: np.ndarray, start_state=None, free=None):
        """The untried waypoint whose palm ray meets the estimated body at the most uncertain vertex,
        among those the touch IK reaches (from ``start_state`` moving ``free``, against the map and
        the estimated person: what the touch will be asked to do); None if the IK reaches none."""
        waypoints, approach = touch_path
        a = np.asarray(approach, dtype=np.float64)
        a = a / np.linalg.norm(a)
        standoff = world.touch_standoff_m
        cands = []
        for w in np.asarray(waypoints, dtype=np.float64):
            target = w + standoff * a
            if len(tried) and (np.linalg.norm(tried - target, axis=1) < 1e-6).any():
                continue
            i = _ray_hits(cur.vertices, w, a, standoff + world.touch_travel_m)
            cands.append((cur.sigma[i] if i >= 0 else -1.0, i, target))
        if not cands:
            return None
        # decreasing score, ties by waypoint order (stable sort)
        order = sorted(range(len(cands)), key=lambda k: -cands[k][0])
        state = None
        if start_state is not None:
            pts = np.stack([cands[k][2] for k in order])
            ok, states = touch_reachability(world.robot, start_state, pts, np.repeat(a[None], len(pts), 0),
                                            self._touch_obstacles(world, cur), standoff, free)
            hit = np.flatnonzero(ok)
            if not len(hit):
                return None
            order, state = [order[int(hit[0])]], states[int(hit[0])]
        score, i, target = cands[order[0]]
        return am.TouchChoice(vertex=i, point=target, approach=a, score=float(score),
                              reason="reachable waypoint of the task trajectory", evaluated=len(cands), state=state)

    def _path_clear(self, world, vertices: np.ndarray, normals: np.ndarray, clear_obs) -> np.ndarray:
        """(V,) bool: the palm's guarded move past the target (along -normal, as far as the touch
        travels beyond it) stays ``MAP_CLEARANCE_M`` clear of the floor and furniture, so a miss
        (the person is not where estimated) does not end on the map."""
        beyond = max(world.touch_travel_m - world.touch_standoff_m, 0.0)
        ok = np.ones(len(vertices), dtype=bool)
        for t in np.linspace(beyond / 3, beyond, 3):
            pts = vertices - t * normals
            if clear_obs.floor_z is not None:
                ok &= pts[:, 2] > clear_obs.floor_z + MAP_CLEARANCE_M
            if len(clear_obs):
                ok &= clear_obs.nearest_distance(pts, MAP_CLEARANCE_M) > MAP_CLEARANCE_M
        return ok

    def _on_map(self, world, point: np.ndarray) -> bool:
        """Whether a contact lies on the robot's map (floor, furniture; not the blanket, through
        which the hand feels the body): the hand touched the support, not the person."""
        _, clear_obs = self._map_obstacles(world)
        p = np.asarray(point, dtype=np.float64).reshape(1, 3)
        if clear_obs.floor_z is not None and p[0, 2] < clear_obs.floor_z + MAP_CONTACT_M:
            return True
        if len(clear_obs):
            return bool(clear_obs.nearest_distance(p, MAP_CONTACT_M)[0] <= MAP_CONTACT_M)
        return False

    def _map_obstacles(self, world):
        """The robot's map as IK obstacles, and the map without the blanket (through a blanket the
        hand still feels the body, ~1 cm out) for the touch candidates' clearance; cached."""
        key = id(world)
        if getattr(self, "_map_key", None) != key:
            meshes = world.map_meshes()
            self._map_cache = (Obstacles.from_meshes(meshes, cached=True),
                               Obstacles.from_meshes([m for m in meshes if m[0] != "blanket"], cached=True))
            self._map_key = key
        return self._map_cache

    def _guarded_move(self, world, cur: Stage, choice, start_state, free) -> tuple[float, float, object]:
        """(standoff_m, travel_m, IK state) of the touch at ``choice``: the guarded move covers
        where the current samples put the target's surface along the approach. The S samples'
        positions of the chosen vertex, projected on the approach line through the target, give
        the 2.5-97.5 % depth interval [lo, hi] (positive = beyond the target); the palm starts
        ``max(touch_standoff_m, -lo + GUARD_MARGIN_M)`` before the target (at most
        ``GUARD_MAX_STANDOFF_M``) and travels ``max(touch_travel_m + standoff - touch_standoff_m, standoff + hi + GUARD_MARGIN_M)``
        (at most ``LoopConfig.touch_max_travel_m``; :func:`active_measurement.guarded_move`, docs/robot.md). A longer standoff is used only if
        the touch IK reaches it (from ``start_state`` moving ``free``, against the map and the
        estimated person); the state is the IK's solution for the standoff used (the choice's
        where the default is kept)."""
        s0, t0 = float(world.touch_standoff_m), float(world.touch_travel_m)
        sv = cur.sample_vertices
        if sv is None or int(choice.vertex) < 0 or not self.config.guarded_move:
            return s0, t0, choice.state
        sv = self._touch_samples(cur, sv, int(choice.vertex))  # (S, 3): the target vertex's
        a = np.asarray(choice.approach, dtype=np.float64)
        a = a / np.linalg.norm(a)
        cap = float(self.config.touch_max_travel_m)
        standoff, travel = am.guarded_move(sv, choice.point, a, s0, t0, max_travel_m=cap)
        state = choice.state
        if standoff > s0 + 1e-9:
            ok, states = touch_reachability(world.robot, start_state, choice.point[None], a[None],
                                            self._touch_obstacles(world, cur), standoff, free)
            if ok[0]:
                state = states[0]
            else:  # the longer standoff is out of reach: the default, its travel as the interval asks
                standoff, travel = am.guarded_move(sv, choice.point, a, s0, t0,
                                                   max_standoff_m=s0, max_travel_m=cap)
        return standoff, travel, state

    def _miss_capsule(self, world, choice, contact, standoff_m: float | None = None) -> FreeSpaceCapsule | None:
        """The swept volume of a touch that met nothing (the palm from its start, ``standoff_m``
        (default ``touch_standoff_m``) before the target, along the approach for the distance it
        moved), or None where the palm did not move (an IK failure) or the option is off."""
        if not self.config.miss_free_space or str(contact.reason).startswith("IK"):
            return None
        travel = float(contact.travel_m)
        a = np.asarray(contact.approach, dtype=np.float64)
        if not (np.isfinite(travel) and travel > 0 and np.isfinite(a).all()):
            return None
        standoff = world.touch_standoff_m if standoff_m is None else float(standoff_m)
        start = np.asarray(choice.point, dtype=np.float64) - standoff * a
        return FreeSpaceCapsule(start, start + travel * a, self.config.palm_radius_m)

    def _fuse(self, image_dist, measurements: SurfacePoints, timings, free_space=None):
        t = time.perf_counter()
        if self.config.fusion == "cs":
            best = fusion.closest_sample(self.fusion_model, image_dist, measurements)
            out = dataclasses.replace(image_dist, ml=best)
        elif len(measurements) == 0 and not free_space:
            out = image_dist
        else:
            support = self.config.support_hint if self.config.fusion_support else None
            res = fusion.fuse(self.fusion_model, image_dist, measurements, free_space=free_space or None, support=support)
            out = fusion.posterior_after(image_dist, res)
        timings["fusion_ms"].append(1000 * (time.perf_counter() - t))
        return out


def _fit_loss(dist) -> float | None:
    """The final objective of the fit that made ``dist`` (``diagnostics["loss"]``), or None."""
    v = (getattr(dist, "diagnostics", None) or {}).get("loss")
    try:
        v = float(v)
    except (TypeError, ValueError):
        return None
    return v if math.isfinite(v) else None


def stage_by(stages: list[Stage], name: str) -> Stage:
    return next(s for s in stages if s.name == name)


def _append(m: SurfacePoints, points: np.ndarray, source: str, sigma: float) -> SurfacePoints:
    return SurfacePoints(
        np.concatenate([m.points, points]),
        np.concatenate([np.asarray(m.source, dtype="<U5"), np.full(len(points), source, dtype="<U5")]),
        np.concatenate([m.sigma_m, np.full(len(points), sigma)]),
    )
