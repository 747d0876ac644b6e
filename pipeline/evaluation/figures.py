"""Suite figures (matplotlib, Agg): error against n for RM/AM × CS/SF (Table I analogue), and
per-joint error bars per sensor combination (episode suites)."""
from __future__ import annotations

import pathlib

import numpy as np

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
    ax.legend(fontsize=7, ncol=2)
    ax.set_title(title, fontsize=10)
    path = pathlib.Path(path)
    atomic_savefig(fig, path)
    return path


def suite_figures(suite: str, summary: dict, recs: dict, fig_dir) -> list[str]:
    fig_dir = pathlib.Path(fig_dir)
    out = []
    for det, tab in summary["tables"].items():
        if suite == "occlusion":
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
