"""The BlazePose-like detector model: its rules, and that its fit recovers a known model."""
import dataclasses
import json

import numpy as np
import pytest

from pipeline.body import skeleton
from pipeline.estimation.detector_models import (
    DEFAULT_BLAZEPOSE_MODEL, BlazePoseLikeDetectorModel, DetectorFitData, fit_blazepose_like, keypoint_classes,
    mirror_index, swapped_views,
)

K = len(skeleton.COCO_KEYPOINT_NAMES)


def _truth(n, rng):
    """n synthetic views: keypoints spread over and beyond a 640 x 480 image at 0.5-3 m."""
    depth = rng.uniform(0.5, 3.0, (n, 1)) + rng.normal(0, 0.05, (n, K))
    uv = np.stack([rng.uniform(-200, 840, (n, K)), rng.uniform(-150, 630, (n, K))], -1)
    in_frame = (uv[..., 0] >= -0.5) & (uv[..., 0] <= 639.5) & (uv[..., 1] >= -0.5) & (uv[..., 1] <= 479.5)
    visible = in_frame & (rng.random((n, K)) < 0.7)
    return uv, in_frame, visible, depth


def _known():
    return BlazePoseLikeDetectorModel(
        found_weights=(1.0, -4.0, -0.5, 1.5, 1.5), error_m=tuple(np.linspace(0.01, 0.03, K)),
        class_scale=(1.0, 2.5, 4.0), outlier_rate=(0.03, 0.08, 0.1), outlier_m=(0.15, 0.25, 0.3),
        swap_rate=0.1, confidence_beta=((8.0, 1.5), (3.0, 2.0), (1.5, 3.0)))


def _landmarks(model, uv, in_frame, visible, depth, rng):
    """The raw landmarks the model would give, everywhere (no image check): the fit's input."""
    wide = dataclasses.replace(model, image_size=(10**6, 10**6))
    # the same rules with an image so large that every landmark is in it (the same pixel errors:
    # the wide camera's pixels mapped back through the two principal points and focal lengths)
    a, b = model.intrinsics, wide.intrinsics
    r = b.fx / a.fx
    c_a, c_b = np.array([a.cx, a.cy]), np.array([b.cx, b.cy])
    out, det, conf = wide.apply((uv - c_a) * r + c_b, in_frame, visible, depth, rng)
    lm = np.where(det[..., None], (out - c_b) / r + c_a, np.nan)
    return lm, np.where(det, conf, np.nan), det.any(1)


def test_apply_reports_nothing_for_a_view_not_found_and_only_in_image_positions():
    rng = np.random.default_rng(0)
    uv, inf, vis, depth = _truth(400, rng)
    m = _known()
    out, det, conf = m.apply(uv, inf, vis, depth, np.random.default_rng(1))
    assert out.shape == (400, K, 2) and det.shape == conf.shape == (400, K)
    assert np.all(out[~det] == 0) and np.all(conf[~det] == 0) and np.all(conf[det] > 0)
    u, v = out[..., 0][det], out[..., 1][det]
    assert u.min() >= -0.5 and u.max() <= 639.5 and v.min() >= -0.5 and v.max() <= 479.5
    p = m.found_probability(inf, vis, depth)
    assert 0.05 < p.mean() < 0.95  # the synthetic views span found and not found
    # behind the camera: never reported
    depth2 = depth.copy()
    depth2[:, 0] = -1.0
    inf2 = inf.copy()
    inf2[:, 0] = False
    _, det2, _ = m.apply(uv, inf2, vis & inf2, depth2, np.random.default_rng(1))
    assert not det2[:, 0].any()


def test_apply_is_deterministic_per_seed():
    rng = np.random.default_rng(0)
    args = _truth(50, rng)
    a = _known().apply(*args, np.random.default_rng(7))
    b = _known().apply(*args, np.random.default_rng(7))
    c = _known().apply(*args, np.random.default_rng(8))
    assert all(np.array_equal(x, y) for x, y in zip(a, b))
    assert not np.array_equal(a[2], c[2])


def test_the_fit_recovers_a_known_model():
    rng = np.random.default_rng(3)
    m = _known()
    uv, inf, vis, depth = _truth(6000, rng)
    lm, lc, _ = _landmarks(m, uv, inf, vis, depth, np.random.default_rng(4))
    found = np.isfinite(lc).any(1)
    data = DetectorFitData(uv, inf, vis, depth, found, lm, lc)
    fit, stats = fit_blazepose_like(data)
    # the features are correlated (truncation, visible fraction): compare the probabilities
    dp = np.abs(fit.found_probability(inf, vis, depth) - m.found_probability(inf, vis, depth))
    assert dp.mean() < 0.02 and dp.max() < 0.1
    assert np.allclose(fit.error_m, m.error_m, rtol=0.15)
    assert np.allclose(fit.class_scale, m.class_scale, rtol=0.2)  # the outliers widen the median a little
    assert np.allclose(fit.outlier_rate, m.outlier_rate, atol=0.03)
    assert abs(fit.swap_rate - m.swap_rate) < 0.03
    for (a, b), (a0, b0) in zip(fit.confidence_beta, m.confidence_beta):
        assert a / (a + b) == pytest.approx(a0 / (a0 + b0), abs=0.03)
    assert stats["found"] == int(found.sum()) and stats["swapped_views"] > 0


def test_swapped_views_are_found_by_the_mirror_match():
    rng = np.random.default_rng(5)
    uv, inf, vis, depth = _truth(20, rng)
    inf[:] = True
    lm = uv.copy()
    lm[:10] = uv[:10][:, mirror_index()]
    data = DetectorFitData(uv, inf, vis, depth, np.ones(20, bool), lm, np.ones((20, K)))
    swapped, decided = swapped_views(data, 554.0)
    assert swapped.tolist() == [True] * 10 + [False] * 10 and decided.all()


def test_classes():
    inf = np.array([[True, True, False, False]])
    vis = np.array([[True, False, False, False]])
    depth = np.array([[1.0, 1.0, 1.0, -0.2]])
    assert keypoint_classes(inf, vis, depth).tolist() == [[0, 1, 2, -1]]


def test_model_files_round_trip_and_bad_files_name_the_problem(tmp_path):
    m = _known()
    p = tmp_path / "model.json"
    p.write_text(json.dumps({"model": m.to_dict()}))
    assert BlazePoseLikeDetectorModel.load(p) == m
    bad = m.to_dict()
    del bad["swap_rate"]
    p.write_text(json.dumps(bad))
    with pytest.raises(ValueError, match="swap_rate"):
        BlazePoseLikeDetectorModel.load(p)
    with pytest.raises(FileNotFoundError, match="fit-detector-model"):
        BlazePoseLikeDetectorModel.load(tmp_path / "none.json")


def test_training_batches_go_through_the_blazepose_like_model(body_model):
    """The generator with the BlazePose-like model: the same seed, the same batch; views the model
    finds nobody in report nothing; occluded keypoints are reported with confidence too."""
    from pipeline.estimation import training_data as td

    cfg = td.TrainingDataConfig(bodies_per_batch=4, views_per_body=16, detector=_known(),
                                phenotypes=td.PhenotypeSource(pool_size=4, batch_size=16, cache=False))
    gen = td.TrainingDataGenerator(cfg, body_model)
    a, b = gen.generate(3), gen.generate(3)
    np.testing.assert_array_equal(a.keypoints, b.keypoints)
    np.testing.assert_array_equal(a.confidence, b.confidence)
    none = ~a.detected.any(1)
    assert 0 < none.sum() < len(a)
    assert np.all(a.keypoints[~a.detected] == 0)
    hidden = a.detected & a.in_frame & ~a.visible
    assert hidden.any()  # BlazePose guesses hidden keypoints
    sim = td.TrainingDataGenerator(dataclasses.replace(cfg, detector=None), body_model).generate(3)
    np.testing.assert_array_equal(sim.pose, a.pose)  # the detector model changes the conditioning only
    assert not np.array_equal(sim.detected, a.detected)
