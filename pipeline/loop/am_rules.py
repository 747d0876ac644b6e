"""The three active-measurement rules (``--am-rule``), on one pose distribution's S samples.

* ``argmax``: the paper's text: the vertex of largest sigma_mesh (the trace of its positional
  covariance), with a 5 cm exclusion around the points already measured (today's rule, unchanged:
  :func:`pipeline.evaluation.occlusion.greedy_uncertain`, :func:`choose_touch_target` on sigma).
* ``paper-code``: the rule of the paper's released code (github meaten/HMRinCloseProximity,
  ``utils/pose_utils.py``, ``CustomEvaluator.simulated_active_measurement``; read, not copied): a
  cost ``100 * posvar_i - normvar_i`` (posvar: the samples' positional variance of vertex i summed
  over xyz; normvar: the same of its unit normal; unbiased, as ``torch.var``) plus the summed
  distance [m] from vertex i to every point drawn so far on the mode mesh; each draw is a sample of
  ``softmax(cost)``; draws go on until n distinct vertices are drawn (a repeat still adds its
  distance), all n at once on the image posterior.
* ``information``: the expected reduction of the pelvis-relative joints' posterior variance as
  the measurement sees it (:mod:`pipeline.loop.information`), greedy with the closed-form update
  after each pick; when no person was detected a farthest-point spread over the body.

Everything here is numpy; :class:`SampleMeshes` runs the body model once on the samples.
"""
from __future__ import annotations

import dataclasses

import numpy as np

from pipeline.loop import information as info

AM_RULES: tuple[str, ...] = ("information", "argmax", "paper-code")
DEFAULT_AM_RULE = "information"  # the expected reduction of the joints' variance (docs/active_measurement.md)
POSITION_WEIGHT = 100.0   # the released code's weight of the positional variance (m^2) against the normals'
CANDIDATE_SPACING_M = 0.02  # information / paper-code candidates: one vertex per 2 cm voxel of the mode mesh


def check_rule(rule: str) -> str:
    if rule not in AM_RULES:
        raise ValueError(f"am_rule: must be one of {', '.join(AM_RULES)} (got {rule!r})")
    return rule


@dataclasses.dataclass
class SampleMeshes:
    """One forward of a distribution's samples.

    vertices: (S, V, 3) [m]; joints: (S, 17, 3) [m]; ml_vertices: (V, 3) the mode's mesh;
    ml_normals: (V, 3) its unit vertex normals; faces (F, 3)."""

    vertices: np.ndarray
    joints: np.ndarray
    ml_vertices: np.ndarray
    ml_normals: np.ndarray
    faces: np.ndarray

    @classmethod
    def from_distribution(cls, model, dist) -> "SampleMeshes":
        import torch

        from pipeline.body.surface import vertex_normals
        from pipeline.estimation.uncertainty import forward_samples

        out = forward_samples(model, dist.samples)
        with torch.no_grad():
            ml = model(dist.ml.to(model.dtype) if hasattr(dist.ml, "to") else dist.ml)
        faces = np.asarray(model.faces)
        v_ml = ml.vertices[0].double().numpy()
        return cls(out.vertices.double().numpy(), out.joints.double().numpy(), v_ml, vertex_normals(v_ml, faces), faces)

    def selector(self, index: np.ndarray, noise_m: float) -> info.InformationSelector:
        """The information selector over vertices ``index`` (K,), each seen along its ML normal with
        noise ``noise_m`` [m]."""
        return info.InformationSelector.from_samples(
            info.joint_state(self.joints), info.normal_observations(self.vertices, self.ml_normals, index), noise_m)

    def paper_code_cost(self) -> np.ndarray:
        """(V,) ``100 * posvar - normvar`` of the released code (unbiased variances over the samples)."""
        from pipeline.body.surface import vertex_normals

        pos = self.vertices.var(0, ddof=1).sum(-1)
        nrm = np.stack([vertex_normals(v, self.faces) for v in self.vertices])
        return POSITION_WEIGHT * pos - nrm.var(0, ddof=1).sum(-1)


def paper_code_draws(rng: np.random.Generator, cost: np.ndarray, mode_vertices: np.ndarray, n: int,
                     allowed: np.ndarray | None = None, max_draws: int = 100_000) -> np.ndarray:
    """The released code's draw: ``n`` distinct vertex indices in order of first draw. Each draw
    samples ``softmax(cost + d)`` (restricted to ``allowed``), d (V,) the summed distance [m] on
    ``mode_vertices`` (V, 3) to every draw so far (repeats included)."""
    c = np.asarray(cost, dtype=np.float64).copy()
    v = np.asarray(mode_vertices, dtype=np.float64)
    ok = np.ones(len(c), bool) if allowed is None else np.asarray(allowed, bool)
    if ok.sum() < n:
        raise ValueError(f"paper_code_draws: {n} requested from {int(ok.sum())} candidates")
    d = np.zeros(len(c))
    out: list[int] = []
    seen: set[int] = set()
    for _ in range(max_draws):
        if len(out) == n:
            break
        z = np.where(ok, c + d, -np.inf)
        p = np.exp(z - z.max())
        p /= p.sum()
        i = int(rng.choice(len(p), p=p))
        if i not in seen:
            seen.add(i)
            out.append(i)
        d += np.linalg.norm(v - v[i], axis=1)
    return np.asarray(out, dtype=np.int64)


def contact_probability(vertices: np.ndarray, ray_points: np.ndarray, ray_normals: np.ndarray, standoff_m: float,
                        travel_m: float, radius_m: float = 0.04) -> np.ndarray:
    """(V,) P(contact) of a touch aimed at each vertex: the fraction of the S samples whose own
    vertex i lies on the palm's swept path. The palm starts ``standoff_m`` outside ``ray_points``
    (V, 3) along ``ray_normals`` (V, 3) (unit, outward), moves along minus the normal for
    ``travel_m``; a sample's vertex counts when it is ahead of the start, within the travel and
    within ``radius_m`` of the axis (the palm's half width). vertices: (S, V, 3)."""
    v = np.asarray(vertices, dtype=np.float64)
    n = np.asarray(ray_normals, dtype=np.float64)
    rel = v - (np.asarray(ray_points, dtype=np.float64) + standoff_m * n)[None]
    t = -(rel * n[None]).sum(-1)
    perp2 = (rel ** 2).sum(-1) - t * t
    hit = (t >= 0) & (t <= travel_m) & (perp2 <= radius_m * radius_m)
    return hit.mean(0)


def candidate_index(ml_vertices: np.ndarray, spacing_m: float = CANDIDATE_SPACING_M) -> np.ndarray:
    """(K,) one vertex per ``spacing_m`` voxel of the mode mesh (lowest index; deterministic)."""
    from pipeline.loop.active_measurement import touch_candidates

    return touch_candidates(ml_vertices, spacing_m)


def choose_vertices(rule: str, meshes: SampleMeshes, n: int, noise_m: float, rng: np.random.Generator | None = None,
                    person_found: bool = True) -> np.ndarray:
    """``n`` vertex indices (in measurement order) to measure on the distribution of ``meshes``,
    all at once, by ``rule`` "information" or "paper-code" (``argmax`` is the caller's
    ``greedy_uncertain``). ``rng`` draws the paper-code rule's softmax samples."""
    check_rule(rule)
    cand = candidate_index(meshes.ml_vertices)
    if rule == "information":
        if not person_found:
            return cand[info.spread_points(meshes.ml_vertices[cand], n)]
        picked, _ = meshes.selector(cand, noise_m).select(n)
        return cand[picked]
    if rule == "paper-code":
        if rng is None:
            raise ValueError("choose_vertices: the paper-code rule needs an rng")
        # over every vertex, as the released code (its SMPL mesh has 6,890; Anny's 13,718)
        return paper_code_draws(rng, meshes.paper_code_cost(), meshes.ml_vertices, n)
    raise ValueError("choose_vertices: the argmax rule is greedy_uncertain's (pipeline.evaluation.occlusion)")


_BLAZEPOSE_LIKE: list = []  # the fitted BlazePose-like model, loaded once


def found_probability(detector, in_frame: np.ndarray, visible: np.ndarray, depth: np.ndarray) -> np.ndarray:
    """(N,) the probability that ``detector`` finds the person in each of N views, from the
    keypoints' flags there (in_frame, visible: (N, 17) bool; depth (N, 17) [m] along the optical
    axis), as the view score of ``LoopConfig.view_points = "keypoints"`` weighs it:

    * a detector with its own ``found_probability(in_frame, visible, depth)`` method: that;
    * ``blazepose``: the BlazePose-like detector model fitted to what BlazePose does on the
      studio's Cycles renders (:class:`pipeline.estimation.detector_models.BlazePoseLikeDetectorModel`,
      its logistic model of truncation, distance and the visible and face fractions);
    * anything else (the simulated detector): found iff some keypoint is visible, as the
      simulated detector reports (1 or 0)."""
    own = getattr(detector, "found_probability", None)
    if callable(own):
        return np.asarray(own(in_frame, visible, depth), dtype=np.float64).reshape(-1)
    if getattr(detector, "name", None) == "blazepose":
        if not _BLAZEPOSE_LIKE:
            from pipeline.estimation.detector_models import BlazePoseLikeDetectorModel

            _BLAZEPOSE_LIKE.append(BlazePoseLikeDetectorModel.load())
        return np.asarray(_BLAZEPOSE_LIKE[0].found_probability(in_frame, visible, depth), dtype=np.float64)
    return (np.asarray(visible, bool) & np.asarray(in_frame, bool)).any(1).astype(np.float64)
