"""``hmr-studio evaluate SUITE``: run a suite's cases against the studio and write its results.

Layout of ``DIR``::

    DIR/run.json                        the run's settings (a rerun with other settings is refused)
    DIR/cases/<detector>/<case>.json    one record per case, written atomically when it is done
    DIR/results.json                    every number (tables, per-case rows), seeds, versions, time
    DIR/results.md                      the tables laid out like the paper's, the paper's beside ours
    DIR/figures/*.png                   error against n, per-joint bars, best/worst Blender renders

Resumable: a rerun skips the cases whose record exists, so an interrupted run gives the same
result as an uninterrupted one. Deterministic: every case is a pure function of (suite, index,
seed) and runs with one torch thread, whatever ``--workers`` is.

Worlds: the simulated detector reads the ground truth, so its cases run on
:class:`pipeline.scene.sim_world.SimWorld` (ray casts, no RGB); BlazePose needs pixels, so its cases run on
:class:`studio.world.BlenderWorld` (Cycles). Worker processes (``--workers K``) are spawned and
replaced after ``MAX_CASES_PER_WORKER`` cases (Blender's memory grows over long loops).
"""
from __future__ import annotations

import dataclasses
import json
import multiprocessing
import pathlib
import platform
import sys
import time
import traceback

import numpy as np

from pipeline.evaluation.cases import IMAGE_SUITES, SIZED_SUITES
from pipeline.loop.registry import DEFAULT_ESTIMATOR

RUN_FORMAT = 1
MAX_CASES_PER_WORKER = 12
DETECTORS = ("simulated", "blazepose")


class RunError(ValueError):
    """Bad settings or a directory holding another run (one line, names the key and value)."""


@dataclasses.dataclass(frozen=True)
class RunConfig:
    suite: str
    quick: bool = False
    detectors: tuple[str, ...] = ("simulated",)
    seed: int = 0
    num_samples: int = 64
    touches: int = 3
    all_starts: bool = False
    limit: int | None = None
    estimator: str = DEFAULT_ESTIMATOR
    am_rule: str = "information"
    compare_rules: tuple[str, ...] = ()  # occlusion: further AM rules on the same camera posterior
    cases: int | None = None  # SIZED_SUITES: the suite's size (default FULL_SIZES; case i is the same in any size)
    estimator_model: str | None = None  # the estimator's trained weights (file@sha256 prefix), where it has any
    support: str = "map"  # the support the estimator is told: the map's seat/mattress height, or "floor" only
    every: int | None = None  # only every k-th case of the suite (0, k, 2k, ...), before ``limit``
    select: str | None = None  # only these case indices (``parse_index_spec``: "0:160:2", "0,4,11"), before ``every``
    exclude: str | None = None  # ... and not these (the same syntax)
    torch_device: str = "cpu"  # where the estimator and fusion computed ("cpu", "cuda", "cuda:N"; resolved from auto)

    def to_dict(self) -> dict:
        d = dataclasses.asdict(self)
        d["detectors"] = list(self.detectors)
        d["compare_rules"] = list(self.compare_rules)
        if d["torch_device"] == "cpu":  # the default, left out: a CPU run's run.json is what it was before the key
            del d["torch_device"]
        d["format"] = RUN_FORMAT
        return d

    @classmethod
    def from_dict(cls, d: dict) -> "RunConfig":
        tuples = ("detectors", "compare_rules")
        return cls(**{k: (tuple(v) if k in tuples else v) for k, v in d.items() if k != "format"})

    @property
    def indices(self) -> list[int]:
        from pipeline.evaluation.cases import suite_indices

        if self.cases is not None and not self.quick:
            idx = list(range(self.cases))
        else:
            idx = suite_indices(self.suite, self.quick, self.all_starts)
        if self.select is not None:
            keep = set(parse_index_spec(self.select, "--indices"))
            idx = [i for i in idx if i in keep]
        if self.exclude is not None:
            drop = set(parse_index_spec(self.exclude, "--exclude"))
            idx = [i for i in idx if i not in drop]
        if self.every is not None:
            idx = idx[:: self.every]
        return idx if self.limit is None else idx[: self.limit]


def _torch_device(args) -> str:
    """``--torch-device`` resolved ("cpu", "cuda", "cuda:N"), or RunError naming it."""
    from pipeline.body.device import DeviceError, torch_device

    text = getattr(args, "torch_device", "cpu")
    try:
        return str(torch_device(text))
    except DeviceError as e:
        raise RunError(f"--torch-device: {e}") from None


def parse_index_spec(text: str, option: str = "--indices") -> list[int]:
    """Case indices from ``text``: comma-separated items, each an index ``i`` or a range ``a:b`` /
    ``a:b:k`` (``range(a, b, k)``); e.g. "0:160:2", "0,4,11", "0:40,100:140". Sorted, without
    repeats; raises RunError naming ``option`` and the item that does not parse."""
    out: set[int] = set()
    items = [t.strip() for t in str(text).split(",")]
    if not any(items):
        raise RunError(f"{option}: no case index given (got {text!r})")
    for item in items:
        if not item:
            raise RunError(f"{option}: an empty item in {text!r}")
        parts = item.split(":")
        try:
            nums = [int(v) for v in parts]
        except ValueError:
            raise RunError(f"{option}: {item!r} is not an index or a range a:b[:k] (got {text!r})") from None
        if any(v < 0 for v in nums) or len(nums) > 3 or (len(nums) == 3 and nums[2] < 1):
            raise RunError(f"{option}: {item!r} is not an index >= 0 or a range a:b[:k] with k >= 1 (got {text!r})")
        if len(nums) == 1:
            out.add(nums[0])
        else:
            r = range(nums[0], nums[1], nums[2] if len(nums) == 3 else 1)
            if len(r) == 0:
                raise RunError(f"{option}: the range {item!r} is empty (got {text!r})")
            out.update(r)
    return sorted(out)


# ---------------------------------------------------------------------------------------------- per process

_CACHE: dict = {}


def _model():
    if "model" not in _CACHE:
        from pipeline.body.model import BodyModel

        _CACHE["model"] = BodyModel()
    return _CACHE["model"]


def _compute_model(cfg: "RunConfig"):
    """The body model on the run's torch device (the estimator's and fusion's; the CPU one by default)."""
    from pipeline.body.device import torch_device

    return _model().on(torch_device(cfg.torch_device))


def _detector(name: str, seed: int):
    from pipeline.loop.episode import make_detector

    return make_detector(name, seed, _CACHE)


def _build(cfg: RunConfig, index: int):
    """The case (first reachable attempt) and its resolved scene, or (case, None, reasons)."""
    from pipeline.evaluation.cases import MAX_ATTEMPTS, make_case
    from pipeline.scene.spec import SpecError
    from studio.scene_build import build_resolved

    reasons = []
    case = None
    for attempt in range(MAX_ATTEMPTS[cfg.suite]):
        case = make_case(cfg.suite, index, cfg.seed, attempt, cfg.all_starts)
        try:
            return case, build_resolved(case.spec, _model(), source=case.case_id), reasons
        except SpecError as e:
            reasons.append(str(e))
    return case, None, reasons


def _world(resolved, detector: str):
    if detector == "blazepose":
        from studio.world import BlenderWorld

        return BlenderWorld(resolved, _model())
    from pipeline.scene.sim_world import SimWorld

    return SimWorld(resolved, _model())


def image_stats(obs) -> dict:
    """Truncation and occlusion of one view: joints in frame / visible, occluded among those in
    frame, visible vertices, pixels of the person and of the robot."""
    from pipeline.visibility.ground_truth import INSTANCE_IDS

    j = obs.joints
    n = len(j.in_frame)
    inf = int(j.in_frame.sum())
    inst = obs.gt.instance
    return {"joints_in_frame": inf, "joints_visible": int(j.visible.sum()), "num_joints": n,
            "truncation": 1.0 - inf / n, "occlusion": float((j.in_frame & j.occluded).sum() / max(inf, 1)),
            "visible_vertex_fraction": float(np.mean(obs.vertex_visibility)),
            "person_pixels": int((inst == INSTANCE_IDS["human"]).sum()),
            "robot_pixels": int((inst == INSTANCE_IDS["robot"]).sum())}


ARM_VIEW_FRACTION = (0.04, 0.35)  # the arm occludes this share of the image (target: the middle)


def _arm_in_view(world, resolved, view: str, rng: np.random.Generator, tries: int = 40):
    """Raise the robot's arm into its own camera's view (base, lift and head fixed: the camera does
    not move): random arm joint values within the limits (flex, roll, wrist), kept when the arm is
    free of collisions (person, furniture, itself) and covers ``ARM_VIEW_FRACTION`` of the image;
    the pose nearest the middle of that range. Returns (observation, info).

    A try's coverage is :func:`pipeline.scene.robot_views.robot_pixel_fraction` (the arm's links
    against the static scene's first hits, cast once): the share of "robot" in the try's ground
    truth, ray for ray, without rebuilding the scene or casting the whole image per try."""
    from pipeline.robot.collision import check
    from pipeline.scene.robot_views import robot_pixel_fraction, static_first_hits

    robot = world.robot
    state0 = resolved.robot_states[view]
    camera = resolved.cameras[view]
    lift = robot.config.touch_free_joints[0] if "lift" in robot.config.touch_free_joints[0] else None
    joints = [j for j in robot.config.touch_free_joints if j != lift]
    lo, hi = ARM_VIEW_FRACTION
    want = 0.5 * (lo + hi)
    best = None
    static_t = None
    for k in range(tries):
        q = {j: float(rng.uniform(*robot.limits[j])) for j in joints}
        state = state0.with_(**q)
        if check(robot, state, world.obstacles()):
            continue
        if static_t is None:
            static_t = static_first_hits(resolved, camera)
        frac = robot_pixel_fraction(resolved, state, camera, static_t)  # ray casts only: no render per try
        if lo <= frac <= hi and (best is None or abs(frac - want) < abs(best[1]["robot_fraction"] - want)):
            best = (state, {"arm_posed": True, "tries": k + 1, "robot_fraction": frac, "joints": q})
            if abs(frac - want) < 0.05:
                break
    if best is None:
        world.set_robot_state(state0)
        return world.observe(camera), {"arm_posed": False, "tries": tries, "robot_fraction": 0.0}
    world.set_robot_state(best[0])
    obs = world.observe(camera)  # the chosen pose, rendered (BlenderWorld) or ray cast (SimWorld)
    world.set_robot_state(state0)
    return obs, best[1]


def _run_occlusion(case, resolved, world, detector_name: str, cfg: RunConfig) -> dict:
    from pipeline.body.device import to_cpu
    from pipeline.evaluation import occlusion
    from pipeline.evaluation.episodes import params_record
    from pipeline.loop.episode import make_estimator, support_hint
    from pipeline.sensing.simulated_detector import observation_evidence

    view = case.spec.views[0].name
    rng = np.random.default_rng([case.spec.seed, 77])
    arm = None
    if case.occluder == "arm":
        obs, arm = _arm_in_view(world, resolved, view, rng)
    else:
        obs = world.observe_view(view)
    ev = observation_evidence(obs, _detector(detector_name, case.spec.seed))
    det = ev.detection
    estimator = make_estimator(cfg.estimator, _compute_model(cfg), resolved.spec.human.support, _CACHE)
    t = time.perf_counter()
    hint = support_hint(resolved.spec, resolved.placement.furniture, cfg.support)
    dist = to_cpu(estimator.fit(ev, support_hint=hint, num_samples=cfg.num_samples,
                                seed=case.spec.seed))  # CPU data back, whatever device it computed on
    fit_s = time.perf_counter() - t
    res = occlusion.evaluate_case(_model(), dist, resolved.human_vertices, resolved.body.joints[0].double().numpy(),
                                  seed=case.spec.seed, am_rule=cfg.am_rule, person_found=bool(det.person_found),
                                  compare_rules=cfg.compare_rules, fusion_model=_compute_model(cfg))
    out = res.to_dict()
    out["timings"]["fit_s"] = [fit_s]
    extra = {k: out[k] for k in ("rows_by_rule", "chosen_by_rule", "timings_by_rule") if k in out}
    return {"rows": out["rows"], "timings": out["timings"], "chosen": out["chosen"], "am_rule": cfg.am_rule, **extra,
            "image": image_stats(obs),
            "arm": arm, "detection": {"name": det.detector, "person_found": bool(det.person_found),
                                     "keypoints": int((np.asarray(det.confidence) > 0).sum()), "message": det.message},
            "camera_ml": params_record(dist.ml), "final_ml": params_record(res.final_ml),
            "calibration": out["calibration"]}


def episode_options(cfg: RunConfig, detector_name: str):
    """The :class:`~pipeline.loop.episode.EpisodeOptions` of one episode of an episode suite
    (robot, blanket, standing-aid) run with ``cfg`` and the detector ``detector_name``: the
    one place that says how a suite's episode is set up (also used by scripts/replay_unseen.py)."""
    from pipeline.loop.episode import EpisodeOptions

    return EpisodeOptions(detector=detector_name, estimator=cfg.estimator, num_samples=cfg.num_samples,
                          touches=cfg.touches, am_rule=cfg.am_rule, support=cfg.support,
                          touch_base="free", lidar_only_stage=True, torch_device=cfg.torch_device)


def _run_episode(case, resolved, world, detector_name: str, cfg: RunConfig) -> dict:
    from pipeline.evaluation.episodes import episode_record
    from pipeline.loop.episode import set_up_episode

    setup = set_up_episode(resolved, _model(), episode_options(cfg, detector_name), cache=_CACHE)
    path = setup.touch_path
    ep = setup.run(world)
    rec = episode_record(ep, resolved.body.joints[0].double().numpy(), resolved.human_vertices, _model().faces)
    rec["image"] = image_stats(ep.observations["initial"])
    if "camera" in ep.observations:
        rec["image_chosen"] = image_stats(ep.observations["camera"])
    if path is not None:
        rec["loop"]["trajectory_waypoints"] = int(len(path[0]))
    rec["loop"]["config"] = setup.loop.config.to_record()  # the settings that made this episode
    return rec


def run_case(cfg_dict: dict, index: int, detector: str) -> dict:
    """One case, start to end (top-level, so worker processes can run it). Never raises: a case
    that fails is a record with ``status`` "failed" and the error. Every record carries ``code``
    (``studio.provenance.code_version``: the commit that made it)."""
    from studio.provenance import code_version

    rec = _run_case(cfg_dict, index, detector)
    rec["code"] = code_version()
    return rec


def _run_case(cfg_dict: dict, index: int, detector: str) -> dict:
    import torch

    cfg = RunConfig.from_dict(cfg_dict)
    torch.set_num_threads(1)  # the same numbers whatever the worker count
    t0 = time.perf_counter()
    case = None
    try:
        case, resolved, reasons = _build(cfg, index)
        if resolved is None:
            return {"index": index, "detector": detector, "case": case.to_dict(), "status": "skipped",
                    "reason": reasons[-1], "attempts": len(reasons), "seconds": time.perf_counter() - t0}
        world = _world(resolved, detector)
        body = _run_occlusion(case, resolved, world, detector, cfg) if cfg.suite in IMAGE_SUITES else \
            _run_episode(case, resolved, world, detector, cfg)
        blanket = resolved.extras.get("blanket")
        rec = {"index": index, "detector": detector, "case": case.to_dict(), "status": "ok", **body,
               "subject": _subject_info(resolved), "attempts": len(reasons) + 1}
        if blanket is not None:
            rec["blanket"] = {"max_penetration_mm": 1000 * blanket["after_fix"]["max_penetration_m"],
                              "simulation_s": blanket["seconds"]["total"], "cached": bool(blanket.get("cached"))}
        rec["seconds"] = time.perf_counter() - t0
        return rec
    except Exception as e:  # recorded, the run goes on
        return {"index": index, "detector": detector, "case": None if case is None else case.to_dict(),
                "status": "failed", "reason": f"{type(e).__name__}: {e}", "traceback": traceback.format_exc(limit=6),
                "seconds": time.perf_counter() - t0}


def _subject_info(resolved) -> dict:
    from pipeline.body.samplers import measure_body

    h, m = measure_body(resolved.params.phenotype[0].double(), _model())
    return {"height_m": float(h), "mass_kg": float(m)}


def _run_case_star(args):
    return run_case(*args)


def _init_worker() -> None:
    """A pool worker's set-up: Blender's script paths dropped (``drop_blender_script_paths``), and the
    detectors the worker caches closed when it exits (after ``MAX_CASES_PER_WORKER`` cases the pool
    replaces it; an open BlazePose graph's threads would keep it alive and the pool waiting for it:
    a multi-worker BlazePose run hung there after 12 cases per worker). A finalizer with an exit
    priority runs in ``multiprocessing``'s exit function, before the interpreter waits for threads."""
    import signal

    signal.signal(signal.SIGINT, signal.SIG_IGN)  # Ctrl-C is the driver's to handle (it stops the pool)
    from multiprocessing import util

    from studio.blender_process import drop_blender_script_paths

    drop_blender_script_paths()
    util.Finalize(None, close_cached_detectors, exitpriority=10)


def _ray_case(args):
    """The Ray task: one case in a Ray worker (Blender's script paths dropped, as for the pool)."""
    from studio.blender_process import drop_blender_script_paths

    drop_blender_script_paths()
    try:
        return run_case(*args)
    finally:  # a Ray worker is reused, then retired after max_calls: no open BlazePose graph left behind
        close_cached_detectors()


def _ray_cases(args: list, workers: int, address: str | None):
    """Yield the records of ``args`` (run_case arguments) run as Ray tasks, as they finish: a local
    cluster of ``workers`` CPUs, or the cluster at ``address`` (every node needs hmr-studio)."""
    import ray

    kwargs = {"include_dashboard": False, "log_to_driver": False, "configure_logging": False}
    started = not ray.is_initialized()
    if started:
        if address:
            ray.init(address=address, **kwargs)
        else:
            ray.init(num_cpus=workers, object_store_memory=256 * 2**20, **kwargs)
    try:
        remote = ray.remote(num_cpus=1, max_calls=MAX_CASES_PER_WORKER)(_ray_case)
        pending = [remote.remote(a) for a in args]
        while pending:
            ready, pending = ray.wait(pending, num_returns=1)
            for ref in ready:
                yield ray.get(ref)
    finally:
        if started:
            ray.shutdown()


# ---------------------------------------------------------------------------------------------- the run

def case_path(out: pathlib.Path, detector: str, index: int, suite: str) -> pathlib.Path:
    prefix = {"occlusion": "occ", "occlusion-far": "far", "robot": "rob", "blanket": "bla", "standing-aid": "aid"}[suite]
    return out / "cases" / detector / f"{prefix}{index:04d}.json"


RUN_FILE = "run.json"


# settings added after runs were committed, and the value those runs had
_ADDED_LATER = {"estimator": "fit", "am_rule": "argmax", "compare_rules": [], "cases": None, "estimator_model": None,
                "support": "floor", "every": None, "select": None, "exclude": None, "torch_device": "cpu"}
# settings that only select cases (case i is the same whatever they are): a run may grow or shrink
_SELECTS_CASES = ("limit", "cases", "every", "select", "exclude")


def _run_check(out: pathlib.Path, cfg: RunConfig):
    """The identity check of ``run.json`` (the folder's marker, ``pipeline.files.claim_output_dir``)."""
    def check(p: pathlib.Path) -> None:
        try:
            with open(p, "rb") as f:
                raw = f.read(1 << 20)
            old = json.loads(raw.decode("utf-8"))
        except (OSError, ValueError) as e:
            raise RunError(f"{p}: not valid JSON ({type(e).__name__}); remove it or use another --out") from None
        if not isinstance(old, dict):
            raise RunError(f"{p}: not a run record; use another --out (got {str(out)!r})")
        new = cfg.to_dict()
        for k in sorted(set(old) | set(new), key=str):
            was = old.get(k, _ADDED_LATER.get(k))  # a run made before the key existed had its default
            now = new.get(k, _ADDED_LATER.get(k))  # (and a default the record leaves out, e.g. torch_device cpu)
            if k not in _SELECTS_CASES and was != now:  # --limit/--cases only select cases: a run may grow
                raise RunError(f"--out: {out} holds a run with other settings: {k} was {was!r}, now "
                               f"{now!r}; use another --out (got {str(out)!r})")
    return check


def check_out_dir(out: pathlib.Path, cfg: RunConfig) -> None:
    """Refuse, touching nothing, an ``--out`` that is not a folder, a non-empty folder that holds no
    run (no run.json), or one that holds a run with other settings (naming the first differing key);
    ``limit`` may differ (the same cases, more or fewer of them). Raises RunError or OutputDirError."""
    from pipeline.files import check_output_dir

    check_output_dir(out, "evaluate", marker=RUN_FILE, check=_run_check(pathlib.Path(out), cfg),
                     describe="an evaluation run folder")


def claim_out_dir(out: pathlib.Path, cfg: RunConfig):
    """Claim ``out`` for this run (``pipeline.files.claim_output_dir``): the checks of
    :func:`check_out_dir`, then ``run.json`` written first and the folder's lock held."""
    from pipeline.files import claim_output_dir
    from studio import dataset_writer as dw

    return claim_output_dir(out, "evaluate", marker=RUN_FILE, check=_run_check(pathlib.Path(out), cfg),
                            content=dw.json_bytes(cfg.to_dict()), describe="an evaluation run folder")


def run_suite(cfg: RunConfig, out: pathlib.Path, workers: int = 1, progress=print, figures: bool = True,
              renders: bool = True, command: str = "", engine: str = "local", address: str | None = None,
              retry_failed: bool = False) -> dict:
    """Run (or resume) every case of ``cfg`` and write the results; returns results.json's content.
    The folder is claimed for the run (:func:`claim_out_dir`): a second run on it refuses. A case
    whose record says "failed" counts as done (its error is a result) unless ``retry_failed``: then
    it runs again and its new record replaces the failed one (a file this command wrote).

    engine: "local" (``workers`` processes here) or "ray" (Ray tasks, one CPU each: a local cluster of
    ``workers`` CPUs, or the running cluster at ``address``); a case is a pure function of its
    arguments on one torch thread, so both give the same records."""
    if engine not in ("local", "ray"):
        raise RunError(f"--engine: must be local or ray (got {engine!r})")
    with claim_out_dir(pathlib.Path(out), cfg) as claim:
        try:
            return _run_suite(cfg, claim.path, workers, progress, figures, renders, command, engine, address,
                              retry_failed)
        finally:
            close_cached_detectors()


def close_cached_detectors() -> None:
    """Close the detectors this process cached (BlazePose's graph threads would otherwise hang the
    interpreter's exit, as ``cmd_demo`` already knows)."""
    for key in [k for k in _CACHE if isinstance(k, tuple) and k[0] == "detector"]:
        det = _CACHE.pop(key)
        if hasattr(det, "close"):
            det.close()


def _failed_record(path: pathlib.Path) -> bool:
    """Whether the case record at ``path`` says its case failed (an unreadable record is not
    judged here: the results' reader names it)."""
    try:
        return json.loads(path.read_text()).get("status") == "failed"
    except (OSError, ValueError, AttributeError):
        return False


def _run_suite(cfg: RunConfig, out: pathlib.Path, workers: int, progress, figures: bool, renders: bool,
               command: str, engine: str = "local", address: str | None = None, retry_failed: bool = False) -> dict:
    from pipeline import files
    from studio import dataset_writer as dw

    t_start = time.perf_counter()
    todo, retried = [], 0
    for d in cfg.detectors:
        for i in cfg.indices:
            path = case_path(out, d, i, cfg.suite)
            if not path.exists():
                todo.append((d, i))
            elif retry_failed and _failed_record(path):
                todo.append((d, i))
                retried += 1
    done0 = len(cfg.detectors) * len(cfg.indices) - len(todo)
    if done0 or retried:
        progress(f"{cfg.suite}: {done0} cases already done, {len(todo)} to run"
                 + (f" ({retried} that failed, retried)" if retried else ""))
    total = len(todo)
    t0 = time.perf_counter()

    def store(rec: dict, k: int) -> None:
        path = case_path(out, rec["detector"], rec["index"], cfg.suite)
        path.parent.mkdir(parents=True, exist_ok=True)
        files.atomic_write_bytes(path, dw.json_bytes(rec))
        el = time.perf_counter() - t0
        rate = k / el if el > 0 else 0.0
        eta = (total - k) / rate if rate > 0 else float("nan")
        summary = _one_line(rec)
        progress(f"[{k}/{total}] {rec['detector']} {path.stem}: {rec['status']} {summary} "
                 f"({rec['seconds']:.0f} s; {60 * rate:.1f} cases/min, ETA {eta / 60:.1f} min)")

    args = [(cfg.to_dict(), i, d) for d, i in todo]
    if engine == "ray":
        for k, rec in enumerate(_ray_cases(args, workers, address), 1):
            store(rec, k)
    elif workers <= 1 or len(args) <= 1:
        for k, a in enumerate(args, 1):
            store(run_case(*a), k)
    else:
        ctx = multiprocessing.get_context("spawn")
        with ctx.Pool(min(workers, len(args)), initializer=_init_worker,
                      maxtasksperchild=MAX_CASES_PER_WORKER) as pool:
            for k, rec in enumerate(pool.imap_unordered(_run_case_star, args), 1):
                store(rec, k)
    run_s = time.perf_counter() - t_start
    return finish(cfg, out, run_s, progress, figures=figures, renders=renders, command=command)


def _one_line(rec: dict) -> str:
    if rec["status"] != "ok":
        return f"({rec.get('reason', '')[:160]})"
    rows = rec["rows"]
    if "AM+SF" in rows:
        last = max(rows["AM+SF"], key=int)
        return f"MPJPE camera {rows['camera']['mpjpe_mm']:.0f} -> AM+SF n={last} {rows['AM+SF'][last]['mpjpe_mm']:.0f} mm"
    return (f"All {rows['camera_start']['errors_mm']['All']:.0f} -> {rows['active_camera']['errors_mm']['All']:.0f} -> "
            f"{rows['touch_lidar']['errors_mm']['All']:.0f} mm")


def load_cases(cfg: RunConfig, out: pathlib.Path) -> dict[str, list[dict]]:
    recs: dict[str, list[dict]] = {}
    for d in cfg.detectors:
        recs[d] = []
        for i in cfg.indices:
            p = case_path(out, d, i, cfg.suite)
            if p.exists():
                recs[d].append(json.loads(p.read_text()))
    return recs


def versions() -> dict:
    import importlib.metadata as md

    out = {"python": platform.python_version(), "platform": platform.platform()}
    for name in ("hmr-studio", "torch", "bpy", "anny", "numpy", "scipy", "embreex", "mediapipe"):
        try:
            out[name] = md.version(name)
        except md.PackageNotFoundError:
            out[name] = None
    return out


def finish(cfg: RunConfig, out: pathlib.Path, run_s: float, progress=print, figures: bool = True,
           renders: bool = True, command: str = "") -> dict:
    """Aggregate the case records into results.json, results.md and figures (from disk, so the
    result is the same after a resume)."""
    from pipeline.evaluation import tables
    from pipeline import files
    from studio import dataset_writer as dw
    from studio.provenance import code_version, records_code

    recs = load_cases(cfg, out)
    summary = tables.summarise(cfg.suite, recs, cfg.am_rule)
    results = {
        "suite": cfg.suite, "command": command, "settings": cfg.to_dict(), "versions": versions(),
        "code": {"this_run": code_version(), "records": records_code(r for rs in recs.values() for r in rs)},
        "tables": summary["tables"], "calibration": summary["calibration"], "timing": summary["timing"],
        "counts": summary["counts"],
        "cases": summary["cases"], "time": {"this_run_s": run_s,
                                            "cases_total_s": float(sum(r.get("seconds", 0.0) for rs in recs.values() for r in rs))},
    }
    fig_dir = out / "figures"
    fig_list: list[str] = []
    if figures:
        from pipeline.evaluation import figures as figs

        fig_list += figs.suite_figures(cfg.suite, summary, recs, fig_dir)
    if renders:
        try:
            fig_list += qualitative_renders(cfg, recs, fig_dir, progress)
        except Exception as e:  # figures are extras; the numbers are written regardless
            progress(f"qualitative renders failed: {type(e).__name__}: {e}")
    results["figures"] = sorted(str(pathlib.Path(f).relative_to(out)) for f in fig_list)
    files.atomic_write_bytes(out / "results.json", dw.json_bytes(results))
    md = tables.results_markdown(cfg.suite, results)
    files.atomic_write_bytes(out / "results.md", md.encode())
    progress(f"wrote {out / 'results.json'} and {out / 'results.md'}")
    return results


# ---------------------------------------------------------------------------------------------- renders

def _score(rec: dict, suite: str) -> float:
    rows = rec["rows"]
    if suite in IMAGE_SUITES:
        return rows["AM+SF"][max(rows["AM+SF"], key=int)]["mpjpe_mm"]
    return rows["touch_lidar"]["errors_mm"]["All"]


def qualitative_renders(cfg: RunConfig, recs: dict, fig_dir: pathlib.Path, progress=print) -> list[str]:
    """Blender renders of the ground truth (grey) against the estimate (orange) for the best and
    the worst case of the first detector: the camera's own view and a view from 2.2 m."""
    from pipeline.evaluation.episodes import params_from_record
    from studio.render_compare import render_comparison

    ok = [r for r in recs.get(cfg.detectors[0], []) if r["status"] == "ok"]
    if not ok:
        return []
    ok.sort(key=lambda r: _score(r, cfg.suite))
    picks = [("best", ok[0]), ("worst", ok[-1])] if len(ok) > 1 else [("best", ok[0])]
    files = []
    for label, rec in picks:
        case, resolved, _ = _build(cfg, rec["index"])
        est = params_from_record(rec["final_ml"])
        path = fig_dir / f"{label}_{case.case_id}.png"
        render_comparison(path, resolved, _model(), est, title=f"{label}: {case.case_id} ({_score(rec, cfg.suite):.0f} mm)")
        files.append(str(path))
        progress(f"rendered {path}")
    return files


def _parse_rules(text: str, primary: str) -> tuple[str, ...]:
    """``--compare-rules`` "a,b" -> ("a", "b"): known rules, no repeats, not the primary rule."""
    from pipeline.loop.am_rules import AM_RULES

    rules = tuple(r.strip() for r in text.split(",") if r.strip())
    for r in rules:
        if r not in AM_RULES:
            raise RunError(f"--compare-rules: unknown rule {r!r}; expected some of {', '.join(AM_RULES)}")
        if r == primary:
            raise RunError(f"--compare-rules: {r!r} is already --am-rule; name the other rules only")
    if len(set(rules)) != len(rules):
        raise RunError(f"--compare-rules: a rule is named twice (got {text!r})")
    return rules


def _check_selection(cfg: RunConfig) -> None:
    """``--indices`` / ``--exclude``: every named index is a case of the suite, and some case is left."""
    if cfg.select is None and cfg.exclude is None:
        return
    full = dataclasses.replace(cfg, select=None, exclude=None, every=None, limit=None).indices
    known = set(full)
    for spec, option in ((cfg.select, "--indices"), (cfg.exclude, "--exclude")):
        if spec is None:
            continue
        bad = [i for i in parse_index_spec(spec, option) if i not in known]
        if bad:
            size = "--quick's cases" if cfg.quick else f"cases {min(full)}..{max(full)}"
            raise RunError(f"{option}: {bad[0]} is not a case of the {cfg.suite} suite ({size}; got {spec!r})")
    if not cfg.indices:
        raise RunError(f"--indices/--exclude: no case is left (got --indices {cfg.select!r}, --exclude {cfg.exclude!r})")


def main_evaluate(args) -> int:
    """The CLI's ``evaluate`` command (arguments from ``studio.cli``)."""
    from pipeline.evaluation.cases import SUITES
    from pipeline.files import OutputDirError

    if args.suite not in SUITES:
        print(f"hmr-studio: error: evaluate: unknown suite {args.suite!r}; expected one of {', '.join(SUITES)}",
              file=sys.stderr)
        return 2
    dets = tuple(DETECTORS) if args.detector == "both" else (args.detector,)
    try:
        if args.workers < 1:
            raise RunError(f"--workers: must be >= 1 (got {args.workers})")
        if args.num_samples < 2:
            raise RunError(f"--num-samples: must be >= 2 (got {args.num_samples})")
        if args.limit is not None and args.limit < 1:
            raise RunError(f"--limit: must be >= 1 (got {args.limit})")
        every = getattr(args, "every", None)
        if every is not None and every < 1:
            raise RunError(f"--every: must be >= 1 (got {every})")
        if args.seed < 0:
            raise RunError(f"--seed: must be >= 0 (got {args.seed})")
        select, exclude = getattr(args, "indices", None), getattr(args, "exclude", None)
        if args.touches < 0:
            raise RunError(f"--touches: must be >= 0 (got {args.touches})")
        engine = getattr(args, "engine", "local")
        if engine not in ("local", "ray"):
            raise RunError(f"--engine: must be local or ray (got {engine!r})")
        if getattr(args, "address", None) is not None and engine != "ray":
            raise RunError(f"--address: needs --engine ray (got {args.address!r})")
        if engine == "ray":
            try:
                import ray  # noqa: F401
            except ImportError:
                raise RunError("--engine: ray is not installed; pip install 'hmr-studio[ray]' (got 'ray')") from None
        from pipeline.loop.registry import DETECTORS as REGISTERED, ESTIMATORS, RegistryError

        try:
            for d in dets:
                REGISTERED.check(d)
        except RegistryError as e:
            raise RunError(f"--detector {args.detector}: {e}") from None
        try:
            ESTIMATORS.check(args.estimator)
        except RegistryError as e:
            raise RunError(f"--estimator {args.estimator}: {e}") from None
        cases = getattr(args, "cases", None)
        if cases is not None and args.suite not in SIZED_SUITES:
            raise RunError(f"--cases: only the {', '.join(SIZED_SUITES)} suites have a size to choose (the robot "
                           f"suite is its poses x starts: --all-starts) (got {cases} for {args.suite!r})")
        if cases is not None and not 1 <= cases <= 100_000:
            raise RunError(f"--cases: must be in 1..100000 (got {cases})")
        am_rule = getattr(args, "am_rule", "argmax")
        compare = _parse_rules(getattr(args, "compare_rules", "") or "", am_rule)
        if compare and args.suite not in IMAGE_SUITES:
            raise RunError(f"--compare-rules: only the occlusion suites compare rules on the same posterior; run "
                           f"the episode suites once per --am-rule (got {args.compare_rules!r} for {args.suite!r})")
        from pipeline.loop.registry import estimator_model_id

        cfg = RunConfig(args.suite, args.quick, dets, args.seed, args.num_samples, args.touches, args.all_starts,
                        args.limit, args.estimator, am_rule, compare, cases, estimator_model_id(args.estimator),
                        getattr(args, "support", "map"), every, select, exclude, _torch_device(args))
        _check_selection(cfg)
        check_out_dir(args.out, cfg)
    except (RunError, OutputDirError) as e:
        print(f"hmr-studio: error: {e}", file=sys.stderr)
        return 2
    t0 = time.perf_counter()

    def progress(msg: str) -> None:
        print(f"[{time.perf_counter() - t0:7.1f} s] {msg}", flush=True)

    results = run_suite(cfg, pathlib.Path(args.out), args.workers, progress, figures=not args.no_figures,
                        renders=not args.no_figures, command="hmr-studio " + " ".join(sys.argv[1:]),
                        engine=getattr(args, "engine", "local"), address=getattr(args, "address", None),
                        retry_failed=getattr(args, "retry_failed", False))
    from pipeline.evaluation.tables import headline

    print(headline(cfg.suite, results))
    c = results["counts"]
    return 0 if all(v.get("failed", 0) == 0 for v in c.values()) else 1
