"""Robot description, forward kinematics, geometry and collision (pipeline.robot)."""
from __future__ import annotations

import math
import pathlib
import re
import shutil

import numpy as np
import pytest

from pipeline.camera import Intrinsics, look_at
from pipeline.scene.placement import Box
from pipeline.robot import Obstacles, Robot, RobotError, RobotState, check, check_batch, robot_meshes
from pipeline.robot.kinematics import ROBOTS_DIR

HSR_DIR = ROBOTS_DIR / "hsr"


@pytest.fixture(scope="module")
def robot() -> Robot:
    return Robot.load("hsr")


def _random_states(robot, n, seed=0):
    rng = np.random.default_rng(seed)
    out = []
    for _ in range(n):
        base = (rng.uniform(-2, 2), rng.uniform(-2, 2), rng.uniform(-math.pi, math.pi))
        joints = {j: rng.uniform(*robot.limits[j]) for j in robot.joint_names}
        out.append(RobotState(base, joints))
    return out


def _planar(x, y, yaw):
    T = np.eye(4)
    c, s = math.cos(yaw), math.sin(yaw)
    T[:2, :2] = [[c, -s], [s, c]]
    T[:2, 3] = x, y
    return T


def test_fk_matches_yourdfpy(robot):
    yourdfpy = pytest.importorskip("yourdfpy")
    u = yourdfpy.URDF.load(str(HSR_DIR / "hsr.urdf"), build_scene_graph=True, load_meshes=False)
    assert set(u.actuated_joint_names) == set(robot.joint_names)  # torso_lift is a mimic joint in both
    for state in _random_states(robot, 6):
        u.update_cfg({j: state.joints[j] for j in u.actuated_joint_names})
        W = _planar(*state.base)
        ours = robot.fk(state)
        assert set(ours) == set(u.link_map)
        for link, T in ours.items():
            ref = W @ u.get_transform(link, "base_link")
            np.testing.assert_allclose(T, ref, atol=1e-9, err_msg=link)
    # the mimic joint: torso_lift = 0.5 * arm_lift
    s = robot.state(arm_lift=0.4)
    assert robot.fk(s)["torso_lift_link"][2, 3] == pytest.approx(0.752 + 0.2, abs=1e-12)


def test_fk_batch_equals_single(robot):
    states = _random_states(robot, 5, seed=3)
    Q = np.stack([robot.q_vector(s) for s in states])
    batch = robot.fk_batch(Q)
    for i, s in enumerate(states):
        for link, T in robot.fk(s).items():
            np.testing.assert_allclose(batch[link][i], T, atol=1e-12)


def test_camera_optical_frame_is_opencv(robot):
    s = robot.state()
    T = robot.world_from_camera(s)
    np.testing.assert_allclose(T[:3, 2], [1, 0, 0], atol=1e-12)  # looks along base +x
    np.testing.assert_allclose(T[:3, 1], [0, 0, -1], atol=1e-12)  # image down = world -z
    np.testing.assert_allclose(T[:3, 0], [0, -1, 0], atol=1e-12)  # image right = robot's right
    np.testing.assert_allclose(T[:3, 3], [0.02 - 0.079796, 0.022, 0.752 + 0.215172], atol=1e-12)
    # equals pipeline.camera.look_at (no roll) for any base yaw, pan and tilt
    for st in _random_states(robot, 5, seed=1):
        T = robot.world_from_camera(st)
        np.testing.assert_allclose(look_at(T[:3, 3], T[:3, 3] + T[:3, 2]), T, atol=1e-9)
        yaw = st.base[2] + st.joints["head_pan_joint"]
        tilt = st.joints["head_tilt_joint"]  # positive tilts up
        np.testing.assert_allclose(T[:3, 2], [math.cos(tilt) * math.cos(yaw), math.cos(tilt) * math.sin(yaw), math.sin(tilt)], atol=1e-9)
    assert robot.camera(s, Intrinsics.from_hfov(320, 240, 1.0)).intrinsics.width == 320
    cam = robot.camera(s)
    assert (cam.intrinsics.width, cam.intrinsics.height) == (640, 480)
    assert cam.intrinsics.hfov_rad == pytest.approx(1.047)
    uv, z = cam.project(np.array([[2.0, 0.022, 0.752 + 0.215172]]))
    np.testing.assert_allclose(uv[0], [cam.intrinsics.cx, cam.intrinsics.cy], atol=1e-6)


def test_sensor_frames(robot):
    s = robot.state(base=(1.0, 2.0, 0.5), arm_lift=0.3, arm_flex=-1.0)
    L = robot.world_from_lidar(s)
    assert L[2, 3] == pytest.approx(0.1844)
    np.testing.assert_allclose(L[:3, 2], [0, 0, 1], atol=1e-12)
    np.testing.assert_allclose(L[:2, 3], [1 + 0.1675 * math.cos(0.5), 2 + 0.1675 * math.sin(0.5)], atol=1e-12)
    # palm approach axis points away from the wrist
    P = robot.world_from_palm(s)
    wrist = robot.fk(s)["wrist_roll_link"][:3, 3]
    a = robot.palm_approach(s)
    assert np.dot(P[:3, 3] - wrist, a) > 0.13
    assert robot.config.ft_link == "wrist_ft_sensor_frame"
    assert robot.sensor_links == {"camera": "head_rgbd_sensor_link", "lidar": "base_range_sensor_link",
                                  "palm": "hand_palm_link", "force_torque": "wrist_ft_sensor_frame"}
    assert set(robot.hand_links) == {"wrist_roll_link", "wrist_ft_sensor_frame", "hand_palm_link"}


def test_limits_and_names(robot):
    assert robot.limits["arm_lift_joint"] == (0.0, 0.69)
    assert robot.limits["head_tilt_joint"] == (-1.57, 0.52)
    assert "torso_lift_joint" not in robot.joint_names
    assert robot.within_limits(robot.stow_state())
    bad = robot.state(arm_flex=0.3)
    assert not robot.within_limits(bad)
    assert "arm_flex_joint" in robot.limit_violations(bad)[0]
    assert robot.resolve("arm_lift") == "arm_lift_joint"
    with pytest.raises(RobotError, match="unknown joint 'elbow'"):
        robot.state(elbow=1.0)
    with pytest.raises(RobotError, match="mimic"):
        robot.state(torso_lift=0.1)


def test_state_helpers():
    s = RobotState((1, 2, 3), {"arm_lift_joint": 0.1})
    t = s.with_(base_yaw=0.5, arm_flex_joint=-1.0)
    assert t.base == (1, 2, 0.5) and t.joints == {"arm_lift_joint": 0.1, "arm_flex_joint": -1.0}
    assert s.joints == {"arm_lift_joint": 0.1}  # unchanged
    assert RobotState.from_dict(t.to_dict()) == t
    with pytest.raises(RobotError):
        RobotState.from_dict({"base": [0, 0, 0], "arm": {}})


def test_head_geometry_behind_optical_centre(robot):
    lo, hi = robot.limits["head_tilt_joint"]
    head_links = {"head_pan_link", "head_tilt_link", "head_rgbd_sensor_link"}
    for tilt in np.linspace(lo, hi, 9):
        for pan in (-1.0, 0.0, 1.0):
            s = robot.state(head_tilt=tilt, head_pan=pan, arm_lift=0.2)
            C = robot.world_from_camera(s)
            for kind in ("visual", "collision"):
                meshes = [m for m in robot_meshes(robot, s, kind) if m.link in head_links]
                assert meshes
                for m in meshes:
                    z = (m.vertices - C[:3, 3]) @ C[:3, 2]
                    assert z.max() <= -0.005 + 1e-9, (m.link, m.name, tilt)


def test_hand_behind_palm_surface(robot):
    s = robot.state(arm_flex=-1.2, wrist_flex=-0.4, arm_lift=0.3)
    P = robot.world_from_palm(s)
    for kind in ("visual", "collision"):
        for m in robot_meshes(robot, s, kind):
            z = (m.vertices - P[:3, 3]) @ robot.palm_approach(s)
            if m.link in ("hand_palm_link", "wrist_roll_link", "wrist_flex_link"):
                assert z.max() <= 0.0, (m.link, m.name)
    # a ray from the palm centre along the approach axis starts outside the robot and hits nothing of it
    from pipeline.visibility.raycast import RayCaster

    rc = RayCaster([(m.vertices, m.faces) for m in robot_meshes(robot, s, "collision")])
    hits = rc.cast(P[:3, 3][None], robot.palm_approach(s)[None])
    assert not hits.hit[0]


def test_meshes_closed_and_outward(robot):
    s = robot.stow_state()
    meshes = robot_meshes(robot, s, "visual")
    assert {m.material for m in meshes} == {"hsr_white", "hsr_dark"}
    for m in robot_meshes(robot, s, "visual") + robot_meshes(robot, s, "collision"):
        f = m.faces
        edges = np.sort(np.concatenate([f[:, [0, 1]], f[:, [1, 2]], f[:, [2, 0]]]), axis=1)
        _, counts = np.unique(edges, axis=0, return_counts=True)
        assert np.all(counts == 2), m.name  # closed (watertight)
        v = m.vertices[f]
        vol = np.einsum("ij,ij->i", v[:, 0], np.cross(v[:, 1], v[:, 2])).sum() / 6
        assert vol > 0, m.name  # outward-facing
    base = next(m for m in meshes if m.name == "base_shell")
    assert len(base.vertices) == 2 * 24 + 2
    body = ("base_link", "torso_lift_link", "head_tilt_link")
    for lift, lo, hi in ((0.0, 0.95, 1.1), (0.69, 1.25, 1.4)):  # the robot is about 1.0-1.35 m tall
        top = max(m.vertices[:, 2].max() for m in robot_meshes(robot, robot.stow_state().with_(arm_lift_joint=lift)) if m.link in body)
        assert lo <= top <= hi


def test_obstacle_sampling_covers_large_triangles():
    v = np.array([[0, 0, 0], [3.0, 0, 0], [0, 2.0, 0]])
    obs = Obstacles.from_meshes([("table", v, np.array([[0, 1, 2]]))], spacing=0.02)
    rng = np.random.default_rng(0)
    a, b = rng.random((2, 2000))
    flip = a + b > 1
    a[flip], b[flip] = 1 - a[flip], 1 - b[flip]
    pts = np.c_[3 * a, 2 * b, np.zeros(2000)]
    d, _ = obs.tree.query(pts)
    assert d.max() < 0.02
    assert len(obs) < 3.0 * 2.0 / 2 / 0.02**2 * 1.5  # not grossly oversampled


def test_collisions_with_obstacles(robot):
    s = robot.stow_state(base=(0.0, 0.0, 0.0))
    floor = Box("floor", (0, 0, -0.05), (6, 6, 0.1))
    obs = Obstacles.from_meshes([("floor", *floor.triangles())])
    assert check(robot, s, obs) == []  # the base stands on the floor by design
    # the arm reaching into the floor collides with it
    down = robot.state(arm_flex=-2.62, wrist_flex=-1.0, arm_lift=0.0)
    assert any(c.other == "floor" for c in check(robot, down, obs))
    # a box whose face is 5 mm inside the base cylinder collides with base_link; 2 cm away it is free
    box = Box("box", (0.225 - 0.005 + 0.1, 0, 0.2), (0.2, 0.4, 0.4))
    obs2 = Obstacles.from_meshes([("floor", *floor.triangles()), ("box", *box.triangles())])
    cols = check(robot, s, obs2)
    assert cols and cols[0].link == "base_link" and cols[0].other == "box"
    assert cols[0].depth == pytest.approx(0.005 + 0.01, abs=0.003)
    assert check(robot, s, obs2, ignore={"base_link": {"box"}}) == []
    far = Box("box", (0.225 + 0.02 + 0.1, 0, 0.2), (0.2, 0.4, 0.4))
    assert check(robot, s, Obstacles.from_meshes([("box", *far.triangles())])) == []
    # batch agrees with the single check
    states = _random_states(robot, 40, seed=5)
    states = [RobotState((0.0, 0.0, st.base[2]), st.joints) for st in states]
    Q = np.stack([robot.q_vector(st) for st in states])
    col = check_batch(robot, Q, obs2)
    assert list(col) == [bool(check(robot, st, obs2)) for st in states]


def test_self_collision(robot):
    assert check(robot, robot.stow_state()) == []
    assert check(robot, robot.state()) == []
    # the upper arm swung down into the base, with the lift at the bottom
    cols = check(robot, robot.state(arm_flex=-2.62, arm_lift=0.0, wrist_flex=0.0))
    assert [(c.link, c.other) for c in cols] == [("arm_flex_link", "self:base_link")]
    assert cols[0].depth > 0.02
    # lifted by 0.3 m, the same arm pose clears the base
    assert check(robot, robot.state(arm_flex=-2.62, arm_lift=0.3, wrist_flex=0.0)) == []


# ------------------------------------------------------------------ bad input
def _copy_desc(tmp_path: pathlib.Path) -> pathlib.Path:
    d = tmp_path / "bot"
    shutil.copytree(HSR_DIR, d)
    return d / "robot.yaml"


@pytest.mark.parametrize(
    "edit, key, value",
    [
        (lambda t: t.replace("hfov_rad: 1.047", "hfov_deg: 60"), "sensors.camera.hfov_deg", "60"),
        (lambda t: t.replace("arm_flex_joint: 0.0\n  arm_roll", "elbow_joint: 0.0\n  arm_roll"), "stow.elbow_joint", "elbow_joint"),
        (lambda t: t.replace("link: hand_palm_link", "link: hand_link"), "sensors.palm.link", "hand_link"),
        (lambda t: t.replace("width: 640", "width: wide"), "sensors.camera.width", "wide"),
        (lambda t: t.replace("arm_lift_joint: 0.0\n  arm_flex", "arm_lift_joint: 0.9\n  arm_flex"), "stow.arm_lift_joint", "0.9"),
        (lambda t: t.replace("urdf: hsr.urdf", "urdf: nothere.urdf"), "urdf", "nothere.urdf"),
        (lambda t: t.replace("hfov_rad: 1.047", "hfov_rad: -1"), "sensors.camera.hfov_rad", "= -1:"),
        (lambda t: t.replace("approach_axis: [0, 0, 1]", "approach_axis: [0, 1]"), "sensors.palm.approach_axis", "[0, 1]"),
        (lambda t: t.replace("  - [head_tilt_link, base_link]", "  - [head_tilt_link]"), "self_collision_ignore[4]", "['head_tilt_link']"),
    ],
)
def test_bad_yaml_names_file_key_value(tmp_path, edit, key, value):
    y = _copy_desc(tmp_path)
    y.write_text(edit(y.read_text()))
    with pytest.raises(RobotError) as e:
        Robot.load(y)
    msg = str(e.value)
    assert str(y) in msg and key in msg and value in msg


def test_duplicate_key_in_robot_yaml(tmp_path):
    y = _copy_desc(tmp_path)
    y.write_text(y.read_text().replace("    width: 640\n", "    width: 640\n    width: 320\n"))
    with pytest.raises(RobotError, match=rf"^{re.escape(str(y))}: duplicate key 'width' \(line \d+\)$"):
        Robot.load(y)


def test_bad_urdf_and_missing_file(tmp_path):
    with pytest.raises(RobotError, match="nosuchbot"):
        Robot.load("nosuchbot")
    y = _copy_desc(tmp_path)
    u = y.parent / "hsr.urdf"
    text = u.read_text()
    u.write_text(text.replace("</robot>", ""))
    with pytest.raises(RobotError, match=r"hsr\.urdf.*malformed XML"):
        Robot.load(y)
    u.write_text(text.replace('<cylinder radius="0.042" length="0.09"/>', '<cylinder radius="-1" length="0.09"/>'))
    with pytest.raises(RobotError, match=r"hsr\.urdf.*wrist_flex_link.*cylinder"):
        Robot.load(y)
    u.write_text(text.replace('<parent link="arm_roll_link"/>', '<parent link="forearm_link"/>'))
    with pytest.raises(RobotError, match=r"hsr\.urdf.*wrist_flex_joint.*forearm_link"):
        Robot.load(y)
    u.write_text(text.replace('<axis xyz="0 -1 0"/>', '<axis xyz="0 -1"/>', 1))
    with pytest.raises(RobotError, match=r"hsr\.urdf.*head_tilt_joint.*'0 -1'"):
        Robot.load(y)


def test_load_by_path_and_urdf(tmp_path):
    r1 = Robot.load(HSR_DIR / "robot.yaml")
    r2 = Robot.load(HSR_DIR / "hsr.urdf")  # a bare URDF uses the HSR metadata
    s = r1.stow_state()
    np.testing.assert_allclose(r1.world_from_camera(s), r2.world_from_camera(s))
