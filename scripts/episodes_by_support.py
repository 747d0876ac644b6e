"""Chosen episodes of an episode suite (robot, blanket, standing-aid) under each ``--support`` mode,
paired: the all-joint error [mm] of every row, one JSON line per (episode, mode), then the means.

    .venv/bin/python scripts/episodes_by_support.py robot 80,90,100,110,120,130,140,150 [--modes map,floor]

Each episode is built and run exactly as ``hmr-studio evaluate SUITE`` runs it (``studio.evaluate``'s
case builder and episode runner, the simulated detector, S = 64, 3 touches); the records are not
written anywhere but stdout. results/README.md (session 8) quotes its output for the robot suite.
"""
from __future__ import annotations

import argparse
import json
import sys
import time

import numpy as np
import torch

ROWS = ("camera_start", "active_camera", "touch", "lidar", "touch_lidar")


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("suite", choices=("robot", "blanket", "standing-aid"))
    ap.add_argument("indices", help="comma-separated episode indices, e.g. 80,90,100")
    ap.add_argument("--modes", default="map,floor", help="the --support modes to compare (default map,floor)")
    args = ap.parse_args(argv)
    torch.set_num_threads(1)
    from studio import evaluate as E

    try:
        idx = [int(a) for a in args.indices.split(",")]
    except ValueError:
        ap.error(f"indices: comma-separated integers, got {args.indices!r}")
    modes = args.modes.split(",")
    rows: dict = {m: {} for m in modes}
    for i in idx:
        for mode in modes:
            cfg = E.RunConfig(args.suite, support=mode)
            case, resolved, reasons = E._build(cfg, i)
            if resolved is None:
                print(json.dumps({"index": i, "mode": mode, "status": "skipped", "reasons": reasons}), flush=True)
                continue
            t = time.perf_counter()
            rec = E._run_episode(case, resolved, E._world(resolved, "simulated"), "simulated", cfg)
            r = {k: rec["rows"][k]["errors_mm"]["All"] for k in ROWS if k in rec["rows"]}
            rows[mode][i] = r
            print(json.dumps({"index": i, "mode": mode, "group": case.group, "all_mm": r,
                              "seconds": round(time.perf_counter() - t, 1)}), flush=True)
    common = sorted(set.intersection(*(set(v) for v in rows.values())))
    for mode in modes:
        if common:
            m = np.mean([[rows[mode][i][k] for k in ROWS] for i in common], 0)
            print(f"{mode}: {len(common)} episodes, " + " -> ".join(f"{x:.1f}" for x in m))
    return 0


if __name__ == "__main__":
    sys.exit(main())
