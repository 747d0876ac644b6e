"""Simulated LiDAR and touch sensors against hand-made geometry with known answers."""
from __future__ import annotations

import json
import math

import numpy as np
import pytest

from pipeline.visibility.ground_truth import INSTANCE_IDS
from pipeline.sensing.leg_detector import detect_legs
from pipeline.sensing.measurements import LidarScan, SurfacePoints, TouchContact
from pipeline.scene.placement import Box
from pipeline.visibility.raycast import RayCaster
from pipeline.scene.spec import LidarSpec, TouchSpec
from pipeline.scene.sensors import sensor_measurements, sensor_pose, simulate_scan, simulate_touch

HUMAN, BLANKET, FURNITURE, BACKGROUND = (INSTANCE_IDS[k] for k in ("human", "blanket", "furniture", "background"))


def cylinder(center_xy, radius, height=1.0, n=256):
    """Closed-side triangulated vertical cylinder (z from 0 to height); vertices on the circle."""
    a = np.linspace(0, 2 * np.pi, n, endpoint=False)
    ring = np.c_[center_xy[0] + radius * np.cos(a), center_xy[1] + radius * np.sin(a)]
    v = np.r_[np.c_[ring, np.zeros(n)], np.c_[ring, np.full(n, height)]]
    f = [[i, (i + 1) % n, n + (i + 1) % n] for i in range(n)] + [[i, n + (i + 1) % n, n + i] for i in range(n)]
    return v, np.array(f)


def ray_circle(origin_xy, angles, center_xy, radius):
    """Analytic distance along unit rays to a circle (nan on a miss)."""
    d = np.stack([np.cos(angles), np.sin(angles)], 1)
    oc = np.asarray(center_xy) - np.asarray(origin_xy)
    b = d @ oc
    disc = b**2 - (oc @ oc - radius**2)
    with np.errstate(invalid="ignore"):
        return np.where(disc >= 0, b - np.sqrt(disc), np.nan)


SENSOR_XY, SENSOR_YAW = np.array([0.3, -0.2]), 0.4
CYL_XY, CYL_R = np.array([0.3 + 1.5 * math.cos(0.5), -0.2 + 1.5 * math.sin(0.5)]), 0.3


@pytest.fixture(scope="module")
def cylinder_scene():
    caster = RayCaster([cylinder(CYL_XY, CYL_R)])
    return caster, sensor_pose((*SENSOR_XY, 0.2), SENSOR_YAW)


def test_ranges_to_a_cylinder_match_the_analytic_distance(cylinder_scene):
    caster, T = cylinder_scene
    spec = LidarSpec(noise_sigma_m=0.0)
    scan = simulate_scan(caster, [HUMAN], T, spec, np.random.default_rng(0))
    assert scan.ranges.shape == (721,) and np.allclose(scan.angles, np.linspace(-2.1, 2.1, 721))
    exact = ray_circle(SENSOR_XY, scan.angles + SENSOR_YAW, CYL_XY, CYL_R)
    hit = np.isfinite(exact)
    # rays grazing the rim may miss the faceted cylinder or hit the true circle's shadow: inner rays
    inner = hit & (np.abs(ray_circle(SENSOR_XY, scan.angles + SENSOR_YAW, CYL_XY, CYL_R * 0.98)) > 0)
    assert inner.sum() > 50
    assert np.all(scan.valid[inner])
    sag = CYL_R * (1 - math.cos(math.pi / 256))  # faceting: chords lie at most this far inside
    err = scan.ranges[inner] - exact[inner]
    assert err.min() >= -1e-4 and err.max() <= sag / math.cos(1.4) + 1e-4  # a few mm at most
    assert np.abs(err).max() < 3e-3
    # everything else misses: invalid, nan, no ground-truth instance
    assert not scan.valid[~hit].any() and np.isnan(scan.ranges[~hit]).all()
    assert np.all(scan.hit_instance[inner] == HUMAN) and np.all(scan.hit_instance[~hit] == -1)
    # the world points lie on the cylinder, at the sensor's height
    p = scan.points_world[inner]
    assert np.allclose(np.linalg.norm(p[:, :2] - CYL_XY, axis=1), CYL_R, atol=3e-3)
    assert np.allclose(p[:, 2], 0.2) and np.isnan(scan.points_world[~scan.valid]).all()
    xy = scan.points_sensor_xy[inner]
    assert np.allclose(np.linalg.norm(xy, axis=1), scan.ranges[inner])


def test_range_noise_has_the_spec_sigma(cylinder_scene):
    caster, T = cylinder_scene
    exact = simulate_scan(caster, [HUMAN], T, LidarSpec(noise_sigma_m=0.0), np.random.default_rng(0))
    res = []
    for seed in range(20):
        noisy = simulate_scan(caster, [HUMAN], T, LidarSpec(noise_sigma_m=0.02), np.random.default_rng(seed))
        m = exact.valid & noisy.valid
        res.append(noisy.ranges[m] - exact.ranges[m])
        # the noise is along the beam: the points stay on their beams
        d = noisy.points_world[m] - T[:3, 3]
        ang = np.arctan2(d[:, 1], d[:, 0]) - SENSOR_YAW
        assert np.allclose(ang, noisy.angles[m], atol=1e-9)
    res = np.concatenate(res)
    assert len(res) > 1000
    assert abs(res.mean()) < 0.003 and abs(res.std() - 0.02) < 0.0015


def test_ranges_to_a_wall_range_limits_and_dropout():
    wall = Box("wall", (2.0, 0.0, 1.0), (0.02, 40.0, 2.0)).triangles()  # front face at x = 1.99
    caster = RayCaster([wall])
    T = sensor_pose((0.0, 0.0, 0.3), 0.0)
    scan = simulate_scan(caster, [BACKGROUND], T, LidarSpec(noise_sigma_m=0.0), np.random.default_rng(0))
    with np.errstate(divide="ignore"):
        exact = np.where(np.abs(scan.angles) < math.pi / 2, 1.99 / np.cos(scan.angles), np.inf)
    on_wall = np.abs(exact * np.sin(scan.angles)) < 20.0  # the wall spans y in [-20, 20]
    front = on_wall & (exact <= 20.0)  # and the default max range is 20 m
    assert front.sum() > 300
    assert np.allclose(scan.ranges[front], exact[front], atol=1e-5)
    assert not scan.valid[~front].any()
    # max range 3 m: beams beyond acos(1.99 / 3) are invalid
    short = simulate_scan(caster, [BACKGROUND], T, LidarSpec(noise_sigma_m=0.0, range_m=(0.05, 3.0)), np.random.default_rng(0))
    assert np.array_equal(short.valid, exact <= 3.0)
    assert np.all(short.ranges[short.valid] <= 3.0) and np.isnan(short.ranges[~short.valid]).all()
    # min range beyond the wall: nothing is valid
    far = simulate_scan(caster, [BACKGROUND], T, LidarSpec(noise_sigma_m=0.0, range_m=(2.5, 20.0)), np.random.default_rng(0))
    assert np.array_equal(far.valid, front & (exact >= 2.5)) and far.valid.sum() > 100
    # dropout: the fraction of lost returns is the probability
    spec = LidarSpec(num_beams=20001, fov_rad=(-1.0, 1.0), noise_sigma_m=0.0, dropout=0.3)
    drop = simulate_scan(caster, [BACKGROUND], T, spec, np.random.default_rng(1))
    assert abs(1 - drop.valid.mean() - 0.3) < 0.015
    assert np.all(drop.hit_instance == BACKGROUND)  # ground truth: what the ray hit, dropped or not


def test_scan_is_deterministic_given_the_seed(cylinder_scene):
    caster, T = cylinder_scene
    spec = LidarSpec(dropout=0.1)
    a = simulate_scan(caster, [HUMAN], T, spec, np.random.default_rng(7))
    b = simulate_scan(caster, [HUMAN], T, spec, np.random.default_rng(7))
    c = simulate_scan(caster, [HUMAN], T, spec, np.random.default_rng(8))
    assert np.array_equal(a.ranges, b.ranges, equal_nan=True) and np.array_equal(a.valid, b.valid)
    assert not np.array_equal(a.ranges, c.ranges, equal_nan=True)
    # round trip through an npz dictionary
    r = LidarScan.from_npz_dict(a.to_npz_dict())
    for k, v in a.to_npz_dict().items():
        assert np.array_equal(getattr(r, k), v, equal_nan=True)


def test_first_hit_wins_and_instance_ids_follow_the_meshes():
    near = cylinder((1.0, 0.0), 0.05)
    far = Box("wall", (3.0, 0.0, 1.0), (0.02, 10.0, 2.0)).triangles()
    caster = RayCaster([far, near])
    scan = simulate_scan(caster, [BACKGROUND, HUMAN], sensor_pose((0, 0, 0.5), 0.0), LidarSpec(noise_sigma_m=0.0), np.random.default_rng(0))
    mid = np.argmin(np.abs(scan.angles))
    assert abs(scan.ranges[mid] - 0.95) < 1e-3 and scan.hit_instance[mid] == HUMAN
    assert scan.hit_instance[mid + 30] == BACKGROUND
    with pytest.raises(ValueError):
        simulate_scan(caster, [HUMAN], np.eye(4), LidarSpec(), np.random.default_rng(0))


# ----------------------------------------------------------------------------------------------
# touch


def body_and_blanket():
    body = Box("body", (0.0, 0.0, 0.6), (0.4, 1.6, 0.2)).triangles()  # top at z = 0.7
    sheet_v = np.array([[-0.6, -1.0, 0.75], [0.6, -1.0, 0.75], [0.6, 1.0, 0.77], [-0.6, 1.0, 0.77]])
    sheet = (sheet_v, np.array([[0, 1, 2], [0, 2, 3]]))  # a tilted sheet 5-7 cm above the body
    return body, sheet


def test_touch_contact_lies_on_the_surface_with_an_opposing_normal():
    body, _ = body_and_blanket()
    caster = RayCaster([body])
    approach = np.array([0.3, 0.1, -1.0])
    approach /= np.linalg.norm(approach)
    start = np.array([0.0, 0.2, 0.7]) - 0.1 * approach
    c = simulate_touch(caster, [HUMAN], start, approach, TouchSpec(noise_sigma_m=0.0), np.random.default_rng(0),
                       palm_radius_m=0.0)  # one ray from the palm centre
    assert c.success and c.reason == "contact" and c.hit_instance == HUMAN
    assert abs(c.point[2] - 0.7) < 1e-6 and np.allclose(c.point, c.point_true)
    assert abs(c.travel_m - 0.1) < 1e-6
    assert np.allclose(c.normal, [0, 0, 1]) and c.normal @ approach < 0
    # from the side: the normal of the face hit
    side = simulate_touch(caster, [HUMAN], np.array([0.35, 0.0, 0.6]), np.array([-1.0, 0, 0]), TouchSpec(noise_sigma_m=0.0), np.random.default_rng(0))
    assert side.success and abs(side.point[0] - 0.2) < 1e-6 and np.allclose(side.normal, [1, 0, 0])
    # noise: isotropic, the exact point kept
    pts = np.array([simulate_touch(caster, [HUMAN], start, approach, TouchSpec(noise_sigma_m=0.02), np.random.default_rng(s),
                                   palm_radius_m=0.0).point for s in range(400)])
    assert np.allclose(pts.mean(0), c.point_true, atol=0.004) and np.allclose(pts.std(0), 0.02, atol=0.003)
    d = json.loads(json.dumps(c.to_dict()))
    r = TouchContact.from_dict(d)
    assert r.success and np.allclose(r.point, c.point) and np.allclose(r.point_true, c.point_true)


def test_touch_feels_the_blanket_before_the_body():
    body, sheet = body_and_blanket()
    caster = RayCaster([body, sheet])
    c = simulate_touch(caster, [HUMAN, BLANKET], np.array([0.0, 0.0, 0.9]), np.array([0.0, 0.0, -1.0]), TouchSpec(noise_sigma_m=0.0), np.random.default_rng(0))
    assert c.success and c.hit_instance == BLANKET
    assert abs(c.point[2] - 0.76) < 0.01 and abs(c.travel_m - (0.9 - c.point[2])) < 1e-6  # the disc: where the tilted sheet is first met
    n = np.array([0.0, -0.02, 2.0])
    assert np.allclose(c.normal, n / np.linalg.norm(n))  # the sheet's tilt, facing the palm


def test_touch_fails_explicitly_when_nothing_is_within_reach():
    body, _ = body_and_blanket()
    caster = RayCaster([body])
    spec = TouchSpec(noise_sigma_m=0.02, max_travel_m=0.20)
    c = simulate_touch(caster, [HUMAN], np.array([0.0, 0.0, 0.95]), np.array([0.0, 0.0, -1.0]), spec, np.random.default_rng(0))
    assert not c.success and c.reason == "nothing within reach along the approach (0.20 m)"
    assert np.isnan(c.point).all() and c.hit_instance == -1 and c.travel_m == 0.20
    assert json.loads(json.dumps(c.to_dict()))["point"] == [None, None, None]
    # within reach (0.25 m away with 0.3 m of travel) it succeeds; away from the body it fails
    assert simulate_touch(caster, [HUMAN], np.array([0.0, 0.0, 0.95]), np.array([0.0, 0.0, -1.0]), TouchSpec(max_travel_m=0.3), np.random.default_rng(0)).success
    assert not simulate_touch(caster, [HUMAN], np.array([0.0, 0.0, 0.95]), np.array([0.0, 0.0, 1.0]), spec, np.random.default_rng(0)).success


def test_sensor_measurements_combine_leg_returns_and_touches():
    caster = RayCaster([cylinder((1.0, 0.12), 0.06, n=64), cylinder((1.0, -0.12), 0.06, n=64)])
    scan = simulate_scan(caster, [HUMAN, HUMAN], sensor_pose((0, 0, 0.18), 0.0), LidarSpec(), np.random.default_rng(3))
    legs = detect_legs(scan)
    assert len(legs.legs) == 2
    touch_ok = TouchContact(True, "contact", np.array([1.0, 0.1, 0.5]), np.array([0, 0, 1.0]), np.array([0, 0, -1.0]), 0.1)
    touch_no = TouchContact(False, "nothing within reach along the approach (0.20 m)", np.full(3, np.nan), np.full(3, np.nan), np.array([0, 0, -1.0]), 0.2)
    sp = sensor_measurements(scan, legs, [touch_ok, touch_no])
    assert isinstance(sp, SurfacePoints)
    assert len(sp) == legs.leg_mask.sum() + 1
    assert (sp.source == "lidar").sum() == legs.leg_mask.sum() and (sp.source == "touch").sum() == 1
    assert np.allclose(sp.of("touch").points, [[1.0, 0.1, 0.5]]) and np.all(np.isfinite(sp.points))
    assert np.allclose(sp.sigma_m, 0.02) and set(sp.codes.tolist()) == {0, 1}
    r = SurfacePoints.from_npz_dict(sp.to_npz_dict())
    assert np.array_equal(r.source, sp.source) and np.allclose(r.points, sp.points)


def test_the_disc_palm_meets_a_thin_limb_the_centre_ray_misses():
    """The palm is a disc (radius PALM_RADIUS_M = 4 cm): a 3 cm thick limb 3 cm beside the palm's
    axis is felt, where the palm's centre ray alone passes it by; the contact lies on the limb."""
    from pipeline.scene.sensors import PALM_RADIUS_M, palm_offsets

    limb = cylinder((0.03, 0.0), 0.015, height=1.0, n=64)  # vertical, axis 3 cm beside the palm's
    caster = RayCaster([limb])
    start, approach = np.array([0.0, -0.15, 0.5]), np.array([0.0, 1.0, 0.0])
    spec = TouchSpec(noise_sigma_m=0.0)
    ray = simulate_touch(caster, [HUMAN], start, approach, spec, np.random.default_rng(0), palm_radius_m=0.0)
    assert not ray.success
    disc = simulate_touch(caster, [HUMAN], start, approach, spec, np.random.default_rng(0))
    assert PALM_RADIUS_M == 0.04 and disc.success and disc.hit_instance == HUMAN
    assert abs(np.hypot(disc.point_true[0] - 0.03, disc.point_true[1]) - 0.015) < 2e-3  # on the limb's surface
    assert abs(disc.travel_m - (disc.point_true[1] - start[1])) < 1e-6
    # the disc's rays: centre + 6 on the rim, perpendicular to the approach
    off = palm_offsets(approach)
    assert off.shape == (7, 3) and np.allclose(off[0], 0) and np.allclose(np.linalg.norm(off[1:], axis=1), 0.04)
    assert np.allclose(off @ approach, 0)


def test_the_guarded_move_travel_can_be_set_per_touch():
    body, _ = body_and_blanket()
    caster = RayCaster([body])
    spec = TouchSpec(noise_sigma_m=0.0, max_travel_m=0.20)
    start, down = np.array([0.0, 0.0, 0.95]), np.array([0.0, 0.0, -1.0])  # the body 0.25 m away
    assert not simulate_touch(caster, [HUMAN], start, down, spec, np.random.default_rng(0)).success
    c = simulate_touch(caster, [HUMAN], start, down, spec, np.random.default_rng(0), max_travel_m=0.30)
    assert c.success and abs(c.travel_m - 0.25) < 1e-6
    with pytest.raises(ValueError, match="max_travel_m"):
        simulate_touch(caster, [HUMAN], start, down, spec, np.random.default_rng(0), max_travel_m=-1.0)
