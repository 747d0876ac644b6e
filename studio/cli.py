"""``hmr-studio``: the one command line, composing pipeline/ (specs, body, ground truth) and studio/ (Blender).

Bad input (scene file, --view, --seed, a flag, an --out folder that is not the command's own, one in
use by another run) is reported as one line ``hmr-studio: error: ...`` naming the flag or file, the
key and the value, with exit code 2, before anything is written. A run that fails while writing
(a full disk, a read-only file system) is one line naming the path, exit code 1, and leaves only
whole files. Every writing command claims its ``--out`` through ``pipeline.files.claim_output_dir``
(docs/conventions.md, "Output folders"). Blender is imported only after validation.
"""
from __future__ import annotations

import argparse
import dataclasses
import hashlib
import math
import pathlib
import sys
import time

from pipeline.loop.registry import DEFAULT_ESTIMATOR

EXIT_BAD_INPUT = 2
EXIT_FAILED = 1
EXIT_INTERRUPTED = 130  # 128 + SIGINT, as a shell reports a command stopped by Ctrl-C
RESUMABLE = ("render", "evaluate", "generate", "train-estimator")  # rerun with the same arguments to go on
MAX_SAMPLES = 4096        # Cycles samples per pixel (RenderSpec's bound)
MAX_TOUCHES = 20          # touches per episode (generate's touch_contacts bound)
MAX_POSE_SAMPLES = 4096   # pose samples S of an episode


class UsageError(ValueError):
    pass


def _error(message) -> None:
    """The project's one line on stderr."""
    text = " ".join(str(message).split())
    print(f"hmr-studio: error: {text}", file=sys.stderr)


class _Parser(argparse.ArgumentParser):
    """argparse with the project's one-line errors (exit code 2) instead of usage + error."""

    def error(self, message):
        self.exit(EXIT_BAD_INPUT, f"hmr-studio: error: {' '.join(str(message).split())}\n")


_VIEW_KEYS = {"name": "name", "az": "azimuth_deg", "azimuth": "azimuth_deg", "h": "height_m", "height": "height_m",
              "d": "distance_m", "distance": "distance_m", "look_at": "look_at"}


def _view_error(e, text: str) -> UsageError:
    """A scene-spec error about one ``--view``, as the flag's own one line (the key without ``views[i].``)."""
    import re

    from pipeline.parsing import short_repr

    key = getattr(e, "key", None)
    if key is None:
        return UsageError(f"--view {short_repr(text)}: {e}")
    key = re.sub(r"^views\[\d+\]\.", "", key)
    return UsageError(f"--view {short_repr(text)}: {key}: {e.reason} (got {short_repr(e.value)})")


def parse_view(text: str):
    """``--view az=45,h=1.2,d=0.7[,name=N][,look_at=Joint]`` -> ViewSpec (validated)."""
    from pipeline.scene.spec import SpecError, ViewSpec, parse_scene

    fields: dict = {}
    if not text.strip():
        raise UsageError(f"--view: empty; expected key=value pairs, keys {', '.join(sorted(set(_VIEW_KEYS)))}")
    for item in filter(None, text.split(",")):
        if "=" not in item:
            raise UsageError(f"--view: expected key=value, keys {', '.join(sorted(set(_VIEW_KEYS)))} (got {item!r})")
        k, v = (s.strip() for s in item.split("=", 1))
        if k not in _VIEW_KEYS:
            raise UsageError(f"--view: unknown key {k!r}; expected one of {', '.join(sorted(set(_VIEW_KEYS)))} (got {text!r})")
        key = _VIEW_KEYS[k]
        if key in fields:
            raise UsageError(f"--view: {k} given twice (got {text!r})")
        if key in ("name", "look_at"):
            fields[key] = v
        else:
            try:
                fields[key] = float(v)
            except ValueError:
                raise UsageError(f"--view: {k} must be a number (got {v!r})") from None
    if "name" not in fields:
        fields["name"] = "az{:03.0f}_h{:.2f}_d{:.2f}".format(
            fields.get("azimuth_deg", 0.0) % 360, fields.get("height_m", ViewSpec.height_m), fields.get("distance_m", ViewSpec.distance_m)
        )
    # validate through the same rules as a scene file (the room's bounds: once merged, _spec_from_args)
    try:
        spec = parse_scene({"views": [fields]}, source="--view")
    except SpecError as e:
        raise _view_error(e, text) from None
    return spec.views[0]


def _scene_source(name_or_path: str) -> str:
    from pipeline.scene.spec import SCENES_DIR

    p = pathlib.Path(name_or_path)
    return str(p) if p.suffix or p.exists() else str(SCENES_DIR / f"{name_or_path}.yaml")


def _spec_from_args(args):
    """The scene of ``--scene`` with ``--seed``, ``--view``, ``--engine``, ``--samples`` applied, all
    checked; returns (spec, the names of the ``--view`` views)."""
    from pipeline.scene.spec import MAX_SEED, SpecError, check_scene, load_scene

    spec = load_scene(args.scene)
    if args.seed is not None:
        if not 0 <= args.seed <= MAX_SEED:
            raise UsageError(f"--seed: must be >= 0 and < 2**63 (got {args.seed})")
        spec = dataclasses.replace(spec, seed=args.seed)
    extra_names: list[str] = []
    if args.view:
        extra = tuple(parse_view(v) for v in args.view)
        names = [v.name for v in spec.views]
        for v in extra:
            if v.name in names:
                raise UsageError(f"--view: view name {v.name!r} already exists (got {v.name!r})")
            names.append(v.name)
        first = len(spec.views)
        spec = dataclasses.replace(spec, views=spec.views + extra)
        try:
            check_scene(spec, "--view", first_view=first)  # inside this scene's room
        except SpecError as e:
            i = int(e.key.split("]")[0].split("[")[1]) - first if e.key and e.key.startswith("views[") else 0
            raise _view_error(e, args.view[max(i, 0)]) from None
        extra_names = [v.name for v in extra]
    render = spec.render
    if args.engine:
        render = dataclasses.replace(render, engine=args.engine)
    if args.samples is not None:
        if not 1 <= args.samples <= MAX_SAMPLES:
            raise UsageError(f"--samples: must be >= 1 and <= {MAX_SAMPLES} (got {args.samples})")
        render = dataclasses.replace(render, samples=args.samples)
    return dataclasses.replace(spec, render=render), extra_names


def _blame(e, source: str, names, flag: str):
    """A scene error about a view a flag added (``--view``, the demo's start view) names the flag,
    not the scene file: ``<flag>: views[<name>]: ...``; any other error is returned unchanged."""
    msg = str(e)
    for n in names:
        prefix = f"{source}: views[{n}]"
        if msg.startswith(prefix):
            return UsageError(f"{flag}: {msg[len(source) + 2:]}")
    return e


def _resolve(spec, model, source: str, blame: dict, simulate_blanket: bool = True):
    """``build_resolved`` with errors about flag-made views blamed on their flag (``blame``: flag -> names)."""
    from pipeline.scene.spec import SpecError
    from studio.scene_build import build_resolved

    try:
        return build_resolved(spec, model, source, simulate_blanket=simulate_blanket)
    except SpecError as e:
        for flag, names in blame.items():
            b = _blame(e, source, names, flag)
            if b is not e:
                raise b from None
        raise


def _check_point_in_room(spec, point, flag: str, text: str) -> None:
    """``point`` (world xyz) must lie inside the scene's room (centred on human.position)."""
    sx, sy = spec.room.size
    px, py = spec.human.position
    x, y, z = (float(c) for c in point)
    if not (abs(x - px) <= sx / 2 and abs(y - py) <= sy / 2 and 0.0 <= z <= spec.room.wall_height):
        raise UsageError(f"{flag}: must lie inside the room: x in [{px - sx / 2:g}, {px + sx / 2:g}], y in "
                         f"[{py - sy / 2:g}, {py + sy / 2:g}], z in [0, {spec.room.wall_height:g}] m (got {text!r})")


def _gt_record(resolved, model) -> dict:
    from pipeline.body import skeleton
    from pipeline.scene.placement import penetration_depth, support_gap

    p = resolved.params
    body = resolved.body
    d = p.to_dict(0)
    verts = resolved.human_vertices
    return {
        "scene": resolved.spec.name,
        "seed": resolved.spec.seed,
        "pose_name": resolved.pose_name,
        "units": "metres; angles in radians (pose_deg in degrees); world Z-up",
        "pose": d["pose"],
        "pose_deg": {k: [math.degrees(a) for a in v] for k, v in d["pose"].items()},
        "pose_joint_bones": skeleton.POSE_JOINTS,
        "global_orient": d["global_orient"],
        "world_from_body_rotation": resolved.placement.rotation.tolist(),
        "transl": [float(x) for x in resolved.placement.translation],
        "phenotype": d["phenotype"],
        "joints3d": {n: [float(x) for x in j] for n, j in skeleton.joints_by_name(body.joints[0]).items()},
        "keypoints3d": {n: [float(x) for x in body.keypoints[0, i]] for i, n in enumerate(skeleton.COCO_KEYPOINT_NAMES)},
        "placement": {
            "support": resolved.placement.support,
            "support_height_m": resolved.placement.support_height,
            "support_gap_m": support_gap(verts, model.vertex_parts, resolved.placement),
            "penetration_m": penetration_depth(verts, resolved.placement),
            "furniture": [
                {"name": b.name, "center": list(b.center), "size": list(b.size), "yaw_rad": b.yaw_rad}
                for b in resolved.placement.furniture
            ],
        },
        "mesh": {"file": "human.ply", "num_vertices": int(len(verts)), "num_faces": int(len(model.faces))},
    }


RENDER_TOP_FILES = ("scene.yaml", "gt.json", "human.ply", "robot.json", "lidar.npz", "touch.json", "assist.json")


def check_render_device(render_spec, source: str) -> None:
    """``render.device: gpu`` where Cycles finds no GPU: one line (UsageError), before any folder is
    claimed. (``auto`` falls back to the CPU; the Workbench ignores the device.)"""
    if render_spec.engine != "cycles" or render_spec.device != "gpu":
        return
    from studio import render as render_mod

    try:
        render_mod.choose_device("gpu")
    except RuntimeError as e:
        raise UsageError(f"{source}: {e}") from None


def cmd_render(args) -> int:
    from pipeline import files
    from pipeline.scene.spec import SpecError, dump_scene

    try:
        files.check_output_dir(args.out, "render")  # "", a file, a dangling link, a foreign folder: before any work
        spec, extra = _spec_from_args(args)
        touch_target = parse_vector(args.touch, "--touch") if args.touch else None
        touch_approach = parse_vector(args.approach, "--approach", unit=True) if args.approach else None
        if touch_approach is not None and touch_target is None:
            raise UsageError(f"--approach: needs --touch (got {args.approach!r})")
        if touch_target is not None and not spec.robot.enabled:
            raise UsageError(f"--touch: the scene has no robot (robot.enabled is false) (got {args.touch!r})")
        if touch_target is not None:
            _check_point_in_room(spec, touch_target, "--touch", args.touch)
        check_render_device(spec.render, _scene_source(args.scene))
        from pipeline.body.model import BodyModel

        model = BodyModel()
        resolved = _resolve(spec, model, _scene_source(args.scene), {"--view": extra})
        scene_text = dump_scene(resolved.spec)
        # the marker first, the lock for the run's lifetime; another scene's folder is refused
        claim = files.claim_output_dir(args.out, "render", hashlib.sha256(scene_text.encode()).hexdigest())
    except (SpecError, UsageError, files.OutputDirError) as e:
        _error(e)
        return EXIT_BAD_INPUT

    with claim:
        return _render_into(claim, args, resolved, model, scene_text, touch_target, touch_approach)


def _render_into(claim, args, resolved, model, scene_text, touch_target, touch_approach) -> int:
    from pipeline import files
    from pipeline.scene.spec import to_dict
    from studio import dataset_writer as dw
    from studio.world import BlenderWorld

    out = claim.path
    names = {v.name for v in resolved.spec.views}
    # what a killed run of this folder left: partial view folders and temporary files, nothing else
    n_partial = claim.remove_partials(out, lambda t: t in RENDER_TOP_FILES)
    n_partial += claim.remove_partials(out / "views", lambda t: t in names)
    if n_partial:
        print(f"removed {n_partial} partial files of a killed run")
    files.atomic_write_bytes(out / "scene.yaml", scene_text.encode())
    files.atomic_write_bytes(out / "gt.json", dw.json_bytes(_gt_record(resolved, model)))
    files.atomic_write_bytes(out / "human.ply", dw.ply_bytes(resolved.human_vertices, model.faces, model.vertex_parts))

    if "blanket" in resolved.extras:
        st = resolved.extras["blanket"]
        cached = " (cached)" if st.get("cached") else ""
        print(f"blanket: {st['seconds']['total']:.1f} s simulation{cached}, max penetration into the body "
              f"{1000 * st['before_fix']['max_penetration_m']:.1f} mm before the fix, "
              f"{1000 * st['after_fix']['max_penetration_m']:.1f} mm after")
    todo = [v for v in resolved.spec.views if not dw.view_complete(out / "views" / v.name)]
    for v in resolved.spec.views:
        if v not in todo:
            print(f"view {v.name}: already complete, kept")
    robot_files = resolved.robot is not None and not all(
        (out / f).exists() for f in ["robot.json", "lidar.npz"] + (["touch.json"] if touch_target is not None else [])
        + (["assist.json"] if resolved.spec.assist.enabled else [])
    )
    if not todo and not robot_files:
        return 0
    world = BlenderWorld(resolved, model)
    joints = resolved.body.joints[0].double().numpy()
    kps = resolved.body.keypoints[0].double().numpy()
    for v in todo:
        obs = world.observe_view(v.name)
        labels = dw.view_labels(v.name, obs, joints, kps, to_dict(v))
        dw.write_view(out / "views", v.name, obs, labels)
        n_in = int(obs.joints.in_frame.sum())
        print(
            f"view {v.name}: rgb {obs.timings['rgb']:.2f} s, gt {obs.timings['gt']:.2f} s, "
            f"{n_in}/{len(joints)} joints in frame, {int(obs.vertex_visibility.sum())} vertices visible"
        )
    if resolved.robot is not None:
        _write_robot_outputs(out, resolved, world, touch_target, touch_approach, args.touch_base)
    print(f"wrote {out}")
    return 0


def parse_vector(text: str, flag: str, unit: bool = False):
    """``X,Y,Z`` -> (3,) float array; ``unit`` normalises it (and rejects zero)."""
    import numpy as np

    parts = [p.strip() for p in text.split(",")]
    try:
        v = np.array([float(p) for p in parts], dtype=np.float64)
    except ValueError:
        raise UsageError(f"{flag}: expected three numbers X,Y,Z (got {text!r})") from None
    if v.shape != (3,) or not np.all(np.isfinite(v)):
        raise UsageError(f"{flag}: expected three finite numbers X,Y,Z (got {text!r})")
    if unit:
        n = float(np.linalg.norm(v))
        if n < 1e-9:
            raise UsageError(f"{flag}: must not be the zero vector (got {text!r})")
        v = v / n
    return v


def _default_approach(resolved, state, target):
    """Into the body along the nearest human vertex normal, if the target is on the person
    (within 5 cm); else horizontally from the robot's base towards the target."""
    import numpy as np
    import trimesh

    verts = resolved.human_vertices
    d = np.linalg.norm(verts - target, axis=1)
    i = int(np.argmin(d))
    if d[i] < 0.05:
        mesh = trimesh.Trimesh(verts, resolved.meshes[resolved.human_index].faces, process=False)
        return -np.asarray(mesh.vertex_normals[i], dtype=np.float64)
    a = np.array([target[0] - state.base[0], target[1] - state.base[1], 0.0])
    return a / max(np.linalg.norm(a), 1e-9)


def _write_robot_outputs(out, resolved, world, touch_target, touch_approach, touch_base="free") -> None:
    """robot.json (every view's robot state), lidar.npz (a scan from the first view's base pose,
    with the leg detector's result), touch.json (--touch) and assist.json (standing aid)."""
    import numpy as np

    from pipeline.robot import BASE_DOFS
    from pipeline.sensing.leg_detector import detect_legs
    from pipeline.scene.robot_views import assist_trajectory, robot_record
    from pipeline import files
    from studio import dataset_writer as dw

    spec = resolved.spec
    first = spec.views[0].name
    state0 = resolved.robot_states[first]
    record = {"views": {v.name: robot_record(resolved, v.name) for v in spec.views}, "scan_view": first}
    files.atomic_write_bytes(out / "robot.json", dw.json_bytes(record))

    rng = np.random.default_rng([spec.seed, 11])
    scan = world.scan(rng, state0)
    legs = detect_legs(scan)
    arrays = scan.to_npz_dict()
    arrays["leg_mask"] = legs.leg_mask
    arrays["leg_centers_world"] = np.array([c.center_world for c in legs.clusters if c.accepted]).reshape(-1, 3)
    arrays["cluster_confidence"] = np.array([c.confidence for c in legs.clusters])
    arrays["cluster_diameter_m"] = np.array([c.diameter_m for c in legs.clusters])
    arrays["cluster_accepted"] = np.array([c.accepted for c in legs.clusters], dtype=bool)
    files.atomic_write_bytes(out / "lidar.npz", dw.npz_bytes(arrays))
    n_acc = int(sum(c.accepted for c in legs.clusters))
    print(f"lidar: {int(scan.valid.sum())}/{len(scan.ranges)} returns, {len(legs.clusters)} clusters, "
          f"{n_acc} legs accepted ({int(legs.leg_mask.sum())} leg points)")

    if touch_target is not None:
        approach = touch_approach if touch_approach is not None else _default_approach(resolved, state0, touch_target)
        arm = tuple(resolved.robot.config.touch_free_joints)
        free = arm if touch_base == "fixed" else BASE_DOFS + arm
        contact, ik = world.touch(touch_target, approach, np.random.default_rng([spec.seed, 12]), state=state0,
                                  free_joints=free)
        rec = {"target": touch_target.tolist(), "approach_requested": approach.tolist(), "touch_base": touch_base,
               "free_joints": list(free), "contact": contact.to_dict(), "ik": {
            "success": ik.success, "reason": ik.reason, "joints": dict(ik.state.joints),
            "base": list(ik.state.base), "position_error_m": ik.position_error_m,
            "angle_error_rad": ik.angle_error_rad}}
        files.atomic_write_bytes(out / "touch.json", dw.json_bytes(rec))
        print(f"touch: {'contact' if contact.success else 'failed'} ({contact.reason or 'ok'})")

    if spec.assist.enabled:
        waypoints, approach = assist_trajectory(resolved)
        rng = np.random.default_rng([spec.seed, 13])
        touches = []
        # the hand supports the person: the base may drive (x, y, yaw) while the arm follows the path
        free = BASE_DOFS + tuple(resolved.robot.config.touch_free_joints)
        for k, w in enumerate(waypoints):
            contact, ik = world.touch(w + spec.touch.standoff_m * approach, approach, rng, state=state0, free_joints=free)
            touches.append({"waypoint": k, "palm_target": w.tolist(), "contact": contact.to_dict(),
                            "ik_success": ik.success, "ik_reason": ik.reason,
                            "base": list(ik.state.base), "joints": dict(ik.state.joints)})
        files.atomic_write_bytes(out / "assist.json", dw.json_bytes({"approach": approach.tolist(), "touches": touches}))
        ok = sum(t["contact"]["success"] for t in touches)
        print(f"assist: {ok}/{len(touches)} waypoints touched the person along the lifting trajectory")


def cmd_demo(args) -> int:
    """The default scenario end to end: start view, estimate, active camera, touches, LiDAR, fusion.

    Every flag is checked (and the scene resolved, the start view solved) before ``--out`` is
    claimed, so a bad flag is its own one line and creates nothing."""
    from pipeline import files
    from pipeline.loop.episode import EpisodeOptions, episode_spec, set_up_episode
    from pipeline.loop.registry import RegistryError
    from pipeline.scene.spec import CAMERA_CLEARANCE_M, SpecError

    t_start = time.perf_counter()
    background = None  # the report's renderer (a child process), once started
    try:
        files.check_output_dir(args.out, "demo")
        if not 0 <= args.start < 8:
            raise UsageError(f"--start: must be 0..7 (one of the 8 positions at 45 deg) (got {args.start})")
        if not 0 <= args.touches <= MAX_TOUCHES:
            raise UsageError(f"--touches: must be >= 0 and <= {MAX_TOUCHES} (got {args.touches})")
        if not 2 <= args.num_samples <= MAX_POSE_SAMPLES:
            raise UsageError(f"--num-samples: must be >= 2 and <= {MAX_POSE_SAMPLES} (got {args.num_samples})")
        spec, extra = _spec_from_args(args)
        ceiling = spec.room.wall_height - CAMERA_CLEARANCE_M
        if not (math.isfinite(args.start_height) and 0 < args.start_height <= ceiling):
            raise UsageError(f"--start-height: must be > 0 and <= {ceiling:g} m (under the ceiling) "
                             f"(got {args.start_height})")
        spec = episode_spec(spec, args.start, args.start_height)
        start_name = spec.views[0].name
        from pipeline.loop.registry import DETECTORS, ESTIMATORS

        for flag, reg, name in (("--detector", DETECTORS, args.detector), ("--estimator", ESTIMATORS, args.estimator)):
            try:
                reg.check(name)  # before anything heavy: a missing extra or missing weights is one line
            except RegistryError as e:
                raise UsageError(f"{flag} {name}: {e}") from None
        options = EpisodeOptions(detector=args.detector, estimator=args.estimator, num_samples=args.num_samples,
                                 touches=args.touches, touch_base=args.touch_base, am_rule=args.am_rule,
                                 support=args.support, torch_device=resolved_torch_device(args.torch_device))
        from pipeline.body.model import BodyModel
        from studio import world as worlds

        # the report's RGB: rendered in a child process during the loop, which starts now (its
        # imports overlap this process's set-up) and is sent the scene once it is resolved
        pixels = worlds.needs_pixels(args.detector)
        background = worlds.BackgroundRenderer() if not pixels and args.background_render else None
        model = BodyModel()
        resolved = _resolve(spec, model, _scene_source(args.scene), {"--view": extra, "--start-height": [start_name]})
        t0 = time.perf_counter()

        def progress(msg: str) -> None:
            print(f"[{time.perf_counter() - t0:6.1f} s] {msg}", flush=True)

        try:
            setup = set_up_episode(resolved, model, options, progress=progress)
        except RegistryError as e:
            raise UsageError(f"--detector {args.detector} / --estimator {args.estimator}: {e}") from None
        claim = files.claim_output_dir(args.out, "demo")  # the marker first; the lock for the run's lifetime
    except (SpecError, UsageError, RegistryError, files.OutputDirError) as e:
        if background is not None:
            background.close()
        _error(e)
        return EXIT_BAD_INPUT
    except BaseException:
        if background is not None:
            background.close()
        raise

    from pipeline.evaluation.report import write_episode_report

    with claim:
        out = claim.path
        # a detector that reads no pixels runs on ray casts alone; the figures' RGB is rendered in the
        # child process while the loop runs (each capture sent as it is made), or after the loop
        if not pixels:
            engine = resolved.spec.render.engine if args.engine else "workbench"
            figure_spec = dataclasses.replace(resolved.spec, render=dataclasses.replace(resolved.spec.render,
                                                                                       engine=engine))
            figures = dataclasses.replace(resolved, spec=figure_spec)
            if background is not None:
                background.set_scene(figures)
        world = worlds.BlenderWorld(resolved, model) if pixels else worlds.RecordingSimWorld(
            resolved, model, on_capture=None if background is None else background.submit)
        try:
            episode = setup.run(world)
        except BaseException:
            if background is not None:
                background.close()
            raise
        finally:
            if hasattr(setup.detector, "close"):
                setup.detector.close()  # BlazePose's graph threads would otherwise keep the process alive
        if background is not None:
            progress(f"collecting the report's {len(world.captures)} views ({engine}, rendered during the loop)")
            t = background.collect(world.captures, model)
            if t["fallback"]:
                progress(f"{t['fallback']}; rendered them here")
        elif not pixels:
            progress(f"rendering the report's {len(world.captures)} views ({engine})")
            worlds.render_captures(figures, model, world.captures)
        progress("writing the report")
        meta = {"scene": resolved.spec.name, "seed": resolved.spec.seed, "detector": args.detector, "start": args.start,
                "start_height_m": args.start_height, "touches": args.touches, "num_samples": args.num_samples,
                "touch_base": args.touch_base, "estimator": args.estimator, "am_rule": args.am_rule,
                "support": args.support, "torch_device": options.torch_device,
                "command": "hmr-studio " + " ".join(sys.argv[1:])}
        metrics = write_episode_report(out, episode, resolved.body.joints[0].double().numpy(), resolved.human_vertices,
                                       meta, time.perf_counter() - t_start)
    first, last = metrics["stages"][0], metrics["stages"][-1]
    print(f"all-joint error: {first['errors_mm']['All']:.0f} mm initial -> {last['errors_mm']['All']:.0f} mm final "
          f"(MPJPE {first['mpjpe_mm']:.0f} -> {last['mpjpe_mm']:.0f} mm, PA-MPJPE {first['pa_mpjpe_mm']:.0f} -> "
          f"{last['pa_mpjpe_mm']:.0f} mm); wrote {out}")
    return 0


def cmd_validate(args) -> int:
    """Everything ``render`` checks before it writes (the scene file, every flag, the robot's camera
    IK for every view), without writing anything."""
    from pipeline.scene.spec import SpecError

    try:
        spec, extra = _spec_from_args(args)
        from pipeline.body.model import BodyModel

        _resolve(spec, BodyModel(), _scene_source(args.scene), {"--view": extra}, simulate_blanket=False)
    except (SpecError, UsageError) as e:
        _error(e)
        return EXIT_BAD_INPUT
    print(f"{args.scene}: ok")
    return 0


def cmd_evaluate(args) -> int:
    from studio.evaluate import main_evaluate

    return main_evaluate(args)


def cmd_list(args) -> int:
    from pipeline.scene.spec import preset_names

    print("scene presets:", ", ".join(preset_names()))
    from pipeline.body import pose_library

    lib = pose_library.load_pose_library()
    for name, entry in lib.items():
        print(f"  {name:32s} {entry.description}")
    return 0


def _am_rule_arg(p) -> None:
    from pipeline.loop.am_rules import AM_RULES, DEFAULT_AM_RULE

    p.add_argument("--am-rule", choices=AM_RULES, default=DEFAULT_AM_RULE,
                   help="active-measurement rule (docs/active_measurement.md): information (expected reduction of "
                        "the joints' variance), argmax (the paper's argmax sigma), paper-code (the released code's "
                        "softmax)")


def _torch_device_arg(p) -> None:
    p.add_argument("--torch-device", default="cpu", metavar="cpu|cuda[:N]|auto",
                   help="where the estimator and sensor fusion compute (torch): cpu (the default: the numbers "
                        "committed in results/), cuda (a CUDA GPU; refused where torch sees none) or auto (a GPU "
                        "where there is one, else the CPU); the rest of the loop stays on the CPU. Check a GPU "
                        "machine first with benchmarks/gpu_check.py")


def resolved_torch_device(text: str) -> str:
    """``--torch-device``'s device as a string ("cpu", "cuda", "cuda:1"; auto resolved), or UsageError."""
    from pipeline.body.device import DeviceError, torch_device

    try:
        return str(torch_device(text))
    except DeviceError as e:
        raise UsageError(f"--torch-device: {e}") from None


def _support_arg(p) -> None:
    p.add_argument("--support", choices=("map", "floor"), default="map",
                   help="what the estimator is told about the person's support: map (the floor under a standing "
                        "person, the seat's or mattress's height from the map under a sitting or lying one; "
                        "the default) or floor (only the floor: the runs before session 8)")


def _registry_names(kind: str) -> list[str]:
    from pipeline.loop.registry import DETECTORS, ESTIMATORS

    return {"detector": DETECTORS, "estimator": ESTIMATORS}[kind].names()


def build_parser() -> argparse.ArgumentParser:
    p = _Parser(prog="hmr-studio", description=__doc__.splitlines()[0])
    sub = p.add_subparsers(dest="command", required=True)

    def scene_args(sp):
        sp.add_argument("--scene", default="standing", help="preset name or scene YAML file (default: standing)")
        sp.add_argument("--seed", type=int, default=None, help="overrides the scene's seed")
        sp.add_argument("--view", action="append", default=[], metavar="az=DEG,h=M,d=M[,name=N][,look_at=JOINT]",
                        help="add a view (repeatable)")
        sp.add_argument("--engine", choices=("cycles", "workbench"), default=None,
                        help="RGB engine (demo with a detector that reads no pixels: the report's figures, "
                             "rendered after the loop, default workbench)")
        sp.add_argument("--samples", type=int, default=None, help="Cycles samples per pixel")

    r = sub.add_parser("render", help="build a scene in Blender and write renders with exact ground truth")
    scene_args(r)
    r.add_argument("--out", required=True, help="output directory (re-running resumes unfinished views)")
    r.add_argument("--touch", default=None, metavar="X,Y,Z", help="touch this world point with the palm (writes touch.json)")
    r.add_argument("--touch-base", choices=("free", "fixed"), default="free",
                   help="free: the base may drive for the touch (the images are taken); fixed: only the arm moves")
    r.add_argument("--approach", default=None, metavar="AX,AY,AZ",
                   help="touch approach direction (default: into the body along its normal)")
    r.set_defaults(func=cmd_render)
    v = sub.add_parser("validate", help="check a scene file without rendering")
    scene_args(v)
    v.set_defaults(func=cmd_validate)
    d = sub.add_parser("demo", help="the closed loop end to end: estimate, active camera, touch, LiDAR, fusion; a report")
    scene_args(d)
    d.add_argument("--out", required=True, help="output directory (metrics.json, report.md, figures)")
    d.add_argument("--detector", choices=_registry_names("detector"), default="simulated")
    d.add_argument("--start", type=int, default=0, help="start position 0..7 (azimuth 45 deg x K around the person)")
    d.add_argument("--start-height", type=float, default=1.0, help="start camera height [m]")
    d.add_argument("--estimator", choices=_registry_names("estimator"), default=DEFAULT_ESTIMATOR,
                   help="the pose estimator (learned-flowprior, the default since session 19: the second flow's mode "
                        "refined by the fit with the flow's density as a prior, learned-converged on a bed or beyond 1.75 m; "
                        "learned-converged: the first flow, its mode refined by the fit run to convergence, the default "
                        "in sessions 15-18; fit: the optimisation fit from two yaw guesses)")
    d.add_argument("--touches", type=int, default=3, help="number of touches")
    d.add_argument("--num-samples", type=int, default=64, help="pose samples S")
    d.add_argument("--no-background-render", dest="background_render", action="store_false",
                   help="render the report's RGB after the loop in this process (default: in a child process "
                        "while the loop runs; the same images)")
    d.add_argument("--touch-base", choices=("fixed", "free"), default="free",
                   help="free: the base may drive for a touch once the image is taken; fixed: the arm only")
    _am_rule_arg(d)
    _support_arg(d)
    _torch_device_arg(d)
    d.set_defaults(func=cmd_demo)
    e = sub.add_parser("evaluate", help="run an evaluation suite (the paper's tables on exact ground truth)")
    e.add_argument("suite", help="occlusion | occlusion-far | robot | blanket | standing-aid")
    e.add_argument("--out", required=True, help="output directory (results.json, results.md, figures; reruns resume)")
    e.add_argument("--quick", action="store_true", help="a small subset that runs in minutes (CI)")
    e.add_argument("--detector", choices=_registry_names("detector") + ["both"], default="simulated",
                   help="a registered detector, or both built-in ones (simulated and blazepose)")
    e.add_argument("--workers", type=int, default=1, help="worker processes (one torch thread each)")
    e.add_argument("--seed", type=int, default=0, help="the suite's seed (cases, noise, samples)")
    e.add_argument("--num-samples", type=int, default=64, help="pose samples S")
    e.add_argument("--touches", type=int, default=3, help="touches per episode (episode suites)")
    e.add_argument("--estimator", choices=_registry_names("estimator"), default=DEFAULT_ESTIMATOR,
                   help="the pose estimator (learned-flowprior, the default since session 19: the second flow's mode "
                        "refined by the fit with the flow's density as a prior, learned-converged on a bed or beyond 1.75 m; "
                        "learned-converged: the first flow, its mode refined by the fit run to convergence, the default "
                        "in sessions 15-18; fit: the optimisation fit from two yaw guesses)")
    e.add_argument("--all-starts", action="store_true", help="robot suite: every pose from all 8 starts")
    e.add_argument("--limit", type=int, default=None, help="only the first N cases")
    e.add_argument("--every", type=int, default=None, metavar="K",
                   help="only every K-th case (0, K, 2K, ...; before --limit): a subset that spans the suite "
                        "(robot: K = 9 also cycles the 8 starts)")
    e.add_argument("--indices", default=None, metavar="SPEC",
                   help="only these case indices: comma-separated indices and ranges a:b[:k] (e.g. 0:160:2 or "
                        "0,4,11); a selection like --every: the same cases, so a run may grow to the whole suite later")
    e.add_argument("--exclude", default=None, metavar="SPEC", help="leave out these case indices (the syntax of --indices)")
    e.add_argument("--cases", type=int, default=None, metavar="N",
                   help="occlusion, occlusion-far, blanket, standing-aid: the suite's size (default 100; 8 for blanket and "
                        "standing-aid); case i is the same in any size, so a run may grow")
    e.add_argument("--compare-rules", default="", metavar="RULE[,RULE]",
                   help="occlusion: further AM rules (argmax, paper-code, information) whose AM rows are computed on "
                        "the same camera posterior, RM draw and noise as --am-rule's, with paired differences")
    e.add_argument("--no-figures", action="store_true", help="numbers only (no plots, no Blender renders)")
    e.add_argument("--retry-failed", action="store_true",
                   help="resuming: run again the cases whose records say they failed (e.g. after a fix); by "
                        "default a failed case counts as done")
    e.add_argument("--engine", default="local", metavar="local|ray",
                   help="local worker processes (default) or Ray tasks (the same records)")
    e.add_argument("--address", default=None, metavar="ADDR", help="a running Ray cluster (with --engine ray)")
    _am_rule_arg(e)
    _support_arg(e)
    _torch_device_arg(e)
    e.set_defaults(func=cmd_evaluate)
    ls = sub.add_parser("list", help="list scene presets and library poses")
    ls.set_defaults(func=cmd_list)
    from studio.generate.cli import add_parser as _add_generate
    from studio.fit_detector_model import add_parser as _add_fit_detector
    from studio.train_estimator import add_parser as _add_train

    _add_generate(sub)
    _add_train(sub)
    _add_fit_detector(sub)
    return p


def main(argv=None) -> int:
    """Run one command. Whatever a command does not report itself ends here as one line: a folder
    it may not write into (exit code 2) or a failed write, e.g. a full disk or a read-only file
    system (exit code 1, naming the path; the atomic writers have removed their temporary files), or
    Ctrl-C (exit code 130, one line; worker processes ignore SIGINT and are stopped by their driver)."""
    from pipeline.files import OutputDirError, os_error_line

    args = build_parser().parse_args(argv)
    t0 = time.perf_counter()
    try:
        rc = args.func(args)
    except OutputDirError as e:
        _error(e)
        return EXIT_BAD_INPUT
    except OSError as e:
        _error(f"{args.command}: {os_error_line(e)}")
        return EXIT_FAILED
    except KeyboardInterrupt:
        # what is complete is on disk (every writer is atomic); a run that resumes says so
        again = "; what is complete is kept: rerun the same command to resume" if args.command in RESUMABLE else ""
        _error(f"{args.command}: interrupted{again}")
        return EXIT_INTERRUPTED
    if rc == 0 and args.command in ("render", "demo", "evaluate"):
        print(f"done in {time.perf_counter() - t0:.1f} s")
    return rc


if __name__ == "__main__":
    sys.exit(main())
