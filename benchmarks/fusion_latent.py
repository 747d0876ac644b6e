"""The learned estimator's distribution fused three ways: as the moment-matched Gaussian it used to
return (parameter space), in the flow's latent space (the default), and latent with the
Geman-McClure loss. The committed flow on the standing preset's two conformance views (front 0.7 m,
side 1.5 m), S samples, K true surface points with 2 cm noise, ``--repeats`` draws of the points per
K; prints the ML joint error [mm] after fusion (mean and each repeat) and the time per ``fuse``.

    .venv/bin/python benchmarks/fusion_latent.py [--samples 32] [--points 3 5 10] [--repeats 3]
"""
from __future__ import annotations

import argparse
import dataclasses
import time

import numpy as np
import torch

from pipeline.body import BodyModel
from pipeline.estimation.conformance import standing_views
from pipeline.estimation.distribution import moment_matched
from pipeline.estimation.fusion import FusionConfig, fuse
from pipeline.estimation.learned import LearnedEstimator
from pipeline.scene.resolve import resolve_scene
from pipeline.scene.spec import load_scene
from pipeline.sensing.measurements import SurfacePoints


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--samples", type=int, default=32)
    ap.add_argument("--points", type=int, nargs="+", default=[3, 5, 10])
    ap.add_argument("--repeats", type=int, default=3)
    args = ap.parse_args()
    torch.set_num_threads(1)
    model = BodyModel()
    evs, gt = standing_views(model)
    spec = load_scene("standing")
    spec = dataclasses.replace(spec, robot=dataclasses.replace(spec.robot, enabled=False))
    verts = resolve_scene(spec, model).body.vertices[0].numpy()
    est = LearnedEstimator(model)

    def ml_error(p) -> float:
        with torch.no_grad():
            j = model(p.to(model.dtype)).joints.double().numpy()
        return float(np.linalg.norm(j - gt[None], axis=-1).mean(-1)[0] * 1000)

    ways = {"gaussian (moment-matched)": FusionConfig(), "latent": FusionConfig(),
            "latent + geman-mcclure": FusionConfig(robust="geman-mcclure")}
    for v, name in enumerate(("front 0.7 m", "side 1.5 m")):
        dist = est.fit(evs[v], num_samples=args.samples, seed=0)
        gauss = moment_matched(dist)
        print(f"view {name}: camera ML error {ml_error(dist.ml):.1f} mm")
        for K in args.points:
            for way, cfg in ways.items():
                errs, times = [], []
                for rep in range(args.repeats):
                    idx = np.random.default_rng([rep, K]).choice(len(verts), K, replace=False)
                    noise = np.random.default_rng([rep, K, 1]).normal(0.0, 0.02, (K, 3))
                    meas = SurfacePoints(verts[idx] + noise, ["touch"] * K, [0.02] * K)
                    t = time.perf_counter()
                    res = fuse(model, gauss if way.startswith("gaussian") else dist, meas, cfg, seed=rep)
                    times.append(time.perf_counter() - t)
                    errs.append(ml_error(res.ml))
                print(f"  K={K:2d} {way:26s} ML {np.mean(errs):6.1f} mm  ({', '.join(f'{e:.0f}' for e in errs)})  "
                      f"fuse {1000 * np.mean(times):5.0f} ms")


if __name__ == "__main__":
    main()
