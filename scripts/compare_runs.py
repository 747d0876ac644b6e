"""Two or more run folders of one suite compared on the cases they share (same index = same case), with
the paired difference of each later folder against the first (bootstrap 95 %).

Occlusion: the camera-only MPJPE / PA-MPJPE (ours and the paper's 14 joints), the camera-only calibration
(e²/σ² mean and median, 50/80/95 % coverage, Spearman(σ, error)), min-of-S, and each AM/RM row at
the largest n. Episode suites (robot, blanket, standing-aid): each row's All (17 joints), MPJPE and
PA-MPJPE, overall and per group (standing, sitting, lying), and the touches' outcomes.

    .venv/bin/python scripts/compare_runs.py results/occlusion-rules out/occ-v2 [--detector simulated] [--cases 30]
    .venv/bin/python scripts/compare_runs.py results/robot-touch results/robot-converged

Reads only the folders' per-case records (``cases/<detector>/occNNNN.json``); writes nothing.
"""
from __future__ import annotations

import argparse
import json
import pathlib
import sys

import numpy as np


def load(folder: pathlib.Path, detector: str) -> dict[int, dict]:
    out = {}
    for p in sorted((folder / "cases" / detector).glob("*.json")):
        try:
            r = json.loads(p.read_text())
        except ValueError as e:
            raise SystemExit(f"{p}: not valid JSON ({e})")
        if r.get("status") == "ok":
            out[int(r["index"])] = r
    return out


def boot_ci(d: np.ndarray, seed: int = 0, n: int = 2000) -> tuple[float, float]:
    rng = np.random.default_rng(seed)
    m = d[rng.integers(0, len(d), (n, len(d)))].mean(1)
    return float(np.percentile(m, 2.5)), float(np.percentile(m, 97.5))


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    ap.add_argument("folders", nargs="+", type=pathlib.Path)
    ap.add_argument("--detector", default="simulated")
    ap.add_argument("--cases", type=int, default=None, help="only the first N shared cases")
    args = ap.parse_args(argv)
    if len(args.folders) < 2:
        ap.error("give at least two run folders")
    from pipeline.evaluation.calibration import summarise_calibration

    runs = [load(f, args.detector) for f in args.folders]
    common = sorted(set.intersection(*(set(r) for r in runs)))
    if args.cases is not None:
        common = common[: args.cases]
    if not common:
        print("no shared cases", file=sys.stderr)
        return 2
    print(f"{len(common)} shared cases ({args.detector}): {common[0]}..{common[-1]}\n")
    if "camera_start" in runs[0][common[0]]["rows"]:
        episodes(args.folders, runs, common)
        return 0
    rows = [k for k in runs[0][common[0]]["rows"] if all(k in r[common[0]]["rows"] for r in runs)]
    head = "| metric | " + " | ".join(str(f) for f in args.folders) + " |"
    print(head)
    print("|" + "---|" * (len(args.folders) + 1))
    vals: dict = {}
    def entry(rec: dict, row: str) -> dict:
        e = rec["rows"][row]
        return e if "mpjpe_mm" in e else e[max(e, key=int)]  # AM/RM rows: per n; the largest n

    for key in ("mpjpe_mm", "pa_mpjpe_mm", "mpjpe_paper_mm"):
        for row in rows:
            v = [np.array([entry(r[i], row)[key] for i in common]) for r in runs]
            vals[(row, key)] = v
            cells = [f"{v[0].mean():.1f}"]
            for x in v[1:]:
                d = x - v[0]
                lo, hi = boot_ci(d)
                cells.append(f"{x.mean():.1f} (Δ {d.mean():+.1f} [{lo:+.1f}, {hi:+.1f}])")
            print(f"| {row} {key} | " + " | ".join(cells) + " |")
    cals = [summarise_calibration([r[i].get("calibration") for i in common]) for r in runs]
    for variant in ("relative", "absolute"):
        for label, get in (("e²/σ² mean", lambda c: c[variant]["joints"]["z2_mean"]),
                           ("e²/σ² median", lambda c: c[variant]["joints"]["z2_median"]),
                           ("coverage 50/80/95", lambda c: "/".join(f"{c[variant]['joints']['coverage'][k]:.2f}"
                                                                    for k in ("0.5", "0.8", "0.95"))),
                           ("Spearman pooled", lambda c: c[variant]["joints"]["spearman_pooled"]),
                           ("RMS σ / error [mm]", lambda c: f"{c[variant]['joints']['sigma_rms_mm']:.0f} / "
                                                            f"{c[variant]['joints']['error_rms_mm']:.0f}")):
            cells = []
            for c in cals:
                try:
                    x = get(c)
                    cells.append(f"{x:.2f}" if isinstance(x, float) else str(x))
                except (KeyError, TypeError):
                    cells.append("-")
            print(f"| {variant} {label} | " + " | ".join(cells) + " |")
    print(f"| min-of-S [mm] | " + " | ".join(
        ", ".join(f"{k} {v:.1f}" for k, v in c["min_of_s"].items()) if c else "-" for c in cals) + " |")
    return 0


def episodes(folders: list[pathlib.Path], runs: list[dict], common: list[int]) -> None:
    """The episode suites' table: per row All / MPJPE / PA-MPJPE, overall and per group; touches."""
    first = runs[0][common[0]]["rows"]
    rows = [k for k in first if all(k in r[common[0]]["rows"] for r in runs)]
    groups = sorted({runs[0][i]["case"]["group"] for i in common})
    print("| row | metric | episodes | " + " | ".join(str(f) for f in folders) + " |")
    print("|" + "---|" * (len(folders) + 3))
    metrics = (("All", lambda e: e["errors_mm"]["All"]), ("MPJPE", lambda e: e["mpjpe_mm"]),
               ("PA-MPJPE", lambda e: e["pa_mpjpe_mm"]))
    for row in rows:
        for name, get in metrics:
            for group in [None] + (groups if name == "All" and len(groups) > 1 else []):
                idx = [i for i in common if group is None or runs[0][i]["case"]["group"] == group]
                v = [np.array([get(r[i]["rows"][row]) for i in idx]) for r in runs]
                cells = [f"{v[0].mean():.1f}"]
                for x in v[1:]:
                    d = x - v[0]
                    lo, hi = boot_ci(d)
                    cells.append(f"{x.mean():.1f} (Δ {d.mean():+.1f} [{lo:+.1f}, {hi:+.1f}]; better in "
                                 f"{int((d < 0).sum())} of {len(d)})")
                print(f"| {row} | {name} | {group or 'all'} ({len(idx)}) | " + " | ".join(cells) + " |")
    keys = ("attempts", "on_person", "on_map", "other", "misses", "ik_failures")
    print("\n| touches | " + " | ".join(keys) + " | share on the person |")
    print("|" + "---|" * (len(keys) + 2))
    for f, r in zip(folders, runs):
        c = {k: sum(int(r[i]["loop"]["touch_counts"].get(k, 0)) for i in common) for k in keys}
        share = 100.0 * c["on_person"] / max(c["attempts"], 1)
        print(f"| {f} | " + " | ".join(str(c[k]) for k in keys) + f" | {share:.1f} % |")


if __name__ == "__main__":
    sys.exit(main())
