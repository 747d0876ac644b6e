"""How far the start view's estimate moves when its input moves by a rounding error.

The robot suite's start views (simulated detector, ray casts: ``SimWorld``; the evidence and the fit
exactly as ``hmr-studio evaluate robot --estimator learned`` makes them: the loop's ``_fit``, seed 0)
are fitted twice:
as they are, and with every keypoint moved by ``--eps`` pixels (1e-9 px: far below anything a
detector could tell apart; a stand-in for another CPU's float rounding). Per episode it prints the
all-joint error [mm] of both fits and how far the estimated joints moved between them (mean over the
17 joints [mm]); then the medians. Refinement variants (``CameraEstimator`` config overrides of the
learned estimator's refinement) run on the same inputs:

- ``default``: the ``learned`` estimator's refinement (Anny in float32 during L-BFGS, tolerance 1e-4,
  20/40/80 iterations; the default estimator before session 15);
- ``float64``: ``optimise_float32=False``;
- ``converged``: tolerance 1e-7 and 20/80/200 iterations (the stages run to convergence): what
  ``learned-converged``, the default estimator since session 15, refines with.

The flow's mode itself does not move (0.0 mm at 1e-9 px): what moves is the L-BFGS refinement.

``--branches K`` (K > 2) fits K inputs, the keypoints moved by 0, eps, 2 eps, ... (K - 1) eps pixels, and
also scores what an ensemble of the K branches would give: the mean of their joints, and the branch
with the lowest fit loss (the refinement's own choice; no ground truth): how much of the error is the
chaos's spread rather than the energy's optimum.

    OMP_NUM_THREADS=1 PYTHONPATH=. .venv/bin/python benchmarks/fit_sensitivity.py --every 8 [--part 0/2] \\
        [--variants default,float64,converged] [--eps 1e-9] [--branches 2] [--jsonl NEW_FILE]
    .venv/bin/python benchmarks/fit_sensitivity.py --summarise A.jsonl [B.jsonl ...]
"""
from __future__ import annotations

import argparse
import dataclasses
import json
import pathlib
import sys
import time

import numpy as np

from pipeline.loop.registry import CONVERGED_REFINEMENT  # what learned-converged refines with

VARIANTS = {
    "default": {},
    "float64": {"optimise_float32": False},
    "converged": dict(CONVERGED_REFINEMENT),
}


def run(every: int, part: tuple[int, int], variants: list[str], eps: float, jsonl: pathlib.Path | None,
        branches: int = 2) -> list[dict]:
    import torch

    from pipeline.estimation.uncertainty import forward_samples
    from pipeline.loop.episode import EpisodeOptions, set_up_episode
    from pipeline.scene.sim_world import SimWorld
    from pipeline.sensing.simulated_detector import observation_evidence
    from studio import evaluate as E

    from touch_outcomes import robot_episodes  # benchmarks/touch_outcomes.py

    torch.set_num_threads(1)
    cfg = E.RunConfig(suite="robot", every=every)
    model = E._model()
    out = []
    for index, case, resolved in robot_episodes(cfg, part):
        setup = set_up_episode(resolved, model, EpisodeOptions(detector="simulated", estimator="learned", support="map",
                                                                touch_base="free", lidar_only_stage=True), cache=E._CACHE)
        obs = SimWorld(resolved, model).capture(setup.start_state)
        ev = observation_evidence(obs, setup.detector)
        inputs = [ev] + [dataclasses.replace(ev, detection=dataclasses.replace(
            ev.detection, keypoints_uv=ev.detection.keypoints_uv + k * eps)) for k in range(1, branches)]
        gt = resolved.body.joints[0].double().numpy()
        refine = setup.loop.estimator.refine_views
        base = refine.config
        rec = {"index": index, "group": case.group, "eps_px": eps}
        try:
            for name in variants:
                refine.config = dataclasses.replace(base, **VARIANTS[name])
                t = time.perf_counter()
                dists = [setup.loop._fit(e, seed_offset=1) for e in inputs]
                joints = [forward_samples(model, d.ml).joints[0].double().numpy() for d in dists]
                err = lambda j: float(1000 * np.linalg.norm(j - gt, axis=1).mean())  # noqa: E731
                rec[name] = {"all_mm": [err(j) for j in joints],
                             "moved_mm": float(1000 * np.linalg.norm(joints[0] - joints[1], axis=1).mean()),
                             "seconds_per_fit": (time.perf_counter() - t) / len(inputs)}
                if branches > 2:
                    loss = [float(d.diagnostics["loss"]) for d in dists]
                    rec[name].update(loss=loss, mean_joints_mm=err(np.mean(joints, 0)),
                                     lowest_loss_mm=err(joints[int(np.argmin(loss))]))
        finally:
            refine.config = base
        out.append(rec)
        print(index, case.group, "  ".join(f"{n}: {rec[n]['all_mm'][0]:.0f} / {rec[n]['all_mm'][1]:.0f} mm, moved "
                                           f"{rec[n]['moved_mm']:.1f}" for n in variants), flush=True)
        if jsonl is not None:
            with open(jsonl, "a") as f:
                f.write(json.dumps(rec) + "\n")
    return out


def summary(recs: list[dict]) -> list[str]:
    names = [n for n in VARIANTS if all(n in r for r in recs)]
    lines = [f"{len(recs)} start views, keypoints moved by {recs[0]['eps_px']:g} px",
             "| refinement | All [mm] (as is) | All [mm] (moved) | median \\|ΔAll\\| | joints moved: median | max | s per fit |",
             "|---|---|---|---|---|---|---|"]
    for n in names:
        a = np.array([r[n]["all_mm"] for r in recs])
        mv = np.array([r[n]["moved_mm"] for r in recs])
        s = np.mean([r[n]["seconds_per_fit"] for r in recs])
        lines.append(f"| {n} | {a[:, 0].mean():.1f} | {a[:, 1].mean():.1f} | {np.median(np.abs(a[:, 0] - a[:, 1])):.1f} | "
                     f"{np.median(mv):.1f} | {mv.max():.1f} | {s:.1f} |")
    ens = [n for n in names if all("mean_joints_mm" in r[n] for r in recs)]
    if ens:
        from pipeline.evaluation.stats import bootstrap_ci

        k = len(recs[0][ens[0]]["all_mm"])
        lines += ["", f"ensembles of the {k} branches (All [mm], mean over the views; each paired against one branch's "
                      "expected error, the mean over the branches; bootstrap 95 %)",
                  "| refinement | one branch (mean over the branches) | the first (as is) | mean of the branches' joints | "
                  "lowest-loss branch | best branch (oracle) |", "|---|---|---|---|---|---|"]
        for n in ens:
            a = np.array([r[n]["all_mm"] for r in recs])
            one = a.mean(1)
            cols = [a[:, 0], np.array([r[n]["mean_joints_mm"] for r in recs]),
                    np.array([r[n]["lowest_loss_mm"] for r in recs]), a.min(1)]
            cells = [f"{c.mean():.1f} ({bootstrap_ci(c - one).fmt()})" for c in cols]
            lines.append(f"| {n} | {one.mean():.1f} | " + " | ".join(cells) + " |")
    return lines


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    ap.add_argument("--every", type=int, default=8, help="every k-th episode of the robot suite (its pose and start are both index %% 8: "
                    "8, the default of the documented runs, sees standing/neutral and sitting/upright from start 0 "
                    "only; an odd k such as 9 sees every pose)")
    ap.add_argument("--part", default="0/1", help="i/m: every m-th of the episodes, from the i-th")
    ap.add_argument("--variants", default="default,float64,converged", help=f"comma-separated, of {', '.join(VARIANTS)}")
    ap.add_argument("--eps", type=float, default=1e-9, help="pixels added to every keypoint's u and v")
    ap.add_argument("--branches", type=int, default=2, help="inputs per view: keypoints moved by 0, eps, ..., (K-1) eps")
    ap.add_argument("--jsonl", type=pathlib.Path, default=None, help="also append the records to this NEW file")
    ap.add_argument("--summarise", nargs="*", type=pathlib.Path, default=None, help="only summarise these files")
    args = ap.parse_args()
    sys.path.insert(0, str(pathlib.Path(__file__).resolve().parent))  # benchmarks/touch_outcomes.py
    if args.summarise is not None:
        recs = [json.loads(line) for f in args.summarise for line in f.read_text().splitlines() if line.strip()]
        print("\n".join(summary(recs)))
        return
    variants = [v for v in args.variants.split(",") if v]
    bad = [v for v in variants if v not in VARIANTS]
    if bad:
        raise SystemExit(f"--variants: unknown {', '.join(bad)}; expected some of {', '.join(VARIANTS)}")
    if args.jsonl is not None and args.jsonl.exists():
        raise SystemExit(f"--jsonl: {args.jsonl} exists; this script writes only a new file")
    if args.branches < 2:
        raise SystemExit(f"--branches: {args.branches}; at least 2 (as is and moved)")
    i, _, m = args.part.partition("/")
    recs = run(args.every, (int(i), int(m or 1)), variants, args.eps, args.jsonl, args.branches)
    print("\n".join(summary(recs)))


if __name__ == "__main__":
    main()
