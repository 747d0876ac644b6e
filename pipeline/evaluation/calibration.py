"""Calibration of a pose distribution: do its samples spread as far as its errors are?

One estimate gives S sample bodies (joints (S, J, 3), vertices (S, V, 3)), its mode (the
estimate the robot uses) and the ground truth. Definitions (the same for every suite and for
``benchmarks/calibration.py``):

- **Centre and spread.** μ = the samples' mean; the predictive variance of a joint is
  σ² = (1 + 1/S) · tr Σ̂ with Σ̂ the unbiased (ddof 1) sample covariance: the variance of a new
  draw about the samples' mean, so that E|gt − μ|² = σ² when the truth is distributed like one
  more sample (a calibrated estimate). Per axis σ_a² = (1 + 1/S) Σ̂_aa. σ [mm] = sqrt(σ²).
- **e²/σ²** (``z2``) per joint: |gt − μ|² / σ² (3D, the joint's own trace: 1 on average when
  calibrated, > 1 overconfident, < 1 underconfident); ``z2_axis``: (gt_a − μ_a)² / σ_a² averaged
  over the world's three axes; ``z2_mode``: the mode's error |mode − gt|² / σ² (the "predicted
  spread against real error" of the estimate the robot uses: ≥ z2 when the mode is off the mean).
  For few samples E[z2] of a calibrated Gaussian is 3(S−1)/(3(S−1)−2): 1.05 at S = 16.
- **Along the surface normals** (what point-to-surface fusion sees): vertex i, unit normal n_i of
  the mode's mesh (``normal_mode``) or of the true mesh (``normal_true``): e = (gt_i − μ_i)·n_i
  against σ_n² = (1 + 1/S) · var_s(x_si · n_i); ``variance_fraction``: mean σ_n² / σ² over
  the vertices (the share of the spread that fusion can see).
- **Coverage** (distribution-free, no Gaussian assumed): the truth's distance d = |gt − μ| (3D
  for joints, |·| along the normal for vertices) is ranked among the samples' distances
  d_s = |x_s − μ| · sqrt((S + 1)/(S − 1)) (scaled so that a sample's distance has a new draw's
  spread): u = (#{s: d_s < d} + 1/2) / (S + 1), uniform when calibrated. The truth lies in the
  central p-region when u ≤ p; coverage(p) = the fraction of joints (vertices) with u ≤ p.
  Nominal: coverage(p) = p (within 1/(2(S + 1))). ``LEVELS`` are the reliability diagram's.
- **Rank correlation**: Spearman's ρ between σ and the mode's real error |mode − gt| of one joint
  across cases (``spearman_per_joint``; ``spearman_mean`` their mean: the target ≥ 0.6), and
  over all (case, joint) pairs pooled (``spearman_pooled``: also rewards the joints' ranking).
- **Min-of-S**: the smallest MPJPE (ours: 17 joints, root-aligned; and the paper's: the 14 LSP
  joints) over the S samples, beside the mode's.

Two variants: ``relative`` (every body's own Pelvis subtracted from its joints and vertices; the
Pelvis itself, with no spread left, is left out: 16 joints) and ``absolute`` (world frame, all 17
joints). The occlusion suite's targets (mean e²/σ² within 0.7–1.5, Spearman ≥ 0.6) are read on
``relative``, as its MPJPE is; the robot tables' errors are absolute.
"""
from __future__ import annotations

import numpy as np

from pipeline.body import skeleton
from pipeline.evaluation.metrics import LSP14_INDEX, ROOT_JOINT

LEVELS: tuple[float, ...] = tuple(round(0.05 * k, 2) for k in range(1, 20))  # 0.05 ... 0.95
HEADLINE_LEVELS: tuple[float, ...] = (0.5, 0.8, 0.95)
VARIANTS: tuple[str, ...] = ("relative", "absolute")
_ROOT = skeleton.EVAL_JOINT_NAMES.index(ROOT_JOINT)
_EPS = 1e-18


def _np(x) -> np.ndarray:
    if hasattr(x, "detach"):
        x = x.detach().cpu().numpy()
    return np.asarray(x, dtype=np.float64)


def _check(name: str, a: np.ndarray, ndim: int) -> np.ndarray:
    if a.ndim != ndim or a.shape[-1] != 3:
        raise ValueError(f"calibration: {name}: expected {ndim} dimensions ending in 3, got shape {a.shape}")
    return a


def predictive_variance(samples: np.ndarray) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """(S, N, 3) sample points -> (mean (N, 3), σ² (N,) [unit²], per-axis σ_a² (N, 3)): the
    predictive variance (1 + 1/S) x the unbiased sample variance (module docstring)."""
    x = _check("samples", _np(samples), 3)
    S = x.shape[0]
    if S < 2:
        raise ValueError(f"calibration: need at least 2 samples, got {S}")
    mu = x.mean(0)
    var_axis = (1.0 + 1.0 / S) * ((x - mu) ** 2).sum(0) / (S - 1)
    return mu, var_axis.sum(-1), var_axis


def pit(truth_dist: np.ndarray, sample_dist: np.ndarray) -> np.ndarray:
    """Rank of the truth's distance among the samples' (module docstring, "Coverage").

    truth_dist (N,), sample_dist (S, N) (already scaled) -> u (N,) in (0, 1)."""
    S = sample_dist.shape[0]
    below = (sample_dist < truth_dist[None]).sum(0)
    return (below + 0.5) / (S + 1)


def coverage(u, levels: tuple[float, ...] = LEVELS) -> dict[str, float]:
    """{"0.5": fraction of u <= 0.5, ...} over the finite values of ``u`` (any shape)."""
    a = _np(u).reshape(-1)
    a = a[np.isfinite(a)]
    return {f"{p:g}": (float((a <= p).mean()) if len(a) else float("nan")) for p in levels}


def rankdata(a) -> np.ndarray:
    """(n,) ranks 1..n of ``a`` (n,), ties given their average rank (scipy's "average" method,
    without importing scipy.stats: a second per process)."""
    a = _np(a).reshape(-1)
    _, inv, counts = np.unique(a, return_inverse=True, return_counts=True)
    ends = np.cumsum(counts)
    return ((ends - counts + 1 + ends) / 2.0)[inv]


def spearman(x, y) -> float:
    """Spearman's rank correlation of two (n,) sequences (average ranks for ties); NaN for fewer
    than 3 finite pairs or a constant sequence."""
    a, b = _np(x).reshape(-1), _np(y).reshape(-1)
    if a.shape != b.shape:
        raise ValueError(f"spearman: x {a.shape} and y {b.shape} differ")
    ok = np.isfinite(a) & np.isfinite(b)
    a, b = a[ok], b[ok]
    if len(a) < 3:
        return float("nan")
    ra, rb = rankdata(a), rankdata(b)
    ra, rb = ra - ra.mean(), rb - rb.mean()
    den = np.sqrt((ra ** 2).sum() * (rb ** 2).sum())
    return float((ra * rb).sum() / den) if den > 0 else float("nan")


def _points(samples: np.ndarray, mode: np.ndarray, gt: np.ndarray) -> dict:
    """Per point (joint or vertex): σ² and per-axis, z², the truth's rank u, the mode's error."""
    S = samples.shape[0]
    mu, var, var_axis = predictive_variance(samples)
    e = gt - mu
    d = np.linalg.norm(e, axis=-1)
    ds = np.linalg.norm(samples - mu, axis=-1) * np.sqrt((S + 1.0) / (S - 1.0))
    err_mode = np.linalg.norm(mode - gt, axis=-1)
    return {"var": var, "z2": d ** 2 / np.maximum(var, _EPS),
            "z2_axis": (e ** 2 / np.maximum(var_axis, _EPS)).mean(-1),
            "z2_mode": err_mode ** 2 / np.maximum(var, _EPS), "u": pit(d, ds), "err_mode": err_mode, "mu": mu}


def _project(points: np.ndarray, normals: np.ndarray) -> np.ndarray:
    """(..., V, 3) points on (V, 3) normals -> (..., V) (three products: faster than einsum here)."""
    return points[..., 0] * normals[:, 0] + points[..., 1] * normals[:, 1] + points[..., 2] * normals[:, 2]


def _normal_stats(proj: np.ndarray, gt_proj: np.ndarray, var3: np.ndarray, normals: np.ndarray) -> dict:
    """Calibration along unit ``normals`` (V, 3) from the samples' projections on them (S, V) and
    the truth's (V,): mean/median z², coverage, variance fraction (of ``var3`` (V,), the 3D σ²)."""
    S = proj.shape[0]
    mu = proj.mean(0)
    var = (1.0 + 1.0 / S) * ((proj - mu) ** 2).sum(0) / (S - 1)
    e = gt_proj - mu
    ok = np.linalg.norm(normals, axis=1) > 0.5  # unused vertices have a zero normal
    z2 = e[ok] ** 2 / np.maximum(var[ok], _EPS)
    ds = np.abs(proj - mu)[:, ok] * np.sqrt((S + 1.0) / (S - 1.0))
    u = pit(np.abs(e[ok]), ds)
    return {"z2_mean": float(z2.mean()), "z2_median": float(np.median(z2)), "coverage": coverage(u),
            "variance_fraction": float(np.mean(var[ok] / np.maximum(var3[ok], _EPS))),
            "sigma_rms_mm": 1000.0 * float(np.sqrt(var[ok].mean())),
            "error_rms_mm": 1000.0 * float(np.sqrt((e[ok] ** 2).mean()))}


def _min_of_s(sample_joints: np.ndarray, gt_joints: np.ndarray, mode_joints: np.ndarray) -> dict:
    rel_s = sample_joints - sample_joints[:, _ROOT:_ROOT + 1]
    rel_g = gt_joints - gt_joints[_ROOT]
    rel_m = mode_joints - mode_joints[_ROOT]
    e_s = np.linalg.norm(rel_s - rel_g, axis=-1)  # (S, 17)
    e_m = np.linalg.norm(rel_m - rel_g, axis=-1)
    lsp = list(LSP14_INDEX)
    return {"mpjpe_mm": 1000.0 * float(e_s.mean(1).min()), "mode_mpjpe_mm": 1000.0 * float(e_m.mean()),
            "mpjpe_paper_mm": 1000.0 * float(e_s[:, lsp].mean(1).min()),
            "mode_mpjpe_paper_mm": 1000.0 * float(e_m[lsp].mean())}


def calibration_record(sample_joints, mode_joints, gt_joints, sample_vertices=None, mode_vertices=None,
                       gt_vertices=None, faces=None) -> dict:
    """The ``calibration`` record of one estimate (JSON-ready; lengths in mm).

    sample_joints (S, 17, 3), mode_joints (17, 3), gt_joints (17, 3) evaluation joints [m];
    optional sample_vertices (S, V, 3), mode_vertices (V, 3), gt_vertices (V, 3) [m] and faces
    (F, 3) for the calibration along the normals. Per variant (``VARIANTS``): per joint σ_mm,
    error_mm (the mode's), z2, z2_axis, z2_mode, u (the truth's rank; coverage(p) = mean(u <= p)),
    their means, coverage at ``LEVELS``, and (with vertices) ``normal_mode``/``normal_true``
    statistics (``_normal_stats``) and the vertices' RMS spread and RMS mode error; ``min_of_s``."""
    sj = _check("sample_joints", _np(sample_joints), 3)
    mj = _check("mode_joints", _np(mode_joints), 2)
    gj = _check("gt_joints", _np(gt_joints), 2)
    J = len(skeleton.EVAL_JOINT_NAMES)
    if sj.shape[1:] != (J, 3) or mj.shape != (J, 3) or gj.shape != (J, 3):
        raise ValueError(f"calibration: expected (S, {J}, 3) and ({J}, 3) joints, got {sj.shape}, {mj.shape}, {gj.shape}")
    with_vertices = sample_vertices is not None
    if with_vertices:
        sv = _check("sample_vertices", _np(sample_vertices), 3)
        mv = _check("mode_vertices", _np(mode_vertices), 2)
        gv = _check("gt_vertices", _np(gt_vertices), 2)
        if sv.shape[0] != sj.shape[0] or sv.shape[1:] != mv.shape or mv.shape != gv.shape:
            raise ValueError(f"calibration: vertices {sv.shape}, {mv.shape}, {gv.shape} do not match "
                             f"{sj.shape[0]} samples")
        from pipeline.body.surface import vertex_normals

        f = np.asarray(faces)
        normals = {"normal_mode": vertex_normals(mv, f), "normal_true": vertex_normals(gv, f)}
        proj = {k: (_project(sv, n), _project(gv, n)) for k, n in normals.items()}  # absolute, (S, V) and (V,)
    rec: dict = {"num_samples": int(sj.shape[0]), "levels": list(LEVELS)}
    keep = [i for i in range(J) if i != _ROOT]
    for variant in VARIANTS:
        if variant == "relative":
            s, m, g = sj - sj[:, _ROOT:_ROOT + 1], mj - mj[_ROOT], gj - gj[_ROOT]
            names = [skeleton.EVAL_JOINT_NAMES[i] for i in keep]
            s, m, g = s[:, keep], m[keep], g[keep]
        else:
            s, m, g = sj, mj, gj
            names = list(skeleton.EVAL_JOINT_NAMES)
        p = _points(s, m, g)
        out = {"joints": names, "sigma_mm": (1000.0 * np.sqrt(p["var"])).tolist(),
               "error_mm": (1000.0 * p["err_mode"]).tolist(), "z2": p["z2"].tolist(),
               "z2_axis": p["z2_axis"].tolist(), "z2_mode": p["z2_mode"].tolist(), "u": p["u"].tolist(),
               "z2_mean": float(p["z2"].mean()), "z2_axis_mean": float(p["z2_axis"].mean()),
               "z2_mode_mean": float(p["z2_mode"].mean()), "coverage": coverage(p["u"]),
               "spearman": spearman(np.sqrt(p["var"]), p["err_mode"])}
        if with_vertices:
            if variant == "relative":
                vs, vm, vg = sv - sj[:, _ROOT:_ROOT + 1], mv - mj[_ROOT], gv - gj[_ROOT]
            else:
                vs, vm, vg = sv, mv, gv
            mu, var3, _ = predictive_variance(vs)
            out["vertices"] = {"sigma_rms_mm": 1000.0 * float(np.sqrt(var3.mean())),
                               "error_rms_mm": 1000.0 * float(np.sqrt(((vm - vg) ** 2).sum(-1).mean()))}
            for key, n in normals.items():
                ps, pg = proj[key]
                if variant == "relative":  # (x - p)·n = x·n - p·n
                    ps, pg = ps - sj[:, _ROOT] @ n.T, pg - n @ gj[_ROOT]
                out[key] = _normal_stats(ps, pg, var3, n)
        rec[variant] = out
    rec["min_of_s"] = _min_of_s(sj, gj, mj)
    return _json(rec)


# ---------------------------------------------------------------------------------------------- suites

def _nanmean(x) -> float:
    a = np.asarray(x, dtype=object).reshape(-1)
    a = np.array([np.nan if v is None else v for v in a], dtype=np.float64)
    a = a[np.isfinite(a)]
    return float(a.mean()) if len(a) else float("nan")


def _json(x):
    """``x`` with every non-finite float as None (JSON null: equal to itself after a reload)."""
    if isinstance(x, dict):
        return {k: _json(v) for k, v in x.items()}
    if isinstance(x, (list, tuple)):
        return [_json(v) for v in x]
    if isinstance(x, (float, np.floating)):
        return float(x) if np.isfinite(x) else None
    return x


def summarise_calibration(records: list[dict | None]) -> dict | None:
    """The suite's calibration from the cases' ``calibration`` records (None entries, e.g. old
    records written before the key existed, are skipped; None when no case has one).

    Per variant: ``joints`` pooled over (case, joint): z2 mean and median, z2_axis, z2_mode means,
    coverage at ``LEVELS`` (the reliability diagram), RMS σ and RMS error [mm], Spearman per
    joint across cases, its mean over joints, and pooled; ``normal_mode``/``normal_true``: the
    cases' means; ``min_of_s``: means over cases [mm]."""
    recs = [r for r in records if r]
    if not recs:
        return None
    out: dict = {"cases": len(recs), "levels": list(LEVELS)}
    for variant in VARIANTS:
        vs = [r[variant] for r in recs]
        names = vs[0]["joints"]
        cat = {k: np.array([[np.nan if x is None else x for x in v[k]] for v in vs], dtype=np.float64) for k in ("sigma_mm", "error_mm", "z2", "z2_axis",
                                                                          "z2_mode", "u")}
        per_joint = {n: spearman(cat["sigma_mm"][:, j], cat["error_mm"][:, j]) for j, n in enumerate(names)}
        o = {"joints": {
            "z2_mean": _nanmean(cat["z2"]), "z2_median": float(np.nanmedian(cat["z2"])),
            "z2_axis_mean": _nanmean(cat["z2_axis"]), "z2_mode_mean": _nanmean(cat["z2_mode"]),
            "z2_mean_per_joint": {n: _nanmean(cat["z2"][:, j]) for j, n in enumerate(names)},
            "coverage": coverage(cat["u"]),
            "sigma_rms_mm": float(np.sqrt(np.nanmean(cat["sigma_mm"] ** 2))),
            "error_rms_mm": float(np.sqrt(np.nanmean(cat["error_mm"] ** 2))),
            "spearman_per_joint": per_joint, "spearman_mean": _nanmean(list(per_joint.values())),
            "spearman_pooled": spearman(cat["sigma_mm"], cat["error_mm"])}}
        for key in ("normal_mode", "normal_true"):
            ns = [v[key] for v in vs if key in v]
            if ns:
                o[key] = {"cases": len(ns), "z2_mean": _nanmean([n["z2_mean"] for n in ns]),
                          "z2_median": _nanmean([n["z2_median"] for n in ns]),
                          "coverage": {p: _nanmean([n["coverage"][p] for n in ns]) for p in ns[0]["coverage"]},
                          "variance_fraction": _nanmean([n["variance_fraction"] for n in ns]),
                          "sigma_rms_mm": float(np.sqrt(np.nanmean([n["sigma_rms_mm"] ** 2 for n in ns]))),
                          "error_rms_mm": float(np.sqrt(np.nanmean([n["error_rms_mm"] ** 2 for n in ns])))}
        vv = [v["vertices"] for v in vs if "vertices" in v]
        if vv:
            o["vertices"] = {k: float(np.sqrt(np.nanmean([x[k] ** 2 for x in vv]))) for k in ("sigma_rms_mm", "error_rms_mm")}
        out[variant] = o
    out["min_of_s"] = {k: _nanmean([r["min_of_s"][k] for r in recs]) for k in recs[0]["min_of_s"]}
    return _json(out)


def calibration_lines(cal: dict | None, title: str, label: str | None = None) -> list[str]:
    """Markdown: the calibration table of one ``summarise_calibration`` result ("—" when None);
    several estimates in one table: ``calibration_table_lines``."""
    return calibration_table_lines({label or "estimate": cal}, title)


def calibration_table_lines(cals: dict, title: str) -> list[str]:
    """Markdown: one table for {label: ``summarise_calibration`` result or None}: per estimate and
    variant, the joints and (with vertices) the normals of the mode's mesh; the min-of-S lines."""
    def f(x, d=2):
        return "—" if x is None or not np.isfinite(x) else f"{x:.{d}f}"

    lines = ["", f"### Calibration — {title}", ""]
    have = {k: c for k, c in cals.items() if c}
    if not have:
        return lines + ["— (no case record holds calibration data: written before it existed)"]
    lines += ["e²/σ² (target 0.7–1.5), coverage (nominal: the level) and Spearman(σ, the mode's error) per joint "
              "across cases (mean over joints; target ≥ 0.6) and pooled over (case, joint); relative = pelvis-relative "
              "(the occlusion suite's targets), absolute = world frame; normals: the error and spread along the mode's "
              "vertex normals, with the normal's share of the variance (pipeline/evaluation/calibration.py).", "",
              "| estimate | n | variant | what | e²/σ² mean | median | per axis | mode's e²/σ² | 50 % | 80 % | 95 % | "
              "RMS σ [mm] | RMS error [mm] | Spearman per joint | pooled |",
              "|---|---|---|---|---|---|---|---|---|---|---|---|---|---|---|"]
    for label, cal in cals.items():
        if not cal:
            lines.append(f"| {label} | 0 | | — | | | | | | | | | | | |")
            continue
        for variant in VARIANTS:
            j = cal[variant]["joints"]
            c = j["coverage"]
            lines.append(f"| {label} | {cal['cases']} | {variant} | joints | {f(j['z2_mean'])} | {f(j['z2_median'])} | "
                         f"{f(j['z2_axis_mean'])} | {f(j['z2_mode_mean'])} | {f(c['0.5'])} | {f(c['0.8'])} | {f(c['0.95'])} | "
                         f"{f(j['sigma_rms_mm'], 0)} | {f(j['error_rms_mm'], 0)} | {f(j['spearman_mean'])} | "
                         f"{f(j['spearman_pooled'])} |")
            n = cal[variant].get("normal_mode")
            if n:
                c = n["coverage"]
                lines.append(f"| {label} | {cal['cases']} | {variant} | normals (share {f(n['variance_fraction'])}) | "
                             f"{f(n['z2_mean'])} | {f(n['z2_median'])} | | | {f(c['0.5'])} | {f(c['0.8'])} | {f(c['0.95'])} | "
                             f"{f(n['sigma_rms_mm'], 0)} | {f(n['error_rms_mm'], 0)} | | |")
    lines.append("")
    for label, cal in have.items():
        m = cal["min_of_s"]
        lines.append(f"- {label}: min-of-S MPJPE {f(m['mpjpe_mm'], 1)} mm against the mode's {f(m['mode_mpjpe_mm'], 1)} "
                     f"(paper's 14 joints: {f(m['mpjpe_paper_mm'], 1)} against {f(m['mode_mpjpe_paper_mm'], 1)})")
    return lines
