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


class _FakeIK:
    """Suc from a fixed feasibility mask; records every vertex asked about."""

    def __init__(self, V, feasible):
        self.V, self.feasible, self.asked = V, feasible, []

    def __call__(self, points, approaches):
        assert np.allclose(np.linalg.norm(approaches, axis=1), 1.0)
        idx = np.array([int(np.argmin(np.linalg.norm(self.V - p, axis=1))) for p in points])
        self.asked.extend(idx.tolist())
        ok = self.feasible[idx]
        return ok, [f"state{i}" if o else None for i, o in zip(idx, ok)]


def test_touch_target_is_the_best_feasible_and_never_infeasible(scene):
    V, F = scene["V"], scene["F"]
    normals = vertex_normals(V, F)
    rng = np.random.default_rng(3)
    sigma = rng.random(len(V)) ** 4
    order = np.argsort(-sigma)
    feasible = rng.random(len(V)) < 0.05
    feasible[order[:150]] = False  # the top-sigma vertex and the next 149 are out of reach
    ik = _FakeIK(V, feasible)
    ch = am.choose_touch_target(sigma, V, normals, ik, batch_size=64)
    assert ch.success and feasible[ch.vertex]
    best = np.flatnonzero(feasible)[np.argmax(sigma[feasible])]
    assert ch.vertex == best and ch.score == sigma[best] and ch.state == f"state{best}"
    assert np.allclose(ch.point, V[best]) and np.allclose(ch.approach, -normals[best])
    assert ch.evaluated == len(ik.asked) and ch.evaluated <= 150 + 2 * 64  # lazy: a few batches
    assert all(not feasible[i] for i in ik.asked[: 150])
    # excluding the chosen vertex, or its neighbourhood as already measured, moves the choice
    ch2 = am.choose_touch_target(sigma, V, normals, _FakeIK(V, feasible), exclude=[best])
    assert ch2.vertex != best and feasible[ch2.vertex]
    ch3 = am.choose_touch_target(sigma, V, normals, _FakeIK(V, feasible), measured_points=V[best][None], exclude_radius_m=0.05)
    assert feasible[ch3.vertex] and np.linalg.norm(V[ch3.vertex] - V[best]) > 0.05
    # a plain bool reachable_fn works too; restricted candidates are respected
    cand = am.touch_candidates(V, 0.02)
    assert 1000 < len(cand) < len(V)
    ch4 = am.choose_touch_target(sigma, V, normals, lambda p, a: _FakeIK(V, feasible)(p, a)[0], candidates=cand)
    assert ch4.vertex in set(cand.tolist()) and feasible[ch4.vertex] and ch4.state is None


def test_touch_target_gives_up_when_nothing_is_reachable(scene):
    V, F = scene["V"], scene["F"]
    normals = vertex_normals(V, F)
    sigma = np.linspace(0, 1, len(V))
    ik = _FakeIK(V, np.zeros(len(V), bool))
    ch = am.choose_touch_target(sigma, V, normals, ik, max_evaluations=300, batch_size=64)
    assert not ch.success and ch.vertex == -1 and ch.evaluated == 300 and "none of the top 300" in ch.reason
    assert np.isnan(ch.point).all()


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
