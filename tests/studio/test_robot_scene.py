"""The robot in the studio: rendered from its URDF, posed by its joints, its LiDAR and touch in the
real scene, end to end through the CLI (real Blender, real Embree casts)."""
from __future__ import annotations

import dataclasses
import json

import bpy
import numpy as np
import pytest
from mathutils import Vector

from pipeline.visibility.ground_truth import INSTANCE_IDS
from pipeline.scene.spec import SpecError, load_scene
from studio import cli
from studio.scene_build import build_resolved
from studio.world import BlenderWorld

ROBOT = INSTANCE_IDS["robot"]


@pytest.fixture(scope="module")
def model(body_model):
    return body_model


@pytest.fixture(scope="module")
def standing_render(tmp_path_factory, model):
    """``render --scene standing --touch`` on a point of the right thigh (Workbench for speed)."""
    from pipeline.scene.resolve import resolve_scene

    resolved = resolve_scene(load_scene("standing"), model)
    v = resolved.human_vertices
    thigh = np.flatnonzero(model.vertex_parts == _part("thigh.R"))
    front = thigh[np.argmin(v[thigh, 1])]  # the most forward (-Y) point of the right thigh
    target = v[front]
    out = tmp_path_factory.mktemp("robot") / "standing"
    rc = cli.main(["render", "--scene", "standing", "--engine", "workbench", "--out", str(out),
                   "--touch=" + ",".join(f"{x:.5f}" for x in target)])
    assert rc == 0
    return out, target, resolved


def _part(name: str) -> int:
    from pipeline.body import skeleton

    return skeleton.BODY_PART_IDS[name]


def test_robot_json_places_camera_at_the_view(standing_render):
    out, _, resolved = standing_render
    rec = json.loads((out / "robot.json").read_text())
    for view in resolved.spec.views:
        r = rec["views"][view.name]
        cam = np.array(r["world_from_camera"])
        eye = cam[:3, 3]
        root = resolved.placement.translation
        # the camera is where the view asked: distance and height (to the IK's 5 mm)
        assert abs(np.hypot(eye[0] - root[0], eye[1] - root[1]) - view.distance_m) < 0.005
        assert abs(eye[2] - view.height_m) < 0.005
        labels = json.loads((out / "views" / view.name / "labels.json").read_text())
        np.testing.assert_allclose(np.array(labels["world_from_camera"]), cam, atol=1e-9)
        assert set(r["joints"]) >= {"arm_lift_joint", "head_pan_joint", "head_tilt_joint"}


def test_lidar_finds_the_standing_legs(standing_render):
    out, _, resolved = standing_render
    scan = np.load(out / "lidar.npz")
    assert scan["ranges"].shape == (721,) and scan["angles"].shape == (721,)
    assert np.isclose(scan["angles"][0], -2.1) and np.isclose(scan["angles"][-1], 2.1)
    centers = scan["leg_centers_world"]
    assert len(centers) == 2, f"expected both legs, got {len(centers)} accepted clusters"
    # each accepted leg centre lies inside the body's cross-section at the scan height
    v = resolved.human_vertices
    z = float(scan["world_from_sensor"][2, 3])
    band = v[np.abs(v[:, 2] - z) < 0.02]
    for c in centers:
        assert np.min(np.linalg.norm(band[:, :2] - c[:2], axis=1)) < 0.08
    # leg points really are human hits; the walls are not passed on
    hit = scan["hit_instance"]
    assert np.all(hit[scan["leg_mask"]] == INSTANCE_IDS["human"])
    assert np.any(hit == INSTANCE_IDS["background"])


def test_touch_contact_lies_on_the_surface(standing_render):
    out, target, _ = standing_render
    rec = json.loads((out / "touch.json").read_text())
    c = rec["contact"]
    assert rec["ik"]["success"] and c["success"], rec
    assert c["hit_instance"] == INSTANCE_IDS["human"]
    # noise-free contact within a few mm of the target surface point; measured one within 4 sigma
    assert np.linalg.norm(np.array(c["point_true"]) - target) < 0.01
    assert np.linalg.norm(np.array(c["point"]) - np.array(c["point_true"])) < 4 * 0.02 * np.sqrt(3)


def test_robot_in_blender_matches_ray_cast_geometry(model):
    """The Blender robot (link objects posed by the FK) is the ray-cast robot: an outside camera
    looks at the robot with its arm stretched; Blender's own ray casts through the pixels our
    ground truth labels 'robot' hit the robot's Blender objects, at the same depth."""
    from pipeline.camera import Camera, Intrinsics, look_at

    spec = load_scene("standing")
    resolved = build_resolved(spec, model)
    world = BlenderWorld(resolved, model)
    view = spec.views[0].name
    state = resolved.robot_states[view].with_(arm_flex_joint=-1.2, arm_roll_joint=0.4, wrist_flex_joint=-0.5)
    world.set_robot_state(state)
    base = np.array(state.base[:2])
    eye = np.array([base[0] - 1.6, base[1] - 0.9, 1.4])
    cam = Camera(Intrinsics.from_hfov(320, 240, 1.0), look_at(eye, np.array([base[0], base[1], 0.7])))
    obs = world.ground_truth(cam)
    robot_px = np.argwhere(obs.gt.instance == ROBOT)
    assert len(robot_px) > 2000, "the robot should fill part of the outside view"
    origin, dirs = cam.pixel_rays()
    dirs = dirs.reshape(obs.gt.depth.shape + (3,))
    depsgraph = bpy.context.evaluated_depsgraph_get()
    rng = np.random.default_rng(0)
    agree = 0
    for (r, c) in robot_px[rng.choice(len(robot_px), 60, replace=False)]:
        d = dirs[r, c] / np.linalg.norm(dirs[r, c])
        ok, loc, _, _, obj, _ = bpy.context.scene.ray_cast(depsgraph, Vector(origin), Vector(d))
        depth = float(np.dot(np.array(loc) - origin, cam.world_from_camera[:3, 2]))
        agree += bool(ok and obj.name.startswith("robot/") and abs(depth - obs.gt.depth[r, c]) < 0.005)
    assert agree >= 58


def test_unreachable_view_is_a_clear_error(model):
    from pipeline.scene.spec import ViewSpec

    spec = load_scene("standing")
    spec = dataclasses.replace(spec, views=(ViewSpec(name="too_high", height_m=2.2, distance_m=0.7),))
    with pytest.raises(SpecError, match=r"views\[too_high\].*cannot take this view"):
        build_resolved(spec, model)


def test_bad_robot_arm_is_a_clear_error(model):
    spec = load_scene("standing")
    spec = dataclasses.replace(spec, robot=dataclasses.replace(spec.robot, arm={"elbow_joint": 0.1}))
    with pytest.raises(SpecError, match=r"robot\.arm\.elbow_joint: unknown joint"):
        build_resolved(spec, model)


@pytest.fixture(scope="module")
def blanket_render(tmp_path_factory, model):
    """The blanket preset (cloth simulated, cached by its inputs) with a touch on the near thigh."""
    from pipeline.scene.resolve import resolve_scene

    resolved = resolve_scene(load_scene("blanket"), model)
    v = resolved.human_vertices
    thigh = np.flatnonzero(model.vertex_parts == _part("thigh.L"))
    target = v[thigh[np.argmax(v[thigh, 0] + 0.5 * v[thigh, 2])]]  # upper outer side, towards the robot
    out = tmp_path_factory.mktemp("robot") / "blanket"
    rc = cli.main(["render", "--scene", "blanket", "--engine", "workbench", "--out", str(out),
                   "--touch=" + ",".join(f"{x:.5f}" for x in target), "--approach=-1,0,-0.5"])
    assert rc == 0
    return out, target


def test_touch_through_the_blanket_feels_the_blanket(blanket_render):
    out, target = blanket_render
    rec = json.loads((out / "touch.json").read_text())
    c = rec["contact"]
    assert c["success"], rec
    assert c["hit_instance"] == INSTANCE_IDS["blanket"]
    # the blanket lies on the skin: felt a little before the body surface, on the approach side
    approach = np.array(c["approach"])
    gap = float(np.dot(target - np.array(c["point_true"]), approach))
    assert 0.0 < gap < 0.04, gap


def test_standing_aid_touches_along_the_lifting_trajectory(tmp_path):
    out = tmp_path / "aid"
    assert cli.main(["render", "--scene", "standing-aid", "--engine", "workbench", "--out", str(out)]) == 0
    rec = json.loads((out / "assist.json").read_text())
    touches = rec["touches"]
    approach = np.array(rec["approach"])
    felt = [t for t in touches if t["contact"]["success"]]
    assert len(felt) >= 6, [t["contact"]["reason"] for t in touches]
    for t in felt:
        assert t["contact"]["hit_instance"] == INSTANCE_IDS["human"]
        # the contact lies on the palm's swept path from its waypoint (within the IK's approach
        # cone, widened by the palm's disc: a rim ray may meet the body first)
        from pipeline.scene.sensors import PALM_RADIUS_M

        p = np.array(t["contact"]["point_true"]) - np.array(t["palm_target"])
        along = float(np.dot(p, approach))
        assert 0.0 < along <= 0.2 + 1e-6
        assert np.linalg.norm(p - along * approach) < along * np.tan(0.61) + PALM_RADIUS_M + 0.005


def test_blanket_scene_rejects_every_leg(blanket_render):
    scan = np.load(blanket_render[0] / "lidar.npz")
    assert scan["valid"].sum() > 100
    assert len(scan["leg_centers_world"]) == 0
    assert not scan["leg_mask"].any()


def test_blanket_is_rendered_and_covers_the_legs(blanket_render):
    import cv2

    for view in ("bedside", "bedside_feet"):
        inst = cv2.imread(str(blanket_render[0] / "views" / view / "instance.png"), cv2.IMREAD_UNCHANGED)
        assert (inst == INSTANCE_IDS["blanket"]).sum() > 5000
    labels = json.loads((blanket_render[0] / "views" / "bedside" / "labels.json").read_text())
    for j in ("R Knee", "L Knee", "R Ankle", "L Ankle"):
        assert labels["joints"][j]["occluded"], j
