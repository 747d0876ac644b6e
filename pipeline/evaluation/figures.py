"""Suite figures (matplotlib, Agg): error against n for RM/AM × CS/SF (Table I analogue),
per-joint error bars per sensor combination (episode suites), and the estimates' calibration
(reliability diagram and σ against the real error)."""
from __future__ import annotations

import pathlib

import numpy as np

from pipeline.evaluation.cases import IMAGE_SUITES
from pipeline.evaluation.episodes import ROW_LABELS
from pipeline.evaluation.tables import COLUMNS


def _plt():
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    return plt


def error_vs_n(path, table1: list[dict], title: str) -> pathlib.Path:
    """MPJPE and PA-MPJPE against n with 95 % intervals; camera only as a dashed line."""
    from pipeline.evaluation.report import atomic_savefig

    plt = _plt()
    fig, axes = plt.subplots(1, 2, figsize=(10, 3.8))
    cam = next(r for r in table1 if r["method"] == "camera")
    styles = {"RM+CS": ("tab:gray", "--", "o"), "RM+SF": ("tab:blue", "-", "o"),
              "AM+CS": ("tab:orange", "--", "s"), "AM+SF": ("tab:red", "-", "s")}
    for ax, key, label in zip(axes, ("mpjpe_mm", "pa_mpjpe_mm"), ("MPJPE [mm]", "PA-MPJPE [mm]")):
        ax.axhline(cam[key]["mean"], color="k", ls=":", label="camera only (n = 0)")
        for m, (c, ls, mk) in styles.items():
            rs = [r for r in table1 if r["method"] == m]
            n = [r["n"] for r in rs]
            mean = np.array([r[key]["mean"] for r in rs])
            lo = np.array([r[key]["lo"] for r in rs])
            hi = np.array([r[key]["hi"] for r in rs])
            ax.plot(n, mean, color=c, ls=ls, marker=mk, label=m)
            ax.fill_between(n, lo, hi, color=c, alpha=0.12)
        ax.set_xscale("log")
        ax.minorticks_off()
        ax.set_xticks([3, 5, 10, 30])
        ax.set_xticklabels(["3", "5", "10", "30"])
        ax.set_xlabel("measured vertices n")
        ax.set_ylabel(label)
        ax.grid(alpha=0.3)
    axes[0].legend(fontsize=8)
    fig.suptitle(title, fontsize=10)
    path = pathlib.Path(path)
    atomic_savefig(fig, path)
    return path


def joint_bars(path, rows: list[dict], title: str) -> pathlib.Path:
    """Grouped bars: per table column, one bar per row (sensor combination)."""
    from pipeline.evaluation.report import atomic_savefig

    plt = _plt()
    fig, ax = plt.subplots(figsize=(10, 3.8))
    k = len(rows)
    w = 0.8 / max(k, 1)
    x = np.arange(len(COLUMNS))
    colors = plt.cm.viridis(np.linspace(0.1, 0.9, max(k, 1)))
    for j, r in enumerate(rows):
        vals = [r["errors_mm"][c] for c in COLUMNS]
        ax.bar(x + (j - (k - 1) / 2) * w, vals, w, color=colors[j], label=f"{ROW_LABELS[r['row']]} (n={r['n']})")
    ax.set_xticks(x)
    ax.set_xticklabels(COLUMNS)
    ax.set_ylabel("absolute error [mm]")
    ax.grid(axis="y", alpha=0.3)
    every = np.array([r["errors_mm"][c] for r in rows for c in COLUMNS], dtype=float)
    if np.isfinite(every).any():
        ax.set_ylim(0, 1.3 * float(every[np.isfinite(every)].max()))  # room for the legend
    ax.legend(fontsize=7, ncol=2, loc="upper right")
    ax.set_title(title, fontsize=10)
    path = pathlib.Path(path)
    atomic_savefig(fig, path)
    return path


def calibration_figure(path, summaries: dict, records: list[dict], title: str, variant: str = "relative") -> pathlib.Path:
    """Left: the reliability diagram (observed against nominal coverage, ``calibration.LEVELS``) of
    the joints of each summary in ``summaries`` ({label: ``summarise_calibration`` result}) and,
    for the first, along the mode's normals; right: σ against the mode's real error per (case,
    joint) of ``records`` (``calibration_record`` results), log-log, y = x dashed."""
    from pipeline.evaluation.report import atomic_savefig

    plt = _plt()
    fig, (ax, bx) = plt.subplots(1, 2, figsize=(10, 4.2))
    ax.plot([0, 1], [0, 1], "k--", lw=1, label="calibrated")
    colors = plt.cm.viridis(np.linspace(0.05, 0.85, max(len(summaries), 1)))
    for k, (label, s) in enumerate(summaries.items()):
        lv = np.array(s["levels"], dtype=float)
        j = s[variant]["joints"]
        obs = np.array([np.nan if j["coverage"][f"{p:g}"] is None else j["coverage"][f"{p:g}"] for p in lv])
        ax.plot(lv, obs, "-o", ms=3, color=colors[k],
                label=f"{label}: joints (e²/σ² {j['z2_mean']:.2f}, n={s['cases']})")
        nm = s[variant].get("normal_mode")
        if k == 0 and nm:
            obs_n = np.array([nm["coverage"][f"{p:g}"] for p in lv], dtype=float)
            ax.plot(lv, obs_n, ":s", ms=3, color=colors[k],
                    label=f"{label}: along the mode's normals (e²/σ² {nm['z2_mean']:.2f})")
    ax.set_xlim(0, 1)
    ax.set_ylim(0, 1)
    ax.set_xlabel("nominal coverage (level)")
    ax.set_ylabel("observed coverage")
    ax.set_title(f"reliability diagram ({variant})", fontsize=9)
    ax.grid(alpha=0.3)
    ax.legend(fontsize=7, loc="upper left")
    sig = np.array([x for r in records for x in r[variant]["sigma_mm"]], dtype=float)
    err = np.array([x for r in records for x in r[variant]["error_mm"]], dtype=float)
    ok = np.isfinite(sig) & np.isfinite(err) & (sig > 0) & (err > 0)
    if ok.any():
        bx.scatter(sig[ok], err[ok], s=8, alpha=0.5, color="tab:blue")
        lo = float(min(sig[ok].min(), err[ok].min()))
        hi = float(max(sig[ok].max(), err[ok].max()))
        bx.plot([lo, hi], [lo, hi], "k--", lw=1, label="error = σ")
        bx.set_xscale("log")
        bx.set_yscale("log")
        bx.legend(fontsize=7, loc="upper left")
    first_label, first = next(iter(summaries.items()), (None, None))
    if first:
        j = first[variant]["joints"]
        rho = "—" if j["spearman_mean"] is None else f"{j['spearman_mean']:.2f}"
        pooled = "—" if j["spearman_pooled"] is None else f"{j['spearman_pooled']:.2f}"
        bx.set_title(f"{first_label}: σ against the mode's error per joint and case\n"
                     f"(Spearman per joint across cases {rho}, pooled {pooled})", fontsize=8)
    bx.set_xlabel("predicted σ [mm]")
    bx.set_ylabel("real error of the mode [mm]")
    bx.grid(alpha=0.3, which="both")
    fig.suptitle(title, fontsize=10)
    fig.tight_layout(rect=(0, 0, 1, 0.93))  # the two-line right title clear of the figure's title
    path = pathlib.Path(path)
    atomic_savefig(fig, path)
    return path


def suite_figures(suite: str, summary: dict, recs: dict, fig_dir) -> list[str]:
    fig_dir = pathlib.Path(fig_dir)
    out = []
    calib = summary.get("calibration") or {}
    for det, by_row in calib.items():
        have = {row: c for row, c in (by_row or {}).items() if c}
        if not have:
            continue
        ok = [r for r in recs.get(det, []) if r.get("status") == "ok"]
        first = next(iter(have))
        if suite in IMAGE_SUITES:
            points = [r["calibration"] for r in ok if r.get("calibration")]
            labels = {"camera only": have[first]}
        else:
            points = [r["calibration"][first] for r in ok if (r.get("calibration") or {}).get(first)]
            labels = {ROW_LABELS.get(row, row): c for row, c in have.items()}
        out.append(str(calibration_figure(fig_dir / f"calibration_{det}.png", labels, points,
                                          f"{suite} suite: calibration of the estimates' samples "
                                          f"(pelvis-relative joints), detector: {det}")))
    for det, tab in summary["tables"].items():
        if suite in IMAGE_SUITES:
            if tab["table1"] and tab["table1"][0]["mpjpe_mm"]["n"]:
                out.append(str(error_vs_n(fig_dir / f"error_vs_n_{det}.png", tab["table1"],
                                          f"occlusion suite ({tab['table1'][0]['mpjpe_mm']['n']} cases), detector: {det}")))
        else:
            for g, rows in tab.items():
                if g == "scenario" or not rows:
                    continue
                out.append(str(joint_bars(fig_dir / f"joints_{g}_{det}.png", rows,
                                          f"{suite} suite, {g} ({rows[0]['n']} episodes), detector: {det}")))
    return out
