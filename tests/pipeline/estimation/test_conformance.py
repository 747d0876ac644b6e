"""The estimator conformance check (``pipeline.estimation.conformance``): the built-in estimator
passes it, a user's small estimator plugged in through an entry point passes it, and estimators
that break a rule fail it with the rule's name."""
from __future__ import annotations

import textwrap

import pytest
import torch

from pipeline.estimation.conformance import ConformanceError, check_estimator, standing_views
from pipeline.estimation.estimator import CameraEstimator, EstimatorConfig
from pipeline.estimation.prior import default_pose_prior
from pipeline.loop.registry import Registry

USER_ESTIMATOR = textwrap.dedent('''
    """A user's estimator: a wide Gaussian around a standing body 1 m in front of the camera."""
    import numpy as np
    import torch

    from pipeline.body.model import BodyParams
    from pipeline.estimation.distribution import PARAM_DIM, PoseDistribution, params_to_vector, sample_gaussian
    from pipeline.sensing.detections import Evidence


    class InFrontEstimator:
        def __init__(self, model, support, spread=0.3, fixed_seed=None):
            self.model, self.spread, self.fixed_seed = model, spread, fixed_seed

        def fit(self, evidence, *, init=None, support_hint=None, num_samples=64, seed=0):
            ev = evidence if isinstance(evidence, Evidence) else evidence[0]
            T = ev.camera.world_from_camera
            centre = T[:3, 3] + 1.0 * T[:3, 2]
            ml = BodyParams.neutral(1, torch.float64)
            ml.transl = torch.tensor([[centre[0], centre[1], 1.0]], dtype=torch.float64)
            mean = params_to_vector(ml)[0]
            prec = torch.eye(PARAM_DIM, dtype=torch.float64) / self.spread ** 2
            chol = torch.linalg.cholesky(prec)
            s = self.fixed_seed if self.fixed_seed is not None else seed
            samples = sample_gaussian(mean, chol, num_samples, s)
            return PoseDistribution(samples, ml.to(torch.float32), mean, prec, ev.detection.detector)


    def make(model, support):
        return InFrontEstimator(model, support)
''')


@pytest.fixture(scope="module")
def views(body_model):
    return standing_views(body_model)


@pytest.fixture
def user_plugin(tmp_path, monkeypatch):
    (tmp_path / "user_estimator.py").write_text(USER_ESTIMATOR)
    info = tmp_path / "user_estimator-0.1.dist-info"
    info.mkdir()
    (info / "METADATA").write_text("Metadata-Version: 2.1\nName: user-estimator\nVersion: 0.1\n")
    (info / "entry_points.txt").write_text("[hmr_studio_test.estimators]\nin-front = user_estimator:make\n")
    monkeypatch.syspath_prepend(str(tmp_path))
    yield
    import sys

    sys.modules.pop("user_estimator", None)


def test_the_built_in_estimator_conforms(body_model, views):
    # the interface is what is checked, not the accuracy: a short optimisation keeps it quick
    cfg = EstimatorConfig(global_iters=4, coarse_iters=4, lbfgs_iters=6)
    est = CameraEstimator(body_model, prior=default_pose_prior("standing"), config=cfg)
    rep = check_estimator(est, body_model, views=views)
    assert rep.checks["determinism"] == "ok" and rep.checks["several_views"] == "ok"


def test_a_users_estimator_plugs_in_through_an_entry_point_and_conforms(user_plugin, body_model, views):
    reg = Registry("estimator", "hmr_studio_test.estimators")
    est = reg.create("in-front", model=body_model, support="floor")
    rep = check_estimator(est, body_model, views=views)
    assert rep.checks["mean_error_in_sigmas"] < 20


def test_an_estimator_that_ignores_the_seed_fails(user_plugin, body_model, views):
    import user_estimator

    with pytest.raises(ConformanceError, match="determinism: another seed gave the same samples"):
        check_estimator(user_estimator.InFrontEstimator(body_model, "floor", fixed_seed=1), body_model, views=views)


def test_an_overconfident_estimator_fails_the_calibration_smoke_test(user_plugin, body_model, views):
    import user_estimator

    with pytest.raises(ConformanceError, match="calibration smoke test"):
        check_estimator(user_estimator.InFrontEstimator(body_model, "floor", spread=1e-4), body_model, views=views)
