"""Active measurement: z-buffer visibility vs Embree, view scoring (eq. 6), touch choice (eq. 8-9),
LiDAR expected gain, the RM baseline and determinism, on the standing Anny body."""
from __future__ import annotations

import dataclasses
import math

import numpy as np
import pytest

from pipeline.body.surface import vertex_normals
from pipeline.loop import active_measurement as am
from pipeline.body import skeleton
from pipeline.camera import Camera, look_at
from pipeline.visibility.ground_truth import vertex_visibility
from pipeline.visibility.raycast import RayCaster
from pipeline.scene.resolve import resolve_scene, view_eye_target
from pipeline.scene.spec import ViewSpec, load_scene
from pipeline.visibility.zbuffer import visible_vertices

LIDAR_HEIGHT_M = 0.1844


@pytest.fixture(scope="module")
def scene(body_model):
    r = resolve_scene(load_scene("standing"), body_model)
    V = np.asarray(r.human_vertices, dtype=np.float64)
    F = np.asarray(r.meshes[r.human_index].faces)
    root = np.asarray(r.placement.translation, dtype=np.float64)
    views = am.candidate_views(root[:2], look_at=root)
    cams = am.candidate_cameras(views)
    return dict(resolved=r, V=V, F=F, root=root, views=views, cams=cams, parts=body_model.vertex_parts)


def test_candidate_views_follow_the_scene_convention(scene):
    r, root = scene["resolved"], scene["root"]
    views = am.candidate_views(root[:2], heights=(1.1,), num_directions=8, distance_m=0.7, look_at=root)
    assert [v.name for v in views][:3] == ["az000_h110", "az045_h110", "az090_h110"]
    for heading_deg in (0.0, 90.0, -30.0):
        spec = dataclasses.replace(r.spec, human=dataclasses.replace(r.spec.human, yaw_deg=heading_deg))
        for v in am.candidate_views(root[:2], heights=(1.1,), look_at=root, heading_rad=math.radians(heading_deg)):
            eye, _ = view_eye_target(ViewSpec("x", v.azimuth_deg, 1.1, 0.7, tuple(root)), spec, root, {})
            assert np.allclose(v.eye, eye, atol=1e-12)
    # azimuth 0 is in front of a person with yaw 0, who faces -Y
    assert np.allclose(views[0].eye[:2], root[:2] + [0.0, -0.7])
    assert len(am.candidate_views(root[:2])) == 24


def test_zbuffer_agrees_with_embree(scene):
    V, F, cams = scene["V"], scene["F"], scene["cams"]
    caster = RayCaster([(V, F)])
    exact = np.stack([vertex_visibility(c, caster, V) for c in cams])
    fast = visible_vertices(V, F, cams)
    assert fast.shape == exact.shape == (24, len(V))
    agree = (fast == exact).mean(1)
    assert agree.min() > 0.95, agree
    in_frame = np.stack([c.in_frame(*c.project(V)) for c in cams])
    assert ((fast == exact) & in_frame).sum() / in_frame.sum() > 0.93
    f1 = 2 * (fast & exact).sum() / (fast.sum() + exact.sum())
    assert f1 > 0.9, f1
    # visibility implies in frame
    assert not (fast & ~in_frame).any()


def test_zbuffer_keypoints_agree_with_the_ground_truth_rule(scene):
    """The COCO keypoints of the standing body from the 48 candidate views at 0.7 and 2.0 m: the z-buffer's version
    of ``point_flags`` (hidden when the first surface lies more than the depth under the skin + 3 cm
    in front) against the exact Embree one."""
    from pipeline.visibility.ground_truth import JOINT_OCCLUSION_MARGIN_M, nearest_vertex_distance, point_flags
    from pipeline.visibility.zbuffer import point_visibility_from_raster, rasterize

    V, F, root = scene["V"], scene["F"], scene["root"]
    # the 0.7 m circle and the 2.0 m one (LoopConfig.step_back "always")
    cams = scene["cams"] + am.candidate_cameras(am.candidate_views(root[:2], look_at=root, distance_m=2.0))
    kp = scene["resolved"].body.keypoints[0].double().numpy()
    caster = RayCaster([(V, F)])
    exact = [point_flags(c, caster, kp, 0, V) for c in cams]
    under = nearest_vertex_distance(kp, V)
    in_frame, vis, depth = point_visibility_from_raster(rasterize(V, F, cams), cams, kp, under, JOINT_OCCLUSION_MARGIN_M)
    assert in_frame.tolist() == [f.in_frame.tolist() for f in exact]
    assert np.allclose(depth, [f.depth for f in exact])
    ex = np.stack([f.visible for f in exact])
    assert (ex & in_frame).sum() > 50 and (~ex & in_frame).sum() > 50  # in frame, both seen and hidden
    assert (vis == ex).mean() > 0.97, (vis == ex).mean()
    assert not (vis & ~in_frame).any()


def test_zbuffer_hides_a_box_behind_another():
    from pipeline.scene.placement import Box

    near_v, near_f = Box("near", (0, 0, 1.0), (0.2, 0.2, 0.2)).triangles()
    far_v, far_f = Box("far", (0, 0, 2.0), (0.1, 0.1, 0.1)).triangles()
    V = np.concatenate([near_v, far_v])
    F = np.concatenate([near_f, far_f + len(near_v)])
    from pipeline.camera import Intrinsics

    cam = Camera(Intrinsics.from_hfov(640, 480, 1.047), look_at(np.zeros(3), np.array([0, 0, 1.0]), up=np.array([0, -1.0, 0])))
    vis = visible_vertices(V, F, [cam])[0]
    exact = vertex_visibility(cam, RayCaster([(V, F)]), V)
    assert vis[: len(near_v)].tolist() == [bool(z < 1.0) for z in near_v[:, 2]]
    assert not vis[len(near_v):].any()  # the small far box lies entirely behind the near one
    assert vis.tolist() == exact.tolist()


def test_view_score_prefers_the_view_behind_when_the_back_is_uncertain(scene):
    V, F, cams, views, root = scene["V"], scene["F"], scene["cams"], scene["views"], scene["root"]
    sigma = np.where(V[:, 1] - root[1] > 0.03, 1e-2, 1e-5)  # the back (+Y: the person faces -Y)
    choice = am.choose_view(V, F, sigma, cams)
    assert views[choice.index].azimuth_deg == 180.0
    s = choice.scores.reshape(3, 8)
    assert (s[:, 4] > s[:, 0]).all()
    # unreachable: the best is skipped, and the next best wins
    reach = np.ones(24, bool)
    reach[[i for i, v in enumerate(views) if v.azimuth_deg == 180.0]] = False
    c2 = am.choose_view(V, F, sigma, cams, reachable=reach)
    assert reach[c2.index] and views[c2.index].azimuth_deg in (135.0, 225.0)
    assert np.isneginf(c2.scores[~reach]).all()
    with pytest.raises(ValueError, match="reachable"):
        am.choose_view(V, F, sigma, cams, reachable=np.zeros(24, bool))


def test_view_score_prefers_a_view_of_the_uncertain_feet(scene):
    V, F, root, parts = scene["V"], scene["F"], scene["root"], scene["parts"]
    feet = np.isin(parts, [skeleton.BODY_PART_IDS["foot.L"], skeleton.BODY_PART_IDS["foot.R"]])
    sigma = np.where(feet, 1e-2, 1e-5)
    front_high = am.candidate_views(root[:2], heights=(1.3,), look_at=root)[0].camera()
    eye = np.array([root[0], root[1] - 1.5, 1.0])
    low_far = Camera(front_high.intrinsics, look_at(eye, np.array([root[0], root[1], 0.5])))
    scores, vis = am.score_views(V, F, sigma, [front_high, low_far], return_visibility=True)
    assert vis[1][feet].mean() > 0.2 and vis[0][feet].mean() < 0.05
    assert scores[1] > 3 * scores[0]
    assert am.choose_view(V, F, sigma, [front_high, low_far]).index == 1


@pytest.fixture(scope="module")
def robot_front(body_model):
    """The HSR at the standing preset's front view (its camera IK), arm only: the real touch IK."""
    from pipeline.robot import Robot
    from pipeline.scene.robot_views import attach_robot

    r = resolve_scene(load_scene("standing"), body_model)
    robot = Robot.load("hsr")
    attach_robot(r, "standing", robot=robot)
    start = r.robot_states[r.spec.views[0].name]
    return robot, start


def _back_first_sigma(V, cand, root, n_back=40):
    """sigma: the n_back candidates furthest behind the person (+Y: they face -Y) first, unreachable
    from the front with the arm alone; then the other vertices in a random order."""
    sigma = np.random.default_rng(3).random(len(V)) ** 4
    back = cand[np.argsort(-(V[cand, 1] - root[1]))[:n_back]]
    sigma[back] += 1.0
    return sigma, back


def test_touch_target_is_the_best_reachable_with_the_real_touch_ik(scene, robot_front):
    """Eq. 8-9 with the robot's own batched touch IK: the choice is feasible (the single-target IK
    reaches it), and every candidate of higher sigma is not (checked one by one): it is the argmax
    of sigma_i Suc_i. Only a few batches are asked (lazy)."""
    from pipeline.robot import touch_ik

    V, F, root = scene["V"], scene["F"], scene["root"]
    robot, start = robot_front
    normals = vertex_normals(V, F)
    cand = am.touch_candidates(V, 0.04)
    sigma, back = _back_first_sigma(V, cand, root)
    fn = am.touch_reachable_fn(robot, start)
    ch = am.choose_touch_target(sigma, V, normals, fn, candidates=cand, batch_size=32)
    assert ch.success and ch.vertex in set(cand.tolist()) and ch.vertex not in set(back.tolist())
    assert np.allclose(ch.point, V[ch.vertex]) and np.allclose(ch.approach, -normals[ch.vertex], atol=1e-9)
    assert ch.score == sigma[ch.vertex] and ch.state is not None
    arm = am.ARM_JOINTS
    res = touch_ik(robot, V[ch.vertex], ch.approach, start=start, free_joints=arm)
    assert res.success, res.reason
    # the solution only moved the arm, and its palm approaches within the IK's cone
    for j, q in ch.state.joints.items():
        if j not in arm:
            assert q == pytest.approx(start.joints[j]), j
    assert np.dot(robot.palm_approach(ch.state), ch.approach) > np.cos(am.math.radians(35.0))
    higher = cand[sigma[cand] > sigma[ch.vertex]]
    assert len(back) <= len(higher) < ch.evaluated + 1
    for i in higher:
        assert not touch_ik(robot, V[i], -normals[i], start=start, free_joints=arm).success, i
    assert ch.evaluated <= len(higher) + 32  # the batch that held the choice, and those before it
    # the neighbourhood of a measured point is left out: the next choice lies beyond 5 cm
    ch2 = am.choose_touch_target(sigma, V, normals, fn, candidates=cand, measured_points=V[ch.vertex][None])
    assert ch2.success and np.linalg.norm(V[ch2.vertex] - V[ch.vertex]) > am.TOUCH_EXCLUDE_RADIUS_M
    assert sigma[ch2.vertex] <= sigma[ch.vertex]


def test_touch_target_gives_up_when_nothing_is_reachable(scene, robot_front):
    V, F, root = scene["V"], scene["F"], scene["root"]
    robot, start = robot_front
    normals = vertex_normals(V, F)
    cand = am.touch_candidates(V, 0.04)
    sigma, back = _back_first_sigma(V, cand, root)
    fn = am.touch_reachable_fn(robot, start)
    ch = am.choose_touch_target(sigma, V, normals, fn, candidates=back, batch_size=16)
    assert not ch.success and ch.vertex == -1 and ch.evaluated == len(back)
    assert f"none of the top {len(back)} of {len(back)}" in ch.reason and np.isnan(ch.point).all()
    ch = am.choose_touch_target(sigma, V, normals, fn, candidates=cand, max_evaluations=24, batch_size=16)
    assert not ch.success and ch.evaluated == 24 and "none of the top 24" in ch.reason


def _lidar_pose(xy, yaw):
    T = np.eye(4)
    c, s = math.cos(yaw), math.sin(yaw)
    T[:3, :3] = [[c, -s, 0], [s, c, 0], [0, 0, 1]]
    T[:3, 3] = [xy[0], xy[1], LIDAR_HEIGHT_M]
    return T


def test_lidar_mask_is_the_plane_band_on_the_sensor_side(scene):
    V, F, root = scene["V"], scene["F"], scene["root"]
    normals = vertex_normals(V, F)
    sigma = np.ones(len(V))
    bases = am.lidar_base_candidates(root[:2], 0.6)
    x, y, yaw = bases[0]  # in front of the person (-Y), facing them
    assert abs(y - (root[1] - 0.6)) < 1e-12 and abs(yaw - math.pi / 2) < 1e-12
    T = _lidar_pose((x, y), yaw)
    for nrm in (None, normals):
        score, mask = am.lidar_expected_gain(sigma, V, T, band_m=0.02, normals=nrm)
        assert mask.sum() >= 10 and score == mask.sum()
        assert (np.abs(V[mask, 2] - LIDAR_HEIGHT_M) <= 0.02).all()
        band = np.abs(V[:, 2] - LIDAR_HEIGHT_M) <= 0.02
        # per leg (x of the person's left / right): the seen vertices are the half towards the sensor
        for side in (V[:, 0] > root[0], V[:, 0] <= root[0]):
            leg = band & side
            centre_y = V[leg, 1].mean()
            seen = mask & side
            assert seen.any() and (V[seen, 1] < centre_y + 0.01).all()
            assert (V[leg & ~mask, 1] > centre_y - 0.04).all() or nrm is None
    # from behind, the other halves; facing away (outside the +-2.1 rad fan), nothing
    xb, yb, yawb = bases[4]
    _, back = am.lidar_expected_gain(sigma, V, _lidar_pose((xb, yb), yawb), normals=normals)
    assert back.sum() >= 5 and (back & mask).sum() < 0.25 * mask.sum()
    assert (np.abs(normals[back & mask, 1]) < 0.5).all()  # both see only grazing side vertices
    s_away, away = am.lidar_expected_gain(sigma, V, _lidar_pose((x, y), yaw + math.pi), normals=normals)
    assert not away.any() and s_away == 0.0
    # a movable base: the pose seeing the most sigma wins
    sig_back = np.where(V[:, 1] > root[1], 1.0, 0.0)
    ch = am.choose_lidar_pose(sig_back, V, [_lidar_pose(b[:2], b[2]) for b in bases], normals=normals)
    assert bases[ch.index][1] > root[1]  # behind the person (+Y)
    ch2 = am.choose_lidar_pose(sig_back, V, [_lidar_pose(b[:2], b[2]) for b in bases], allowed=[True] + [False] * 7)
    assert ch2.index == 0 and np.isneginf(ch2.scores[1:]).all()


def test_random_measured_vertices_and_determinism(scene):
    V, F, cams = scene["V"], scene["F"], scene["cams"]
    mask = np.zeros(len(V), bool)
    mask[::7] = True
    a = am.random_measured_vertices(np.random.default_rng(0), mask, 20)
    b = am.random_measured_vertices(np.random.default_rng(0), mask, 20)
    assert a.tolist() == b.tolist() and len(set(a.tolist())) == 20 and mask[a].all()
    assert am.random_measured_vertices(np.random.default_rng(1), mask, 20).tolist() != a.tolist()
    assert am.random_measured_vertices(np.random.default_rng(0), np.flatnonzero(mask), 20).tolist() == a.tolist()
    with pytest.raises(ValueError):
        am.random_measured_vertices(np.random.default_rng(0), mask[:0], 1)
    sigma = np.random.default_rng(5).random(len(V))
    c1 = am.choose_view(V, F, sigma, cams)
    c2 = am.choose_view(V.copy(), F, sigma, cams)
    assert c1.index == c2.index and np.array_equal(c1.scores, c2.scores) and np.array_equal(c1.visible, c2.visible)
