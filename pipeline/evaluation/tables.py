"""Aggregation of case records into the paper's tables, our numbers beside the paper's, and a
check of each of the paper's findings against ours.

Numbers are mm. Table I analogue: MPJPE / PA-MPJPE means with 95 % bootstrap intervals over the
cases. Tables II/III analogue: mean absolute (no alignment) Euclidean error per joint column.
Beside ours, the paper's metric (``metrics.mpjpe_paper``: the 14 LSP joints, pelvis excluded):
``*_paper_*`` keys and "(14)" columns. Records written before those keys existed tabulate with
"—" there, except the absolute 14-joint mean, which is recomputed from ``per_joint_mm``.
The calibration of the estimates (``calibration.summarise_calibration``) is summarised per
detector (occlusion: the camera-only estimate; episodes: per row whose stage kept its samples).
"""
from __future__ import annotations

import numpy as np

from pipeline.evaluation.cases import IMAGE_SUITES
from pipeline.evaluation.calibration import calibration_table_lines, summarise_calibration
from pipeline.evaluation.episodes import ROW_LABELS, ROW_SENSORS, ROWS
from pipeline.evaluation.occlusion import MEASURED_NS, METHODS
from pipeline.evaluation.paired import below_zero, paired_table, rule_means
from pipeline.evaluation.stats import bootstrap_ci, mean_std
from pipeline.evaluation.metrics import TABLE_JOINTS, abs_error_paper_from_record

COLUMNS: tuple[str, ...] = TABLE_JOINTS + ("All",)

# the seed paper's numbers (ProHMR rows), mm
PAPER_TABLE1 = {
    ("camera", 0): (92.9, 62.2),
    ("RM+CS", 3): (89.0, 62.3), ("RM+CS", 5): (87.1, 60.7), ("RM+CS", 10): (84.9, 58.8), ("RM+CS", 30): (82.7, 57.1),
    ("RM+SF", 3): (86.0, 61.6), ("RM+SF", 5): (81.6, 58.4), ("RM+SF", 10): (75.6, 53.7), ("RM+SF", 30): (68.5, 47.6),
    ("AM+CS", 3): (88.3, 61.1), ("AM+CS", 5): (86.3, 59.5), ("AM+CS", 10): (84.1, 57.9), ("AM+CS", 30): (82.7, 57.2),
    ("AM+SF", 3): (83.5, 59.2), ("AM+SF", 5): (78.0, 55.1), ("AM+SF", 10): (71.1, 49.3), ("AM+SF", 30): (67.2, 46.1),
}
PAPER_ROBOT = {  # columns Head, Pelvis, R Wrist, L Wrist, R Ankle, L Ankle, All
    "standing": {
        "camera_start": (400.4, 370.7, 437.3, 409.1, 533.4, 547.5, 418.1),
        "active_camera": (210.6, 224.4, 274.0, 275.4, 428.7, 442.5, 266.5),
        "touch": (210.2, 201.5, 256.6, 264.3, 387.1, 400.8, 249.8),
        "lidar": (276.5, 215.9, 288.2, 298.8, 210.7, 210.5, 243.0),
        "touch_lidar": (269.1, 203.9, 275.8, 287.6, 202.8, 215.8, 235.9),
    },
    "sitting": {
        "camera_start": (452.7, 514.0, 515.2, 510.6, 791.3, 759.5, 572.4),
        "active_camera": (206.3, 273.9, 322.1, 298.5, 539.1, 534.4, 322.9),
        "touch": (219.3, 212.6, 293.0, 264.1, 446.9, 449.9, 284.2),
        "lidar": (206.1, 199.1, 267.6, 254.2, 442.9, 415.4, 274.9),
        "touch_lidar": (210.3, 192.7, 267.1, 249.5, 419.4, 405.8, 270.0),
    },
}
PAPER_TIMING_MS = {"active_measurement": (6.4, 2.0), "sensor_fusion": (2417.7, 814.4)}


def _get(rec: dict, key: str) -> float:
    """``rec[key]`` as a float, NaN where an older record lacks it (bootstrap_ci drops NaNs)."""
    v = rec.get(key)
    return float("nan") if v is None else float(v)


def _all_paper(rec: dict) -> float:
    v = abs_error_paper_from_record(rec)
    return float("nan") if v is None else v


def _ok(recs: list[dict]) -> list[dict]:
    return [r for r in recs if r.get("status") == "ok"]


def _counts(recs: list[dict]) -> dict:
    out = {"ok": 0, "skipped": 0, "failed": 0}
    for r in recs:
        out[r.get("status", "failed")] = out.get(r.get("status", "failed"), 0) + 1
    out["failed_cases"] = [{"index": r["index"], "reason": r.get("reason")} for r in recs if r.get("status") == "failed"]
    out["skipped_cases"] = [{"index": r["index"], "reason": r.get("reason")} for r in recs if r.get("status") == "skipped"]
    return out


TOUCH_KEYS = ("attempts", "on_person", "on_map", "other", "misses", "ik_failures", "backed_off")


def touch_summary(recs: list[dict]) -> dict | None:
    """The touches of the suite's episodes that ran (``loop.touch_counts`` of each record, see
    ``pipeline.evaluation.episodes.touch_counts``), summed: attempts, on_person, on_map (floor,
    furniture), other (the blanket, the robot), misses, ik_failures, ``episodes`` and
    ``episodes_without_contact`` (none on the person); None without episode records."""
    tcs = [r["loop"]["touch_counts"] for r in _ok(recs) if (r.get("loop") or {}).get("touch_counts") is not None]
    if not tcs:
        return None
    out = {k: int(sum(int(t.get(k, 0)) for t in tcs)) for k in TOUCH_KEYS}
    out["episodes"] = len(tcs)
    out["episodes_without_contact"] = int(sum(int(t.get("on_person", 0)) == 0 for t in tcs))
    return out


def _touch_md(counts: dict) -> list[str]:
    rows = [(det, c["touch"]) for det, c in counts.items() if c.get("touch")]
    if not rows:
        return []
    lines = ["", "## Touches", "", "What the touches did, summed over the episodes (on the map: the floor or "
             "furniture, not fused; other: the blanket or the robot, fused; backed off: the pre-touch pose was refused, "
             "tried once more from the longest standoff, counted by that try's outcome).", "",
             "| detector | episodes | attempts | on the person | on the map | other (blanket) | misses | IK failures "
             "| backed off | share on the person | episodes without a contact on the person |",
             "|---|---|---|---|---|---|---|---|---|---|---|"]
    for det, t in rows:
        share = f"{100 * t['on_person'] / t['attempts']:.0f} %" if t["attempts"] else "—"
        lines.append(f"| {det} | {t['episodes']} | " + " | ".join(str(t[k]) for k in TOUCH_KEYS)
                     + f" | {share} | {t['episodes_without_contact']} |")
    return lines


def _timing(recs: list[dict], keys: dict[str, tuple[str, ...]]) -> dict:
    out = {}
    for name, ks in keys.items():
        vals = [v for r in recs for k in ks for v in r.get("timings", {}).get(k, [])]
        m, s, n = mean_std(vals)
        out[name] = {"mean": m, "std": s, "n": n}
    return out


# ---------------------------------------------------------------------------------------------- occlusion

def occlusion_table(recs: list[dict], seed: int = 0) -> list[dict]:
    """Rows (method, n, MPJPE interval, PA-MPJPE interval, paper's numbers) over the ok cases."""
    ok = _ok(recs)
    rows = []

    def row(method, n, records):
        mp = bootstrap_ci([x["mpjpe_mm"] for x in records], seed=seed)
        pa = bootstrap_ci([x["pa_mpjpe_mm"] for x in records], seed=seed + 1)
        mp14 = bootstrap_ci([_get(x, "mpjpe_paper_mm") for x in records], seed=seed)
        pa14 = bootstrap_ci([_get(x, "pa_mpjpe_paper_mm") for x in records], seed=seed + 1)
        paper = PAPER_TABLE1.get((method, n))
        rows.append({"method": method, "n": n, "mpjpe_mm": mp.to_dict(), "pa_mpjpe_mm": pa.to_dict(),
                     "paper_mpjpe_mm": None if paper is None else paper[0],
                     "paper_pa_mpjpe_mm": None if paper is None else paper[1],
                     "mpjpe_paper_metric_mm": mp14.to_dict(), "pa_mpjpe_paper_metric_mm": pa14.to_dict()})

    row("camera", 0, [r["rows"]["camera"] for r in ok])
    for m in METHODS:
        for n in MEASURED_NS:
            row(m, n, [r["rows"][m][str(n)] for r in ok if str(n) in r["rows"][m]])
    return rows


def occlusion_breakdown(recs: list[dict]) -> list[dict]:
    """Camera-only and AM+SF (largest n) MPJPE per kind of case (group, occluder)."""
    ok = _ok(recs)
    kinds = sorted({(r["case"]["group"], r["case"]["occluder"]) for r in ok})
    out = []
    nmax = str(max(MEASURED_NS))
    for g, o in kinds:
        rs = [r for r in ok if (r["case"]["group"], r["case"]["occluder"]) == (g, o)]
        out.append({"group": g, "occluder": o, "n": len(rs),
                    "truncation": float(np.mean([r["image"]["truncation"] for r in rs])),
                    "camera_mpjpe_mm": float(np.mean([r["rows"]["camera"]["mpjpe_mm"] for r in rs])),
                    "am_sf_mpjpe_mm": float(np.mean([r["rows"]["AM+SF"][nmax]["mpjpe_mm"] for r in rs])),
                    "person_found": int(sum(r["detection"]["person_found"] for r in rs))})
    return out


# ---------------------------------------------------------------------------------------------- episodes

def episode_table(recs: list[dict], group: str | None = None, seed: int = 0) -> list[dict]:
    """Rows (ROWS order): mean error per column, the All column's 95 % interval, PA-MPJPE, paper's."""
    ok = [r for r in _ok(recs) if group is None or r["case"]["group"] == group]
    out = []
    for row, _ in ROWS:
        rs = [r["rows"][row] for r in ok if row in r["rows"]]
        if not rs:
            continue
        cols = {c: float(np.mean([x["errors_mm"][c] for x in rs])) for c in COLUMNS}
        paper = PAPER_ROBOT.get(group or "", {}).get(row)
        out.append({"row": row, "label": ROW_LABELS[row], "sensors": ROW_SENSORS[row], "n": len(rs),
                    "errors_mm": cols, "all_ci": bootstrap_ci([x["errors_mm"]["All"] for x in rs], seed=seed).to_dict(),
                    "mpjpe_mm": float(np.mean([x["mpjpe_mm"] for x in rs])),
                    "pa_mpjpe_mm": float(np.mean([x["pa_mpjpe_mm"] for x in rs])),
                    "paper_mm": None if paper is None else dict(zip(COLUMNS, paper)),
                    # the paper's metric: the 14 LSP joints (absolute "All", root-aligned, Procrustes)
                    "all_paper_metric_ci": bootstrap_ci([_all_paper(x) for x in rs], seed=seed).to_dict(),
                    "mpjpe_paper_metric_mm": bootstrap_ci([_get(x, "mpjpe_paper_mm") for x in rs]).mean,
                    "pa_mpjpe_paper_metric_mm": bootstrap_ci([_get(x, "pa_mpjpe_paper_mm") for x in rs]).mean})
    return out


def _legs_summary(recs: list[dict]) -> dict:
    ok = _ok(recs)
    legs = [r["loop"]["legs"] for r in ok]
    return {"episodes": len(ok),
            "episodes_with_legs_accepted": int(sum(l["accepted"] > 0 for l in legs)),
            "accepted_not_human": int(sum(l["accepted_not_human"] for l in legs)),
            "blanket_clusters": int(sum(l.get("blanket_clusters", 0) for l in legs)),
            "blanket_clusters_accepted": int(sum(l.get("blanket_accepted", 0) for l in legs)),
            "contacts_ok": int(sum(r["loop"]["num_contacts"] for r in ok)),
            "contacts_tried": int(sum(len(r["loop"]["contacts"]) for r in ok)),
            "contacts_on_blanket": int(sum(c.get("what") == 3 for r in ok for c in r["loop"]["contacts"])),
            "chosen_views": sorted({str(r["loop"]["chosen_view"]) for r in ok})}


# ---------------------------------------------------------------------------------------------- summary

def summarise(suite: str, recs_by_detector: dict[str, list[dict]], am_rule: str | None = None) -> dict:
    """tables, timing, counts, per-case rows and calibration (per detector: {row: the suite's
    ``summarise_calibration`` or None}; occlusion's one row is "camera", the camera-only estimate).
    Occlusion also gets ``paired`` (``paired.paired_table``: AM − RM case by case, per rule) and
    ``rules`` (each rule's mean AM rows); ``am_rule``: the run's rule, for records without one."""
    tables, timing, counts, cases, calib = {}, {}, {}, {}, {}
    for det, recs in recs_by_detector.items():
        counts[det] = _counts(recs)
        if suite != "occlusion" and (touch := touch_summary(recs)) is not None:
            counts[det]["touch"] = touch
        ok = _ok(recs)
        if suite in IMAGE_SUITES:
            tables[det] = {"table1": occlusion_table(recs), "by_kind": occlusion_breakdown(recs),
                           "paired": paired_table(recs, MEASURED_NS, am_rule),
                           "rules": rule_means(recs, MEASURED_NS, am_rule)}
            calib[det] = {"camera": summarise_calibration([r.get("calibration") for r in ok])}
            timing[det] = _timing(ok, {"active_measurement_ms": ("active_ms",), "sensor_fusion_ms": ("fusion_ms",),
                                       "closest_sample_ms": ("cs_ms",), "sigma_mesh_ms": ("sigma_ms",)})
            cases[det] = [{"index": r["index"], "group": r["case"]["group"], "occluder": r["case"]["occluder"],
                           "truncation": r["image"]["truncation"], "person_found": r["detection"]["person_found"],
                           "camera": [r["rows"]["camera"]["mpjpe_mm"], r["rows"]["camera"]["pa_mpjpe_mm"]],
                           **{m: {n: [x["mpjpe_mm"], x["pa_mpjpe_mm"]] for n, x in r["rows"][m].items()} for m in METHODS},
                           # the same on the paper's 14 joints (None in records written before they existed)
                           "paper_metric": {"camera": [r["rows"]["camera"].get("mpjpe_paper_mm"),
                                                       r["rows"]["camera"].get("pa_mpjpe_paper_mm")],
                                            **{m: {n: [x.get("mpjpe_paper_mm"), x.get("pa_mpjpe_paper_mm")]
                                                   for n, x in r["rows"][m].items()} for m in METHODS}}}
                          for r in ok]
        else:
            groups = sorted({r["case"]["group"] for r in ok})
            tables[det] = {g: episode_table(recs, g) for g in groups}
            calib[det] = {row: summarise_calibration([(r.get("calibration") or {}).get(row) for r in ok])
                          for row, _ in ROWS}
            if suite in ("blanket", "standing-aid"):
                tables[det]["scenario"] = _legs_summary(recs)
            timing[det] = _timing(ok, {"active_camera_ms": ("active_camera_ms",),
                                       "active_touch_ms": ("active_touch_ms",),
                                       "sensor_fusion_ms": ("fusion_ms",), "fit_s": ("fit_s",)})
            cases[det] = [{"index": r["index"], "group": r["case"]["group"], "pose": r["case"]["pose"],
                           "subject": r["case"]["subject"], "start": r["case"]["start"],
                           "chosen_view": r["loop"]["chosen_view"], "contacts": r["loop"]["num_contacts"],
                           "legs_accepted": r["loop"]["legs"]["accepted"],
                           **{row: [round(r["rows"][row]["errors_mm"][c], 2) for c in COLUMNS]
                              for row, _ in ROWS if row in r["rows"]},
                           # the absolute error over the paper's 14 joints, per row
                           "all_paper_metric": {row: (None if (v := abs_error_paper_from_record(r["rows"][row])) is None
                                                      else round(v, 2)) for row, _ in ROWS if row in r["rows"]}}
                          for r in ok]
    return {"tables": tables, "timing": timing, "counts": counts, "cases": cases, "calibration": calib}


def findings(suite: str, tables: dict) -> list[dict]:
    """The paper's findings, checked on our numbers: {claim, holds (bool), detail}."""
    out = []
    if suite in IMAGE_SUITES:
        for det, t in tables.items():
            rows = {(r["method"], r["n"]): r for r in t["table1"]}
            if ("AM+SF", MEASURED_NS[0]) not in rows or rows[("AM+SF", MEASURED_NS[0])]["mpjpe_mm"]["n"] == 0:
                continue
            mp = lambda m, n: rows[(m, n)]["mpjpe_mm"]["mean"]  # noqa: E731
            sf_cs = [(sel, n, mp(f"{sel}+SF", n), mp(f"{sel}+CS", n)) for sel in ("RM", "AM") for n in MEASURED_NS]
            out.append({"claim": "SF beats CS at every n", "detector": det,
                        "holds": all(a < b for _, _, a, b in sf_cs),
                        "detail": "; ".join(f"{s} n={n}: SF {a:.1f} vs CS {b:.1f}" for s, n, a, b in sf_cs)})
            am_rm = [(n, mp("AM+SF", n), mp("RM+SF", n)) for n in MEASURED_NS]
            out.append({"claim": "AM beats RM with SF", "detector": det, "holds": all(a < b for _, a, b in am_rm),
                        "detail": "; ".join(f"n={n}: AM {a:.1f} vs RM {b:.1f}" for n, a, b in am_rm)})
            paired = t.get("paired") or []
            for rule in dict.fromkeys(r["rule"] for r in paired):
                sel = {r["n"]: r for r in paired if r["rule"] == rule and r["fusion"] == "SF" and r["subset"] == "detected"}
                if not all(n in sel for n in (5, 10)):
                    continue
                out.append({"claim": f"AM ({rule}) beats RM with SF at n = 5 and 10: paired 95 % CI below zero "
                                     "(cases with a detection)", "detector": det,
                            "holds": below_zero(paired, rule, (5, 10)),
                            "detail": "; ".join(f"n={n}: {sel[n]['mean_mm']:+.1f} [{sel[n]['lo_mm']:+.1f}, "
                                                f"{sel[n]['hi_mm']:+.1f}] on {sel[n]['cases']}"
                                                for n in MEASURED_NS if n in sel)})
            out.append({"claim": "measurements lower the error (AM+SF n=30 below camera only)", "detector": det,
                        "holds": mp("AM+SF", MEASURED_NS[-1]) < mp("camera", 0),
                        "detail": f"camera {mp('camera', 0):.1f} -> AM+SF n={MEASURED_NS[-1]} {mp('AM+SF', MEASURED_NS[-1]):.1f}"})
        return out
    for det, t in tables.items():
        for g, rows in t.items():
            if g == "scenario" or not rows:
                continue
            by = {r["row"]: r["errors_mm"] for r in rows}
            if "active_camera" in by and "camera_start" in by:
                out.append({"claim": "the active camera lowers the error", "detector": det, "group": g,
                            "holds": by["active_camera"]["All"] < by["camera_start"]["All"],
                            "detail": f"All {by['camera_start']['All']:.1f} -> {by['active_camera']['All']:.1f}"})
            if "touch" in by and "active_camera" in by:
                better = [c for c in COLUMNS if by["touch"][c] < by["active_camera"][c]]
                claim = "touch still helps under the blanket" if suite == "blanket" else "touch lowers the error of all joints"
                out.append({"claim": claim, "detector": det, "group": g,
                            "holds": len(better) == len(COLUMNS) if suite != "blanket" else by["touch"]["All"] < by["active_camera"]["All"],
                            "detail": "; ".join(f"{c} {by['active_camera'][c]:.1f} -> {by['touch'][c]:.1f}" for c in COLUMNS)})
            if suite == "robot" and g == "standing" and "lidar" in by:
                ratio = [by["lidar"][c] / max(by["active_camera"][c], 1e-9) for c in ("R Ankle", "L Ankle")]
                out.append({"claim": "LiDAR roughly halves the ankle error (standing)", "detector": det, "group": g,
                            "holds": all(r <= 0.65 for r in ratio),
                            "detail": f"ankle error x{ratio[0]:.2f} (R), x{ratio[1]:.2f} (L) with LiDAR"})
        sc = t.get("scenario")
        if suite == "blanket" and sc:
            out.append({"claim": "the leg detector rejects the blanket", "detector": det,
                        "holds": sc["blanket_clusters_accepted"] == 0 and sc["accepted_not_human"] == 0,
                        "detail": f"{sc['blanket_clusters']} clusters on the blanket, {sc['blanket_clusters_accepted']} accepted; "
                                  f"{sc['accepted_not_human']} accepted clusters not on the person"})
    return out


# ---------------------------------------------------------------------------------------------- markdown

def _f(x, d=1):
    return "—" if x is None or (isinstance(x, float) and not np.isfinite(x)) else f"{x:.{d}f}"


def _timing_md(timing: dict) -> list[str]:
    lines = ["", "### Timing (mean ± std per step, this machine, one torch thread)", "",
             "| step | ours [ms] | paper [ms] |", "|---|---|---|"]
    for det, t in timing.items():
        for k, v in t.items():
            unit = 1000.0 if k.endswith("_s") else 1.0
            name = k[:-2] + "_ms" if k.endswith("_s") else k
            paper = PAPER_TIMING_MS.get("sensor_fusion" if "fusion" in k else "active_measurement" if "active" in k else "", None)
            ps = "" if paper is None else f"{paper[0]} ± {paper[1]} (GPU)"
            lines.append(f"| {det}: {name} | {_f(v['mean'] * unit)} ± {_f(v['std'] * unit)} (n={v['n']}) | {ps} |")
    return lines


def _ci_md(d: dict | None) -> str:
    """An interval's "mean [lo, hi]", "—" where absent (an older result) or empty."""
    if not d or d.get("mean") is None or not np.isfinite(d["mean"]):
        return "—"
    return f"{_f(d['mean'])} [{_f(d['lo'])}, {_f(d['hi'])}]"


def _paired_md(tab: dict, det: str) -> list[str]:
    """The paired AM − RM table and the rules side by side (occlusion), empty for older results."""
    paired = tab.get("paired") or []
    if not paired:
        return []
    lines = ["", f"### Paired differences AM − RM — detector: {det}", "",
             "MPJPE difference [mm] case by case (the same posterior, RM draw and noise in both), mean "
             "[95 % bootstrap CI over cases]; negative: AM is better; 'AM better': cases where it is; "
             "(14): the paper's 14-joint metric. 'detected': the cases where the detector found the person.", "",
             "| rule | fusion | subset | n | cases | AM − RM | AM better | AM − RM (14) |", "|---|---|---|---|---|---|---|---|"]
    for r in paired:
        lines.append(f"| {r['rule']} | {r['fusion']} | {r['subset']} | {r['n']} | {r['cases']} | "
                     f"{_f(r['mean_mm'])} [{_f(r['lo_mm'])}, {_f(r['hi_mm'])}] | {r['am_better']} | "
                     f"{_f(r['mean_paper_mm'])} [{_f(r['lo_paper_mm'])}, {_f(r['hi_paper_mm'])}] |")
    rules = tab.get("rules") or []
    names = list(dict.fromkeys(r["rule"] for r in rules))
    if len(names) > 1:
        ns = sorted({r["n"] for r in rules})
        lines += ["", f"### The AM rules on the same cases — detector: {det}", "",
                  "Mean MPJPE [mm] over all ok cases (RM rows: the Table I above).", "",
                  "| rule | " + " | ".join(f"{m} n={n}" for m in ("AM+CS", "AM+SF") for n in ns) + " |",
                  "|---|" + "---|" * (2 * len(ns))]
        for name in names:
            by = {(r["method"], r["n"]): r["mpjpe_mm"] for r in rules if r["rule"] == name}
            lines.append(f"| {name} | " + " | ".join(_f(by.get((m, n))) for m in ("AM+CS", "AM+SF") for n in ns) + " |")
    return lines


def _code_lines(code: dict | None) -> list[str]:
    """The results.md line that says which commits made the records (``results.json`` ``code``)."""
    if not code:
        return []
    def short(key: str) -> str:
        return key if key == "unrecorded" else key[:12] + (" (uncommitted edits)" if key.endswith("+dirty") else "")
    recs = ", ".join(f"{short(k)}: {n}" for k, n in code.get("records", {}).items())
    this = (code.get("this_run") or {}).get("commit")
    return [f"Records by the commit that made them: {recs or 'none'}; aggregated at "
            f"{'an unknown commit' if this is None else this[:12]}."]


def results_markdown(suite: str, results: dict) -> str:
    t = results["tables"]
    s = results["settings"]
    lines = [f"# `{suite}` suite results", "",
             f"Command: `{results.get('command') or 'hmr-studio evaluate ' + suite}`  ",
             f"Seed {s['seed']}, {'quick subset' if s['quick'] else 'full suite'}, S = {s['num_samples']} samples, "
             f"detectors: {', '.join(s['detectors'])}; hmr-studio {results['versions'].get('hmr-studio')}, "
             f"torch {results['versions'].get('torch')}, bpy {results['versions'].get('bpy')}, anny {results['versions'].get('anny')}.  ",
             f"Cases run in {results['time']['cases_total_s'] / 60:.1f} CPU-min "
             f"(this invocation {results['time']['this_run_s'] / 60:.1f} min wall).  ",
             *_code_lines(results.get("code")), ""]
    for det, c in results["counts"].items():
        lines.append(f"- {det}: {c['ok']} cases ok, {c['skipped']} skipped (robot could not take the view), {c['failed']} failed")
    if suite in IMAGE_SUITES:
        for det, tab in t.items():
            lines += ["", f"## Table I analogue — detector: {det}", "",
                      "MPJPE and PA-MPJPE [mm], mean [95 % bootstrap CI over cases]: ours on the 17 evaluation joints "
                      "(pelvis included), and (14) the paper's metric on the 14 LSP joints (pelvis excluded, "
                      "pipeline/evaluation/metrics.py); the paper's ProHMR rows on 3DPW-OC beside.",
                      "", "| method | n | MPJPE | PA-MPJPE | MPJPE (14) | PA-MPJPE (14) | paper MPJPE | paper PA-MPJPE |",
                      "|---|---|---|---|---|---|---|---|"]
            for r in tab["table1"]:
                lines.append(f"| {'camera only' if r['method'] == 'camera' else r['method']} | {r['n']} | "
                             f"{_ci_md(r['mpjpe_mm'])} | {_ci_md(r['pa_mpjpe_mm'])} | {_ci_md(r.get('mpjpe_paper_metric_mm'))} | "
                             f"{_ci_md(r.get('pa_mpjpe_paper_metric_mm'))} | "
                             f"{_f(r['paper_mpjpe_mm'])} | {_f(r['paper_pa_mpjpe_mm'])} |")
            lines += ["", "By kind of case (MPJPE [mm], means):", "",
                      "| group | occluder | cases | truncation (joints out of frame) | person found | camera only | AM+SF n=30 |",
                      "|---|---|---|---|---|---|---|"]
            for b in tab["by_kind"]:
                lines.append(f"| {b['group']} | {b['occluder']} | {b['n']} | {100 * b['truncation']:.0f} % | {b['person_found']} | "
                             f"{_f(b['camera_mpjpe_mm'])} | {_f(b['am_sf_mpjpe_mm'])} |")
            lines += calibration_table_lines({"camera only": ((results.get("calibration") or {}).get(det) or {}).get("camera")},
                                             f"detector: {det}")
            lines += _paired_md(tab, det)
    else:
        for det, tab in t.items():
            for g, rows in tab.items():
                if g == "scenario":
                    continue
                lines += ["", f"## {suite}: {g} poses — detector: {det}", "",
                          "Absolute Euclidean error [mm] (no translation alignment), mean over episodes; the paper's "
                          "ProHMR rows (real HSR, EasyMocap ground truth) in brackets." if g in PAPER_ROBOT and suite == "robot"
                          else "Absolute Euclidean error [mm] (no translation alignment), mean over episodes.", "",
                          "| row | camera | touch | LiDAR | " + " | ".join(COLUMNS) + " | All 95 % CI | PA-MPJPE | All (14) | "
                          "MPJPE (14) | PA-MPJPE (14) |",
                          "|---|---|---|---|" + "---|" * len(COLUMNS) + "---|---|---|---|---|"]
                for r in rows:
                    cells = []
                    for c in COLUMNS:
                        cell = _f(r["errors_mm"][c])
                        if r["paper_mm"] and suite == "robot":
                            cell += f" ({_f(r['paper_mm'][c])})"
                        cells.append(cell)
                    ci = r["all_ci"]
                    sens = " | ".join("✓" if x else "" for x in r["sensors"])
                    lines.append(f"| {r['label']} (n={r['n']}) | {sens} | " + " | ".join(cells)
                                 + f" | [{_f(ci['lo'])}, {_f(ci['hi'])}] | {_f(r['pa_mpjpe_mm'])} | "
                                 f"{_f((r.get('all_paper_metric_ci') or {}).get('mean'))} | "
                                 f"{_f(r.get('mpjpe_paper_metric_mm'))} | {_f(r.get('pa_mpjpe_paper_metric_mm'))} |")
            lines += ["", "(14): the paper's metric on the 14 LSP joints (pelvis excluded): the absolute mean "
                      "('All' on the paper's joints), root-aligned MPJPE and PA-MPJPE (pipeline/evaluation/metrics.py)."]
            cal = ((results.get("calibration") or {}).get(det) or {})
            lines += calibration_table_lines({ROW_LABELS.get(row, row): c for row, c in cal.items()},
                                             f"detector: {det}, all groups")
            sc = tab.get("scenario")
            if sc:
                lines += ["", f"Scenario facts ({det}): {sc['episodes']} episodes; LiDAR: "
                          f"{sc['episodes_with_legs_accepted']} episodes with a leg accepted, {sc['blanket_clusters']} clusters "
                          f"on the blanket ({sc['blanket_clusters_accepted']} accepted), {sc['accepted_not_human']} accepted "
                          f"clusters not on the person; touch: {sc['contacts_ok']}/{sc['contacts_tried']} contacts "
                          f"({sc['contacts_on_blanket']} felt the blanket); chosen views: {', '.join(sc['chosen_views'])}."]
    lines += _touch_md(results["counts"])
    lines += _timing_md(results["timing"])
    f = findings(suite, t)
    if f:
        lines += ["", "## The paper's findings, on these numbers", "", "| finding | detector | group | holds | detail |",
                  "|---|---|---|---|---|"]
        for x in f:
            lines.append(f"| {x['claim']} | {x['detector']} | {x.get('group', '')} | {'yes' if x['holds'] else 'NO'} | {x['detail']} |")
    if results.get("figures"):
        lines += ["", "## Figures", ""] + [f"![{p}]({p})" for p in results["figures"]]
    return "\n".join(lines) + "\n"


def headline(suite: str, results: dict) -> str:
    t = results["tables"]
    parts = []
    for det, tab in t.items():
        if suite in IMAGE_SUITES:
            rows = {(r["method"], r["n"]): r["mpjpe_mm"]["mean"] for r in tab["table1"]}
            parts.append(f"{det}: MPJPE camera {_f(rows.get(('camera', 0)))} -> AM+SF n=30 {_f(rows.get(('AM+SF', 30)))} mm "
                         f"(RM+SF {_f(rows.get(('RM+SF', 30)))}, AM+CS {_f(rows.get(('AM+CS', 30)))})")
        else:
            for g, rows in tab.items():
                if g == "scenario" or not rows:
                    continue
                by = {r["row"]: r["errors_mm"]["All"] for r in rows}
                parts.append(f"{det} {g}: All " + " -> ".join(f"{_f(by[k])}" for k, _ in ROWS if k in by) + " mm")
    return "; ".join(parts)
