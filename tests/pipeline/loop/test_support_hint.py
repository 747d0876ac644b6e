"""What the robot's map tells the estimator about the support: the floor, the seat's or the
mattress's height (pipeline.loop.episode.support_hint), and the estimator's term that reads it."""
import numpy as np
import pytest
import torch

from pipeline.estimation.distribution import SLICES, params_to_vector
from pipeline.estimation.estimator import CameraEstimator
from pipeline.loop.episode import EpisodeOptions, support_hint
from pipeline.scene.resolve import resolve_scene
from pipeline.scene.spec import SpecError, load_scene
from pipeline.sensing.detections import Support


@pytest.fixture(scope="module")
def scenes(body_model):
    return {name: resolve_scene(load_scene(name), body_model) for name in ("standing", "sitting", "lying")}


def test_the_map_gives_the_seat_and_the_mattress_height(scenes):
    assert support_hint(scenes["standing"].spec, scenes["standing"].placement.furniture) == "floor"
    for name, kind in (("sitting", "chair"), ("lying", "bed")):
        r = scenes[name]
        s = support_hint(r.spec, r.placement.furniture)
        assert s.kind == kind and s.height_m == pytest.approx(r.placement.support_height, abs=1e-9)
        assert support_hint(r.spec, r.placement.furniture, mode="floor") is None  # the runs before session 8
        assert support_hint(r.spec) is None  # no map given
        with pytest.raises(SpecError, match="no 'chair_seat'|no 'bed_mattress'"):
            support_hint(r.spec, ())
    with pytest.raises(ValueError, match="support mode"):
        support_hint(scenes["sitting"].spec, (), mode="sofa")
    with pytest.raises(SpecError, match="support"):
        EpisodeOptions(support="sofa")


def test_the_seat_term_is_zero_on_the_true_body_and_grows_with_the_gap(body_model, scenes):
    est = CameraEstimator(body_model)
    for name in ("sitting", "lying"):
        r = scenes[name]
        s = support_hint(r.spec, r.placement.furniture)
        x = params_to_vector(r.params).double()
        lifted = x.clone()
        lifted[0, SLICES["transl"].start + 2] += 0.10  # 10 cm higher
        ctx = est._context([], x[0, SLICES["transl"]].clone(), s)
        terms = est._terms(torch.cat([x, lifted]), ctx)
        seat = terms["seat"][:, 0].numpy() * est.config.seat_sigma_m  # metres
        assert abs(seat[0]) < 0.01, (name, seat)  # the lowest supported vertex is on the seat / mattress
        assert seat[1] == pytest.approx(seat[0] + 0.10, abs=0.005)
        assert ("floor" in terms) == (name == "sitting")  # a sitting person's feet are on the floor too
        if name == "sitting":
            assert abs(terms["floor"][0, 0].item() * est.config.floor_sigma_m) < 0.03
