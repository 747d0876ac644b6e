"""The camera estimator: fit accuracy in a fully visible view, determinism, prior-only fallback."""
import dataclasses
import functools

import numpy as np
import pytest
import torch

from pipeline.body import skeleton
from pipeline.sensing.detections import Detection2D, Evidence
from pipeline.estimation.estimator import CameraEstimator
from pipeline.estimation.distribution import PARAM_DIM, params_to_vector, vector_to_params
from pipeline.estimation.prior import PhenotypePrior, PosePrior
from pipeline.scene.resolve import resolve_scene, view_camera
from pipeline.scene.spec import ViewSpec, load_scene
from pipeline.sensing.simulated_detector import SimulatedDetector, observation_evidence
from pipeline.scene.sim_world import SimWorld


@functools.lru_cache(maxsize=1)
def _scene(model):
    spec = load_scene("standing")
    # a larger room so that a camera 3 m away is not inside the wall
    spec = dataclasses.replace(
        spec, robot=dataclasses.replace(spec.robot, enabled=False), room=dataclasses.replace(spec.room, size=(10.0, 10.0))
    )
    return resolve_scene(spec, model)


@pytest.fixture(scope="module")
def far_fit(body_model):
    r = _scene(body_model)
    joints = skeleton.joints_by_name(r.body.joints[0])
    cam = view_camera(ViewSpec("far", 0.0, 1.1, 3.0, "Spine"), r.spec, r.placement.translation, joints)
    obs = SimWorld(r, body_model).ground_truth(cam)
    assert obs.keypoints.visible.all()
    ev = observation_evidence(obs, SimulatedDetector(seed=1))
    est = CameraEstimator(body_model)
    return r, ev, est, est.fit(ev, support_hint="floor")


def test_vector_roundtrip():
    x = torch.randn(4, PARAM_DIM, dtype=torch.float64)
    np.testing.assert_array_equal(params_to_vector(vector_to_params(x)).numpy(), x.numpy())


def test_pose_prior_prefers_library_poses():
    prior = PosePrior("standing")
    neutral = prior.mean_pose[None].double()
    bent = neutral.clone()
    bent[0, skeleton.POSE_JOINT_NAMES.index("knee.L"), 0] += 0.8
    outside = neutral.clone()
    outside[0, skeleton.POSE_JOINT_NAMES.index("knee.L"), 0] = -0.5  # beyond the limits
    nll = prior.neg_log_prob(torch.cat([neutral, bent, outside]))
    assert nll[0] < nll[1] < nll[2]
    x = neutral.clone().requires_grad_(True)
    prior.neg_log_prob(x).sum().backward()
    assert torch.isfinite(x.grad).all()
    ph = PhenotypePrior()
    assert ph.neg_log_prob(ph.mean[None]) < ph.neg_log_prob(torch.full((1, 6), 0.05, dtype=torch.float64))


def test_fit_recovers_joints_in_full_view(far_fit):
    r, ev, est, dist = far_fit
    with torch.no_grad():
        j = est.model(dist.ml.to(torch.float64)).joints[0]
    err = (j - r.body.joints[0].double()).norm(dim=-1).numpy()
    assert err.mean() < 0.08, err  # measured ~5 cm: depth/size stays ambiguous from one view
    assert err.max() < 0.15, err
    res = dist.diagnostics["keypoint_residual_px"]
    assert np.median(list(res.values())) < 5.0
    assert dist.diagnostics["timings"]["total"] > 0  # recorded (its size depends on the machine's load)


def test_distribution_shapes_and_density(far_fit):
    r, ev, est, dist = far_fit
    assert dist.samples.batch_size == est.config.num_samples and dist.ml.batch_size == 1
    assert dist.detector == "simulated"
    assert est.prior.limits.within(dist.samples.pose, tol=1e-5)
    p = dist.samples.to(torch.float64)
    p.pose.requires_grad_(True)
    ld = dist.log_density(p)
    assert ld.shape == (dist.samples.batch_size,)
    ld.sum().backward()
    assert torch.isfinite(p.pose.grad).all() and p.pose.grad.abs().sum() > 0
    assert float(dist.log_density(dist.ml.to(torch.float64))[0]) >= float(ld.detach().max())


def test_same_seed_same_samples(far_fit):
    r, ev, est, dist = far_fit
    a, b, c = dist.draw(16, seed=4), dist.draw(16, seed=4), dist.draw(16, seed=5)
    for x, y in zip(a.tensors(), b.tensors()):
        assert torch.equal(x, y)
    assert not torch.equal(a.pose, c.pose)


def test_no_person_gives_prior_only(body_model, far_fit):
    r, ev, est, _ = far_fit
    empty = Evidence(Detection2D.empty("simulated", (640, 480)), ev.camera)
    d1 = est.fit(empty, seed=3)
    d2 = est.fit(empty, seed=3)
    assert d1.diagnostics["prior_only"]
    for x, y in zip(d1.samples.tensors(), d2.samples.tensors()):
        assert torch.equal(x, y)
    std = d1.std_params()
    assert float(std.transl.min()) > 0.5  # nothing says where the person is
    assert float(std.global_orient[0, 2]) > 1.0  # nor which way they face
    with torch.no_grad():
        v = body_model(d1.samples).vertices
    assert torch.isfinite(v).all()


def test_nobody_seen_but_placed_settles_the_priors_body_onto_the_support(body_model, far_fit):
    """No image evidence, but a place (the loop's localisation: a neutral standing body at a made-up
    height): a sitting estimator returns the sitting prior's body there, its seat vertices on the
    seat's top and its feet on the floor; lying keeps the place as given."""
    from pipeline.body.model import BodyParams
    from pipeline.estimation.prior import default_pose_prior
    from pipeline.sensing.detections import Support

    _, ev, _, _ = far_fit
    empty = Evidence(Detection2D.empty("simulated", (640, 480)), ev.camera)
    init = BodyParams.neutral(1, torch.float64)
    init.global_orient = torch.tensor([[0.0, 0.0, 0.7]], dtype=torch.float64)
    init.transl = torch.tensor([[0.3, -0.2, 0.95]], dtype=torch.float64)
    seat_top = 0.45
    est = CameraEstimator(body_model, prior=default_pose_prior("sitting"))
    d = est.fit(empty, init=init, support_hint=Support("chair", seat_top))
    assert d.diagnostics["prior_only"] and d.diagnostics["settled"]
    with torch.no_grad():
        v = est.model(d.ml.to(torch.float64)).vertices[0]
    assert abs(float(v[est._seat_idx, 2].min()) - seat_top) < 0.02
    assert float(v[est._foot_idx, 2].min()) < 0.02
    knee = skeleton.POSE_JOINT_NAMES.index("knee.L")
    assert abs(float(d.ml.pose[0, knee, 0] - est.prior.mean_pose[knee, 0])) < 0.3  # the sitting prior's knee
    np.testing.assert_allclose(d.ml.transl[0, :2].double().numpy(), [0.3, -0.2], atol=0.05)  # stays at the place
    lying = CameraEstimator(body_model, prior=default_pose_prior("lying"))
    dl = lying.fit(empty, init=init, support_hint=Support("bed", 0.5))
    assert not dl.diagnostics["settled"]
    np.testing.assert_allclose(dl.ml.transl.double().numpy(), init.transl.numpy(), atol=1e-6)


def test_the_localised_place_is_a_soft_prior_on_the_roots_horizontal_position(body_model, far_fit):
    """``Support.place_xy`` (the robot's localisation) pulls the root of a fit the keypoints leave
    free (two keypoints: the depth along their rays is open) to the place, as the Gaussian "place"
    term of ``place_sigma_m``; without a place the same fit stays where the keypoints put it."""
    from pipeline.sensing.detections import Support

    r, ev, est, _ = far_fit
    det = ev.detection
    keep = np.isin(np.arange(len(det.confidence)), [skeleton.COCO_KEYPOINT_NAMES.index(n)
                                                   for n in ("left_shoulder", "right_shoulder")])
    few = Evidence(dataclasses.replace(det, confidence=np.where(keep, det.confidence, 0.0)), ev.camera)
    truth = r.body.joints[0].double().numpy()[skeleton.EVAL_JOINT_NAMES.index("Pelvis")]
    cam_xy = ev.camera.world_from_camera[:2, 3]
    away = truth[:2] + 0.5 * (truth[:2] - cam_xy) / np.linalg.norm(truth[:2] - cam_xy)  # 0.5 m deeper
    free = est.fit(few, support_hint="floor")
    placed = est.fit(few, support_hint=Support("floor", place_xy=tuple(away), place_sigma_m=0.05))
    assert "place" not in free.diagnostics["terms"]
    t = placed.ml.transl[0, :2].double().numpy()
    assert np.linalg.norm(t - away) < 0.5 * np.linalg.norm(free.ml.transl[0, :2].double().numpy() - away)
    expected = 0.5 * float((((t - away) / 0.05) ** 2).sum())
    assert placed.diagnostics["terms"]["place"] == pytest.approx(expected, rel=1e-3)
    assert placed.diagnostics["support_hint"]["place_xy"] == pytest.approx(tuple(away))
    # the Laplace posterior knows the place: the root's horizontal spread is at most the prior's
    assert float(placed.std_params().transl[0, :2].max()) <= 0.05 + 1e-6


def test_the_maps_facing_is_a_soft_prior_on_the_heading_of_a_settled_body(body_model, far_fit):
    """``Support.facing_xy`` (a chair's front, from the map) turns the priors' body settled where
    nobody was seen to face it, as the "facing" term of ``facing_sigma_rad``, and the Laplace
    posterior's heading spread is then about that scale; without it the body keeps the heading it
    was placed with (the 180 deg orientation prior leaves the heading free)."""
    from pipeline.body.model import BodyParams
    from pipeline.rotations import axis_angle_to_matrix
    from pipeline.sensing.detections import Support

    r, ev, est, _ = far_fit
    i = ev.camera.intrinsics
    nobody = Evidence(Detection2D.empty("none", (i.width, i.height), "no person found"), ev.camera)
    init = BodyParams.neutral(1)
    pelvis = r.body.joints[0].double().numpy()[skeleton.EVAL_JOINT_NAMES.index("Pelvis")]
    init.transl = torch.tensor([[pelvis[0], pelvis[1], 0.95]], dtype=torch.float32)

    def front(d):
        f = -axis_angle_to_matrix(d.ml.global_orient.double())[0, :2, 1].numpy()
        return f / np.linalg.norm(f)

    free = est.fit(nobody, init=init, support_hint="floor")
    turned = est.fit(nobody, init=init, support_hint=Support("floor", facing_xy=(2.0, 0.0), facing_sigma_rad=0.1))
    assert free.diagnostics["settled"] and turned.diagnostics["settled"]
    assert "facing" not in free.diagnostics["terms"] and "facing" in turned.diagnostics["terms"]
    assert np.degrees(np.arccos(np.clip(front(free) @ [0.0, -1.0], -1, 1))) < 10.0  # placed facing -Y
    assert np.degrees(np.arccos(np.clip(front(turned) @ [1.0, 0.0], -1, 1))) < 10.0  # turned to +X
    assert turned.diagnostics["support_hint"]["facing_xy"] == pytest.approx((1.0, 0.0))  # stored as a unit vector
    # the heading's spread: the yaw of the posterior's samples about the mode, within ~ the prior's scale
    f_s = -axis_angle_to_matrix(turned.samples.global_orient.double())[:, :2, 1].numpy()
    spread = np.degrees(np.std(np.arctan2(f_s[:, 1], f_s[:, 0])))
    f_free = -axis_angle_to_matrix(free.samples.global_orient.double())[:, :2, 1].numpy()
    assert spread < 12.0 < np.degrees(np.std(np.arctan2(f_free[:, 0], -f_free[:, 1]))), spread


def test_one_view_list_is_the_single_evidence_fit(far_fit):
    r, ev, est, dist = far_fit
    d = est.fit([ev], support_hint="floor")
    assert torch.equal(d.mean, dist.mean) and torch.equal(d.precision, dist.precision)
    assert d.diagnostics["keypoint_residual_px"] == dist.diagnostics["keypoint_residual_px"]
    assert d.diagnostics["num_views"] == 1 and len(d.diagnostics["views"]) == 1
    with pytest.raises(ValueError):
        est.fit([])


def _in_frame(cam, pts):
    T = cam.camera_from_world
    c = pts @ T[:3, :3].T + T[:3, 3]
    i = cam.intrinsics
    u, v = i.fx * c[:, 0] / c[:, 2] + i.cx, i.fy * c[:, 1] / c[:, 2] + i.cy
    return (c[:, 2] > 0) & (u >= 0) & (u < i.width) & (v >= 0) & (v < i.height)


def test_two_views_combine_evidence(body_model):
    """A truncated front view (0.7 m, h = 1.0: no head, no knees) plus a view from 45 deg, 1.5 m,
    h = 1.3 (head and knees in frame): the joint fit is at least as good as each single-view fit on
    the joints that view sees, and the parts only the second view sees get narrower than in the
    first view's fit."""
    from pipeline.estimation.uncertainty import uncertainty

    r = _scene(body_model)
    names = skeleton.EVAL_JOINT_NAMES
    gt = r.body.joints[0].double().numpy()
    joints = {n: gt[i] for i, n in enumerate(names)}
    views = [ViewSpec("front", 0.0, 1.0, 0.7, "Spine"), ViewSpec("side", 45.0, 1.3, 1.5, "Spine")]
    cams = [view_camera(v, r.spec, r.placement.translation, joints) for v in views]
    evs = [observation_evidence(SimWorld(r, body_model).ground_truth(c), SimulatedDetector(seed=1)) for c in cams]
    seen = [_in_frame(c, gt) for c in cams]
    head = names.index("Head")
    knees = [names.index("L Knee"), names.index("R Knee")]
    assert not seen[0][head] and seen[1][head] and not seen[0][knees].any() and seen[1][knees].all()
    est = CameraEstimator(body_model)
    fits = [est.fit(evs[0]), est.fit(evs[1]), est.fit(evs)]
    err, std = [], []
    for d in fits:
        with torch.no_grad():
            j = est.model(d.ml.to(torch.float64)).joints[0].numpy()
        err.append(np.linalg.norm(j - gt, axis=1))
        js = uncertainty(body_model, d).joint_std_by_name()
        std.append(np.array([js[n] for n in names]))
    both = fits[2].diagnostics
    assert both["num_views"] == 2 and [v["num_keypoints"] for v in both["views"]] == [
        f.diagnostics["num_keypoints"] for f in fits[:2]
    ]
    # measured: all joints 55 / 82 mm (front / side alone) -> 21 mm together
    assert err[2].mean() <= min(err[0].mean(), err[1].mean()), [e.mean() for e in err]
    for v in (0, 1):
        assert err[2][seen[v]].mean() <= err[v][seen[v]].mean(), (v, [e[seen[v]].mean() for e in err])
    # measured: head std 6.1 cm (front alone) -> 1.8 cm, knees 6.2 -> 1.9 cm
    assert std[2][head] < 0.6 * std[0][head], (std[0][head], std[2][head])
    assert np.all(std[2][knees] < 0.6 * std[0][knees]), (std[0][knees], std[2][knees])


def test_the_nearest_in_frame_point_is_that_of_the_masked_distance_table():
    """``_nearest`` over the in-frame points alone returns what the full (B, C, N) table with the
    others at infinity returns (its first minimum), ties and bodies with nothing in frame included."""
    from pipeline.estimation.estimator import _nearest

    def masked_table(contour, uv, inside):
        c, p = contour.float(), uv.float()
        d2 = torch.baddbmm((p * p).sum(-1)[:, None, :], c[None].expand(p.shape[0], -1, -1), p.transpose(1, 2),
                           alpha=-2.0) + (c * c).sum(-1)[None, :, None]
        return d2.masked_fill(~inside[:, None, :], float("inf")).argmin(-1)

    g = torch.Generator().manual_seed(0)
    for trial in range(60):
        B = 1 + trial % 3
        C, N = int(torch.randint(5, 160, (1,), generator=g)), int(torch.randint(1, 3000, (1,), generator=g))
        contour = torch.rand(C, 2, generator=g, dtype=torch.float64) * torch.tensor([640.0, 480.0], dtype=torch.float64)
        uv = torch.rand(B, N, 2, generator=g, dtype=torch.float64) * 900 - 100
        if trial % 3 == 0:
            uv = uv.round()  # equal distances
        inside = (uv[..., 0] >= 0) & (uv[..., 0] < 640) & (uv[..., 1] >= 0) & (uv[..., 1] < 480)
        if trial % 7 == 0:
            inside[0] = False  # nothing of the first body in frame
        assert torch.equal(_nearest(contour, uv, inside), masked_table(contour, uv, inside)), trial


def test_upright_hinge_is_zero_near_upright_and_grows_to_a_body_upside_down(body_model):
    """Standing/sitting: the body's up axis may lean ``upright_free_deg`` freely, beyond it the hinge grows
    monotonically to 180 deg (the Gaussian "tilt" term on the sine falls back to 0 there)."""
    from pipeline.estimation.prior import default_pose_prior

    est = CameraEstimator(body_model, prior=default_pose_prior("standing"))
    deg = torch.tensor([0.0, 15.0, 25.0, 50.0, 90.0, 135.0, 179.0], dtype=torch.float64)
    rotvec = torch.zeros(len(deg), 3, dtype=torch.float64)
    rotvec[:, 0] = torch.deg2rad(deg)  # about the world x axis
    terms = est._orientation_terms(rotvec)
    hinge = terms["_upright"][:, 0]
    assert hinge[:2].abs().max() == 0.0  # within 20 deg: free
    assert (hinge[2:].diff() > 0).all() and hinge[2] > 0
    assert terms["tilt"][-1].norm() < terms["tilt"][4].norm()  # the sine term alone would accept upside down
    lying = CameraEstimator(body_model, prior=default_pose_prior("lying"))
    assert "_upright" not in lying._orientation_terms(rotvec)
    off = CameraEstimator(body_model, prior=default_pose_prior("standing"),
                          config=dataclasses.replace(est.config, upright_free_deg=None))
    assert "_upright" not in off._orientation_terms(rotvec)
