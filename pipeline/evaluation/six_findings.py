"""The paper's six findings checked across suites, each with a paired 95 % bootstrap interval.

One suite's ``results.md`` checks the findings it can see on its own means
(:func:`pipeline.evaluation.tables.findings`); this module checks them across the occlusion, robot,
standing-aid and blanket suites from their per-case records, always as *paired* differences (the
same case or episode under both settings), which is what resolves effects of a few mm:

1. SF beats CS: (X+SF) − (X+CS), X in RM and AM, at every n (occlusion; all cases).
2. AM beats RM with SF: (AM+SF) − (RM+SF) at every n, on the cases where the detector found the
   person (occlusion; ``pipeline.evaluation.paired``'s "detected" subset).
3. The measurements lower the error: (AM+SF at the largest n) − camera only, MPJPE and PA-MPJPE
   (occlusion; all cases).
4. The active camera lowers the error: active camera − start view, All (episode suites, per group).
5. The touch lowers the error of every joint: touch − active camera for each table joint and All
   (episode suites, all episodes of the suite).
6. The LiDAR roughly halves the standing ankle error: (LiDAR row) / (active camera row) of the mean
   ankle error (robot suite, standing; the ratio of means, its interval by resampling episodes).

Every row is a dict {finding, detector, suite, group, quantity, cases, mean, lo, hi, holds}; a
finding "holds" on a row where the interval lies below zero (finding 6: the ratio at most 0.65, the
paper's "roughly halves", and its interval below 1); ``verdicts`` sums the rows of one finding. mm
throughout; negative is better.
"""
from __future__ import annotations

import numpy as np

from pipeline.evaluation.metrics import TABLE_JOINTS
from pipeline.evaluation.occlusion import MEASURED_NS
from pipeline.evaluation.stats import bootstrap_ci

FINDINGS: dict[int, str] = {
    1: "SF beats CS at every n",
    2: "AM beats RM (with SF) at every n",
    3: "the measurements lower the error",
    4: "the active camera lowers the error",
    5: "the touch lowers the error of every joint",
    6: "the LiDAR roughly halves the standing ankle error",
}
EPISODE_SUITES: tuple[str, ...] = ("robot", "standing-aid", "blanket")
JOINT_COLUMNS: tuple[str, ...] = TABLE_JOINTS + ("All",)
HALVES_BELOW = 0.65  # finding 6 holds where the ratio is at most this (and its interval below 1)


def _ok(recs) -> list[dict]:
    return [r for r in recs if r.get("status") == "ok"]


def _row(finding: int, detector: str, suite: str, group: str, quantity: str, values, seed: int,
         holds_below: float = 0.0) -> dict:
    ci = bootstrap_ci(values, seed=seed)
    return {"finding": finding, "detector": detector, "suite": suite, "group": group, "quantity": quantity,
            "cases": ci.n, "mean": ci.mean, "lo": ci.lo, "hi": ci.hi,
            "holds": bool(ci.n > 1 and ci.hi < holds_below)}


def occlusion_rows(recs: list[dict], detector: str, seed: int = 0) -> list[dict]:
    """Findings 1-3 on one detector's occlusion records (``cases/<detector>/occNNNN.json``)."""
    ok = _ok(recs)
    out = []
    for sel in ("RM", "AM"):
        for n in MEASURED_NS:
            k = str(n)
            d = [r["rows"][f"{sel}+SF"][k]["mpjpe_mm"] - r["rows"][f"{sel}+CS"][k]["mpjpe_mm"] for r in ok
                 if k in r["rows"][f"{sel}+SF"] and k in r["rows"][f"{sel}+CS"]]
            out.append(_row(1, detector, "occlusion", "all", f"{sel}+SF − {sel}+CS, n = {n}", d, seed))
    found = [r for r in ok if r["detection"]["person_found"]]
    for n in MEASURED_NS:
        k = str(n)
        d = [r["rows"]["AM+SF"][k]["mpjpe_mm"] - r["rows"]["RM+SF"][k]["mpjpe_mm"] for r in found
             if k in r["rows"]["AM+SF"] and k in r["rows"]["RM+SF"]]
        out.append(_row(2, detector, "occlusion", "detected", f"AM+SF − RM+SF, n = {n}", d, seed))
    n = str(MEASURED_NS[-1])
    for metric, label in (("mpjpe_mm", "MPJPE"), ("pa_mpjpe_mm", "PA-MPJPE")):
        d = [r["rows"]["AM+SF"][n][metric] - r["rows"]["camera"][metric] for r in ok if n in r["rows"]["AM+SF"]]
        out.append(_row(3, detector, "occlusion", "all", f"AM+SF n = {n} − camera, {label}", d, seed))
    return out


def episode_rows(recs: list[dict], suite: str, detector: str, seed: int = 0) -> list[dict]:
    """Findings 4-6 on one detector's records of an episode suite (robot, standing-aid, blanket)."""
    ok = [r for r in _ok(recs) if {"camera_start", "active_camera"} <= set(r["rows"])]
    out = []
    groups = sorted({r["case"]["group"] for r in ok})
    for g in (["all"] + groups if len(groups) > 1 else groups):
        sel = [r for r in ok if g == "all" or r["case"]["group"] == g]
        d = [r["rows"]["active_camera"]["errors_mm"]["All"] - r["rows"]["camera_start"]["errors_mm"]["All"] for r in sel]
        out.append(_row(4, detector, suite, g, "active camera − start view, All", d, seed))
    touched = [r for r in ok if "touch" in r["rows"]]
    for c in JOINT_COLUMNS:
        d = [r["rows"]["touch"]["errors_mm"][c] - r["rows"]["active_camera"]["errors_mm"][c] for r in touched]
        out.append(_row(5, detector, suite, "all", f"touch − active camera, {c}", d, seed))
    standing = [r for r in ok if r["case"]["group"] == "standing" and "lidar" in r["rows"]]
    if suite == "robot" and standing:
        rng = np.random.default_rng([seed, 6])
        for c in ("R Ankle", "L Ankle"):
            a = np.array([r["rows"]["active_camera"]["errors_mm"][c] for r in standing])
            b = np.array([r["rows"]["lidar"]["errors_mm"][c] for r in standing])
            idx = rng.integers(0, len(a), size=(2000, len(a)))
            ratios = b[idx].mean(1) / np.maximum(a[idx].mean(1), 1e-9)
            lo, hi = np.quantile(ratios, [0.025, 0.975])
            out.append({"finding": 6, "detector": detector, "suite": suite, "group": "standing",
                        "quantity": f"LiDAR / active camera, {c} (ratio of means)", "cases": len(a),
                        "mean": float(b.mean() / max(a.mean(), 1e-9)), "lo": float(lo), "hi": float(hi),
                        "holds": bool(len(a) > 1 and b.mean() <= HALVES_BELOW * a.mean() and hi < 1.0)})
    return out


def verdicts(rows: list[dict]) -> list[dict]:
    """Per (finding, detector): {finding, claim, detector, rows, holding}: how many of its rows hold."""
    out = {}
    for r in rows:
        v = out.setdefault((r["finding"], r["detector"]), {"finding": r["finding"], "claim": FINDINGS[r["finding"]],
                                                           "detector": r["detector"], "rows": 0, "holding": 0})
        v["rows"] += 1
        v["holding"] += int(r["holds"])
    return [out[k] for k in sorted(out)]


def markdown(rows: list[dict]) -> str:
    """The rows as one table per finding, then the verdicts (how many rows' intervals hold)."""
    lines = []
    for f, claim in FINDINGS.items():
        sel = [r for r in rows if r["finding"] == f]
        if not sel:
            continue
        unit = "" if f == 6 else " [mm]"
        lines += [f"### {f}. {claim}", "", f"| detector | suite | group | quantity | cases | mean{unit} | 95 % CI | holds |",
                  "|---|---|---|---|---:|---:|---|---|"]
        fmt = "{:.2f}" if f == 6 else "{:+.1f}"  # a ratio, or a paired difference
        for r in sel:
            lines.append(f"| {r['detector']} | {r['suite']} | {r['group']} | {r['quantity']} | {r['cases']} | "
                         f"{fmt.format(r['mean'])} | [{fmt.format(r['lo'])}, {fmt.format(r['hi'])}] | "
                         f"{'yes' if r['holds'] else 'no'} |")
        lines.append("")
    lines += ["| finding | detector | rows whose interval holds |", "|---|---|---|"]
    lines += [f"| {v['finding']}. {v['claim']} | {v['detector']} | {v['holding']} of {v['rows']} |" for v in verdicts(rows)]
    return "\n".join(lines) + "\n"
