"""Table I analogue: one given image, measured vertices simulated from the exact ground-truth mesh.

As in the paper's 3DPW-OC experiment, the camera viewpoint is not optimised (the image is given)
and the touch/range sensors are simulated: a measured vertex i is the ground-truth position of
vertex i plus isotropic Gaussian noise (σ = 0.02 m). Anny's topology is fixed, so vertex i of the
estimate and of the ground truth are the same body point. Rows:

- ``camera`` (n = 0): the estimator's maximum-likelihood pose.
- ``RM+CS``, ``RM+SF``: n vertices drawn uniformly from the whole mesh (one draw of 30 per case;
  n = 3, 5, 10 are its first n, so the rows are nested), then the closest sample (CS) or sensor
  fusion (SF).
- ``AM+CS``: the n most uncertain vertices of the image posterior (greedy argmax σ_i with a 5 cm
  exclusion around those already chosen; CS leaves σ unchanged, so they are chosen at once).
- ``AM+SF``: one placement at a time, as in the paper, up to n = 10: vertex k is argmax σ_i of the
  distribution fused with the k - 1 measurements so far (5 cm exclusion around those), then all
  k are fused again; from 10 to 30 in rounds of 5 (14 fusions per case instead of 30, for time).
  Choosing in rounds ending at n = 3, 5, 10, 30 (4 fusions) piles a round's picks onto one
  uncertain part (all 20 of the last round on the head in case 0) and measured worse there: 94
  against 81 mm at n = 30 one at a time.

Errors are root-aligned MPJPE and PA-MPJPE (the paper's Table I columns) plus the absolute
per-joint errors, all in mm, each also on the paper's 14 LSP joints (``metrics.mpjpe_paper``).
The camera-only estimate's calibration (``calibration.calibration_record``) rides along.
"""
from __future__ import annotations

import dataclasses
import time

import numpy as np
import torch

from pipeline.body.model import BodyModel, BodyParams
from pipeline.sensing.measurements import SurfacePoints
from pipeline.evaluation.calibration import calibration_record
from pipeline.evaluation.metrics import error_table

MEASURED_NS: tuple[int, ...] = (3, 5, 10, 30)
MEASUREMENT_SIGMA_M = 0.02
AM_EXCLUSION_M = 0.05
SEQUENTIAL_UP_TO = 10  # AM+SF: one vertex per fusion up to here, then ROUND_SIZE per fusion
ROUND_SIZE = 5
METHODS: tuple[str, ...] = ("RM+CS", "RM+SF", "AM+CS", "AM+SF")


@dataclasses.dataclass
class OcclusionResult:
    """rows: {"camera": record, "RM+CS": {n: record}, ...}, each record ``metrics.error_table`` of
    the ML joints; timings: lists of ms (``active_ms`` per AM choice, ``fusion_ms`` per SF call,
    ``cs_ms`` per CS call, ``calibration_ms``); chosen: vertex indices per method (in measurement
    order); calibration: the camera-only estimate's calibration record (its S samples against the
    truth, from the forward that sigma_mesh needs anyway)."""

    rows: dict
    timings: dict
    chosen: dict
    final_ml: BodyParams | None = None  # AM+SF at the largest n
    calibration: dict | None = None  # of the camera-only estimate (``calibration.calibration_record``)
    am_rule: str = "argmax"  # the rule of rows["AM+CS"] and rows["AM+SF"]
    by_rule: dict = dataclasses.field(default_factory=dict)  # {rule: {"AM+CS": {n: record}, "AM+SF": ..., ...}}

    def to_dict(self) -> dict:
        rows = {"camera": self.rows["camera"]}
        for m in METHODS:
            rows[m] = {str(n): r for n, r in self.rows[m].items()}
        out = {"rows": rows, "timings": self.timings, "chosen": {k: [int(i) for i in v] for k, v in self.chosen.items()},
               "calibration": self.calibration, "am_rule": self.am_rule}
        if self.by_rule:
            out["rows_by_rule"] = {rule: {m: {str(n): r for n, r in d[m].items()} for m in ("AM+CS", "AM+SF")}
                                   for rule, d in self.by_rule.items()}
            out["chosen_by_rule"] = {rule: {m: [int(i) for i in v] for m, v in d["chosen"].items()}
                                     for rule, d in self.by_rule.items()}
            out["timings_by_rule"] = {rule: d["timings"] for rule, d in self.by_rule.items()}
        return out


def ml_joints(model: BodyModel, params: BodyParams) -> np.ndarray:
    """(17, 3) evaluation joints [m] of ``params`` (batch 1)."""
    with torch.no_grad():
        out = model(params.to(model.dtype) if hasattr(params, "to") else params)
    return out.joints[0].double().numpy()


def _ml_vertices(model: BodyModel, params: BodyParams) -> np.ndarray:
    with torch.no_grad():
        out = model(params.to(model.dtype) if hasattr(params, "to") else params)
    return out.vertices[0].double().numpy()


def measured_points(gt_vertices: np.ndarray, indices: np.ndarray, noise: np.ndarray) -> SurfacePoints:
    """SurfacePoints at ``gt_vertices[indices] + noise`` (K, 3), σ = 0.02 m each."""
    idx = np.asarray(indices, dtype=np.int64)
    pts = np.asarray(gt_vertices, dtype=np.float64)[idx] + noise[: len(idx)]
    return SurfacePoints(pts, np.full(len(idx), "touch"), np.full(len(idx), MEASUREMENT_SIGMA_M))


def greedy_uncertain(sigma: np.ndarray, vertices: np.ndarray, n: int, exclude_points: np.ndarray | None = None,
                     radius_m: float = AM_EXCLUSION_M) -> np.ndarray:
    """``n`` vertex indices by decreasing σ, none within ``radius_m`` of another chosen one or of
    ``exclude_points`` (M, 3) (positions on ``vertices``, the current ML mesh)."""
    order = np.argsort(-np.asarray(sigma), kind="stable")
    taken = [] if exclude_points is None else [np.asarray(p, dtype=np.float64) for p in exclude_points]
    out: list[int] = []
    r2 = radius_m * radius_m
    for i in order:
        p = vertices[i]
        if taken and (((np.asarray(taken) - p) ** 2).sum(1) < r2).any():
            continue
        out.append(int(i))
        taken.append(p)
        if len(out) == n:
            break
    return np.asarray(out, dtype=np.int64)


def evaluate_case(model: BodyModel, dist, gt_vertices: np.ndarray, gt_joints: np.ndarray,
                  ns: tuple[int, ...] = MEASURED_NS, seed: int = 0, am_rule: str = "argmax",
                  person_found: bool = True, compare_rules: tuple[str, ...] = (),
                  fusion_model: BodyModel | None = None) -> OcclusionResult:
    """All rows of Table I for one case, from the image posterior ``dist`` (a PoseDistribution).

    gt_vertices: (V, 3) ground-truth mesh [m]; gt_joints: (17, 3) [m]; ``seed`` fixes the RM draw
    and every measurement's noise (the same noise per vertex index in every method).
    ``am_rule`` (``pipeline.loop.am_rules.AM_RULES``): "argmax" is the module docstring's AM;
    "information" and "paper-code" choose all n_max vertices at once on the image posterior
    (information: greedy with the closed-form covariance update, a spread over the body when
    ``person_found`` is false; paper-code: the released code's softmax draws), so AM+CS and AM+SF
    measure the same nested prefixes and AM+SF fuses only at the ``ns``.
    ``compare_rules``: further rules whose AM+CS and AM+SF rows are computed on the same image
    posterior, RM draw and measurement noise (``OcclusionResult.by_rule``), so the rules can be
    compared case by case; the primary ``am_rule``'s rows are ``rows["AM+CS"]``/``rows["AM+SF"]``.
    ``fusion_model``: the body model CS and SF compute with (its device; default ``model``)."""
    from pipeline.estimation import fusion
    from pipeline.estimation.uncertainty import forward_samples

    ns = tuple(sorted(ns))
    fmodel = model if fusion_model is None else fusion_model
    n_max = ns[-1]
    V = len(gt_vertices)
    rules = (am_rule,) + tuple(r for r in compare_rules if r != am_rule)
    if len(set(rules)) != len(rules):
        raise ValueError(f"evaluate_case: compare_rules repeats a rule: {compare_rules!r}")
    rng = np.random.default_rng([seed, 3301])
    noise_by_vertex = rng.normal(0.0, MEASUREMENT_SIGMA_M, size=(V, 3))  # one draw per vertex
    timings = {"active_ms": [], "fusion_ms": [], "cs_ms": [], "sigma_ms": []}
    rows: dict = {"camera": error_table(ml_joints(model, dist.ml), gt_joints)}
    chosen: dict = {}

    def record(params):
        return error_table(ml_joints(model, params), gt_joints)

    def pts(idx):
        idx = np.asarray(idx, dtype=np.int64)
        return measured_points(gt_vertices, idx, noise_by_vertex[idx])

    def cs(idx, tm):
        t = time.perf_counter()
        best = fusion.closest_sample(fmodel, dist, pts(idx))
        tm["cs_ms"].append(1000 * (time.perf_counter() - t))
        return best

    def sf(idx, tm):
        t = time.perf_counter()
        res = fusion.fuse(fmodel, dist, pts(idx))
        tm["fusion_ms"].append(1000 * (time.perf_counter() - t))
        return fusion.posterior_after(dist, res)

    # RM: one uniform draw of n_max distinct vertices; n = prefix
    rm = np.random.default_rng([seed, 3302]).choice(V, size=n_max, replace=False)
    chosen["RM"] = rm
    rows["RM+CS"] = {n: record(cs(rm[:n], timings)) for n in ns}
    rows["RM+SF"] = {n: record(sf(rm[:n], timings).ml) for n in ns}

    # the camera-only estimate's calibration, from the one forward of the S samples
    t = time.perf_counter()
    sample_out = forward_samples(model, dist.samples)
    calib = calibration_record(sample_out.joints, ml_joints(model, dist.ml), gt_joints, sample_out.vertices,
                               _ml_vertices(model, dist.ml), gt_vertices, model.faces)
    timings["calibration_ms"] = [1000 * (time.perf_counter() - t)]

    by_rule: dict = {}
    final_ml = None
    for k, rule in enumerate(rules):
        tm = timings if k == 0 else {"active_ms": [], "fusion_ms": [], "cs_ms": [], "sigma_ms": []}
        args = (model, dist, ns, seed, person_found, record, lambda i: cs(i, tm), lambda i: sf(i, tm), tm)
        if rule == "argmax":
            am = _am_argmax(*args, vertices_out=sample_out.vertices)  # the same samples whatever the rule
        else:
            am = _am_at_once(rule, *args)
        if k == 0:
            rows["AM+CS"], rows["AM+SF"] = am["AM+CS"], am["AM+SF"]
            chosen["AM+CS"], chosen["AM+SF"] = am["chosen_cs"], am["chosen_sf"]
            final_ml = am["final_ml"]
        else:
            by_rule[rule] = {"AM+CS": am["AM+CS"], "AM+SF": am["AM+SF"], "timings": tm,
                             "chosen": {"AM+CS": am["chosen_cs"], "AM+SF": am["chosen_sf"]}}
    del sample_out
    return OcclusionResult(rows, timings, chosen, final_ml, calib, am_rule, by_rule)


def _am_argmax(model, dist, ns, seed, person_found, record, cs, sf, timings, vertices_out=None) -> dict:
    """The paper's AM rows (module docstring): AM+CS the greedy argmax σ on the image posterior,
    AM+SF one placement at a time up to ``SEQUENTIAL_UP_TO``, then in rounds of ``ROUND_SIZE``."""
    from pipeline.estimation.uncertainty import forward_samples, positional_variance, vertex_sigma

    n_max = ns[-1]
    t = time.perf_counter()
    if vertices_out is None:
        vertices_out = forward_samples(model, dist.samples).vertices
    sigma0 = np.asarray(positional_variance(vertices_out))
    timings["sigma_ms"].append(1000 * (time.perf_counter() - t))
    v_ml = _ml_vertices(model, dist.ml)
    t = time.perf_counter()
    am_cs = greedy_uncertain(sigma0, v_ml, n_max)
    timings["active_ms"].append(1000 * (time.perf_counter() - t))
    out = {"AM+CS": {n: record(cs(am_cs[:n])) for n in ns}, "AM+SF": {}, "chosen_cs": am_cs}

    # AM+SF one placement at a time up to n = SEQUENTIAL_UP_TO, then in rounds of ROUND_SIZE:
    # each choice by sigma of the distribution fused with all measurements so far
    picked = np.zeros(0, dtype=np.int64)
    cur, sigma, verts = dist, sigma0, v_ml
    while len(picked) < n_max:
        k = len(picked)
        step = 1 if k < SEQUENTIAL_UP_TO else ROUND_SIZE
        nxt = min([n for n in ns if n > k] + [k + step])
        m = min(step, nxt - k, n_max - k)
        t = time.perf_counter()
        new = greedy_uncertain(sigma, verts, m, exclude_points=verts[picked] if len(picked) else None)
        timings["active_ms"].append(1000 * (time.perf_counter() - t))
        picked = np.concatenate([picked, new])
        cur = sf(picked)
        if len(picked) in ns:
            out["AM+SF"][len(picked)] = record(cur.ml)
        if len(picked) < n_max:
            t = time.perf_counter()
            sigma = np.asarray(vertex_sigma(model, cur))
            timings["sigma_ms"].append(1000 * (time.perf_counter() - t))
            verts = _ml_vertices(model, cur.ml)
    out["chosen_sf"] = picked
    out["final_ml"] = cur.ml
    return out


def _am_at_once(am_rule, model, dist, ns, seed, person_found, record, cs, sf, timings) -> dict:
    """The AM rows for the rules that choose all n_max vertices at once (see :func:`evaluate_case`)."""
    from pipeline.loop.am_rules import SampleMeshes, check_rule, choose_vertices

    check_rule(am_rule)
    t = time.perf_counter()
    meshes = SampleMeshes.from_distribution(model, dist)
    timings["sigma_ms"].append(1000 * (time.perf_counter() - t))
    t = time.perf_counter()
    picked = choose_vertices(am_rule, meshes, ns[-1], MEASUREMENT_SIGMA_M, np.random.default_rng([seed, 3303]),
                             person_found=person_found)
    timings["active_ms"].append(1000 * (time.perf_counter() - t))
    out = {"AM+CS": {n: record(cs(picked[:n])) for n in ns}, "AM+SF": {}, "chosen_cs": picked, "chosen_sf": picked}
    cur = dist
    for n in ns:
        cur = sf(picked[:n])
        out["AM+SF"][n] = record(cur.ml)
    out["final_ml"] = cur.ml
    return out
