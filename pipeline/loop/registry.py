"""Detectors and estimators chosen by name: one registry per kind, filled by the project's own
entries and by Python entry points, so a user's detector or estimator plugs in without editing the
project.

Built in:

========== ============ =====================================================================
kind       name         what
========== ============ =====================================================================
detector   simulated    ``pipeline.sensing.SimulatedDetector`` (reads the ground truth, noisy)
detector   blazepose    ``pipeline.sensing.BlazePoseDetector`` (the real pretrained model;
                        needs the ``blazepose`` extra)
estimator  fit          ``pipeline.estimation.CameraEstimator`` with the pose prior of the
                        person's support (floor: standing, chair: sitting, bed: lying)
estimator  learned      ``pipeline.estimation.learned.LearnedEstimator`` (the flow; several
                        views refined by ``fit``); needs trained weights
estimator  learned-...  the other trained flows (``learned-mask*``: with the person mask;
                        ``learned-blazepose``: trained on the BlazePose-like detector model)
========== ============ =====================================================================

A plug-in is an entry point in the group ``hmr_studio.detectors`` or ``hmr_studio.estimators``
whose object is a factory: ``factory(seed=...) -> Detector`` for a detector,
``factory(model=..., support=...) -> estimator`` for an estimator (``model``: the
:class:`~pipeline.body.BodyModel`, ``support``: "floor" | "chair" | "bed", what the robot's map says
the person is on). In a package's ``pyproject.toml``::

    [project.entry-points."hmr_studio.detectors"]
    my-detector = "my_package.detector:make_detector"
"""
from __future__ import annotations

import dataclasses
import importlib.metadata
from typing import Callable


class RegistryError(ValueError):
    """An unknown name, or a plug-in that cannot be loaded (one line naming it)."""


@dataclasses.dataclass(frozen=True)
class Entry:
    """name: what users type; factory: makes one (keyword arguments per kind, see the module doc);
    shared: one instance may serve many episodes in a process (no per-scene state), so callers
    may cache it; description: one line for ``--help``."""

    name: str
    factory: Callable[..., object]
    shared: bool = False
    description: str = ""
    unavailable: Callable[[], str | None] = lambda: None  # why it cannot be made here (None: it can)


class Registry:
    """Named factories of one kind, plus the entry points of ``group``."""

    def __init__(self, kind: str, group: str):
        self.kind = kind
        self.group = group
        self._entries: dict[str, Entry] = {}
        self._plugins_loaded = False

    def register(self, name: str, factory: Callable[..., object], shared: bool = False, description: str = "",
                 unavailable: Callable[[], str | None] | None = None) -> None:
        if name in self._entries:
            raise RegistryError(f"{self.kind} {name!r} is registered twice")
        self._entries[name] = Entry(name, factory, shared, description, unavailable or (lambda: None))

    def check(self, name: str) -> None:
        """Raise one line when ``name`` is unknown or cannot be made here (missing extra, weights)."""
        why = self.entry(name).unavailable()
        if why:
            raise RegistryError(f"{self.kind} {name!r}: {why}")

    def _load_plugins(self) -> None:
        if self._plugins_loaded:
            return
        self._plugins_loaded = True
        for ep in importlib.metadata.entry_points(group=self.group):
            if ep.name not in self._entries:
                self._entries[ep.name] = Entry(ep.name, _LazyFactory(ep, self.kind), False, f"plug-in {ep.value}")

    def names(self) -> list[str]:
        self._load_plugins()
        return list(self._entries)

    def entry(self, name: str) -> Entry:
        self._load_plugins()
        if name not in self._entries:
            raise RegistryError(f"unknown {self.kind} {name!r}; expected one of {', '.join(self._entries)}")
        return self._entries[name]

    def create(self, name: str, **kwargs) -> object:
        """A new instance of ``name`` (``kwargs`` as the kind's factories take them)."""
        return self.entry(name).factory(**kwargs)


@dataclasses.dataclass
class _LazyFactory:
    """An entry point, loaded when first used (a broken plug-in only fails when chosen)."""

    ep: importlib.metadata.EntryPoint
    kind: str

    def __call__(self, **kwargs):
        try:
            factory = self.ep.load()
        except Exception as e:  # noqa: BLE001 - any import error of a user's package
            raise RegistryError(f"{self.kind} {self.ep.name!r}: cannot load {self.ep.value!r}: "
                                f"{type(e).__name__}: {e}") from None
        return factory(**kwargs)


def _simulated_detector(seed: int = 0):
    from pipeline.sensing.simulated_detector import SimulatedDetector

    return SimulatedDetector(seed=seed)


def _blazepose_detector(seed: int = 0):
    try:
        from pipeline.sensing.blazepose import BlazePoseDetector

        return BlazePoseDetector()
    except ImportError as e:
        raise RegistryError(f"detector 'blazepose' needs the optional extra "
                            f"(HMR_EXTRAS=blazepose bash scripts/setup.sh): {e}") from None


def _fit_estimator(model, support: str):
    from pipeline.estimation.estimator import CameraEstimator
    from pipeline.estimation.prior import default_pose_prior
    from pipeline.scene.resolve import SUPPORT_GROUP

    return CameraEstimator(model, prior=default_pose_prior(SUPPORT_GROUP[support]))


def _learned_estimator(model, support: str, weights=None, spread: str | None = None, refine_single_view: bool = True,
                       starts: int = 1, refine: dict | None = None, flow_prior_weight: float = 0.0,
                       flow_prior_views: str = "each"):
    from pipeline.estimation.estimator import CameraEstimator
    from pipeline.estimation.learned import DEFAULT_SPREAD, DEFAULT_WEIGHTS, LearnedEstimator
    from pipeline.estimation.prior import default_pose_prior
    from pipeline.scene.resolve import SUPPORT_GROUP

    try:
        return LearnedEstimator(model, weights=DEFAULT_WEIGHTS if weights is None else weights,
                                refine_views=CameraEstimator(model, prior=default_pose_prior(SUPPORT_GROUP[support]),
                                                             **(refine or {})),
                                refine_single_view=refine_single_view, spread=spread or DEFAULT_SPREAD, starts=starts,
                                flow_prior_weight=flow_prior_weight, flow_prior_views=flow_prior_views)
    except FileNotFoundError as e:
        raise RegistryError(str(e)) from None


# the estimator demo and evaluate use unless told otherwise (session 19; "learned-converged" in sessions
# 15-18, "learned" before): results/README.md "Session 19"
DEFAULT_ESTIMATOR = "learned-flowprior"

# the refinement's L-BFGS stages run to convergence (``benchmarks/fit_sensitivity.py``, docs/estimator.md
# "The refinement is chaotic in its input"): tolerance 1e-7 per iteration, 20 / 80 / 200 iterations
CONVERGED_REFINEMENT = {"lbfgs_tolerance_change": 1e-7, "coarse_iters": 80, "lbfgs_iters": 200}


def _learned_converged(model, support: str):
    return _learned_estimator(model, support, refine=CONVERGED_REFINEMENT)


def _learned_mask(model, support: str, **kw):
    from pipeline.estimation.learned import MASK_WEIGHTS

    return _learned_estimator(model, support, weights=MASK_WEIGHTS, **kw)


def _learned_blazepose(model, support: str):
    from pipeline.estimation.learned import BLAZEPOSE_WEIGHTS

    return _learned_estimator(model, support, weights=BLAZEPOSE_WEIGHTS)


def _learned_mask_spread(model, support: str):
    return _learned_mask(model, support, spread="flow", starts=4)


def _learned_mask_laplace(model, support: str):
    return _learned_mask(model, support, spread="laplace")


# learned-flowprior: which views' densities a refinement of several views adds (LearnedEstimator.flow_prior_views)
FLOW_PRIOR_VIEWS = "each"


# learned-flowprior: the density prior only where the mask flow's mode for the first view is at most
# this deep in its camera [m] (the flows' training views: 0.4-1.5 m; pipeline.estimation.gated)
FLOW_PRIOR_MAX_DEPTH_M = 1.75


def _learned_flowprior(model, support: str):
    """The second flow (with the person mask), its density given the views the refinement's prior,
    for a person on the floor or a chair seen from close range (the flow's mode for the first view
    at most FLOW_PRIOR_MAX_DEPTH_M deep; farther, ``learned-converged``: ``DepthGatedEstimator``);
    on a bed (the robot's map says so, as it picks the pose prior's group) the first flow as
    ``learned-converged``: the second flow is poor on lying people (its mode and its density;
    docs/estimator.md)."""
    from pipeline.estimation.gated import DepthGatedEstimator
    from pipeline.scene.resolve import SUPPORT_GROUP

    if SUPPORT_GROUP[support] == "lying":
        return _learned_converged(model, support)
    near = _learned_mask(model, support, refine=CONVERGED_REFINEMENT, flow_prior_weight=1.0,
                         flow_prior_views=FLOW_PRIOR_VIEWS)
    return DepthGatedEstimator(near, _learned_converged(model, support), FLOW_PRIOR_MAX_DEPTH_M)


def _learned_mask_flow(model, support: str):
    return _learned_mask(model, support, refine_single_view=False)


def estimator_model_id(name: str) -> str | None:
    """'FILE@SHA256[:12]' of the trained weights a built-in learned estimator ``name`` loads (what a
    run folder records: a run made with other weights under the same name is another run); None for
    an estimator without weights, a plug-in, or weights that are not there."""
    import hashlib

    from pipeline.estimation import learned

    if name == "learned-flowprior":  # the second flow, the first on a bed
        paths = [learned.MASK_WEIGHTS, learned.DEFAULT_WEIGHTS]
    else:
        path = {"learned": learned.DEFAULT_WEIGHTS, "learned-converged": learned.DEFAULT_WEIGHTS,
                "learned-blazepose": learned.BLAZEPOSE_WEIGHTS}.get(
            name, learned.MASK_WEIGHTS if name in LEARNED_MASK else None)
        paths = [path]
    if any(p is None or not p.is_file() for p in paths):
        return None
    return "+".join(f"{p.name}@{hashlib.sha256(p.read_bytes()).hexdigest()[:12]}" for p in paths)


LEARNED_MASK = ("learned-mask", "learned-mask-laplace", "learned-mask-flow")


DETECTORS = Registry("detector", "hmr_studio.detectors")
DETECTORS.register("simulated", _simulated_detector,
                   description="reads the ground-truth keypoint flags; pixel noise, drop-outs, false positives")
def _blazepose_unavailable() -> str | None:
    import importlib.util

    if importlib.util.find_spec("mediapipe") is None:
        return "needs the optional extra (HMR_EXTRAS=blazepose bash scripts/setup.sh)"
    return None


def _learned_unavailable() -> str | None:
    from pipeline.estimation.learned import DEFAULT_WEIGHTS

    if not DEFAULT_WEIGHTS.is_file():
        return (f"no trained weights at {DEFAULT_WEIGHTS}; train them with `hmr-studio train-estimator --out DIR` "
                f"and copy DIR/weights.pt there")
    return None


def _mask_unavailable() -> str | None:
    from pipeline.estimation.learned import MASK_WEIGHTS

    if not MASK_WEIGHTS.is_file():
        return f"no trained weights at {MASK_WEIGHTS}; train them with `hmr-studio train-estimator --out DIR`"
    return None


def _flowprior_unavailable() -> str | None:
    return _mask_unavailable() or _learned_unavailable()


def _blazepose_weights_unavailable() -> str | None:
    from pipeline.estimation.learned import BLAZEPOSE_WEIGHTS

    if not BLAZEPOSE_WEIGHTS.is_file():
        return (f"no trained weights at {BLAZEPOSE_WEIGHTS}; train them with `hmr-studio train-estimator --out DIR "
                f"--detector-model blazepose` and copy DIR/weights.pt there")
    return None


DETECTORS.register("blazepose", _blazepose_detector, shared=True,
                   description="mediapipe's pretrained BlazePose (optional extra)", unavailable=_blazepose_unavailable)

ESTIMATORS = Registry("estimator", "hmr_studio.estimators")
ESTIMATORS.register("fit", _fit_estimator, shared=True,
                    description="Anny fitted to keypoints and silhouette, Laplace posterior")
ESTIMATORS.register("learned", _learned_estimator, shared=True,
                    description="conditional normalising flow trained on the studio's data (needs its weights)",
                    unavailable=_learned_unavailable)
ESTIMATORS.register("learned-converged", _learned_converged, shared=True,
                    description="learned, its refinement's L-BFGS run to convergence (the default in sessions 15-18; 1.7x the fit time: "
                                "start views 24 mm better on 20 robot episodes; docs/estimator.md)",
                    unavailable=_learned_unavailable)
ESTIMATORS.register("learned-blazepose", _learned_blazepose, shared=True,
                    description="a flow trained on the BlazePose-like detector model (with the person mask), its "
                                "mode refined by fit: for the blazepose detector",
                    unavailable=_blazepose_weights_unavailable)
ESTIMATORS.register("learned-mask", _learned_mask_spread, shared=True,
                    description="the second flow (with the coarse person mask): its mode and 3 likeliest samples "
                                "refined by fit, the flow's samples carried to the refined mode",
                    unavailable=_mask_unavailable)
ESTIMATORS.register("learned-mask-laplace", _learned_mask_laplace, shared=True,
                    description="the second flow's mode refined by fit, the refinement's Laplace posterior",
                    unavailable=_mask_unavailable)
ESTIMATORS.register("learned-flowprior", _learned_flowprior, shared=True,
                    description="the second flow's mode refined by fit with the flow's density given the views as the "
                                "refinement's prior (ProHMR's fitting prior), L-BFGS to convergence, Laplace posterior; "
                                "on a bed (the map), or when the flow puts the person beyond 1.75 m (outside its training "
                                "distances), learned-converged (the default since session 19)",
                    unavailable=_flowprior_unavailable)
ESTIMATORS.register("learned-mask-flow", _learned_mask_flow, shared=True,
                    description="the second flow's own distribution for one view (no refinement)",
                    unavailable=_mask_unavailable)
