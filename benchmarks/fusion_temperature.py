"""Does a calibrated (wider) camera posterior make sensor fusion better? The Gaussian camera
posteriors of an evaluation run's cases with a detection, tempered by tau (covariance x tau^2: the
precision / tau^2, each sample's offset from the mean x tau, clamped to the joint limits as the
estimator clamps), fused with the suite's RM and AM (``information``) points at n = 3, 5, 10, 30.

The learned estimator's Laplace posterior is 4-9x too narrow (results/README.md, calibration
tables: median e^2/sigma^2 15-85), so a temperature of 2-4 is what calibrating it would take. This
benchmark measures what that does to fusion, the posterior's main consumer. tau = 1 reproduces the
run's own per-case SF numbers exactly (checked against ``results/occlusion-400/cases``).

Each case's scene and view are rebuilt exactly as ``hmr-studio evaluate`` does (via
``benchmarks/fusion_wide.py``'s cached posteriors); the points, their noise and the AM rule are
the suite's (``pipeline.evaluation.occlusion``). Ground truth is read only to score. Printed: per
n and tau the mean ML MPJPE of RM and AM, and AM - RM with a paired 95 % bootstrap CI; PA-MPJPE.

    OMP_NUM_THREADS=1 PYTHONPATH=. .venv/bin/python benchmarks/fusion_temperature.py \\
        --run results/occlusion-400 --cases 0-59 --taus 1,2,4 --cache /tmp/temper [--jsonl NEW_FILE]
"""
from __future__ import annotations

import argparse
import json
import pathlib
import sys

import numpy as np
import torch

NS = (3, 5, 10, 30)


def tempered(dist, tau: float):
    """``dist`` (a GaussianPoseDistribution) with its covariance times tau^2 (see the docstring)."""
    from pipeline.body.joint_limits import default_joint_limits
    from pipeline.body.model import BodyParams
    from pipeline.estimation.distribution import GaussianPoseDistribution, params_to_vector, vector_to_params

    if tau == 1.0:
        return dist
    x = params_to_vector(dist.samples).double()
    m = dist.mean.double()[None]
    p = vector_to_params(m + tau * (x - m))
    p = BodyParams(default_joint_limits().clamp(p.pose), p.global_orient, p.transl, p.phenotype.clamp(0.0, 1.0))
    return GaussianPoseDistribution(samples=BodyParams(*(t.float() for t in p.tensors())), ml=dist.ml, mean=dist.mean,
                                    precision=dist.precision / tau ** 2, detector=dist.detector,
                                    diagnostics=dict(dist.diagnostics))


def parse_cases(text: str) -> list[int]:
    out = []
    for part in text.split(","):
        a, _, b = part.partition("-")
        out += list(range(int(a), int(b) + 1)) if b else [int(a)]
    return out


def case_rows(run: pathlib.Path, index: int, cache: pathlib.Path, taus: list[float]) -> dict | None:
    """One case's fused errors for every tau, or None (no detection: not a Gaussian posterior)."""
    from fusion_wide import posterior

    from pipeline.estimation import fusion
    from pipeline.evaluation.metrics import error_table
    from pipeline.evaluation.occlusion import MEASUREMENT_SIGMA_M, measured_points, ml_joints
    from pipeline.loop.am_rules import SampleMeshes, choose_vertices
    from studio.evaluate import _model

    model = _model()
    rec = posterior(run, index, cache)
    d0, gtv, gtj, seed = rec["dist"], rec["gt_vertices"], rec["gt_joints"], rec["seed"]
    if getattr(d0, "has_latent", False) or not rec["person_found"]:
        return None
    V = len(gtv)
    noise = np.random.default_rng([seed, 3301]).normal(0.0, MEASUREMENT_SIGMA_M, size=(V, 3))
    rm = np.random.default_rng([seed, 3302]).choice(V, size=max(NS), replace=False)
    row = {"index": index, "group": rec["group"], "occluder": rec["occluder"],
           "camera": error_table(ml_joints(model, d0.ml), gtj)["mpjpe_mm"]}
    for tau in taus:
        d = tempered(d0, tau)
        am = choose_vertices("information", SampleMeshes.from_distribution(model, d), max(NS), MEASUREMENT_SIGMA_M,
                             np.random.default_rng([seed, 3303]), person_found=True)
        for rule, idx in (("RM", rm), ("AM", am)):
            for n in NS:
                res = fusion.fuse(model, d, measured_points(gtv, idx[:n], noise[idx[:n]]), seed=seed)
                e = error_table(ml_joints(model, res.ml), gtj)
                row[f"{rule}{n}_t{tau:g}"] = e["mpjpe_mm"]
                row[f"{rule}{n}_t{tau:g}_pa"] = e["pa_mpjpe_mm"]
    return row


def summary(rows: list[dict], taus: list[float]) -> list[str]:
    from pipeline.evaluation.stats import bootstrap_ci

    lines = [f"{len(rows)} cases with a detection; camera-only ML MPJPE {np.mean([r['camera'] for r in rows]):.1f} mm",
             "| n | tau | RM+SF MPJPE | AM+SF MPJPE | AM - RM [95 % CI] | RM / AM PA-MPJPE |", "|---|---|---|---|---|---|"]
    for n in NS:
        for tau in taus:
            k = f"{n}_t{tau:g}"
            rm = np.array([r[f"RM{k}"] for r in rows])
            am = np.array([r[f"AM{k}"] for r in rows])
            ci = bootstrap_ci(am - rm)
            pa = (np.mean([r[f"RM{k}_pa"] for r in rows]), np.mean([r[f"AM{k}_pa"] for r in rows]))
            lines.append(f"| {n} | {tau:g} | {rm.mean():.1f} | {am.mean():.1f} | {ci.mean:+.1f} [{ci.lo:+.1f}, {ci.hi:+.1f}] | "
                         f"{pa[0]:.1f} / {pa[1]:.1f} |")
    return lines


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    ap.add_argument("--run", type=pathlib.Path, required=True, help="an evaluation run folder (its run.json)")
    ap.add_argument("--cases", required=True, help="case indices: 0-59 or 1,4,7")
    ap.add_argument("--taus", default="1,2,4", help="temperatures (covariance x tau^2)")
    ap.add_argument("--cache", type=pathlib.Path, required=True, help="folder for the cached posteriors")
    ap.add_argument("--jsonl", type=pathlib.Path, default=None, help="also write the per-case rows to this NEW file")
    ap.add_argument("--summarise", nargs="*", type=pathlib.Path, default=None,
                    help="only print the summary of these jsonl files (from --jsonl)")
    args = ap.parse_args()
    torch.set_num_threads(1)
    here = pathlib.Path(__file__).resolve()
    sys.path[:0] = [str(here.parent), str(here.parents[1])]
    taus = [float(t) for t in args.taus.split(",")]
    if args.summarise is not None:
        rows = [json.loads(line) for f in args.summarise for line in f.read_text().splitlines() if line.startswith("{")]
        print("\n".join(summary(rows, taus)))
        return
    if args.jsonl is not None and args.jsonl.exists():
        raise SystemExit(f"--jsonl: {args.jsonl} exists; this script writes only a new file")
    rows = []
    for index in parse_cases(args.cases):
        row = case_rows(args.run, index, args.cache, taus)
        if row is None:
            print(f"case {index}: no detection (not a Gaussian posterior): skipped", flush=True)
            continue
        rows.append(row)
        print(json.dumps(row), flush=True)
        if args.jsonl is not None:
            with open(args.jsonl, "a") as f:
                f.write(json.dumps(row) + "\n")
    print("\n".join(summary(rows, taus)))


if __name__ == "__main__":
    main()
