"""An estimator that uses a flow's density prior only within the distances the flow was trained on.

``DepthGatedEstimator(near, far, max_depth_m)``: each ``fit`` reads the near estimator's flow mode
for the first view (what the robot's camera sees: keypoints, mask, camera attitude; no ground
truth), takes its root depth in that camera (the z of the mode's root in the OpenCV camera frame,
metres, docs/conventions.md) and fits with ``near`` when that depth is at most ``max_depth_m``,
else with ``far``. The decision is per fit; a fit of several views decides by the first view, so
the start view and a later two-view refit of one episode take the same branch whenever their first
view is the same.

Why (docs/estimator.md, "The density prior outside the flow's training distances"): the flows are
trained on head-camera views 0.4-1.5 m from the person; at 2.5-4 m (the far suite) the density of
the body given the view pulls the refinement towards the depths it was trained on, and
``learned-flowprior`` was worse there than ``learned-converged`` (12 far cases: camera MPJPE
+12.7 mm). The flow's own depth estimate extrapolates poorly too (the mask flow's mode is
1.5-2.7 m on far views whose true root depth is 2.5-4 m) but it separates the two regimes: it
is at most 1.75 m on 278 of the occlusion suite's 280 views off the beds (the others: a view of
one keypoint at 0.48 m that the flow puts at 1.98 m, and one with the robot's arm in view) and on all 54 robot start views measured,
above 1.75 m on 20 of the far suite's 24 views (``benchmarks/flow_prior_gate.py`` prints the
distributions; docs/estimator.md, "The density prior outside the flow's training distances").
"""
from __future__ import annotations

from typing import Sequence

import numpy as np

from pipeline.body.model import BodyParams
from pipeline.estimation.distribution import PoseDistributionBase
from pipeline.sensing.detections import Evidence

# the flows' training views are 0.4-1.5 m from the person's look-at joint (TrainingDataConfig)
DEFAULT_MAX_DEPTH_M = 1.75


class DepthGatedEstimator:
    """``fit(evidence or [evidence, ...], *, init, support_hint, num_samples, seed)`` -> the
    distribution of ``near`` (the flow's mode for the first view at most ``max_depth_m`` deep in
    its camera) or of ``far``; ``dist.diagnostics["depth_gate"]`` says which and why.

    ``near`` must have ``flow_mode_depth(evidence) -> float`` (``LearnedEstimator`` has)."""

    name = "depth-gated"

    def __init__(self, near, far, max_depth_m: float = DEFAULT_MAX_DEPTH_M):
        if not hasattr(near, "flow_mode_depth"):
            raise TypeError(f"DepthGatedEstimator: near ({type(near).__name__}) has no flow_mode_depth(evidence)")
        if not float(max_depth_m) > 0.0:
            raise ValueError(f"DepthGatedEstimator: max_depth_m must be > 0, got {max_depth_m!r}")
        self.near = near
        self.far = far
        self.max_depth_m = float(max_depth_m)

    def branch(self, evidence: Evidence | Sequence[Evidence]) -> tuple[str, float]:
        """("near" or "far", the near flow's mode root depth [m] in the first view's camera)."""
        ev = evidence if isinstance(evidence, Evidence) else list(evidence)[0]
        depth = float(self.near.flow_mode_depth(ev))
        return ("near" if depth <= self.max_depth_m else "far"), depth

    def fit(self, evidence: Evidence | Sequence[Evidence], *, init: BodyParams | None = None,
            support_hint: str | None = None, num_samples: int = 64, seed: int = 0) -> PoseDistributionBase:
        which, depth = self.branch(evidence)
        est = self.near if which == "near" else self.far
        dist = est.fit(evidence, init=init, support_hint=support_hint, num_samples=num_samples, seed=seed)
        dist.diagnostics["depth_gate"] = {"branch": which, "flow_mode_depth_m": round(depth, 4),
                                          "max_depth_m": self.max_depth_m}
        return dist


def camera_depth(world_point: np.ndarray, world_from_camera: np.ndarray) -> float:
    """z [m] of a world point (3,) in the OpenCV camera frame of ``world_from_camera`` (4, 4)."""
    T = np.asarray(world_from_camera, dtype=np.float64)
    return float((np.asarray(world_point, dtype=np.float64) - T[:3, 3]) @ T[:3, 2])
