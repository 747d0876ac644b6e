"""What the depth gate of ``learned-flowprior`` sees on the suites' first views (no Blender, no fit).

``learned-flowprior`` uses the mask flow's density as the refinement's prior only when the mask
flow's mode for the first view puts the person's root at most ``FLOW_PRIOR_MAX_DEPTH_M`` deep in
that camera (``pipeline.estimation.gated.DepthGatedEstimator``); farther, it is
``learned-converged``. This prints that depth for the suites' cases (the occlusion suites' image,
the robot suites' start view; the simulated detector, the suites' own seeds) beside the true root
depth (ground truth, for this report only: the gate never reads it), and per suite and support how
many cases take the far branch. Cases on a bed are listed but are ``learned-converged`` whatever
the depth (the registry's bed rule).

    OMP_NUM_THREADS=1 PYTHONPATH=. .venv/bin/python benchmarks/flow_prior_gate.py \\
        --suite occlusion occlusion-far robot [--cases 40] [--every 1] [--json new-file.json]
"""
from __future__ import annotations

import argparse
import json
import pathlib
import sys
import time

import numpy as np

sys.path.insert(0, str(pathlib.Path(__file__).resolve().parents[1]))

SUITES = ("occlusion", "occlusion-far", "robot", "standing-aid", "blanket")


def first_view_evidence(suite: str, index: int):
    """(case, resolved, Evidence of the case's first view) or None where the case is skipped."""
    from pipeline.loop.episode import EpisodeOptions, set_up_episode
    from pipeline.sensing.simulated_detector import observation_evidence
    from studio import evaluate as E

    cfg = E.RunConfig(suite=suite)
    case, resolved, _ = E._build(cfg, index)
    if resolved is None:
        return None
    world = E._world(resolved, "simulated")
    if suite in E.IMAGE_SUITES:
        view = case.spec.views[0].name
        if case.occluder == "arm":  # the robot's arm placed in the view as the suite places it
            obs, _ = E._arm_in_view(world, resolved, view, np.random.default_rng([case.spec.seed, 77]))
        else:
            obs = world.observe_view(view)
        detector = E._detector("simulated", case.spec.seed)
    else:
        setup = set_up_episode(resolved, E._model(), EpisodeOptions(), cache=E._CACHE)
        obs, detector = world.capture(setup.start_state), setup.detector
    return case, resolved, observation_evidence(obs, detector)


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    ap.add_argument("--suite", nargs="+", choices=SUITES, default=["occlusion", "occlusion-far", "robot"])
    ap.add_argument("--cases", type=int, default=40, help="cases per suite (the first, or every k-th)")
    ap.add_argument("--every", type=int, default=1, help="take every k-th case")
    ap.add_argument("--json", type=pathlib.Path, default=None, help="also write the numbers to this NEW file")
    args = ap.parse_args(argv)
    if args.cases < 1 or args.every < 1:
        ap.error(f"--cases and --every must be >= 1 (got {args.cases}, {args.every})")
    if args.json is not None and args.json.exists():
        ap.error(f"--json: {args.json} exists; this script writes only a new file")
    import torch

    from pipeline.estimation.gated import camera_depth
    from pipeline.estimation.learned import MASK_WEIGHTS, LearnedEstimator
    from pipeline.loop.registry import FLOW_PRIOR_MAX_DEPTH_M
    from studio import evaluate as E

    torch.set_num_threads(1)
    flow = LearnedEstimator(E._model(), weights=MASK_WEIGHTS)
    rows = []
    t0 = time.perf_counter()
    for suite in args.suite:
        for index in range(0, args.cases * args.every, args.every):
            got = first_view_evidence(suite, index)
            if got is None:
                continue
            case, resolved, ev = got
            root = resolved.body.joints[0].double().numpy()[0]
            row = {"suite": suite, "case": case.case_id, "support": resolved.spec.human.support,
                   "person_found": bool(ev.detection.person_found),
                   "true_depth_m": round(camera_depth(root, ev.camera.world_from_camera), 3),
                   "flow_mode_depth_m": round(flow.flow_mode_depth(ev), 3)}
            row["branch"] = "near" if row["flow_mode_depth_m"] <= FLOW_PRIOR_MAX_DEPTH_M else "far"
            rows.append(row)
            print(f"{suite:14s} {row['case']} {row['support']:6s} found {int(row['person_found'])}  true "
                  f"{row['true_depth_m']:.2f} m  flow mode {row['flow_mode_depth_m']:.2f} m  -> {row['branch']}",
                  flush=True)
    print(f"\n{len(rows)} cases in {time.perf_counter() - t0:.0f} s; gate at {FLOW_PRIOR_MAX_DEPTH_M} m (the mask "
          f"flow's mode depth); on a bed the registry uses learned-converged anyway")
    print("| suite | support | cases | true depth [m] min-max | flow mode depth [m] min / median / max | far branch |")
    print("|---|---|---:|---|---|---:|")
    for suite in args.suite:
        for support in ("floor", "chair", "bed"):
            sel = [r for r in rows if r["suite"] == suite and r["support"] == support]
            if not sel:
                continue
            t = np.array([r["true_depth_m"] for r in sel])
            f = np.array([r["flow_mode_depth_m"] for r in sel])
            print(f"| {suite} | {support} | {len(sel)} | {t.min():.2f}-{t.max():.2f} | {f.min():.2f} / "
                  f"{np.median(f):.2f} / {f.max():.2f} | {sum(r['branch'] == 'far' for r in sel)} |")
    if args.json is not None:
        from pipeline.files import atomic_write_bytes

        atomic_write_bytes(args.json, json.dumps({"max_depth_m": FLOW_PRIOR_MAX_DEPTH_M, "rows": rows}, indent=1).encode())
    return 0


if __name__ == "__main__":
    sys.exit(main())
