"""A conformance check that any pose estimator can be run through (the project's own and a user's).

    from pipeline.estimation.conformance import check_estimator
    report = check_estimator(my_estimator, body_model)      # raises ConformanceError naming the check
    print(report.summary())

An estimator is an object with ``fit(evidence or [evidence, ...], *, init=None, support_hint=None,
num_samples=64, seed=0) -> PoseDistribution`` (docs/estimator.md, "Plugging in an estimator").
The checks, on real ray-cast views of a resolved standing scene (no Blender):

1. **shapes**: S samples and a batch-1 mode, finite, poses within the joint limits, phenotype in
   [0, 1]; a finite, differentiable ``log_density``;
2. **determinism**: the same seed gives the same samples, another seed other samples;
3. **no detection**: an empty detection (the detector saw nobody) still gives a valid distribution;
4. **several views**: a list of two views gives a valid distribution;
5. **calibration smoke test**: the truth's joints lie within ``max_sigma`` predicted standard
   deviations of the samples' mean, on average over joints (a loose bound that catches a
   collapsed or exploded spread, not a calibration metric).
"""
from __future__ import annotations

import dataclasses
import time

import numpy as np
import torch

from pipeline.body.joint_limits import default_joint_limits
from pipeline.body.model import BodyModel, BodyParams
from pipeline.estimation.distribution import PoseDistributionBase
from pipeline.sensing.detections import Detection2D, Evidence


class ConformanceError(AssertionError):
    """A failed check: the message names it and what was found."""


@dataclasses.dataclass
class ConformanceReport:
    """What each check measured (seconds per fit, the calibration ratio, ...)."""

    checks: dict = dataclasses.field(default_factory=dict)

    def summary(self) -> str:
        return "; ".join(f"{k}: {v}" for k, v in self.checks.items())


def _fail(check: str, msg: str) -> ConformanceError:
    return ConformanceError(f"estimator conformance: {check}: {msg}")


def _validate(dist, check: str, num_samples: int) -> None:
    if not isinstance(dist, PoseDistributionBase):
        raise _fail(check, f"fit must return a PoseDistributionBase (got {type(dist).__name__})")
    s, ml = dist.samples, dist.ml
    if not isinstance(s, BodyParams) or s.batch_size != num_samples:
        raise _fail(check, f"samples must be BodyParams of batch {num_samples} (got {getattr(s, 'batch_size', s)})")
    if not isinstance(ml, BodyParams) or ml.batch_size != 1:
        raise _fail(check, "ml (the mode) must be BodyParams of batch 1")
    for name, t in zip(("pose", "global_orient", "transl", "phenotype"), s.tensors()):
        if not torch.isfinite(t).all():
            raise _fail(check, f"samples.{name} has non-finite values")
    lim = default_joint_limits()
    if not lim.within(s.pose.double(), tol=1e-4):
        raise _fail(check, "sample poses lie outside the joint limits")
    if (s.phenotype < -1e-6).any() or (s.phenotype > 1 + 1e-6).any():
        raise _fail(check, "sample phenotypes lie outside [0, 1]")
    x = BodyParams(*(t.detach().clone().double().requires_grad_(True) for t in ml.tensors()))
    lp = dist.log_density(x)
    if lp.shape != (1,) or not torch.isfinite(lp).all():
        raise _fail(check, f"log_density of the mode must be a finite (1,) tensor (got {lp})")
    lp.sum().backward()
    if x.pose.grad is None or not torch.isfinite(x.pose.grad).all():
        raise _fail(check, "log_density must be differentiable w.r.t. the pose")


def standing_views(model: BodyModel, detector=None):
    """Two ray-cast views (front 0.7 m, side 1.5 m) of the standing preset without the robot, the
    evidence of each, and the ground-truth joints (17, 3)."""
    from pipeline.body import skeleton
    from pipeline.scene.resolve import resolve_scene, view_camera
    from pipeline.scene.sim_world import SimWorld
    from pipeline.scene.spec import ViewSpec, load_scene
    from pipeline.sensing.simulated_detector import SimulatedDetector, observation_evidence

    spec = load_scene("standing")
    spec = dataclasses.replace(spec, robot=dataclasses.replace(spec.robot, enabled=False))
    r = resolve_scene(spec, model)
    world = SimWorld(r, model)
    joints = skeleton.joints_by_name(r.body.joints[0])
    views = [ViewSpec("front", 0.0, 1.0, 0.7, "Spine"), ViewSpec("side", 45.0, 1.3, 1.5, "Spine")]
    det = detector or SimulatedDetector(seed=1)
    evs = [observation_evidence(world.ground_truth(view_camera(v, r.spec, r.placement.translation, joints)), det)
           for v in views]
    return evs, r.body.joints[0].double().numpy()


def check_estimator(estimator, model: BodyModel, num_samples: int = 16, max_sigma: float = 20.0,
                    views=None) -> ConformanceReport:
    """Run the checks of the module docstring on ``estimator``; raises :class:`ConformanceError`."""
    rep = ConformanceReport()
    evs, gt = views or standing_views(model)
    t = time.perf_counter()
    d1 = estimator.fit(evs[0], num_samples=num_samples, seed=3)
    rep.checks["fit_s"] = round(time.perf_counter() - t, 3)
    _validate(d1, "shapes", num_samples)
    d2 = estimator.fit(evs[0], num_samples=num_samples, seed=3)
    if not all(torch.equal(a, b) for a, b in zip(d1.samples.tensors(), d2.samples.tensors())):
        raise _fail("determinism", "the same seed gave different samples")
    d3 = estimator.fit(evs[0], num_samples=num_samples, seed=4)
    if all(torch.equal(a, b) for a, b in zip(d1.samples.tensors(), d3.samples.tensors())):
        raise _fail("determinism", "another seed gave the same samples")
    rep.checks["determinism"] = "ok"
    w, h = evs[0].camera.intrinsics.width, evs[0].camera.intrinsics.height
    empty = Evidence(Detection2D.empty("nobody", (w, h)), evs[0].camera)
    _validate(estimator.fit(empty, num_samples=num_samples, seed=0), "no detection", num_samples)
    rep.checks["no_detection"] = "ok"
    _validate(estimator.fit(list(evs), num_samples=num_samples, seed=0), "several views", num_samples)
    rep.checks["several_views"] = "ok"
    with torch.no_grad():
        j = model(d1.samples.to(model.dtype)).joints.double().numpy()  # (S, 17, 3)
    mean, std = j.mean(0), j.std(0) + 1e-3
    z = float(np.mean(np.linalg.norm((gt - mean) / std, axis=-1) / np.sqrt(3)))
    rep.checks["mean_error_in_sigmas"] = round(z, 2)
    if not z < max_sigma:
        raise _fail("calibration smoke test", f"the truth lies {z:.1f} predicted standard deviations from the "
                                              f"samples' mean on average (bound {max_sigma})")
    return rep
