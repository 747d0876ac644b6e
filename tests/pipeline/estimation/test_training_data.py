"""The estimator's training data without Cycles (pipeline/estimation/training_data.py): shapes and
ranges, determinism, visibility against the ground-truth rule, the blanket, the detector model."""
import dataclasses

import numpy as np
import pytest

from pipeline.body import skeleton
from pipeline.body.joint_limits import default_joint_limits
from pipeline.camera import Camera, look_at
from pipeline.estimation import training_data as td
from pipeline.scene.resolve import resolve_scene
from pipeline.scene.spec import load_scene
from pipeline.sensing.simulated_detector import SimulatedDetector
from pipeline.visibility.ground_truth import point_flags
from pipeline.visibility.raycast import RayCaster

SMALL_POOL = td.PhenotypeSource(pool_size=6, batch_size=16, cache=False)


def small(**kw) -> td.TrainingDataConfig:
    return td.TrainingDataConfig(**{"bodies_per_batch": 6, "views_per_body": 8, "phenotypes": SMALL_POOL, **kw})


@pytest.fixture(scope="module")
def gen(body_model):
    return td.TrainingDataGenerator(small(arm_probability=0.5, box_probability=0.5), body_model)


@pytest.fixture(scope="module")
def batch(gen):
    return gen.generate(0)


def test_shapes(batch):
    n = len(batch)
    assert n == 6 * 8
    shapes = {"pose": (n, 19, 3), "orient_cam": (n, 3), "orient_cam_matrix": (n, 3, 3), "phenotype": (n, 6),
              "root_image": (n, 2), "root_log_depth": (n,), "root_cam": (n, 3), "keypoints": (n, 17, 2),
              "detected": (n, 17), "confidence": (n, 17), "camera_height": (n,), "camera_pitch": (n,),
              "camera_roll": (n,), "keypoints_true": (n, 17, 2), "keypoints_depth": (n, 17), "in_frame": (n, 17),
              "visible": (n, 17), "keypoints3d_cam": (n, 17, 3), "joints3d_cam": (n, 17, 3), "body_index": (n,)}
    for name, shape in shapes.items():
        assert getattr(batch, name).shape == shape, name
    for name, arr in batch.arrays().items():
        assert np.all(np.isfinite(arr)), name


def test_ranges(gen, batch):
    cfg = gen.config
    assert default_joint_limits().within(batch.pose.astype(np.float64), tol=1e-5)
    assert np.all((batch.phenotype >= 0) & (batch.phenotype <= 1))
    # the eye on the circle about the root: uniform range or the ring, bedside range on a bed
    d = batch.distance
    bed = batch.support == td.SUPPORTS.index("bed")
    lo = np.where(bed, cfg.bed_distance_range_m[0], cfg.distance_range_m[0])
    assert np.all(((d >= lo - 1e-6) & (d <= cfg.distance_range_m[1] + 1e-6)) | np.isclose(d, cfg.ring_distance_m))
    depth = np.exp(batch.root_log_depth)
    assert np.all((depth > 0.1) & (depth < 2.5))
    np.testing.assert_allclose(batch.root_image * depth[:, None], batch.root_cam[:, :2], atol=1e-5)
    h_lo, h_hi = gen.camera_height_range()
    assert np.all((batch.camera_height >= h_lo - 1e-6) & (batch.camera_height <= h_hi + 1e-6))
    assert 0.8 < h_lo < 0.9 and 1.2 < h_hi < 1.4  # HSR: lift 0-0.69 m (torso x0.5), tilt -1.57..0.52 rad
    assert np.all((batch.camera_pitch >= -1.57 - 1e-6) & (batch.camera_pitch <= 0.52 + 1e-6))
    assert np.abs(batch.camera_roll).max() < 1e-9
    # the orientation target is camera_from_body
    from scipy.spatial.transform import Rotation

    np.testing.assert_allclose(Rotation.from_rotvec(batch.orient_cam).as_matrix(), batch.orient_cam_matrix, atol=1e-5)
    # visible keypoints are in the image; detections are normalised pixels inside the image
    assert not np.any(batch.visible & ~batch.in_frame)
    w, h = batch.intrinsics.width, batch.intrinsics.height
    uv = batch.uv_pixels(batch.keypoints_true)[batch.visible]
    assert np.all((uv >= -0.5) & (uv < [w - 0.5, h - 0.5]))
    det = batch.uv_pixels(batch.keypoints)[batch.detected]
    assert np.all((det >= -0.5 - 1e-3) & (det < [w - 0.5 + 1e-3, h - 0.5 + 1e-3]))
    assert np.all((batch.confidence > 0) == batch.detected)
    # the camera aims at its look-at joint unless the tilt was clamped
    look = np.array([skeleton.EVAL_JOINT_NAMES.index(j) for j in batch.look_at_names])[batch.look_at]
    tgt = batch.joints3d_cam[np.arange(len(batch)), look]
    free = (batch.camera_pitch > -1.57 + 1e-4) & (batch.camera_pitch < 0.52 - 1e-4)
    assert free.mean() > 0.8
    np.testing.assert_allclose(tgt[free, :2] / tgt[free, 2:3], 0, atol=1e-5)
    # some views have the arm or a box, on a bed sometimes a blanket
    assert batch.arm.any() and batch.box.any()
    assert not np.any(batch.blanket & ~bed)


def test_same_seed_same_batch(gen, batch, body_model):
    other = gen.generate(1)  # refits the scenes with other bodies in between
    again = gen.generate(0)
    fresh = td.TrainingDataGenerator(gen.config, body_model).generate(0)
    for name, arr in batch.arrays().items():
        np.testing.assert_array_equal(arr, getattr(again, name), err_msg=name)
        np.testing.assert_array_equal(arr, getattr(fresh, name), err_msg=name)
    assert not np.array_equal(other.keypoints_true, batch.keypoints_true)


def _random_views(root: np.ndarray, joints: np.ndarray, rng: np.random.Generator, n: int) -> np.ndarray:
    out = []
    for _ in range(n):
        az, d, h = rng.uniform(0, 2 * np.pi), rng.uniform(0.5, 1.5), rng.uniform(0.9, 1.3)
        eye = np.array([root[0] + d * np.sin(az), root[1] - d * np.cos(az), h])
        out.append(look_at(eye, joints[rng.integers(len(joints))]))
    return np.stack(out)


@pytest.fixture(scope="module")
def standing(body_model):
    spec = load_scene("standing")
    spec = dataclasses.replace(spec, robot=dataclasses.replace(spec.robot, enabled=False))
    return resolve_scene(spec, body_model)


@pytest.mark.parametrize("backend", ["raycaster", "refit"])
def test_visibility_matches_point_flags(standing, backend):
    if backend == "refit" and not td.refit_available():
        pytest.skip("the Embree library of embreex cannot be loaded")
    r = standing
    intr = r.cameras["front"].intrinsics
    kp = r.body.keypoints[0].double().numpy()
    verts = r.human_vertices
    wfc = np.concatenate([np.stack([r.cameras[v].world_from_camera for v in ("front", "front_left")]),
                          _random_views(r.placement.translation, r.body.joints[0].double().numpy(),
                                        np.random.default_rng(0), 30)])
    full = RayCaster([(m.vertices, m.faces) for m in r.meshes])  # human, room (and furniture, if any)
    ref = [point_flags(Camera(intr, T), full, kp, r.human_index, verts) for T in wfc]
    # no occluder added: exactly the ground truth's flags
    got = td.visibility_flags(wfc, intr, kp, verts, r.meshes[0].faces, backend=backend)
    for name in ("in_frame", "occluded", "visible"):
        np.testing.assert_array_equal(getattr(got, name), np.stack([getattr(f, name) for f in ref]), err_msg=name)
    np.testing.assert_allclose(got.uv, np.stack([f.uv for f in ref]), atol=1e-9)
    assert got.visible.any() and (got.in_frame & ~got.visible).any()
    # a box between each camera and the person (analytic here, triangles in the reference)
    rng = np.random.default_rng(1)
    boxes = []
    for T in wfc:
        eye = T[:3, 3]
        c = eye + rng.uniform(0.3, 0.7) * (kp[rng.integers(17)] - eye)
        yaw = rng.uniform(0, 2 * np.pi)
        axes = np.array([[np.cos(yaw), -np.sin(yaw), 0], [np.sin(yaw), np.cos(yaw), 0], [0, 0, 1.0]])
        boxes.append([td.OrientedBox(c, axes, rng.uniform(0.05, 0.2, 3))])
    got = td.visibility_flags(wfc, intr, kp, verts, r.meshes[0].faces, boxes=boxes, backend=backend)
    ref = np.stack([point_flags(Camera(intr, T), RayCaster([(m.vertices, m.faces) for m in r.meshes] + [b[0].triangles()]),
                                kp, r.human_index, verts).visible for T, b in zip(wfc, boxes)])
    assert (got.visible == ref).mean() >= 0.95
    assert (ref.sum() < np.stack([f.visible for f in [point_flags(Camera(intr, T), full, kp, r.human_index, verts)
                                                      for T in wfc]]).sum())  # the boxes hide something


def test_refit_scene_equals_raycaster(body_model):
    if not td.refit_available():
        pytest.skip("the Embree library of embreex cannot be loaded")
    import torch

    from pipeline.body.model import BodyParams

    g = torch.Generator().manual_seed(0)
    p = BodyParams.neutral(4, dtype=torch.float32)
    p.pose = torch.randn(4, 19, 3, generator=g) * 0.3
    p.phenotype = torch.rand(4, 6, generator=g)
    with torch.no_grad():
        V = body_model(p).vertices.double().numpy()
    casters = td._Casters("refit")
    box = td.OrientedBox(np.array([0.2, -0.9, 0.2]), np.eye(3), np.array([0.02, 0.02, 0.04])).triangles()
    rng = np.random.default_rng(0)
    for v in V:  # the first body builds the BVH, the others refit it
        meshes = [(v, body_model.faces), box]
        scene = casters.caster("test", meshes)
        origin = np.array([0.3, -1.2, 0.1])  # Anny's body frame: the pelvis at the origin
        d = v[rng.integers(0, len(v), 4000)] + rng.normal(0, 0.05, (4000, 3)) - origin
        a, b = scene.cast(origin, d), RayCaster(meshes).cast(origin, d)
        np.testing.assert_array_equal(a.mesh, b.mesh)
        np.testing.assert_array_equal(a.triangle, b.triangle)
        np.testing.assert_array_equal(a.t, b.t)
        assert (a.mesh == 0).mean() > 0.3 and (a.mesh == 1).mean() > 0.01


def test_blanket_hides_more_keypoints(body_model):
    base = dict(supports=(("bed", 1.0),), arm_probability=0.0, box_probability=0.0, views_per_body=16)
    with_b = td.TrainingDataGenerator(small(blanket_probability=1.0, **base), body_model).generate(2)
    without = td.TrainingDataGenerator(small(blanket_probability=0.0, **base), body_model).generate(2)
    np.testing.assert_array_equal(with_b.keypoints_true, without.keypoints_true)  # the same bodies and views
    assert with_b.blanket.all() and not without.blanket.any()
    assert not np.any(with_b.visible & ~without.visible)
    assert with_b.visible.sum() < 0.8 * without.visible.sum()
    np.testing.assert_array_equal(with_b.in_frame, without.in_frame)


def test_blanket_lies_on_the_body(body_model):
    cfg = small(supports=(("bed", 1.0),))
    g = td.TrainingDataGenerator(cfg, body_model)
    body = g._draw_bodies(4, td._Timer())[0]
    mattress = next(b for b in body.furniture if b.name == "bed_mattress")
    for cover in ("legs", "lower_body", "full"):
        v, f = td.blanket_heightfield(body.vertices, body.joints, mattress, cover, (1.7, 1.4), 40)
        assert v.shape == (1600, 3) and f.shape == (2 * 39 * 39, 3)
        P = body.vertices
        down = RayCaster([(v, f)]).cast(np.c_[P[:, :2], np.full(len(P), 5.0)], np.tile([0, 0, -1.0], (len(P), 1)))
        under = np.isfinite(down.t)
        assert under.mean() > 0.3
        assert np.all(P[under, 2] <= 5.0 - down.t[under] + 1e-6)  # no vertex above the blanket it lies under
        assert v[:, 2].min() >= mattress.center[2] + mattress.size[2] / 2 - 0.3 - 1e-9


def _synthetic_views(n: int, rng: np.random.Generator):
    uv = rng.uniform([40, 40], [600, 440], (n, 17, 2))  # far from the border: no clipping of the noise
    visible = rng.random((n, 17)) < 0.6
    return uv, visible


def test_simulated_detector_model_is_the_simulated_detector():
    rng = np.random.default_rng(0)
    uv, visible = _synthetic_views(200, rng)
    visible[:5] = False  # "no person found" views too
    model = td.SimulatedDetectorModel()
    got_uv, got_det, got_conf = model.apply(uv, visible, visible, np.ones(visible.shape), np.random.default_rng(7))
    det = SimulatedDetector()
    stream = np.random.default_rng(7)
    for i in range(len(uv)):
        obs = td._DetectorView(model._view.camera.intrinsics)
        obs.keypoints = td._KeypointFlags(uv[i], visible[i])
        d = det.detect(obs, stream)
        np.testing.assert_array_equal(got_uv[i], d.keypoints_uv)
        np.testing.assert_array_equal(got_conf[i], d.confidence)
        np.testing.assert_array_equal(got_det[i], d.detected)
    assert not got_det[:5].any()


def test_simulated_detector_model_statistics():
    rng = np.random.default_rng(1)
    uv, visible = _synthetic_views(3000, rng)
    got_uv, det, conf = td.SimulatedDetectorModel().apply(uv, visible, visible, np.ones(visible.shape),
                                                          np.random.default_rng(2))
    s = SimulatedDetector()
    fp = det & (conf < td_true_min())
    true = det & ~fp
    # drop-outs among visible keypoints that are not false positives
    dropout = 1.0 - true[visible].sum() / (visible & ~fp).sum()
    assert abs(dropout - s.dropout) < 0.006
    assert abs(fp.mean() - s.false_positive_rate) < 0.004
    assert not np.any(true & ~visible)
    err = (got_uv - uv)[true]
    assert abs(err.std() - s.pixel_noise_px) < 0.05 and np.abs(err.mean(0)).max() < 0.05
    assert abs(conf[true].mean() - 0.85) < 0.01 and conf[true].min() >= 0.5


def td_true_min() -> float:
    from pipeline.sensing.simulated_detector import TRUE_CONFIDENCE

    return TRUE_CONFIDENCE[2]


def test_pose_source():
    lib = td.PoseSource().library()
    assert len(lib) >= 20
    src = td.PoseSource(exclude=("standing/neutral", "standing/waving"))
    poses, keys = src.draw(np.random.default_rng(0), "standing", 200)
    assert "standing/neutral" not in keys and "standing/waving" not in keys and len(set(keys)) > 5
    exact, k2 = td.PoseSource(keys=("sitting/upright",), noise_frac=0.0).draw(np.random.default_rng(0), "sitting", 3)
    assert k2 == ["sitting/upright"] * 3
    np.testing.assert_allclose(exact, np.repeat(lib["sitting/upright"].angles.numpy()[None], 3, 0), atol=1e-6)
    uni, _ = td.PoseSource(uniform_probability=1.0).draw(np.random.default_rng(1), "standing", 50)
    assert default_joint_limits().within(uni.astype(np.float64), tol=1e-5)
    legs = [skeleton.POSE_JOINT_NAMES.index(n) for n in skeleton.POSE_JOINT_NAMES if n.split(".")[0] in ("hip", "knee")]
    arms = [skeleton.POSE_JOINT_NAMES.index(n) for n in td.UPPER_BODY_JOINTS]
    base, _ = td.PoseSource(uniform_probability=0.0).draw(np.random.default_rng(1), "standing", 50)
    assert np.abs(uni[:, arms] - base[:, arms]).mean() > 3 * np.abs(uni[:, legs] - base[:, legs]).mean()
    with pytest.raises(ValueError, match="unknown library pose"):
        td.PoseSource(exclude=("standing/nonsense",)).library()
    with pytest.raises(ValueError, match="no support"):
        td.TrainingDataGenerator(small(supports=(("bed", 1.0),), poses=td.PoseSource(keys=("standing/neutral",))))


def test_phenotype_pool_is_cached(tmp_path, monkeypatch, body_model):
    monkeypatch.setenv("HMR_STUDIO_CACHE", str(tmp_path))
    src = td.PhenotypeSource(pool_size=3, pool_seed=5, batch_size=16)
    a = td.phenotype_pool(src)
    files = list((tmp_path / "phenotypes").glob("*.npy"))
    assert a.shape == (3, 6) and len(files) == 1
    np.testing.assert_array_equal(np.load(files[0]), a)
    np.testing.assert_array_equal(td.phenotype_pool(src), a)


def test_coarse_mask_is_the_instance_pass_at_cell_centres(standing):
    """Without the segmenter's errors the coarse mask is the person's pixels of the ground-truth
    instance pass read at the cell centres; with them it is that mask with its contour moved."""
    from pipeline.estimation.flow import mask_cells

    r = standing
    intr = r.cameras["front"].intrinsics
    wfc = np.stack([r.cameras[v].world_from_camera for v in ("front", "front_left")])
    caster = RayCaster([(m.vertices, m.faces) for m in r.meshes])
    exact = td.coarse_masks(caster, wfc, intr, None, (16, 12), np.random.default_rng(0))
    noisy = td.coarse_masks(caster, wfc, intr, None, (16, 12), np.random.default_rng(0), shift_px=6.0, wobble_px=4.0)
    for v, T in enumerate(wfc):
        origin, dirs = Camera(intr, T).pixel_rays()
        person = (caster.cast(origin, dirs).mesh == r.human_index).reshape(intr.height, intr.width)
        ref = mask_cells(person, (16, 12)).astype(bool)
        assert ref.sum() >= 20
        assert (exact[v] == ref).mean() >= 0.98
        assert 0.85 <= (noisy[v] == ref).mean() < 1.0 or (noisy[v] == ref).all()
    missing = td.coarse_masks(caster, wfc, intr, None, (16, 12), np.random.default_rng(0), missing_probability=1.0)
    assert not missing.any()


def test_generated_masks_follow_the_visible_keypoints(body_model):
    from pipeline.estimation.flow import mask_cell_centres

    b = td.TrainingDataGenerator(small(mask_missing_probability=0.0), body_model).generate(5)
    assert b.mask.shape == (len(b), 192) and b.mask.dtype == bool
    seen = b.visible.sum(1) >= 3
    assert (b.mask[seen].sum(1) > 0).mean() >= 0.9
    # a visible keypoint lies within a cell of a person cell
    cen = mask_cell_centres(b.intrinsics.width, b.intrinsics.height, (16, 12))
    uv = b.uv_pixels(b.keypoints_true)
    near = []
    for i, k in zip(*np.nonzero(b.visible)):
        cells = cen[b.mask[i]]
        if len(cells):
            near.append(np.abs(cells - uv[i, k]).max(1).min() <= 45.0)
    assert np.mean(near) >= 0.9
    assert td.TrainingDataGenerator(small(mask_grid=None), body_model).generate(5).mask is None
