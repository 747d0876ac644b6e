"""One dataset sample in Blender (runs in a worker process: a local pool worker or a Ray task).

:func:`make_sample` draws sample ``(seed, index)`` (:mod:`studio.generate.sample`), builds the
scene (resolve, side table, blanket cloth, the robot's camera IK for drawn views until one is
reachable and sees the person), renders RGB (not with ``sensors.rgb: false``: render-free), computes the exact ground truth and returns every
file of the sample as bytes. Any error of an attempt (a view the robot cannot take, a cloth that
explodes, a placement that fails) redraws the sample from ``[seed, index, attempt + 1]``; after
``retries.attempts`` the sample is returned as a failure with the reasons.

Ratios written per sample:

* ``truncation`` = fraction of the body's 13,718 vertices that project outside the image (or lie
  behind the camera);
* ``occlusion`` = 1 - visible person pixels / amodal person pixels, where the amodal pixels are
  those in which the person is hit first when every other object (robot arm, blanket, furniture,
  room) is removed: occlusion by other things, not self-occlusion.

Heavy imports (torch, bpy) happen inside the functions: the driver imports this module's names
without starting Blender.
"""
from __future__ import annotations

import collections
import dataclasses
import os
import resource
import threading
import time

import numpy as np

from studio.generate import layout
from studio.generate.config import config_digest
from studio.generate.tasks import SampleResult, SampleTask

_STATE: dict = {}
# scenes shared by several samples (camera.views_per_scene > 1): (config digest, scene index, attempt) -> scene
_SCENES: collections.OrderedDict = collections.OrderedDict()
SCENE_CACHE_SIZE = 2


class SampleError(RuntimeError):
    """A sample attempt that cannot give a valid sample (the message says why)."""


def init_worker(quiet: bool = True, watch_parent: bool = True) -> None:
    """Per-process set-up: single-threaded torch (results must not depend on the thread count),
    Blender's render log away from stdout, and exit when the driver dies (no orphans)."""
    import signal

    signal.signal(signal.SIGINT, signal.SIG_IGN)  # Ctrl-C is the driver's to handle (it stops the pool)
    from studio.blender_process import drop_blender_script_paths

    drop_blender_script_paths()  # a parent that imported bpy passes its script folders on
    os.environ.setdefault("OMP_NUM_THREADS", "1")
    import torch

    torch.set_num_threads(1)
    if quiet:
        devnull = os.open(os.devnull, os.O_WRONLY)
        os.dup2(devnull, 1)  # Blender prints every render to stdout
        os.close(devnull)
    if watch_parent:
        start_parent_watch()


def start_parent_watch() -> None:
    """A daemon thread that ends this worker process when its driver dies (no orphans)."""
    parent = os.getppid()

    def watch() -> None:
        while True:
            time.sleep(1.0)
            if os.getppid() != parent:
                os._exit(3)

    threading.Thread(target=watch, name="hmr-parent-watch", daemon=True).start()


def _model():
    if "model" not in _STATE:
        from pipeline.body.model import BodyModel

        _STATE["model"] = BodyModel()
    return _STATE["model"]


def _robot(description: str):
    key = ("robot", description)
    if key not in _STATE:
        from pipeline.robot import Robot

        _STATE[key] = Robot.load(description)
    return _STATE[key]


def peak_rss_mb() -> float:
    return resource.getrusage(resource.RUSAGE_SELF).ru_maxrss / 1024.0


def make_sample(task: SampleTask) -> SampleResult:
    """Every file of sample ``task.index`` as bytes, or a failure record; never raises for a
    sample's own errors."""
    t0, c0 = time.perf_counter(), time.process_time()
    attempts = []
    for attempt in range(task.config.retries.attempts):
        try:
            files, info = _make_attempt(task, attempt, attempts)
        except Exception as e:  # noqa: BLE001 - a sample's error must not stop the run
            attempts.append({"attempt": attempt, "reason": _reason(e)})
            continue
        stats = {"seconds": time.perf_counter() - t0, "cpu_seconds": time.process_time() - c0,
                 "peak_rss_mb": peak_rss_mb(), "pid": os.getpid(), "attempt": attempt, **info}
        return SampleResult(task.index, True, files, None, stats)
    failure = {"index": task.index, "seed": task.seed, "kind": "error", "reason": attempts[-1]["reason"],
               "attempts": attempts}
    stats = {"seconds": time.perf_counter() - t0, "peak_rss_mb": peak_rss_mb(), "pid": os.getpid()}
    return SampleResult(task.index, False, {}, failure, stats)


def _reason(e: BaseException) -> str:
    from pipeline.scene.spec import SpecError

    msg = str(e).splitlines()[0] if str(e) else ""
    return msg if isinstance(e, (SpecError, SampleError)) else f"{type(e).__name__}: {msg}"


def _check_blanket(stats: dict, vertices: np.ndarray, spec, src: str) -> None:
    """A cloth simulation that exploded: non-finite vertices, a blanket torn far beyond its size, or
    deep penetration left after the fix."""
    if not np.all(np.isfinite(vertices)):
        raise SampleError(f"{src}: blanket simulation exploded (non-finite vertices)")
    extent = float(np.max(np.ptp(vertices[:, :2], axis=0)))
    if extent > 1.5 * max(spec.size) or vertices[:, 2].min() < -0.05 or vertices[:, 2].max() > 2.5:
        raise SampleError(f"{src}: blanket simulation exploded (extent {extent:.2f} m, z "
                          f"{vertices[:, 2].min():.2f}..{vertices[:, 2].max():.2f} m)")
    pen = stats["after_fix"]["max_penetration_m"]
    if pen > 0.01:
        raise SampleError(f"{src}: blanket penetrates the body by {1000 * pen:.0f} mm after the fix")


def _make_attempt(task: SampleTask, attempt: int, earlier: list[dict]) -> tuple[dict[str, bytes], dict]:
    from pipeline.visibility import ground_truth as gtm
    from pipeline.scene import ground_truth_sample as gts
    from pipeline.scene.robot_views import attach_robot
    from pipeline.scene.spec import SpecError
    from studio.generate import sample as smp
    from pipeline.scene.sim_world import SimWorld

    cfg, index = task.config, task.index
    src = f"sample {layout.sample_name(index)} (attempt {attempt})"
    per_scene = cfg.camera.views_per_scene
    scene_index = index - index % per_scene
    model = _model()
    if per_scene > 1:  # several views of one scene: built once per worker (samples of a scene run in any order)
        key = (config_digest(cfg, task.seed), scene_index, attempt)
        if key not in _SCENES:
            _SCENES[key] = _build_scene(task, scene_index, attempt, model, src)
            while len(_SCENES) > SCENE_CACHE_SIZE:
                _SCENES.popitem(last=False)
        _SCENES.move_to_end(key)
        draw, resolved, joints, table, blanket_stats, static = _SCENES[key]
    else:
        draw, resolved, joints, table, blanket_stats, static = _build_scene(task, index, attempt, model, src)
    robot = _robot(draw.spec.robot.description)

    # views: drawn until the robot can take one that sees enough of the person
    def rng(stream: int) -> np.random.Generator:  # the view, LiDAR and touch draws are the sample's own
        return smp.sample_rng(task.seed, index, attempt, stream)

    rng_view = rng(smp.STREAM_VIEW)
    human_id = gtm.INSTANCE_IDS["human"]
    last = "no view drawn"
    for k in range(cfg.camera.view_draws):
        view, look_joint = smp.draw_view(cfg, draw.spec, rng_view, joints, table)
        resolved.spec = dataclasses.replace(resolved.spec, views=(view,))
        try:
            attach_robot(resolved, src, robot=robot)
        except SpecError as e:
            last = str(e)
            continue
        obs = gts.observe(resolved, static, resolved.robot_states["view"], resolved.cameras["view"], model.face_parts)
        frac = float(np.mean(obs.gt.instance == human_id))
        if frac < cfg.camera.min_visible_fraction:
            last = f"{src}: the person covers {100 * frac:.1f} % of the image (< camera.min_visible_fraction " \
                   f"{100 * cfg.camera.min_visible_fraction:.1f} %)"
            continue
        break
    else:
        raise SampleError(f"{src}: no usable view in {cfg.camera.view_draws} draws; last: {last}")
    view_draws = k + 1
    camera = resolved.cameras["view"]
    state = resolved.robot_states["view"]

    t_r = time.perf_counter()
    if cfg.sensors.rgb:
        # RGB from Blender; the ground truth above is the same view of the same triangles
        from studio import blender_scene, render
        from studio.world import BlenderWorld

        world = BlenderWorld(resolved, model)
        _set_threads(task.threads)
        world.set_robot_state(state)
        blender_scene.set_camera(camera)
        rgb = render.render_rgb()
        scan = world.scan(rng(smp.STREAM_LIDAR), state)
    else:  # render-free (sensors.rgb: false): the LiDAR by the same ray casts, the touches in the SimWorld
        rgb = None
        scan = gts.scan(resolved, static, state, rng(smp.STREAM_LIDAR))
        world = SimWorld(resolved, model) if cfg.sensors.touch_contacts else None
    render_s = time.perf_counter() - t_r

    # amodal person mask: the human alone
    visible = obs.gt.instance == human_id
    amodal = gts.amodal_person_mask(camera, static.human_only, resolved.human_vertices, visible)
    uv_v, z_v = camera.project(resolved.human_vertices)
    truncation = 1.0 - float(np.mean(camera.in_frame(uv_v, z_v)))
    occlusion = 1.0 - float(visible.sum()) / max(float(amodal.sum()), 1.0)

    touches = _touches(world, resolved, model, state, cfg.sensors.touch_contacts, rng(smp.STREAM_TOUCH)) \
        if cfg.sensors.touch_contacts else None

    files = _sample_files(task, draw, resolved, model, obs, rgb, camera, state, amodal, visible, truncation,
                          occlusion, scan, touches, table, blanket_stats, view, look_joint, view_draws, earlier)
    return files, {"render_s": render_s, "view_draws": view_draws}


def _build_scene(task: SampleTask, scene_index: int, attempt: int, model, src: str):
    """The scene of sample ``scene_index`` (attempt ``attempt``): the drawn spec resolved, the side
    table and the blanket's cloth added. Returns (draw, resolved, joints by name, table, blanket
    stats or None, the :class:`StaticScene` of its ray casts); the views are attached per sample."""
    from pipeline.body import skeleton
    from pipeline.scene.resolve import SceneMesh, resolve_scene
    from pipeline.scene import ground_truth_sample as gts
    from studio.generate import sample as smp

    cfg = task.config
    draw = smp.draw_sample(cfg, task.seed, scene_index, attempt)
    resolved = resolve_scene(draw.spec, model, src)
    joints = skeleton.joints_by_name(resolved.body.joints[0])
    table = smp.place_table(draw, cfg, resolved.human_vertices, resolved.placement.translation,
                            list(resolved.placement.furniture))
    if table is not None:
        v, f = table.box.triangles()
        resolved.meshes.append(SceneMesh("side_table", v, f, "furniture", tuple(cfg.occluders.furniture.color)))
    blanket_stats = None
    if draw.spec.blanket.enabled:
        from studio.scene_build import blanket_mesh

        mesh, blanket_stats = blanket_mesh(resolved, model)
        _check_blanket(blanket_stats, mesh.vertices, draw.spec.blanket, src)
        resolved.meshes.append(mesh)
    return draw, resolved, joints, table, blanket_stats, gts.StaticScene.build(resolved, model.faces)


def _set_threads(threads: int) -> None:
    import bpy

    r = bpy.context.scene.render
    r.threads_mode = "FIXED"
    r.threads = max(1, int(threads))


def _touches(world, resolved, model, state, n: int, rng: np.random.Generator) -> list[dict]:
    """``n`` touches at random body vertices, approaching against the vertex normal; the base may
    drive (the image is taken)."""
    import trimesh

    from pipeline.robot import BASE_DOFS

    verts = resolved.human_vertices
    normals = trimesh.Trimesh(verts, model.faces, process=False).vertex_normals
    free = BASE_DOFS + tuple(resolved.robot.config.touch_free_joints)
    out = []
    for _ in range(n):
        i = int(rng.integers(len(verts)))
        target, approach = verts[i], -np.asarray(normals[i], np.float64)
        contact, ik = world.touch(target, approach, rng, state=state, free_joints=free)
        out.append({"vertex": i, "target": target.tolist(), "approach": approach.tolist(),
                    "contact": contact.to_dict(), "ik_success": bool(ik.success), "ik_reason": ik.reason,
                    "base": list(ik.state.base), "joints": dict(ik.state.joints)})
    world.set_robot_state(state)
    return out


def _flags(names, points_world, flags, camera_from_world) -> dict:
    cam = points_world @ camera_from_world[:3, :3].T + camera_from_world[:3, 3]
    return {n: {"world": points_world[i], "camera": cam[i], "uv": flags.uv[i], "depth": float(flags.depth[i]),
                "in_frame": bool(flags.in_frame[i]), "occluded": bool(flags.occluded[i]),
                "visible": bool(flags.visible[i])} for i, n in enumerate(names)}


def _sample_files(task, draw, resolved, model, obs, rgb, camera, state, amodal, visible, truncation, occlusion,
                  scan, touches, table, blanket_stats, view, look_joint, view_draws, earlier) -> dict[str, bytes]:
    from pipeline.body import skeleton
    from pipeline.body.model import PHENOTYPE_NAMES
    from pipeline.visibility.ground_truth import INSTANCE_IDS
    from studio.dataset_writer import png_bytes
    from studio.generate import coco

    index = task.index
    name = layout.sample_name(index)
    p = resolved.params
    joints = resolved.body.joints[0].double().numpy()
    kps = resolved.body.keypoints[0].double().numpy()
    cfw = camera.camera_from_world
    vis = coco.visibility(obs.keypoints.in_frame, obs.keypoints.occluded)
    w, h = camera.intrinsics.width, camera.intrinsics.height
    inst = obs.gt.instance
    fractions = {k: float(np.mean(inst == v)) for k, v in INSTANCE_IDS.items()}

    gt = {
        "pose": p.pose[0].numpy().astype(np.float32),                       # (19, 3) rad
        "global_orient": p.global_orient[0].numpy().astype(np.float32),     # (3,) axis-angle, world_from_body
        "transl": p.transl[0].numpy().astype(np.float32),                   # (3,) m
        "phenotype": p.phenotype[0].numpy().astype(np.float32),             # (6,)
        "world_from_body_rotation": np.asarray(resolved.placement.rotation, np.float64),
        "body_translation": np.asarray(resolved.placement.translation, np.float64),
        "K": camera.intrinsics.K,                                           # (3, 3) px
        "world_from_camera": camera.world_from_camera,                      # (4, 4)
        "camera_from_world": cfw,
        "joints3d": joints,                                                 # (17, 3) world m
        "joints3d_cam": joints @ cfw[:3, :3].T + cfw[:3, 3],
        "joints2d": obs.joints.uv.astype(np.float64),                       # (17, 2) px
        "joints_in_frame": obs.joints.in_frame.astype(bool),
        "joints_occluded": obs.joints.occluded.astype(bool),
        "keypoints3d": kps,                                                 # (17, 3) COCO, world m
        "keypoints3d_cam": kps @ cfw[:3, :3].T + cfw[:3, 3],
        "keypoints2d": obs.keypoints.uv.astype(np.float64),
        "keypoints_in_frame": obs.keypoints.in_frame.astype(bool),
        "keypoints_occluded": obs.keypoints.occluded.astype(bool),
        "keypoints_vis": vis,                                               # (17,) 0/1/2
        "truncation": np.float64(truncation),
        "occlusion": np.float64(occlusion),
    }
    occluders = {
        "blanket": bool(resolved.spec.blanket.enabled),
        "side_table": table is not None,
        "robot_arm_raised": bool(draw.arm_raised),
        "furniture_support": resolved.spec.human.support in ("chair", "bed"),
    }
    info = {
        "sample": index, "seed": task.seed, "attempt": draw.attempt, "earlier_attempts": list(earlier),
        "scene_seed": resolved.spec.seed,
        "preset": draw.preset, "support": resolved.spec.human.support, "pose_base": draw.pose_base,
        "occluders": occluders,
        "truncation": truncation, "occlusion": occlusion,
        "visible_pixels": int(visible.sum()), "amodal_pixels": int(amodal.sum()),
        "pixel_fractions": fractions,
        "num_visible_vertices": int(obs.vertex_visibility.sum()),
        "view": {"azimuth_deg": view.azimuth_deg, "height_m": view.height_m, "distance_m": view.distance_m,
                 "look_at_joint": look_joint, "look_at_world": list(view.look_at), "draws": view_draws},
        "camera": camera.to_dict(),
        "robot": {"base": list(state.base), "joints": dict(state.joints)},
        "body": {
            "pose_rad": {n: p.pose[0, i].tolist() for i, n in enumerate(skeleton.POSE_JOINT_NAMES)},
            "global_orient": p.global_orient[0].tolist(), "transl": p.transl[0].tolist(),
            "phenotype": {n: float(p.phenotype[0, i]) for i, n in enumerate(PHENOTYPE_NAMES)},
            "support": resolved.placement.support,
        },
        "lights": dataclasses.asdict(resolved.spec.lights),
        "appearance": dataclasses.asdict(resolved.spec.human.appearance),
        "render": dataclasses.asdict(resolved.spec.render),
        "joints": _flags(skeleton.EVAL_JOINT_NAMES, joints, obs.joints, cfw),
        "keypoints": _flags(skeleton.COCO_KEYPOINT_NAMES, kps, obs.keypoints, cfw),
        "lidar": {"beams": int(len(scan.ranges)), "returns": int(scan.valid.sum())},
        "conventions": "docs/conventions.md: world Z-up metres, OpenCV camera, pixel centres at integer uv; "
                       "depth.npy float32 metres along the optical axis, 0 = no hit",
    }
    if task.config.camera.views_per_scene > 1:
        info["scene"] = {"index": index - index % task.config.camera.views_per_scene,
                         "views_per_scene": task.config.camera.views_per_scene}
    if table is not None:
        b = table.box
        info["side_table"] = {"center": list(b.center), "size": list(b.size), "yaw_rad": b.yaw_rad,
                              "azimuth_deg": table.azimuth_deg}
    if blanket_stats is not None:
        bl = resolved.spec.blanket
        info["blanket"] = {"cover": bl.cover, "size": list(bl.size), "resolution": bl.resolution,
                           "frames": bl.frames, "max_penetration_m_before_fix": blanket_stats["before_fix"]["max_penetration_m"],
                           "max_penetration_m_after_fix": blanket_stats["after_fix"]["max_penetration_m"]}
    if draw.arm_raised:
        info["robot"]["arm_request"] = dict(resolved.spec.robot.arm)
    extra = {"sample": index, "preset": draw.preset, "support": resolved.spec.human.support, "occluders": occluders,
             "truncation": round(truncation, 6), "occlusion": round(occlusion, 6)}
    image = layout.RGB_FILE if rgb is not None else "instance.png"  # render-free: the instance mask
    frag = coco.sample_annotation(index, f"{layout.SAMPLES_DIR}/{name}/{image}", w, h, obs.keypoints.uv, vis,
                                  visible, amodal, extra)
    files = {} if rgb is None else {layout.RGB_FILE: png_bytes(rgb)}
    files |= {
        "depth.npy": layout.npy_bytes(obs.gt.depth.astype(np.float32)),
        "instance.png": png_bytes(inst.astype(np.uint8)),
        "parts.png": png_bytes(obs.gt.parts.astype(np.uint8)),
        "vertex_visibility.npy": layout.npy_bytes(obs.vertex_visibility.astype(bool)),
        "lidar.npz": layout.npz_bytes(scan.to_npz_dict()),
        "gt.npz": layout.npz_bytes(gt),
        "labels.json": layout.json_bytes(info),
        "coco.json": layout.json_bytes(frag, indent=None),
    }
    if touches is not None:
        files["touch.json"] = layout.json_bytes({"touches": touches})
    return files
