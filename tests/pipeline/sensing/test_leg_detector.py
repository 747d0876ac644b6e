"""The LiDAR leg detector on synthetic scans (numpy geometry) and on scans of the real scenes."""
from __future__ import annotations

import math

import numpy as np
import pytest

from pipeline.sensing.leg_detector import LegDetectorParams, detect_legs, fit_circle, segment_scan
from pipeline.sensing.measurements import LidarScan

ANGLES = np.linspace(-2.1, 2.1, 721)  # the HSR's base LiDAR


def circle_poly(c, r, n=720):
    a = np.linspace(0, 2 * np.pi, n + 1)
    return np.c_[c[0] + r * np.cos(a), c[1] + r * np.sin(a)]


def ray_polyline(angles, poly):
    """Distance along unit rays from the origin to a 2D polyline (inf on a miss)."""
    d = np.stack([np.cos(angles), np.sin(angles)], 1)[:, None, :]  # (N, 1, 2)
    a, b = poly[:-1][None], poly[1:][None]  # (1, M, 2)
    e = b - a
    den = d[..., 0] * e[..., 1] - d[..., 1] * e[..., 0]
    with np.errstate(divide="ignore", invalid="ignore"):
        t = (a[..., 0] * e[..., 1] - a[..., 1] * e[..., 0]) / den
        s = (a[..., 0] * d[..., 1] - a[..., 1] * d[..., 0]) / den
    ok = (np.abs(den) > 1e-15) & (t > 0) & (s >= 0) & (s <= 1)
    return np.where(ok, t, np.inf).min(1)


def make_scan(shapes, seed=0, sigma=0.02, angles=ANGLES):
    """A scan from the origin (sensor = world, looking +x) of polylines, range noise sigma."""
    r = np.min([ray_polyline(angles, p) for p in shapes], axis=0)
    r = r + np.random.default_rng(seed).normal(0, sigma, len(r))
    return LidarScan.from_ranges(angles, r, np.eye(4), range_limits=(0.05, 20.0))


BACK_WALL = np.array([[3.0, -6.0], [3.0, 6.0]])


def legs_at(distance, diameter, gap=0.12):
    y = gap / 2 + diameter / 2
    return [circle_poly((distance, y), diameter / 2), circle_poly((distance, -y), diameter / 2)], np.array([[distance, y], [distance, -y]])


@pytest.mark.parametrize("distance", [0.5, 1.0, 1.5])
@pytest.mark.parametrize("diameter", [0.10, 0.14])
def test_two_legs_are_accepted_at_the_papers_noise(distance, diameter):
    shapes, centres = legs_at(distance, diameter)
    found = 0
    for seed in range(20):
        det = detect_legs(make_scan(shapes + [BACK_WALL], seed))
        legs = det.legs
        assert len(legs) <= 2  # never the wall
        for leg in legs:
            err = np.linalg.norm(centres - leg.center_xy, axis=1).min()
            assert err < 0.03, (leg.summary(), centres)
            assert 0.06 < leg.size_m < 0.25 and leg.confidence >= 0.5
            assert det.leg_mask[leg.indices].all()
        found += len(legs) == 2
        assert det.leg_mask.sum() == sum(c.num_points for c in legs)
    assert found >= 18, found  # both legs in at least 90 % of the noisy scans


def test_noise_free_legs_fit_exactly():
    shapes, centres = legs_at(1.0, 0.12)
    det = detect_legs(make_scan(shapes, sigma=0.0))
    assert len(det.clusters) == 2 and len(det.legs) == 2
    for leg in det.legs:
        assert abs(leg.diameter_m - 0.12) < 2e-3 and leg.residual_m < 1e-3 and leg.arc_depth_m > 0.03
        assert np.linalg.norm(centres - leg.center_xy, axis=1).min() < 5e-3


@pytest.mark.parametrize("sigma", [0.0, 0.02])
def test_walls_are_rejected(sigma):
    walls = [
        [np.array([[1.0, -3.0], [1.0, 3.0]])],  # facing the sensor
        [np.array([[0.5, -3.0], [4.0, 1.0]])],  # oblique
        [np.array([[1.2, -2.0], [1.2, 0.0], [3.0, 0.0], [3.0, 2.0]])],  # a corner
    ]
    for shapes in walls:
        for seed in range(10):
            det = detect_legs(make_scan(shapes, seed, sigma))
            assert det.clusters and not det.legs and not det.leg_mask.any()


@pytest.mark.parametrize("sigma", [0.0, 0.02])
def test_broad_draped_surfaces_are_rejected(sigma):
    u = np.linspace(-0.6, 0.6, 400)
    wavy = np.c_[1.0 + 0.04 * np.sin(2 * np.pi * u / 0.3), u]  # a 1.2 m sheet with 4 cm folds
    bulge = circle_poly((1.5, 0.0), 0.5)  # a blanket over a body: an arc of radius 0.5 m
    a = np.linspace(-1.0, 1.0, 200)
    concave = np.c_[0.5 + 1.0 - 0.5 * np.cos(a), 0.5 * np.sin(a)]  # hollow facing the sensor
    for shapes in ([wavy, BACK_WALL], [bulge, BACK_WALL], [concave, BACK_WALL]):
        for seed in range(10):
            det = detect_legs(make_scan(shapes, seed, sigma))
            assert not det.legs, [c.summary() for c in det.legs]
            big = max(det.clusters, key=lambda c: c.num_points)
            assert big.extent_m > 0.5 or big.size_m > 0.25  # "too large diameters of blanket surface"


def test_legs_in_front_of_a_blanket_edge_still_found_and_blanket_not():
    shapes, _ = legs_at(0.8, 0.12)
    sheet = np.array([[1.4, -0.8], [1.45, 0.0], [1.4, 0.8]])
    det = detect_legs(make_scan(shapes + [sheet, BACK_WALL], 1))
    assert len(det.legs) == 2 and all(c.center_xy[0] < 1.0 for c in det.legs)


def test_thin_chair_legs_are_rejected_by_size():
    legs = []
    for x, y in ((0.8, -0.2), (0.8, 0.2), (1.2, -0.2), (1.2, 0.2)):
        legs.append(np.array([[x - 0.02, y - 0.02], [x - 0.02, y + 0.02], [x + 0.02, y + 0.02], [x + 0.02, y - 0.02], [x - 0.02, y - 0.02]]))
    for seed in range(10):
        det = detect_legs(make_scan(legs + [BACK_WALL], seed))
        assert not det.legs, [c.summary() for c in det.legs]


def test_wall_strip_seen_through_a_gap_is_not_a_leg():
    # two wide boxes near the sensor leave a 2 cm gap: a narrow strip of the far wall shows through
    near = [np.array([[0.6, 0.01], [0.6, 1.0]]), np.array([[0.6, -0.01], [0.6, -1.0]])]
    for seed in range(10):
        det = detect_legs(make_scan(near + [BACK_WALL], seed))
        strips = [c for c in det.clusters if c.center_xy[0] > 2.5 and abs(c.center_xy[1]) < 0.3]
        assert len(strips) == 1 and strips[0].scores["foreground"] < 0.5 and not strips[0].accepted
        assert not det.legs


def test_leg_sized_flat_and_concave_pieces_are_rejected_by_shape():
    plate = np.array([[1.0, -0.06], [1.0, 0.06]])  # a 12 cm flat plate: a line
    a = np.linspace(-1.2, 1.2, 100)
    hollow = np.c_[1.0 + 0.07 * np.cos(a), 0.07 * np.sin(a)]  # a 12 cm hollow facing the sensor
    for shape, feature in ((plate, "linearity"), (hollow, "arc")):
        det = detect_legs(make_scan([shape, BACK_WALL], sigma=0.0))
        (c,) = [c for c in det.clusters if c.center_xy[0] < 1.5]
        assert 0.08 < c.width_m < 0.16 and c.scores["size"] > 0.9  # leg-sized ...
        assert c.scores[feature] < 0.1 and not c.accepted  # ... but not leg-shaped
    rejected = sum(not detect_legs(make_scan([hollow, BACK_WALL], seed)).legs for seed in range(20))
    assert rejected >= 16  # at 0.02 m range noise the hollow is still mostly told apart


def test_segmentation_bridges_a_single_dropout_and_splits_at_jumps():
    shapes, _ = legs_at(1.0, 0.12)
    scan = make_scan(shapes + [BACK_WALL], sigma=0.0)
    n0 = len(segment_scan(scan))
    leg = detect_legs(scan).legs[0]
    scan.valid[leg.indices[len(leg.indices) // 2]] = False
    assert len(segment_scan(scan)) == n0  # one missing return inside a leg is bridged
    assert len(segment_scan(scan, LegDetectorParams(max_gap_beams=0))) == n0 + 1


def test_circle_fit_of_an_arc():
    a = np.linspace(-1.0, 1.0, 30)
    p = np.c_[2.0 + 0.07 * np.cos(a + np.pi), 0.5 + 0.07 * np.sin(a + np.pi)]
    c, r, rms = fit_circle(p)
    assert np.allclose(c, [2.0, 0.5], atol=1e-9) and abs(r - 0.07) < 1e-9 and rms < 1e-9
    _, r_line, _ = fit_circle(np.c_[np.linspace(0, 1, 20), np.zeros(20)])
    assert r_line > 10 or math.isinf(r_line)


# ----------------------------------------------------------------------------------------------
# real geometry: the standing and sitting presets, scanned by the studio's simulated LiDAR

SENSOR_HEIGHT = 0.1844  # the HSR's base_range_sensor_link above the floor


def plane_section(v, f, h):
    """Points where the mesh's triangle edges cross the plane z = h."""
    out = []
    for i, j in ((0, 1), (1, 2), (2, 0)):
        a, b = v[f[:, i]], v[f[:, j]]
        da, db = a[:, 2] - h, b[:, 2] - h
        m = da * db < 0
        t = da[m] / (da[m] - db[m])
        out.append(a[m] + t[:, None] * (b[m] - a[m]))
    return np.concatenate(out)


def scan_scene(name, seeds):
    from pipeline.visibility.raycast import RayCaster
    from pipeline.scene.resolve import resolve_scene
    from pipeline.scene.spec import LidarSpec, load_scene
    from pipeline.scene.sensors import sensor_pose, simulate_scan

    res = resolve_scene(load_scene(name))
    caster = RayCaster([(m.vertices, m.faces) for m in res.meshes])
    ids = [m.instance_id for m in res.meshes]
    x0, y0 = res.placement.translation[:2]
    T = sensor_pose((x0, y0 - 0.7, SENSOR_HEIGHT), math.pi / 2)  # 0.7 m in front, looking +Y at them
    scans = [simulate_scan(caster, ids, T, LidarSpec(noise_sigma_m=0.02), np.random.default_rng(s)) for s in seeds]
    section = plane_section(res.human_vertices, res.meshes[res.human_index].faces, SENSOR_HEIGHT)
    shins = []
    for side in (section[:, 0] > x0, section[:, 0] <= x0):
        s = section[side, :2]
        shins.append((s.max(0) + s.min(0)) / 2)
    return scans, np.array(shins)


@pytest.fixture(scope="module")
def standing_scans():
    return scan_scene("standing", range(5))


@pytest.fixture(scope="module")
def sitting_scans():
    return scan_scene("sitting", range(5))


def test_real_standing_person_both_shins_found_walls_rejected(standing_scans):
    scans, shins = standing_scans
    for scan in scans:
        det = detect_legs(scan)
        assert len(det.legs) == 2, [c.summary() for c in det.clusters]
        for leg in det.legs:
            assert np.linalg.norm(shins - leg.center_world[:2], axis=1).min() < 0.05
            assert np.all(scan.hit_instance[leg.indices] == 1)  # the human
        walls = [c for c in det.clusters if np.all(scan.hit_instance[c.indices] == 0)]
        assert walls and not any(c.accepted for c in walls)


def test_real_sitting_person_shins_found_chair_legs_alone_rejected(sitting_scans):
    scans, shins = sitting_scans
    for scan in scans:
        det = detect_legs(scan)
        # every accepted cluster is mostly a shin, near one; both shins found
        assert len(det.legs) == 2, [c.summary() for c in det.clusters]
        for leg in det.legs:
            inst = scan.hit_instance[leg.indices]
            assert (inst == 1).mean() > 0.5
            assert np.linalg.norm(shins - leg.center_world[:2], axis=1).min() < 0.05
        # clusters made only of chair legs (3-4 cm boxes) and only of walls are rejected
        furniture_only = [c for c in det.clusters if np.all(scan.hit_instance[c.indices] == 4)]
        assert furniture_only and not any(c.accepted for c in furniture_only)
        assert not any(c.accepted for c in det.clusters if np.all(scan.hit_instance[c.indices] == 0))


def _near(det, centre, radius):
    return [c for c in det.clusters if np.linalg.norm(c.center_xy - centre) < radius]


def test_a_leg_half_hidden_behind_the_other_leg():
    """Two 12 cm legs in line with the sensor, the far one shifted sideways so that about half of it
    shows beside the near one. The near leg is found where it is; the far one's cluster has only one
    end occluded (a foreground object, not background through a gap) and is accepted in most noisy
    scans, its centre within a leg radius (its fit sees only one side)."""
    near, far = np.array([0.8, 0.0]), np.array([1.05, 0.08])
    shapes = [circle_poly(near, 0.06), circle_poly(far, 0.06), BACK_WALL]
    found = 0
    for seed in range(20):
        det = detect_legs(make_scan(shapes, seed))
        (front,) = [c for c in det.legs if np.linalg.norm(c.center_xy - near) < 0.03]
        assert front.scores["foreground"] == 1.0
        back = _near(det, far, 0.07)
        assert len(back) <= 1 and all(c.scores["foreground"] == 1.0 for c in back)
        found += any(c.accepted for c in back)
        assert len(det.legs) <= 2
    assert found >= 14, found


def test_a_leg_partly_behind_a_chair_leg():
    """A 4 cm chair leg 30 cm in front of a 12 cm leg, covering its side: the leg is still found
    within 5 cm of its centre in most noisy scans, and the chair leg never is."""
    leg = np.array([1.0, 0.0])
    for off in (0.03, 0.05):
        x, y = 0.7, off
        box = np.array([[x - 0.02, y - 0.02], [x - 0.02, y + 0.02], [x + 0.02, y + 0.02], [x + 0.02, y - 0.02],
                        [x - 0.02, y - 0.02]])
        found = 0
        for seed in range(20):
            det = detect_legs(make_scan([circle_poly(leg, 0.06), box, BACK_WALL], seed))
            found += any(np.linalg.norm(c.center_xy - leg) < 0.05 for c in det.legs)
            assert not any(np.linalg.norm(c.center_xy - [x, y]) < 0.05 for c in det.legs)
        assert found >= 16, (off, found)


def test_jump_limit_uses_the_nearer_return_and_min_points_is_inclusive():
    """A cluster splits where neighbouring returns lie more than jump_distance_m + jump_per_range x
    (the nearer range) apart: 13.2 cm behind a return at 1 m splits (limit 13 cm; with the farther
    range it would be 13.4 cm). A cluster of exactly min_points returns is scored."""
    a = np.linspace(-0.1, 0.1, 40)
    r = np.where(np.arange(40) < 20, 1.0, 1.132)
    scan = LidarScan.from_ranges(a, r, np.eye(4), range_limits=(0.05, 20.0))
    assert [len(s) for s in segment_scan(scan)] == [20, 20]
    assert len(segment_scan(scan, LegDetectorParams(jump_distance_m=0.104))) == 1
    shapes, _ = legs_at(1.0, 0.12)
    scan = make_scan(shapes, sigma=0.0)
    leg = detect_legs(scan).legs[0]
    n = leg.num_points
    assert any(c.num_points == n for c in detect_legs(scan, LegDetectorParams(min_points=n)).legs)
    assert not any(c.num_points == n for c in detect_legs(scan, LegDetectorParams(min_points=n + 1)).legs)


def _prism(c, r, z0=0.0, z1=1.0, n=32):
    """A vertical n-gon prism (vertices, faces) around centre c (2,), radius r: a mapped post."""
    a = np.linspace(0, 2 * np.pi, n, endpoint=False)
    ring = np.c_[c[0] + r * np.cos(a), c[1] + r * np.sin(a)]
    v = np.concatenate([np.c_[ring, np.full(n, z0)], np.c_[ring, np.full(n, z1)]])
    f = []
    for i in range(n):
        j = (i + 1) % n
        f += [[i, j, n + j], [i, n + j, n + i]]
    return v, np.array(f)


def test_a_leg_sized_mapped_post_is_not_a_leg_but_a_leg_in_front_of_it_is():
    """A leg-sized post in the robot's map (a bed leg, 7 cm) and a person's leg 25 cm in front of a
    second mapped post: without the map both look like legs; with the map the post alone is rejected
    and the leg in front of the other post is kept."""
    from pipeline.sensing.leg_detector import map_ranges

    post_a, post_b, leg = np.array([1.0, 0.35]), np.array([1.3, -0.2]), np.array([1.05, -0.2])
    shapes = [circle_poly(post_a, 0.035), circle_poly(post_b, 0.035), circle_poly(leg, 0.06), BACK_WALL]
    mapped = [_prism(post_a, 0.035, -0.5, 0.5, 720), _prism(post_b, 0.035, -0.5, 0.5, 720)]
    wall = np.array([[3.0, -6.0, -1.0], [3.0, 6.0, -1.0], [3.0, 6.0, 1.0], [3.0, -6.0, 1.0]])
    mapped.append((wall, np.array([[0, 1, 2], [0, 2, 3]])))
    rejected_without = 0
    for seed in range(10):
        scan = make_scan(shapes, seed)
        plain = detect_legs(scan)
        rejected_without += not any(np.linalg.norm(c.center_xy - post_a) < 0.05 for c in plain.legs)
        m = map_ranges(scan, mapped)
        assert np.isfinite(m[scan.valid]).mean() > 0.9  # the wall closes the map in front
        det = detect_legs(scan, map_ranges=m)
        assert not any(np.linalg.norm(c.center_xy - post_a) < 0.06 for c in det.legs)
        assert any(np.linalg.norm(c.center_xy - leg) < 0.05 for c in det.legs), [c.summary() for c in det.clusters]
        on_map = [c for c in det.clusters if np.linalg.norm(c.center_xy - post_a) < 0.06]
        assert on_map and all(c.scores["map"] == 0.0 for c in on_map)
    assert rejected_without <= 3  # the map, not the shape, rejects the post
    with pytest.raises(ValueError, match="map_ranges"):
        detect_legs(make_scan(shapes, 0), map_ranges=np.zeros(3))


def test_a_leg_behind_a_mapped_chair_leg_is_a_leg_made_of_its_own_returns():
    """A chair leg (mapped, 4 cm) 7 cm in front of a person's leg (12 cm; standing-aid episode 3 of
    session 18): one segment, about half its returns on the chair leg, so not a known obstacle; the
    map's returns are dropped from it, the rest is the person's leg, centred on it."""
    from pipeline.sensing.leg_detector import map_ranges

    chair, leg = np.array([0.83, 0.0]), np.array([0.96, 0.0])
    shapes = [circle_poly(chair, 0.02), circle_poly(leg, 0.06), BACK_WALL]
    wall = np.array([[3.0, -6.0, -1.0], [3.0, 6.0, -1.0], [3.0, 6.0, 1.0], [3.0, -6.0, 1.0]])
    mapped = [_prism(chair, 0.02, -0.5, 0.5, 720), (wall, np.array([[0, 1, 2], [0, 2, 3]]))]
    mixed = 0
    for seed in range(10):
        scan = make_scan(shapes, seed, sigma=0.01)
        m = map_ranges(scan, mapped)
        on_chair = np.abs(scan.ranges - m) < 0.04
        det = detect_legs(scan, map_ranges=m)
        near = [c for c in det.clusters if np.linalg.norm(c.center_xy - leg) < 0.1]
        assert near, [c.summary() for c in det.clusters]
        for c in near:
            assert not on_chair[c.indices].any()  # no chair-leg return in the leg's cluster
        mixed += any(c.accepted for c in near)
        assert not any(np.linalg.norm(c.center_xy - chair) < 0.03 for c in det.legs)
    assert mixed >= 7  # the leg itself is found


def test_real_sitting_scene_with_the_map_keeps_both_shins(sitting_scans):
    from pipeline.scene.resolve import resolve_scene
    from pipeline.scene.spec import load_scene
    from pipeline.sensing.leg_detector import map_ranges

    res = resolve_scene(load_scene("sitting"))
    meshes = [(m.vertices, m.faces) for i, m in enumerate(res.meshes) if i != res.human_index]
    scans, shins = sitting_scans
    for scan in scans:
        det = detect_legs(scan, map_ranges=map_ranges(scan, meshes))
        assert len(det.legs) == 2, [c.summary() for c in det.clusters]
        for leg in det.legs:
            assert (scan.hit_instance[leg.indices] == 1).mean() > 0.5
        assert not any(c.accepted for c in det.clusters if (scan.hit_instance[c.indices] != 1).mean() > 0.5)
