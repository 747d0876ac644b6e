"""Detectors and estimators by name: the built-in ones, one clear error for an unknown name, and a
user's plug-in found through a real entry point (a distribution installed on ``sys.path``)."""
from __future__ import annotations

import sys
import textwrap

import pytest

from pipeline.loop.episode import make_detector, make_estimator
from pipeline.loop.registry import DETECTORS, ESTIMATORS, Registry, RegistryError
from pipeline.sensing.simulated_detector import SimulatedDetector


def test_built_in_names():
    assert {"simulated", "blazepose"} <= set(DETECTORS.names())
    assert "fit" in ESTIMATORS.names()
    det = DETECTORS.create("simulated", seed=3)
    assert isinstance(det, SimulatedDetector) and det.seed == 3


def test_learned_converged_is_learned_with_its_refinement_run_to_convergence(body_model):
    """``learned-converged``: the same flow and refinement as ``learned``, only the refinement's L-BFGS
    settings differ (the settings ``benchmarks/fit_sensitivity.py`` measured as "converged")."""
    import dataclasses
    import importlib.util
    import pathlib

    from pipeline.loop.registry import CONVERGED_REFINEMENT, estimator_model_id

    a = make_estimator("learned", body_model, "floor")
    b = make_estimator("learned-converged", body_model, "floor")
    assert dataclasses.replace(a.refine_views.config, **CONVERGED_REFINEMENT) == b.refine_views.config
    assert b.refine_views.config != a.refine_views.config and b.refine_views.config.lbfgs_tolerance_change == 1e-7
    assert estimator_model_id("learned-converged") == estimator_model_id("learned") is not None
    path = pathlib.Path(__file__).resolve().parents[3] / "benchmarks" / "fit_sensitivity.py"
    spec = importlib.util.spec_from_file_location("fit_sensitivity", path)
    bench = importlib.util.module_from_spec(spec)
    spec.loader.exec_module(bench)
    assert bench.VARIANTS["converged"] == CONVERGED_REFINEMENT


def test_learned_flowprior_is_the_mask_flow_with_its_density_as_prior_and_the_first_flow_on_a_bed(body_model):
    """``learned-flowprior``: on the floor or a chair the second flow (person mask), its density the
    refinement's prior, the refinement run to convergence, gated by depth (far: ``learned-converged``);
    on a bed exactly ``learned-converged``."""
    import dataclasses

    from pipeline.estimation.learned import DEFAULT_WEIGHTS, MASK_WEIGHTS
    from pipeline.loop.registry import CONVERGED_REFINEMENT, estimator_model_id

    from pipeline.estimation.gated import DepthGatedEstimator
    from pipeline.loop.registry import FLOW_PRIOR_MAX_DEPTH_M

    conv = make_estimator("learned-converged", body_model, "chair")
    for support in ("floor", "chair"):
        gated = make_estimator("learned-flowprior", body_model, support)
        # close range: the flow prior; beyond the flows' training distances: learned-converged
        assert isinstance(gated, DepthGatedEstimator) and gated.max_depth_m == FLOW_PRIOR_MAX_DEPTH_M == 1.75
        fp, far = gated.near, gated.far
        assert fp.flow.config.mask_grid == (16, 12) and fp.flow_prior_weight == 1.0 and fp.spread == "laplace"
        assert fp.refine_views.config == conv.refine_views.config  # the same refinement settings
        assert fp.refine_views.prior.group == make_estimator("learned-converged", body_model, support).refine_views.prior.group
        assert far.flow.config.mask_grid is None and far.flow_prior_weight == 0.0
        assert far.refine_views.config == conv.refine_views.config
        assert far.refine_views.prior.group == fp.refine_views.prior.group
    bed = make_estimator("learned-flowprior", body_model, "bed")
    assert bed.flow.config.mask_grid is None and bed.flow_prior_weight == 0.0
    assert dataclasses.replace(bed.refine_views.config) == dataclasses.replace(
        make_estimator("learned", body_model, "bed").refine_views.config, **CONVERGED_REFINEMENT)
    mid = estimator_model_id("learned-flowprior")
    assert mid.startswith(MASK_WEIGHTS.name + "@") and ("+" + DEFAULT_WEIGHTS.name + "@") in mid


def test_unknown_name_is_one_line_naming_it_and_the_choices():
    with pytest.raises(RegistryError, match=r"unknown detector 'nope'; expected one of simulated, blazepose"):
        DETECTORS.create("nope", seed=0)


def test_shared_instances_come_from_the_cache_and_seeded_ones_do_not(body_model):
    cache: dict = {}
    a = make_estimator("fit", body_model, "floor", cache)
    assert make_estimator("fit", body_model, "floor", cache) is a
    assert make_estimator("fit", body_model, "chair", cache) is not a
    assert make_detector("simulated", 1, cache) is not make_detector("simulated", 1, cache)


@pytest.fixture
def plugin_dist(tmp_path, monkeypatch):
    """A distribution 'my-plugin' with entry points in a test group, importable from tmp_path."""
    pkg = tmp_path / "my_plugin"
    pkg.mkdir()
    (pkg / "__init__.py").write_text(textwrap.dedent('''
        class EveryPixelDetector:
            name = "every-pixel"
            def __init__(self, seed):
                self.seed = seed

        def make(seed=0):
            return EveryPixelDetector(seed)

        def broken(seed=0):
            raise AssertionError("never called: the module does not import")
    '''))
    (pkg / "bad.py").write_text("raise ImportError('missing dependency xyz')\n")
    info = tmp_path / "my_plugin-0.1.dist-info"
    info.mkdir()
    (info / "METADATA").write_text("Metadata-Version: 2.1\nName: my-plugin\nVersion: 0.1\n")
    (info / "entry_points.txt").write_text(
        "[hmr_studio_test.detectors]\nevery-pixel = my_plugin:make\nbroken = my_plugin.bad:broken\n")
    monkeypatch.syspath_prepend(str(tmp_path))
    yield
    sys.modules.pop("my_plugin", None)
    sys.modules.pop("my_plugin.bad", None)


def test_a_plugin_is_found_through_its_entry_point(plugin_dist):
    reg = Registry("detector", "hmr_studio_test.detectors")
    reg.register("simulated", lambda seed=0: SimulatedDetector(seed=seed))
    assert reg.names() == ["simulated", "every-pixel", "broken"]
    det = reg.create("every-pixel", seed=7)
    assert det.name == "every-pixel" and det.seed == 7
    with pytest.raises(RegistryError, match=r"detector 'broken': cannot load 'my_plugin.bad:broken': "
                                            r"ImportError: missing dependency xyz"):
        reg.create("broken", seed=0)


def test_a_name_registered_twice_is_refused():
    reg = Registry("estimator", "hmr_studio_test.none")
    reg.register("a", dict)
    with pytest.raises(RegistryError, match="registered twice"):
        reg.register("a", dict)
