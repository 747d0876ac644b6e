"""Paired differences between the methods of the occlusion suite, case by case.

Every method of a case reads the same image posterior, the same random draw (RM) and the same
measurement noise per vertex, so the difference AM − RM of one case has far less spread than either
error: the paired difference, with a bootstrap interval over the cases, is what can resolve an AM
effect of a few mm (the unpaired intervals are ±25 mm wide on 100 cases). Rows per AM rule (the run's
``--am-rule`` and every ``--compare-rules`` one), per fusion (SF: AM+SF − RM+SF; CS: AM+CS − RM+CS),
per n and per subset of cases ("detected": the detector found the person; "all"), in mm on our
17-joint MPJPE and on the paper's 14-joint MPJPE. Negative: AM is better.
"""
from __future__ import annotations

import numpy as np

from pipeline.evaluation.stats import bootstrap_ci

SUBSETS: tuple[str, ...] = ("detected", "all")


def rules_of(recs: list[dict], primary: str | None = None) -> tuple[str, ...]:
    """The AM rules the records carry: the primary one (``rec["am_rule"]``, or ``primary`` for
    records written before it was stored) first, then those of ``rows_by_rule`` in sorted order."""
    first = next((r.get("am_rule") for r in recs if r.get("am_rule")), primary)
    extra = sorted({k for r in recs for k in (r.get("rows_by_rule") or {})} - {first})
    return ((first,) if first else ()) + tuple(extra)


def am_rows(rec: dict, rule: str, primary: str) -> dict | None:
    """{"AM+CS": {n: record}, "AM+SF": {...}} of ``rule`` in one case record (None if absent)."""
    if rule == (rec.get("am_rule") or primary):
        return {m: rec["rows"][m] for m in ("AM+CS", "AM+SF")}
    return (rec.get("rows_by_rule") or {}).get(rule)


def paired_table(recs: list[dict], ns: tuple[int, ...], primary: str | None = None, seed: int = 0,
                 subsets: tuple[str, ...] = SUBSETS) -> list[dict]:
    """Rows {rule, fusion, n, subset, cases, mean_mm, lo_mm, hi_mm, am_better, mean_paper_mm,
    lo_paper_mm, hi_paper_mm} over the ok records ``recs`` (95 % percentile bootstrap, 2,000
    resamples, ``seed``). ``primary``: the run's ``--am-rule`` (for records without ``am_rule``)."""
    ok = [r for r in recs if r.get("status") == "ok"]
    out = []
    for rule in rules_of(ok, primary):
        for fusion in ("SF", "CS"):
            for n in ns:
                key = str(n)
                for subset in subsets:
                    d, d14 = [], []
                    for r in ok:
                        if subset == "detected" and not r["detection"]["person_found"]:
                            continue
                        am = am_rows(r, rule, primary)
                        if am is None or key not in am[f"AM+{fusion}"] or key not in r["rows"][f"RM+{fusion}"]:
                            continue
                        a, b = am[f"AM+{fusion}"][key], r["rows"][f"RM+{fusion}"][key]
                        d.append(a["mpjpe_mm"] - b["mpjpe_mm"])
                        if a.get("mpjpe_paper_mm") is not None and b.get("mpjpe_paper_mm") is not None:
                            d14.append(a["mpjpe_paper_mm"] - b["mpjpe_paper_mm"])
                    ci = bootstrap_ci(d, seed=seed)
                    ci14 = bootstrap_ci(d14, seed=seed)
                    out.append({"rule": rule, "fusion": fusion, "n": int(n), "subset": subset, "cases": ci.n,
                                "mean_mm": ci.mean, "lo_mm": ci.lo, "hi_mm": ci.hi,
                                "am_better": int(np.sum(np.asarray(d) < 0)),
                                "mean_paper_mm": ci14.mean, "lo_paper_mm": ci14.lo, "hi_paper_mm": ci14.hi})
    return out


def rule_means(recs: list[dict], ns: tuple[int, ...], primary: str | None = None) -> list[dict]:
    """Rows {rule, method, n, cases, mpjpe_mm}: the mean MPJPE of each rule's AM rows over the ok
    records (all cases), so the rules can be read side by side."""
    ok = [r for r in recs if r.get("status") == "ok"]
    out = []
    for rule in rules_of(ok, primary):
        for m in ("AM+CS", "AM+SF"):
            for n in ns:
                v = [am[m][str(n)]["mpjpe_mm"] for r in ok if (am := am_rows(r, rule, primary)) is not None
                     and str(n) in am[m]]
                out.append({"rule": rule, "method": m, "n": int(n), "cases": len(v),
                            "mpjpe_mm": float(np.mean(v)) if v else float("nan")})
    return out


def below_zero(rows: list[dict], rule: str, ns: tuple[int, ...], subset: str = "detected",
               fusion: str = "SF") -> bool:
    """Whether the paired interval of ``rule`` lies below zero at every n of ``ns``."""
    sel = {r["n"]: r for r in rows if r["rule"] == rule and r["fusion"] == fusion and r["subset"] == subset}
    return all(n in sel and sel[n]["cases"] > 1 and sel[n]["hi_mm"] < 0 for n in ns)
