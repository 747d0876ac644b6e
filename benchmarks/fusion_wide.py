"""Fusion of wide posteriors (nobody detected): the latent fusion's global search on and off, on the
camera posteriors of an evaluation run's cases (docs/estimator.md, "Wide posteriors").

For each case index the case's scene and view are rebuilt exactly as ``hmr-studio evaluate`` does
(``studio.evaluate``: the run's settings from its ``run.json``), the detector and estimator run,
and the posterior is cached (``--cache``, a torch file per case: a BlazePose case costs a Cycles
render, ~50 CPU-s); only posteriors with a latent space (the flow's, where nobody was found) are
fused. The points are the suite's: RM (the case's uniform draw) and AM (the ``information`` rule on
the image posterior), the first n of them, the suite's 2 cm noise per vertex. Printed per case and
as means: the fused ML's root-aligned MPJPE [mm] for each setting, and the mean time of a ``fuse``.

    PYTHONPATH=. .venv/bin/python benchmarks/fusion_wide.py --run results/occlusion-blazepose-bp \\
        --cases 8,18,27,28,37,47,57,58,67,68,78,88,97 --cache /tmp/wide --ns 10,30
    (BlazePose runs need HMR_EXTRAS=blazepose; --run results/occlusion-400 --cases 4,38 for
    simulated ones)
"""
from __future__ import annotations

import argparse
import dataclasses
import json
import pathlib
import sys
import time

import numpy as np
import torch

SETTINGS = {
    "before": {"latent_align": False, "latent_polish": 0},
    "align": {"latent_align": True, "latent_polish": 0},
    "polish": {"latent_align": False},
    "both": {},  # the defaults
}


def posterior(run: pathlib.Path, index: int, cache: pathlib.Path) -> dict:
    """The case's camera posterior and ground truth (cached)."""
    f = cache / f"{run.name}-{index:04d}.pt"
    if f.exists():
        return torch.load(f, weights_only=False)
    from pipeline.loop.episode import make_estimator, support_hint
    from pipeline.sensing.simulated_detector import observation_evidence
    from studio import evaluate as E

    cfg = E.RunConfig.from_dict(json.loads((run / "run.json").read_text()))
    det_name = cfg.detectors[0]
    case, resolved, reasons = E._build(cfg, index)
    if resolved is None:
        raise SystemExit(f"case {index}: no reachable attempt ({reasons[-1]})")
    world = E._world(resolved, det_name)
    view = case.spec.views[0].name
    if case.occluder == "arm":
        obs, _ = E._arm_in_view(world, resolved, view, np.random.default_rng([case.spec.seed, 77]))
    else:
        obs = world.observe_view(view)
    ev = observation_evidence(obs, E._detector(det_name, case.spec.seed))
    est = make_estimator(cfg.estimator, E._model(), resolved.spec.human.support, E._CACHE)
    hint = support_hint(resolved.spec, resolved.placement.furniture, cfg.support)
    dist = est.fit(ev, support_hint=hint, num_samples=cfg.num_samples, seed=case.spec.seed)
    rec = {"dist": dist, "gt_vertices": resolved.human_vertices, "gt_joints": resolved.body.joints[0].double().numpy(),
           "seed": case.spec.seed, "person_found": bool(ev.detection.person_found), "group": case.group,
           "occluder": case.occluder}
    cache.mkdir(parents=True, exist_ok=True)
    torch.save(rec, f)
    return rec


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    ap.add_argument("--run", type=pathlib.Path, required=True, help="an evaluation run folder (its run.json)")
    ap.add_argument("--cases", required=True, help="case indices, comma-separated")
    ap.add_argument("--cache", type=pathlib.Path, required=True, help="folder for the cached posteriors")
    ap.add_argument("--ns", default="10,30", help="numbers of points")
    ap.add_argument("--settings", default=",".join(SETTINGS), help=f"which of {', '.join(SETTINGS)}")
    args = ap.parse_args()
    torch.set_num_threads(1)
    sys.path.insert(0, str(pathlib.Path(__file__).resolve().parents[1]))
    from pipeline.estimation import fusion
    from pipeline.evaluation.metrics import error_table
    from pipeline.evaluation.occlusion import MEASUREMENT_SIGMA_M, measured_points, ml_joints
    from pipeline.loop.am_rules import SampleMeshes, choose_vertices
    from studio.evaluate import _model

    model = _model()
    ns = [int(n) for n in args.ns.split(",")]
    names = args.settings.split(",")
    unknown = sorted(set(names) - set(SETTINGS))
    if unknown:
        raise SystemExit(f"--settings: unknown {unknown}; expected some of {', '.join(SETTINGS)}")
    configs = {k: dataclasses.replace(fusion.FusionConfig(), **SETTINGS[k]) for k in names}
    out: dict = {}
    for index in (int(i) for i in args.cases.split(",")):
        rec = posterior(args.run, index, args.cache)
        dist, gtv, gtj, seed = rec["dist"], rec["gt_vertices"], rec["gt_joints"], rec["seed"]
        if not getattr(dist, "has_latent", False):
            print(f"case {index}: person found, a Gaussian posterior (fused as before): skipped")
            continue
        V = len(gtv)
        noise = np.random.default_rng([seed, 3301]).normal(0.0, MEASUREMENT_SIGMA_M, size=(V, 3))
        picks = {"RM": np.random.default_rng([seed, 3302]).choice(V, size=max(ns), replace=False),
                 "AM": choose_vertices("information", SampleMeshes.from_distribution(model, dist), max(ns),
                                       MEASUREMENT_SIGMA_M, np.random.default_rng([seed, 3303]),
                                       person_found=rec["person_found"])}
        cam = error_table(ml_joints(model, dist.ml), gtj)["mpjpe_mm"]
        out.setdefault("camera", []).append(cam)
        line = f"case {index:4d} {rec['group']}/{rec['occluder']}: camera {cam:.0f}"
        for rule, idx in picks.items():
            for n in ns:
                pts = measured_points(gtv, idx[:n], noise[idx[:n]])
                line += f" | {rule} n={n}"
                for name, cfg in configs.items():
                    t = time.perf_counter()
                    res = fusion.fuse(model, dist, pts, cfg, seed=seed)
                    e = error_table(ml_joints(model, res.ml), gtj)["mpjpe_mm"]
                    out.setdefault((rule, n, name), []).append((e, time.perf_counter() - t))
                    line += f" {name} {e:.0f}"
        print(line, flush=True)
    if "camera" not in out:
        raise SystemExit("no case with a latent posterior")
    print(f"\n{len(out['camera'])} cases; camera-only ML MPJPE {np.mean(out.pop('camera')):.1f} mm")
    for (rule, n, name), v in out.items():
        a = np.array(v)
        print(f"{rule} n={n:<3d} {name:7s} ML MPJPE {a[:, 0].mean():7.1f} mm   fuse {a[:, 1].mean():5.2f} s")


if __name__ == "__main__":
    main()
