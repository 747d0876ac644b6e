"""Time of one sensor-fusion update (pipeline.estimation.fusion.fuse), like the paper's 2417.7 +- 814.4 ms.

A hand-made pose distribution (a known pose with the leg joints 0.15 rad off, sigma 0.15 rad on the
legs, 0.05 elsewhere, the translation ``--depth-error`` off, default 10 cm: the camera's depth
ambiguity the paper's offset is for; no estimator needed), S samples, K touch points on the true legs (sigma 1 cm,
no noise); each repeat draws other samples and points. Reports mean +- std [ms] of ``fuse`` (all
stages, what a robot waits for) and its stages, and the ML / mean-sample joint error before and
after [mm].

    .venv/bin/python benchmarks/fusion.py [--samples 16 64 256] [--points 5 10] [--repeats 8] [--iters 10]
"""
from __future__ import annotations

import argparse
import time

import numpy as np
import torch

from pipeline.body import skeleton
from pipeline.body.model import BodyModel, BodyParams
from pipeline.estimation.fusion import FusionConfig, closest_sample, fuse
from pipeline.sensing.measurements import SurfacePoints
from pipeline.estimation.distribution import PARAM_DIM, SLICES, PoseDistribution, params_to_vector, sample_gaussian, vector_to_params
from pipeline.estimation.uncertainty import forward_samples

J = skeleton.POSE_JOINT_NAMES
LEGS = ["hip.L", "hip.R", "knee.L", "knee.R", "ankle.L", "ankle.R"]
LEG_PARTS = ["thigh.L", "thigh.R", "shin.L", "shin.R", "foot.L", "foot.R"]


def true_params() -> BodyParams:
    pose = torch.zeros(1, skeleton.NUM_POSE_JOINTS, 3)
    for name, v in {"hip.L": [-0.5, 0, 0.1], "knee.L": [0.8, 0, 0], "hip.R": [-0.2, 0, 0], "knee.R": [0.3, 0, 0]}.items():
        pose[0, J.index(name)] = torch.tensor(v)
    return BodyParams(pose, torch.tensor([[0.0, 0.0, 0.3]]), torch.tensor([[0.2, 1.5, 0.9]]), torch.full((1, 6), 0.5))


def distribution(S: int, seed: int, depth_error_m: float = 0.0) -> PoseDistribution:
    true = true_params()
    sd = torch.full((PARAM_DIM,), 0.05, dtype=torch.float64)
    off = torch.zeros(PARAM_DIM, dtype=torch.float64)
    for n in LEGS:
        j = J.index(n)
        sd[3 * j : 3 * j + 3] = 0.15
        off[3 * j] = 0.15 if j % 2 else -0.15
    sd[SLICES["transl"]] = 0.05
    off[SLICES["transl"].start + 1] = depth_error_m  # along world y (the person faces -y here, rotated 0.3 rad)
    mean = params_to_vector(true).double()[0] + off
    prec = torch.diag(1.0 / sd**2)
    samples = sample_gaussian(mean, torch.linalg.cholesky(prec), S, seed=seed)
    return PoseDistribution(samples, vector_to_params(mean[None]).to(torch.float32), mean, prec, "hand-made")


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--samples", type=int, nargs="+", default=[16, 64, 256])
    ap.add_argument("--points", type=int, nargs="+", default=[5, 10])
    ap.add_argument("--repeats", type=int, default=8)
    ap.add_argument("--iters", type=int, default=10)
    ap.add_argument("--threads", type=int, default=2)
    ap.add_argument("--depth-error", type=float, default=0.1, help="error of the distribution's translation [m]")
    args = ap.parse_args()
    torch.set_num_threads(args.threads)
    model = BodyModel()
    with torch.no_grad():
        truth = model(true_params())
    ids = [skeleton.BODY_PART_IDS[n] for n in LEG_PARTS]
    cand = np.flatnonzero(np.isin(model.vertex_parts, ids))

    def jerr(p):
        out = forward_samples(model, p)
        return (out.joints - truth.joints).norm(dim=-1).mean(-1) * 1e3

    # warm-up (coarse surface cache, first-call allocations)
    fuse(model, distribution(16, 0), SurfacePoints(truth.vertices[0].numpy()[cand[:5]], ["touch"] * 5, [0.01] * 5))
    print(f"torch threads {torch.get_num_threads()}, L-BFGS iters {args.iters}, repeats {args.repeats}, "
          f"translation error {args.depth_error * 100:.0f} cm")
    head = f"{'S':>4} {'K':>3} | {'fuse [ms]':>16} | {'rest':>5} {'offset':>6} {'optim':>6} {'final':>5} | {'evals':>5} | {'CS [ms]':>8} | ML err before->after [mm] | samples before->after [mm] | CS [mm]"
    print(head)
    print("-" * len(head))
    for S in args.samples:
        for K in args.points:
            tot, st, ev, cs_t = [], {k: [] for k in ("rest", "offset", "optimise", "final")}, [], []
            e = {k: [] for k in ("ml0", "ml1", "s0", "s1", "cs")}
            for r in range(args.repeats):
                dist = distribution(S, seed=100 + r, depth_error_m=args.depth_error)
                rng = np.random.default_rng(r)
                sel = rng.choice(cand, K, replace=False)
                meas = SurfacePoints(truth.vertices[0].numpy()[sel], ["touch"] * K, [0.01] * K)
                t = time.perf_counter()
                res = fuse(model, dist, meas, FusionConfig(iters=args.iters), seed=r)
                tot.append(time.perf_counter() - t)
                for k in st:
                    st[k].append(res.timings[k])
                ev.append(res.iterations)
                t = time.perf_counter()
                cs = closest_sample(model, dist, meas)
                cs_t.append(time.perf_counter() - t)
                e["ml0"].append(float(jerr(dist.ml)))
                e["ml1"].append(float(jerr(res.ml)))
                e["s0"].append(float(jerr(dist.samples).mean()))
                e["s1"].append(float(jerr(res.samples).mean()))
                e["cs"].append(float(jerr(cs)))
            ms = np.array(tot) * 1e3
            stage = " ".join(f"{np.mean(st[k]) * 1e3:>{w}.0f}" for k, w in (("rest", 5), ("offset", 6), ("optimise", 6), ("final", 5)))
            m = {k: np.mean(v) for k, v in e.items()}
            print(f"{S:>4} {K:>3} | {ms.mean():>7.1f} +- {ms.std():>5.1f} | {stage} | {np.mean(ev):>5.1f} | {np.mean(cs_t) * 1e3:>8.1f} | "
                  f"{m['ml0']:>9.1f} -> {m['ml1']:>5.1f}{'':>9} | {m['s0']:>10.1f} -> {m['s1']:>5.1f}{'':>9} | {m['cs']:>6.1f}")


if __name__ == "__main__":
    main()
