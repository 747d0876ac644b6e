"""Real Blender renders and ray casts: the written ground truth against Blender's own geometry."""
from __future__ import annotations

import json
import pathlib

import bpy
import cv2
import numpy as np
import pytest
from bpy_extras.object_utils import world_to_camera_view
from mathutils import Vector

from pipeline.body import skeleton
from pipeline.body.model import BodyModel
from pipeline.camera import Camera, Intrinsics
from pipeline.visibility.ground_truth import INSTANCE_IDS
from pipeline.scene.resolve import resolve_scene
from pipeline.scene.spec import load_scene
from studio import cli
from studio.world import BlenderWorld

HUMAN = INSTANCE_IDS["human"]


@pytest.fixture(scope="module")
def rendered(tmp_path_factory) -> pathlib.Path:
    """The default standing preset, rendered by the CLI (Workbench for speed; Cycles is tested below)."""
    out = tmp_path_factory.mktemp("render") / "standing"
    rc = cli.main(["render", "--scene", "standing", "--engine", "workbench", "--out", str(out)])
    assert rc == 0
    return out


@pytest.fixture(scope="module")
def world():
    """A scene kept loaded in Blender, to compare our ground truth with bpy's own ray casts."""
    model = BodyModel()
    resolved = resolve_scene(load_scene("standing"), model)
    w = BlenderWorld(resolved, model)
    cam = resolved.cameras["front"]
    obs = w.ground_truth(cam)
    from studio import blender_scene

    blender_scene.set_camera(cam)
    return w, cam, obs


def _load_view(view_dir: pathlib.Path):
    labels = json.loads((view_dir / "labels.json").read_text())
    return (
        labels,
        cv2.imread(str(view_dir / "rgb.png"), cv2.IMREAD_UNCHANGED),
        np.load(view_dir / "depth.npy"),
        cv2.imread(str(view_dir / "instance.png"), cv2.IMREAD_UNCHANGED),
        cv2.imread(str(view_dir / "parts.png"), cv2.IMREAD_UNCHANGED),
        np.load(view_dir / "vertex_visibility.npy"),
    )


def _camera(labels) -> Camera:
    K = np.array(labels["K"])
    w, h = labels["image_size"]
    return Camera(Intrinsics(K[0, 0], K[1, 1], K[0, 2], K[1, 2], w, h), np.array(labels["world_from_camera"]))


def _read_ply(path: pathlib.Path) -> tuple[np.ndarray, np.ndarray]:
    data = path.read_bytes()
    head, body = data.split(b"end_header\n", 1)
    n = int([l for l in head.decode().splitlines() if l.startswith("element vertex")][0].split()[-1])
    v = np.frombuffer(body[: n * 13], dtype=[("x", "<f4"), ("y", "<f4"), ("z", "<f4"), ("part", "u1")])
    return np.stack([v["x"], v["y"], v["z"]], 1).astype(np.float64), v["part"].astype(np.int64)


def test_files_and_formats(rendered):
    for name in ("scene.yaml", "gt.json", "human.ply"):
        assert (rendered / name).is_file()
    gt = json.loads((rendered / "gt.json").read_text())
    for j in ("Head", "Pelvis", "R Wrist", "L Wrist", "R Ankle", "L Ankle"):
        assert j in gt["joints3d"]
    assert set(gt["pose"]) == set(skeleton.POSE_JOINT_NAMES)
    assert abs(gt["placement"]["support_gap_m"]) < 1e-6  # feet on the floor
    views = sorted(p.name for p in (rendered / "views").iterdir())
    assert views == ["front", "front_left"]
    labels, rgb, depth, inst, parts, vis = _load_view(rendered / "views" / "front")
    assert rgb.shape == (480, 640, 3) and rgb.dtype == np.uint8
    assert depth.shape == (480, 640) and depth.dtype == np.float32
    assert inst.shape == (480, 640) and inst.dtype == np.uint8 and parts.dtype == np.uint8
    assert vis.dtype == bool and vis.shape == (13718,)
    K = np.array(labels["K"])
    assert K[0, 0] == pytest.approx(554.3, abs=0.5) and labels["image_size"] == [640, 480]
    for n in skeleton.EVAL_JOINT_NAMES + skeleton.COCO_KEYPOINT_NAMES:
        entry = labels["joints"].get(n) or labels["keypoints"][n]
        assert set(entry) >= {"world", "uv", "in_frame", "occluded", "visible"}
    # human pixels carry a body part, other pixels none
    assert ((parts > 0) == (inst == HUMAN)).all()
    assert set(np.unique(inst)) <= set(INSTANCE_IDS.values())
    # the rgb image shows something where the human is (not a blank frame)
    assert rgb[inst == HUMAN].std() > 5


def test_instance_mask_agrees_with_projected_visible_vertices(rendered):
    labels, _, _, inst, parts, vis = _load_view(rendered / "views" / "front")
    cam = _camera(labels)
    verts, vparts = _read_ply(rendered / "human.ply")
    uv, _ = cam.project(verts[vis])
    px = np.rint(uv).astype(int)
    assert vis.sum() > 500
    # a visible vertex lands on a human pixel, up to one pixel at the silhouette
    human = (inst == HUMAN).astype(np.uint8)
    near_human = cv2.dilate(human, np.ones((3, 3), np.uint8)) > 0
    assert near_human[px[:, 1], px[:, 0]].mean() > 0.995
    assert (human[px[:, 1], px[:, 0]] > 0).mean() > 0.9
    # and on a pixel of its own body part, but at part borders
    assert (parts[px[:, 1], px[:, 0]] == vparts[vis]).mean() > 0.85
    # hidden in-frame vertices exist (the back), and none of them is counted visible
    uv_all, z_all = cam.project(verts)
    assert (cam.in_frame(uv_all, z_all) & ~vis).sum() > 500


def test_default_view_truncates_and_flags_joints(rendered):
    labels, *_ = _load_view(rendered / "views" / "front")
    w, h = labels["image_size"]
    flags = labels["joints"]
    out_of_frame = [n for n, f in flags.items() if not f["in_frame"]]
    assert "L Ankle" in out_of_frame and "R Ankle" in out_of_frame  # truncated at 0.7 m
    assert len(out_of_frame) >= 4
    assert any(f["in_frame"] for f in flags.values())
    for n, f in {**flags, **labels["keypoints"]}.items():
        u, v = f["uv"]
        inside = f["depth"] > 0 and -0.5 <= u < w - 0.5 and -0.5 <= v < h - 0.5
        assert f["in_frame"] == inside, n
        assert f["visible"] == (f["in_frame"] and not f["occluded"]), n
    assert labels["truncated_joints"] == out_of_frame


def test_projection_matches_blender_camera(world):
    """Our K / world_from_camera project exactly where Blender's camera does."""
    w, cam, _ = world
    scene = bpy.context.scene
    pts = w.resolved.body.joints[0].double().numpy()
    uv, z = cam.project(pts)
    for p, (u, v), zz in zip(pts, uv, z):
        ndc = world_to_camera_view(scene, scene.camera, Vector(p.tolist()))
        # Blender's normalised coordinates: x right from the left edge, y up from the bottom edge
        u_b = ndc.x * cam.intrinsics.width - 0.5
        v_b = (1.0 - ndc.y) * cam.intrinsics.height - 0.5
        assert u == pytest.approx(u_b, abs=1e-3) and v == pytest.approx(v_b, abs=1e-3)
        assert zz == pytest.approx(ndc.z, abs=1e-6)


def test_depth_equals_blender_ray_distance(world):
    """Depth at human pixels against bpy's scene.ray_cast along the same pixel rays (within 5 mm)."""
    w, cam, obs = world
    scene = bpy.context.scene
    depsgraph = bpy.context.evaluated_depsgraph_get()
    rng = np.random.default_rng(0)
    px = np.argwhere(obs.gt.instance == HUMAN)
    px = px[rng.choice(len(px), 300, replace=False)]
    origin, dirs = cam.pixel_rays()
    width = cam.intrinsics.width
    R = cam.world_from_camera[:3, :3]
    errors = []
    for r, c in px:
        d = dirs[r * width + c]
        hit, loc, _, _, obj, _ = scene.ray_cast(depsgraph, Vector(origin.tolist()), Vector((d / np.linalg.norm(d)).tolist()))
        assert hit and obj.name == "human"
        z = (R.T @ (np.array(loc) - origin))[2]
        errors.append(abs(z - obs.gt.depth[r, c]))
    assert max(errors) < 0.005, max(errors)


def test_vertex_visibility_agrees_with_blender_ray_test(world):
    w, cam, obs = world
    scene = bpy.context.scene
    depsgraph = bpy.context.evaluated_depsgraph_get()
    verts = w.resolved.human_vertices
    uv, z = cam.project(verts)
    in_frame = cam.in_frame(uv, z)
    rng = np.random.default_rng(1)
    idx = np.concatenate([rng.choice(np.flatnonzero(in_frame), 400, replace=False),
                          rng.choice(np.flatnonzero(~in_frame), 100, replace=False)])
    origin = cam.position
    agree = 0
    for i in idx:
        d = verts[i] - origin
        dist = np.linalg.norm(d)
        hit, loc, *_ = scene.ray_cast(depsgraph, Vector(origin.tolist()), Vector((d / dist).tolist()), distance=dist + 1.0)
        unblocked = (not hit) or np.linalg.norm(np.array(loc) - origin) >= dist - 2e-3
        agree += (bool(in_frame[i] and unblocked) == bool(obs.vertex_visibility[i]))
    assert agree / len(idx) > 0.98, agree / len(idx)
    assert obs.vertex_visibility[in_frame].mean() < 0.9  # the back of the body is hidden
    assert not obs.vertex_visibility[~in_frame].any()


def _files(d: pathlib.Path) -> dict[str, bytes]:
    return {str(p.relative_to(d)): p.read_bytes() for p in sorted(d.rglob("*")) if p.is_file()}


def test_same_seed_same_files_with_cycles(tmp_path):
    args = ["render", "--scene", "sitting", "--seed", "7", "--samples", "4", "--view", "az=90,h=1.1,d=0.75,name=extra"]
    a, b = tmp_path / "a", tmp_path / "b"
    assert cli.main(args + ["--out", str(a)]) == 0
    assert cli.main(args + ["--out", str(b)]) == 0
    fa, fb = _files(a), _files(b)
    assert fa.keys() == fb.keys() and "views/extra/rgb.png" in fa
    for k in fa:
        assert fa[k] == fb[k], k
    c = tmp_path / "c"
    assert cli.main(["render", "--scene", "sitting", "--seed", "8", "--samples", "4", "--out", str(c)]) == 0
    assert _files(c)["gt.json"] != fa["gt.json"]  # another seed, another person


def test_interrupted_run_resumes(tmp_path):
    """A view folder appears only complete; re-running renders what is missing and keeps the rest."""
    out = tmp_path / "o"
    args = ["render", "--scene", "standing", "--engine", "workbench", "--out", str(out)]
    assert cli.main(args) == 0
    kept = (out / "views" / "front" / "rgb.png").stat().st_mtime_ns
    before = _files(out / "views" / "front_left")
    # simulate a run killed while writing front_left: a half-assembled hidden folder (the writer's unique
    # temporary name) and a half-written temporary file, no final folder
    import shutil

    shutil.rmtree(out / "views" / "front_left")
    partial = out / "views" / ".front_left.partial-k1lled00"
    partial.mkdir()
    (partial / "rgb.png").write_bytes(b"half")
    (out / ".robot.json.abcd1234.tmp").write_bytes(b"half")
    assert cli.main(args) == 0
    assert (out / "views" / "front" / "rgb.png").stat().st_mtime_ns == kept
    assert _files(out / "views" / "front_left") == before
    assert not partial.exists() and not (out / ".robot.json.abcd1234.tmp").exists()
    assert not [p for p in (out / "views").iterdir() if p.name.startswith(".")]  # no temporary names left
    # another scene into the same directory is refused, nothing overwritten
    snapshot = _files(out)
    assert cli.main(["render", "--scene", "sitting", "--engine", "workbench", "--out", str(out)]) == 2
    assert _files(out) == snapshot


def test_render_device_and_sampling_settings(world):
    """``render.device``: cpu is the CPU; auto falls back to it where Cycles finds no GPU; gpu
    without one is one clear error. Adaptive sampling, the light tree and the denoiser's quality and
    prefilter reach Cycles."""
    import bpy

    from pipeline.scene.spec import RenderSpec
    from studio import render

    backend, names = render.gpu_devices()
    render.configure(RenderSpec(device="cpu", adaptive_threshold=0.05, light_tree=False), 0)
    c = bpy.context.scene.cycles
    assert c.device == "CPU" and c.use_adaptive_sampling and c.adaptive_threshold == pytest.approx(0.05)
    assert not c.use_light_tree
    assert (c.denoising_quality, c.denoising_prefilter) == ("HIGH", "ACCURATE")  # Blender's defaults
    render.configure(RenderSpec(device="cpu", denoise_quality="balanced", denoise_prefilter="fast"), 0)
    assert (c.denoising_quality, c.denoising_prefilter) == ("BALANCED", "FAST")
    render.configure(RenderSpec(device="auto"), 0)
    assert bpy.context.scene.cycles.device == ("GPU" if backend else "CPU")
    assert not bpy.context.scene.cycles.use_adaptive_sampling and bpy.context.scene.cycles.use_light_tree
    if not backend:
        with pytest.raises(RuntimeError, match="render.device: gpu: Cycles finds no GPU"):
            render.configure(RenderSpec(device="gpu"), 0)
    render.configure(load_scene("standing").render, 0)  # as the fixture's scene had it
