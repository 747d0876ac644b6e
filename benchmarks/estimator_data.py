"""Throughput of the estimator's training data (pipeline.estimation.training_data): samples per second
in one process and with K worker processes, milliseconds per stage, peak memory.

Each process runs one torch thread (and one Embree thread), generates one warm-up batch, then
``--batches`` timed batches (``--bodies`` bodies x ``--views`` views each, default 32 x 32 = 1,024
samples). With workers, every worker does the same on its own seeds after a common barrier, and
the throughput is all their samples over the span from the first start to the last end. The
phenotype pool (``PhenotypeSource``) is drawn or loaded first and reported apart (it is a one-off:
cached on disk). Shares the machine with whatever else runs: the load average is printed.

    .venv/bin/python benchmarks/estimator_data.py [--bodies 32] [--views 32] [--batches 6] [--workers 2]
                                                  [--detector-model simulated|blazepose]
"""
from __future__ import annotations

import argparse
import multiprocessing as mp
import os
import resource
import time

import numpy as np

STAGES = ("pose draw", "anny forward", "placement", "under-skin", "views", "occluders", "bvh build", "casts",
          "detector model", "assemble")


def _config(args):
    from pipeline.estimation.training_data import PhenotypeSource, TrainingDataConfig

    detector = None
    if args.detector_model == "blazepose":
        from pipeline.estimation.detector_models import BlazePoseLikeDetectorModel

        detector = BlazePoseLikeDetectorModel.load()
    return TrainingDataConfig(bodies_per_batch=args.bodies, views_per_body=args.views,
                              phenotypes=PhenotypeSource(pool_size=args.pool_size), ray_backend=args.backend,
                              detector=detector)


def _run(args, seeds, barrier=None):
    """Generate one warm-up batch and the timed ``seeds``; returns samples, start, end, stage ms, stats."""
    import torch

    torch.set_num_threads(1)
    from pipeline.estimation.training_data import TrainingDataGenerator

    t0 = time.perf_counter()
    gen = TrainingDataGenerator(_config(args))
    init_s = time.perf_counter() - t0
    gen.generate(10_000_000 + seeds[0])  # warm-up (imports, first BVH builds)
    if barrier is not None:
        barrier.wait()
    stages = {k: 0.0 for k in STAGES}
    n = 0
    stats = []
    start = time.time()
    for s in seeds:
        b = gen.generate(s)
        n += len(b)
        for k in STAGES:
            stages[k] += b.timings.get(k, 0.0)
        stats.append((b.in_frame.sum(1).mean(), b.visible.sum(1).mean(), b.detected.sum(1).mean(), b.arm.mean(),
                      b.box.mean(), b.blanket.mean(), (b.detected.sum(1) == 0).mean(), len(b)))
    end = time.time()
    peak_mb = resource.getrusage(resource.RUSAGE_SELF).ru_maxrss / 1024.0
    return {"samples": n, "start": start, "end": end, "stages": stages, "stats": stats, "init_s": init_s,
            "peak_mb": peak_mb, "backend": gen.backend, "batches": len(seeds)}


def _worker(args, wid, barrier, queue):
    seeds = [1000 * (wid + 1) + i for i in range(args.batches)]
    queue.put(_run(args, seeds, barrier))


def _load() -> str:
    return " ".join(f"{x:.2f}" for x in os.getloadavg())


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--bodies", type=int, default=32)
    ap.add_argument("--views", type=int, default=32)
    ap.add_argument("--batches", type=int, default=6)
    ap.add_argument("--workers", type=int, default=2)
    ap.add_argument("--pool-size", type=int, default=2048)
    ap.add_argument("--backend", default="auto", choices=("auto", "refit", "raycaster"))
    ap.add_argument("--detector-model", default="simulated", choices=("simulated", "blazepose"),
                    help="the simulated detector's model, or the BlazePose-like one (blend_assets/detector_models/)")
    args = ap.parse_args()

    import torch

    torch.set_num_threads(1)
    from pipeline.estimation.training_data import PhenotypeSource, phenotype_pool

    print(f"cpus {os.cpu_count()}, load average (1/5/15 min) {_load()}")
    t = time.perf_counter()
    pool = phenotype_pool(PhenotypeSource(pool_size=args.pool_size))
    print(f"phenotype pool: {len(pool)} adults in {time.perf_counter() - t:.1f} s (drawn once, then loaded from the cache)")

    r = _run(args, list(range(args.batches)))
    wall = r["end"] - r["start"]
    per_batch = {k: v / r["batches"] for k, v in r["stages"].items()}
    st = np.array(r["stats"])
    print(f"\ndetector model {args.detector_model}; backend {r['backend']}; {args.bodies} bodies x {args.views} views per batch; generator set-up {r['init_s']:.1f} s")
    print(f"single process: {r['samples']} samples in {wall:.2f} s = {r['samples'] / wall:.0f} samples/s "
          f"(peak RSS {r['peak_mb']:.0f} MB); load {_load()}")
    total = sum(per_batch.values())
    print("stage ms per batch (us per sample, share):")
    for k in STAGES:
        print(f"  {k:15s} {per_batch[k]:8.1f} ms  {1e3 * per_batch[k] / (r['samples'] / r['batches']):7.1f} us  {100 * per_batch[k] / total:5.1f} %")
    print(f"per view: {st[:, 0].mean():.1f} of 17 keypoints in frame, {st[:, 1].mean():.1f} visible, "
          f"{st[:, 2].mean():.1f} detected, {100 * st[:, 6].mean():.1f} % no detection; arm {100 * st[:, 3].mean():.0f} %, "
          f"box {100 * st[:, 4].mean():.0f} %, blanket {100 * st[:, 5].mean():.0f} % of views")

    if args.workers > 1:
        ctx = mp.get_context("spawn")
        barrier, queue = ctx.Barrier(args.workers), ctx.Queue()
        procs = [ctx.Process(target=_worker, args=(args, w, barrier, queue)) for w in range(args.workers)]
        for p in procs:
            p.start()
        res = [queue.get() for _ in procs]
        for p in procs:
            p.join()
        n = sum(x["samples"] for x in res)
        span = max(x["end"] for x in res) - min(x["start"] for x in res)
        rates = ", ".join(f"{x['samples'] / (x['end'] - x['start']):.0f}" for x in res)
        peaks = ", ".join(f"{x['peak_mb']:.0f}" for x in res)
        print(f"\n{args.workers} worker processes: {n} samples in {span:.2f} s = {n / span:.0f} samples/s "
              f"(per worker {rates}; peak RSS per worker {peaks} MB); load {_load()}")


if __name__ == "__main__":
    main()
