"""Sensor fusion's device handling (pipeline/estimation/fusion.py, pipeline/body/surface.py).

Fusion takes CPU inputs, computes on its body model's device and hands back CPU results
(pipeline/body/device.py). Without a GPU that is checked with ``device_discipline()``: inside it a
tensor made without naming a device is a data-less "meta" tensor, so fusion code that forgets its
device fails at the first operation mixing it with a real one. Each test runs the same call once
normally and once under the discipline (inputs built outside it) and asserts identical CPU
results: the device placement neither breaks nor moves the CPU numbers.
"""
import dataclasses

import numpy as np
import pytest
import torch

from pipeline.body.device import device_discipline
from pipeline.body.surface import downsampled_surface, point_to_surface
from pipeline.estimation import fusion as fu
from pipeline.estimation.fusion import (FusionConfig, SurfaceForward, closest_sample, fuse, global_offset,
                                        posterior_after, surface_forward)
from pipeline.sensing.detections import Support
from pipeline.sensing.measurements import FreeSpaceCapsule, SurfacePoints

from tests.pipeline.estimation.test_fusion import _distribution, _full_distribution, _leg_measurements, _true_params

S = 8


@pytest.fixture(scope="module")
def truth(body_model):
    with torch.no_grad():
        return body_model(_true_params())


def _fresh_caches():
    """Fusion's kept rest states and fast forwards dropped, so that the disciplined run computes
    them itself (not the tensors of the plain run)."""
    fu._REST_CACHE.clear()
    fu._FORWARDS.clear()


def _disciplined(fn):
    _fresh_caches()
    with device_discipline():
        out = fn()
    assert torch.get_default_device().type == "cpu"
    return out


def _tensors_of(obj, prefix=""):
    """{name: tensor} of a FusionResult / BodyParams / distribution / dict, one level into dicts."""
    out = {}
    if torch.is_tensor(obj):
        out[prefix] = obj
    elif dataclasses.is_dataclass(obj) and not isinstance(obj, type):
        for f in dataclasses.fields(obj):
            out.update(_tensors_of(getattr(obj, f.name), f"{prefix}.{f.name}"))
    elif isinstance(obj, dict):
        for k, v in obj.items():
            if torch.is_tensor(v) or dataclasses.is_dataclass(v):
                out.update(_tensors_of(v, f"{prefix}[{k}]"))
    return out


def _assert_identical_on_cpu(a, b):
    ta, tb = _tensors_of(a), _tensors_of(b)
    assert ta.keys() == tb.keys() and ta
    for k in ta:
        assert ta[k].device.type == "cpu" and tb[k].device.type == "cpu", k
        assert ta[k].dtype == tb[k].dtype and ta[k].shape == tb[k].shape, k
        assert torch.equal(ta[k].nan_to_num(123.0), tb[k].nan_to_num(123.0)), k


def _assert_same_result(a, b):
    _assert_identical_on_cpu(a, b)
    assert (a.ml_source, a.iterations) == (b.ml_source, b.iterations)
    assert a.ml_loss == b.ml_loss or (np.isnan(a.ml_loss) and np.isnan(b.ml_loss))
    plain = {k: v for k, v in a.diagnostics.items() if not torch.is_tensor(v)}
    assert plain == {k: v for k, v in b.diagnostics.items() if not torch.is_tensor(v)}


def test_the_disciplined_surface_forward_is_the_plain_one(body_model):
    g = torch.Generator().manual_seed(3)
    p = _true_params()
    p = dataclasses.replace(p, pose=p.pose + 0.1 * torch.randn(p.pose.shape, generator=g))
    plain = SurfaceForward(body_model)
    with torch.no_grad():
        ref = plain(p)
    fwd = _disciplined(lambda: SurfaceForward(body_model))
    for name in ("_vi", "_parents", "_eff", "_posed", "_anc", "_pair_vertex", "_pair_slot", "_slot_vertex"):
        assert getattr(fwd, name).device == body_model.device and torch.equal(getattr(fwd, name), getattr(plain, name))
    assert fwd.device == body_model.device and surface_forward(body_model).device == body_model.device
    with device_discipline(), torch.no_grad():
        mine = fwd(p)
    assert mine.device.type == "cpu" and torch.equal(mine, ref)


CONFIGS = {
    "default": (FusionConfig(iters=4), {}),
    "icp, from the samples": (FusionConfig(iters=3, offset="icp", offset_from="samples"), {}),
    "density prior, no ml": (FusionConfig(iters=3, include_ml=False, prior="density"), {}),
    "phenotype": (FusionConfig(iters=2, optimise_phenotype=True), {}),
    "robust, free space": (FusionConfig(iters=3, robust="cauchy"), {"free_space": True}),
    "chair": (FusionConfig(iters=3), {"support": Support("chair", 0.45)}),
    "bed, paper term": (FusionConfig(iters=2, data_term="paper"), {"support": Support("bed", 0.6)}),
    "offset only": (FusionConfig(method="offset"), {}),
    "closest sample": (FusionConfig(method="cs"), {}),
}


@pytest.mark.parametrize("name", list(CONFIGS))
def test_gaussian_fusion_under_the_discipline_is_the_plain_one(body_model, truth, name):
    cfg, kw = CONFIGS[name]
    dist = _distribution(S, depth_error_m=0.05)
    meas = _leg_measurements(body_model, truth, K=6)
    kw = dict(kw)
    if kw.pop("free_space", False):
        v = truth.vertices[0].numpy()
        kw["free_space"] = [FreeSpaceCapsule(start=v[100] + 0.05, end=v[2000] + 0.05, radius=0.05)]
    plain = fuse(body_model, dist, meas, cfg, seed=1, **kw)
    mine = _disciplined(lambda: fuse(body_model, dist, meas, cfg, seed=1, **kw))
    _assert_same_result(plain, mine)


def test_no_measurements_under_the_discipline(body_model):
    dist = _distribution(S)
    none = SurfacePoints(np.zeros((0, 3)), [], [])
    plain = fuse(body_model, dist, none)
    mine = _disciplined(lambda: fuse(body_model, dist, none))
    _assert_same_result(plain, mine)
    assert mine.ml_source == "ml"


def _chain_is_identical(body_model, dist, meas, more, cfg, **fuse_kw):
    """closest_sample, fuse, posterior_after and a second fuse on ``more``: identical under the
    discipline, every result on the CPU. Returns (plain, disciplined) outputs."""
    def run():
        best, i = closest_sample(body_model, dist, meas, return_index=True)
        res = fuse(body_model, dist, meas, cfg, **fuse_kw)
        post = posterior_after(dist, res)
        res2 = fuse(body_model, post, more, cfg, **fuse_kw)
        return best, i, res, post, res2

    plain = run()
    mine = _disciplined(run)
    _assert_identical_on_cpu(plain[0], mine[0])
    assert plain[1] == mine[1]
    _assert_same_result(plain[2], mine[2])
    _assert_identical_on_cpu(plain[3], mine[3])
    _assert_same_result(plain[4], mine[4])
    return plain, mine


def test_closest_sample_posterior_after_and_a_second_update_under_the_discipline(body_model, truth):
    dist = _full_distribution(S)
    meas = _leg_measurements(body_model, truth, K=6)
    more = _leg_measurements(body_model, truth, K=8)
    plain, mine = _chain_is_identical(body_model, dist, meas, more, FusionConfig(iters=3))
    assert torch.equal(mine[3].diagnostics["fusion_state"]["anchor"], plain[3].diagnostics["fusion_state"]["anchor"])


@pytest.mark.parametrize("method", ["icp", "paper"])
def test_global_offset_and_point_to_surface_under_the_discipline(truth, method):
    shift = torch.tensor([0.1, -0.05, 0.02], dtype=torch.float64)
    s = downsampled_surface()
    sel = np.random.default_rng(2).choice(np.flatnonzero(s.cluster >= 0), 10, replace=False)
    m = truth.vertices[0].double()[sel].numpy()
    V = truth.vertices.double() + shift
    cov = torch.eye(3, dtype=torch.float64) * 0.01

    def run():
        t = global_offset(V, m, method=method, prior_cov=cov, prior_center=-shift)
        d, c = point_to_surface(V, torch.as_tensor(m, device="cpu"))
        return t, d, c

    plain = run()
    mine = _disciplined(run)
    for a, b in zip(plain, mine):
        assert b.device.type == "cpu" and torch.equal(a, b)


# ----------------------------------------------------------------------------------------------
# the latent path: the learned estimator's flow distribution


@pytest.fixture(scope="module")
def flow_case(body_model):
    from pipeline.estimation.conformance import standing_views
    from pipeline.estimation.learned import LearnedEstimator
    from pipeline.scene.resolve import resolve_scene
    from pipeline.scene.spec import load_scene

    evs, _ = standing_views(body_model)
    spec = load_scene("standing")
    spec = dataclasses.replace(spec, robot=dataclasses.replace(spec.robot, enabled=False))
    verts = resolve_scene(spec, body_model).body.vertices[0].double().numpy()
    dist = LearnedEstimator(body_model).fit(evs[0], num_samples=S, seed=0)
    idx = np.random.default_rng(0).choice(len(verts), 8, replace=False)
    return dist, SurfacePoints(verts[idx], ["touch"] * 8, [0.02] * 8)


LATENT_CONFIGS = {
    "default": FusionConfig(iters=4, latent_polish=2, latent_polish_iters=3),
    "charged offset": FusionConfig(iters=3, latent_free_offset=False, latent_polish=2, latent_polish_iters=3),
    "phenotype": FusionConfig(iters=2, optimise_phenotype=True, latent_align=False, latent_polish=0),
}


@pytest.mark.parametrize("name", list(LATENT_CONFIGS))
def test_latent_fusion_under_the_discipline_is_the_plain_one(body_model, flow_case, name):
    dist, meas = flow_case
    assert dist.has_latent
    cfg = LATENT_CONFIGS[name]
    plain = fuse(body_model, dist, meas, cfg, seed=0)
    mine = _disciplined(lambda: fuse(body_model, dist, meas, cfg, seed=0))
    assert mine.diagnostics["space"] == "latent"
    _assert_same_result(plain, mine)


def test_latent_closest_sample_and_posterior_after_under_the_discipline(body_model, flow_case):
    dist, meas = flow_case
    _chain_is_identical(body_model, dist, meas, meas, FusionConfig(iters=3, latent_polish=2, latent_polish_iters=3),
                        seed=0)
