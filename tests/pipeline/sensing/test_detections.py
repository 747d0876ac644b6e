"""Detection2D / Evidence and the simulated detector, on ground truth built without Blender."""
import dataclasses

import numpy as np
import pytest

from pipeline.body import skeleton
from pipeline.sensing.detections import Detection2D, Evidence
from pipeline.visibility.ground_truth import PointFlags
from pipeline.scene.resolve import resolve_scene
from pipeline.scene.spec import load_scene
from pipeline.sensing.simulated_detector import SimulatedDetector, simulated_silhouette, observation_evidence
from pipeline.scene.sim_world import SimWorld


@pytest.fixture(scope="module")
def front_obs(body_model):
    spec = load_scene("standing")
    spec = dataclasses.replace(spec, robot=dataclasses.replace(spec.robot, enabled=False))
    resolved = resolve_scene(spec, body_model)
    return SimWorld(resolved, body_model).ground_truth(resolved.cameras["front"])


def test_detection_validates_and_zeroes_undetected():
    uv = np.full((17, 2), 7.0)
    conf = np.zeros(17)
    conf[3] = 0.9
    d = Detection2D("x", uv, conf, True, "ok", (640, 480))
    assert d.detected.sum() == 1 and np.all(d.keypoints_uv[~d.detected] == 0)
    with pytest.raises(ValueError):
        Detection2D("x", uv, np.full(17, 1.5), True, "ok", (640, 480))
    e = Detection2D.empty("x", (640, 480))
    assert not e.person_found and e.message == "no person found" and e.confidence.sum() == 0


def test_evidence_checks_sizes(front_obs):
    det = Detection2D.empty("x", (640, 480))
    with pytest.raises(ValueError):
        Evidence(det, front_obs.camera, silhouette=np.zeros((10, 10), bool))
    with pytest.raises(ValueError):
        Evidence(Detection2D.empty("x", (320, 240)), front_obs.camera)


def test_reports_only_visible_keypoints(front_obs):
    vis = front_obs.keypoints.visible
    assert 0 < vis.sum() < 17  # the truncated 0.7 m view: head and legs out of frame
    det = SimulatedDetector(dropout=0.0, false_positive_rate=0.0, seed=3)
    for _ in range(20):
        d = det.detect(front_obs)
        assert d.person_found and d.detector == "simulated"
        np.testing.assert_array_equal(d.detected, vis)
        assert np.all(d.confidence[vis] >= 0.5)


def test_noise_statistics(front_obs):
    vis = front_obs.keypoints.visible
    det = SimulatedDetector(pixel_noise_px=3.0, dropout=0.0, false_positive_rate=0.0, seed=1)
    errs = np.concatenate([(det.detect(front_obs).keypoints_uv - front_obs.keypoints.uv)[vis] for _ in range(300)])
    assert abs(errs.mean()) < 0.3
    assert 2.7 < errs.std() < 3.3


def test_dropout_and_false_positives(front_obs):
    vis = front_obs.keypoints.visible
    det = SimulatedDetector(dropout=0.3, false_positive_rate=0.2, seed=2)
    w, h = 640, 480
    n_drop = n_vis = n_fp = n_hidden = 0
    for _ in range(300):
        d = det.detect(front_obs)
        n_vis += vis.sum()
        n_drop += (~d.detected & vis).sum()
        n_hidden += (~vis).sum()
        fp = d.detected & ~vis
        n_fp += fp.sum()
        assert np.all(d.confidence[fp] <= 0.3)
        assert np.all((d.keypoints_uv[d.detected] >= -0.5) & (d.keypoints_uv[d.detected] < [w - 0.5, h - 0.5]))
    # a visible keypoint is missing when dropped and not replaced by a false positive: 0.3 * 0.8
    assert 0.19 < n_drop / n_vis < 0.29
    assert 0.16 < n_fp / n_hidden < 0.24


def test_deterministic_per_seed_and_call(front_obs):
    a, b = SimulatedDetector(seed=5), SimulatedDetector(seed=5)
    da = [a.detect(front_obs).keypoints_uv for _ in range(3)]
    db = [b.detect(front_obs).keypoints_uv for _ in range(3)]
    for x, y in zip(da, db):
        np.testing.assert_array_equal(x, y)
    assert not np.array_equal(da[0], da[1])  # successive calls differ
    r1 = a.detect(front_obs, rng=np.random.default_rng(9)).keypoints_uv
    r2 = b.detect(front_obs, rng=np.random.default_rng(9)).keypoints_uv
    np.testing.assert_array_equal(r1, r2)


def test_no_person_found(front_obs):
    flags = front_obs.keypoints
    hidden = PointFlags(flags.uv, flags.depth, np.zeros(17, bool), flags.occluded, np.zeros(17, bool))
    obs = dataclasses.replace(front_obs, keypoints=hidden)
    d = SimulatedDetector(false_positive_rate=0.5).detect(obs)
    assert not d.person_found and d.message == "no person found" and d.confidence.sum() == 0


def test_silhouette_is_the_human_instance(front_obs):
    m = simulated_silhouette(front_obs)
    assert m.dtype == bool and m.shape == (480, 640)
    np.testing.assert_array_equal(m, front_obs.gt.instance == 1)
    ev = observation_evidence(front_obs, SimulatedDetector())
    assert ev.silhouette is not None and ev.camera is front_obs.camera
    assert len(skeleton.COCO_KEYPOINT_NAMES) == ev.detection.keypoints_uv.shape[0]


def test_support_validates_and_reads_the_floor_string():
    from pipeline.sensing.detections import Support, as_support

    assert as_support(None) is None
    assert as_support("floor") == Support("floor", 0.0)
    s = Support("bed", 0.5)
    assert as_support(s) is s and s.height_m == 0.5
    for bad in (dict(kind="sofa"), dict(kind="chair", height_m=float("nan")), dict(kind="bed", height_m=-0.1),
                dict(kind="floor", height_m=0.3), dict(kind="floor", place_xy=(0.1, float("inf"))),
                dict(kind="chair", height_m=0.45, place_xy=(1.0, 2.0, 3.0)),
                dict(kind="floor", place_xy=(0.0, 0.0), place_sigma_m=0.0),
                dict(kind="chair", height_m=0.45, facing_xy=(0.0, 0.0)), dict(kind="chair", height_m=0.45, facing_xy=(1.0,)),
                dict(kind="chair", height_m=0.45, facing_xy=(float("nan"), 1.0)),
                dict(kind="chair", height_m=0.45, facing_xy=(0.0, 1.0), facing_sigma_rad=-0.1)):
        with pytest.raises(ValueError, match="Support"):
            Support(**bad)
    placed = Support("chair", 0.45, place_xy=np.array([1, 2]), place_sigma_m=0.05)
    assert placed.place_xy == (1.0, 2.0) and isinstance(placed.place_xy[0], float)
    facing = Support("chair", 0.45, facing_xy=np.array([0.0, -3.0]), facing_sigma_rad=0.35)
    assert facing.facing_xy == (0.0, -1.0) and facing.facing_sigma_rad == 0.35  # a unit vector
    with pytest.raises(ValueError, match="support_hint"):
        as_support("chair")  # a chair needs its seat's height: a Support, not a string
