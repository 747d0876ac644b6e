"""Two starts for the start view's fit: the estimator's own (the flow's mode) and the body the LiDAR's
legs or the mapped seat localised; the lower objective is kept (``LoopConfig.placed_start``: the sources
where it is tried; the default the seat only)."""
from __future__ import annotations

import dataclasses

import numpy as np
import pytest

from pipeline.loop.closed_loop import LoopConfig, _fit_loss
from pipeline.loop.episode import EpisodeOptions, episode_spec, set_up_episode
from pipeline.scene.resolve import resolve_scene
from pipeline.scene.robot_views import attach_robot
from pipeline.scene.sim_world import SimWorld
from pipeline.scene.spec import load_scene
from pipeline.sensing.detections import Detection2D


class FewKeypoints:
    """The simulated detector, keeping only its first two keypoints: what a truncated 0.7 m view
    often gives (results/README.md, session 29: 35 of the 80 standing start views have 0-2)."""

    name = "simulated"

    def __init__(self, inner):
        self._det = inner
        self.segmenter = getattr(inner, "segmenter", None)

    def detect(self, observation):
        d = self._det.detect(observation)
        conf = np.asarray(d.confidence, dtype=np.float64).copy()
        keep = np.flatnonzero(conf > 0)[:2]
        conf[np.setdiff1d(np.arange(len(conf)), keep)] = 0.0
        return Detection2D(d.detector, d.keypoints_uv, conf, bool(len(keep)), d.message, d.image_size)


class NoLoss:
    """An estimator whose distributions say nothing of their fit's objective (a user's may not)."""

    def __init__(self, inner):
        self.inner = inner

    def fit(self, evidence, **kw):
        dist = self.inner.fit(evidence, **kw)
        dist.diagnostics = {k: v for k, v in dist.diagnostics.items() if k != "loss"}
        return dist


@pytest.fixture(scope="module")
def scene(body_model):
    return attach_robot(resolve_scene(episode_spec(load_scene("standing"), start=0), body_model))


def _start(scene, body_model, detector=None, wrap=None, **over):
    setup = set_up_episode(scene, body_model, EpisodeOptions(num_samples=8, touches=0))
    if detector is not None:
        setup = dataclasses.replace(setup, detector=detector(setup.detector))
    if wrap is not None:
        setup.loop.estimator = wrap(setup.loop.estimator)
    setup.loop.config = dataclasses.replace(setup.loop.config, active_camera=False, use_lidar=False, **over)
    return setup.run(SimWorld(scene, body_model))


def test_the_start_view_keeps_the_fit_with_the_lower_objective(scene, body_model):
    ep = _start(scene, body_model, FewKeypoints, placed_start=("legs", "seat"))
    st = ep.stage("initial")
    rec = st.info["placed_start"]
    assert ep.detections["initial"].person_found and int(ep.detections["initial"].detected.sum()) == 2
    assert st.info["localised"]["source"] == "legs" and len(ep.timings["fit_s"]) == 2
    la, lb = rec["loss"], rec["loss_placed"]
    assert np.isfinite(la) and np.isfinite(lb) and la != lb
    assert rec["kept"] == ("placed" if lb < la else "estimator")
    # the suites' records carry it (pipeline.evaluation.episodes.episode_record)
    from pipeline.evaluation.episodes import episode_record

    assert episode_record(ep, scene.body.joints[0].double().numpy())["loop"]["placed_start"] == rec
    own = _start(scene, body_model, FewKeypoints)  # the default: the seat only, not the legs
    assert "placed_start" not in own.stage("initial").info and len(own.timings["fit_s"]) == 1
    assert own.stage("initial").info.get("localised") is not None
    # the estimator's own start is the first of the two, bit for bit
    assert _fit_loss(own.stages[0]) is None  # a Stage is not a distribution
    kept_loss = min(la, lb)
    own_loss = rec["loss"]
    assert own_loss == pytest.approx(la)
    if rec["kept"] == "estimator":
        np.testing.assert_array_equal(st.joints, own.stage("initial").joints)
    else:
        assert kept_loss == lb and not np.array_equal(st.joints, own.stage("initial").joints)


def test_an_estimator_without_an_objective_keeps_its_own_start(scene, body_model):
    ep = _start(scene, body_model, FewKeypoints, wrap=NoLoss, placed_start=("legs",))
    rec = ep.stage("initial").info["placed_start"]
    assert rec["loss"] is None and rec["loss_placed"] is None and rec["kept"] == "estimator"
    own = _start(scene, body_model, FewKeypoints, wrap=NoLoss, placed_start=())
    np.testing.assert_array_equal(ep.stage("initial").joints, own.stage("initial").joints)


def test_fit_loss_reads_only_a_finite_objective():
    class D:
        def __init__(self, diag):
            self.diagnostics = diag

    assert _fit_loss(D({"loss": 3.5})) == 3.5
    assert _fit_loss(D({"loss": float("nan")})) is None
    assert _fit_loss(D({"loss": "x"})) is None
    assert _fit_loss(D({})) is None and _fit_loss(object()) is None
    assert LoopConfig().placed_start == ("seat",)
    for bad in ("seat", ["seat"], None, ("legs", "mattress")):
        with pytest.raises(ValueError, match="placed_start"):
            LoopConfig(placed_start=bad)
