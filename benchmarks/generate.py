"""Benchmark: `hmr-studio generate` throughput (samples/s) and peak memory per worker process.

    .venv/bin/python benchmarks/generate.py [--num 8] [--workers 1 2] [--settings no-blanket default render-free]
                                            [--engine local] [--image-size 640 480]

Settings: ``default`` is the embedded default config (Cycles 640x480, 16 samples, denoised; a
blanket on 35 % of the chair and bed scenes); ``no-blanket`` is the same with the blanket
probability 0; ``blanket`` with probability 1 (every chair and bed scene). Each run makes samples
0..num-1 into a fresh folder with an empty blanket cache (so every cloth simulation is timed),
through the same driver and engine as the command line. samples/s counts the engine's wall time
(worker start-up included); s/sample is the median time a worker spent per sample; peak MB is the
largest resident set size of any worker process. Not a test: run it on demand and quote its figures.
"""
from __future__ import annotations

import argparse
import dataclasses
import os
import pathlib
import statistics
import sys
import tempfile

sys.path.insert(0, str(pathlib.Path(__file__).resolve().parents[1]))

from studio.generate.config import load_config  # noqa: E402
from studio.generate.run import GenerateOptions, generate  # noqa: E402


def setting_config(name: str, image_size):
    cfg = load_config(None)
    if image_size:
        cfg = dataclasses.replace(cfg, camera=dataclasses.replace(cfg.camera, image_size=tuple(image_size)))
    p = {"default": None, "no-blanket": 0.0, "blanket": 1.0, "render-free": 0.0}[name]
    if p is not None:
        occ = cfg.occluders
        cfg = dataclasses.replace(cfg, occluders=dataclasses.replace(occ, blanket=dataclasses.replace(occ.blanket, probability=p)))
    if name == "render-free":
        cfg = dataclasses.replace(cfg, sensors=dataclasses.replace(cfg.sensors, rgb=False))
    return cfg


def main() -> None:
    ap = argparse.ArgumentParser()
    ap.add_argument("--num", type=int, default=8)
    ap.add_argument("--workers", type=int, nargs="+", default=[1, 2])
    ap.add_argument("--settings", nargs="+", default=["no-blanket", "default"], choices=("no-blanket", "default", "blanket", "render-free"))
    ap.add_argument("--engine", default="local", choices=("local", "ray"))
    ap.add_argument("--image-size", type=int, nargs=2, default=None)
    ap.add_argument("--seed", type=int, default=0)
    args = ap.parse_args()

    rows = []
    for setting in args.settings:
        cfg = setting_config(setting, args.image_size)
        for k in args.workers:
            with tempfile.TemporaryDirectory(prefix="hmr_bench_gen_") as tmp:
                os.environ["HMR_STUDIO_CACHE"] = str(pathlib.Path(tmp) / "cache")
                opts = GenerateOptions(out=pathlib.Path(tmp) / "ds", num=args.num, config=cfg, seed=args.seed,
                                       workers=k, engine=args.engine, progress=False)
                rep = generate(opts, log=lambda m: None)
                blankets = 0
                import json

                for i in rep.summary.complete:
                    lab = json.loads((opts.out / "samples" / f"{i:08d}" / "labels.json").read_text())
                    blankets += bool(lab["occluders"]["blanket"])
            per = statistics.median(s["seconds"] for s in rep.stats if s.get("ok")) if rep.made else float("nan")
            row = (setting, k, rep.made, rep.failed, blankets, rep.engine_seconds, rep.rate, per, rep.peak_rss_mb)
            rows.append(row)
            print(f"{setting:10s} workers {k}: {rep.made} made, {rep.failed} failed, {blankets} with a blanket, "
                  f"{rep.engine_seconds:.1f} s, {rep.rate:.3f} samples/s, {per:.1f} s/sample/worker (median), "
                  f"peak {rep.peak_rss_mb:.0f} MB per worker", flush=True)
    print()
    print(f"| config | workers | samples (blanket) | samples/s | s/sample/worker (median) | peak MB per worker |")
    print("| --- | ---: | ---: | ---: | ---: | ---: |")
    for setting, k, made, failed, bl, secs, rate, per, peak in rows:
        print(f"| {setting} | {k} | {made} ({bl}) | {rate:.3f} | {per:.1f} | {peak:.0f} |")
    print(f"\n{os.cpu_count()} CPUs; engine {args.engine}; seed {args.seed}; indices 0..{args.num - 1}")


if __name__ == "__main__":
    main()
