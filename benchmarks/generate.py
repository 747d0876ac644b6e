"""Benchmark: `hmr-studio generate` throughput (samples/s) and peak memory per worker process.

    .venv/bin/python benchmarks/generate.py [--num 8] [--workers 1 2] [--settings no-blanket default render-free]
                                            [--engine local] [--image-size 640 480] [--views-per-scene K]
                                            [--render SAMPLES[:prefilter=P][:quality=Q] ...]

    .venv/bin/python benchmarks/generate.py --settings render-free render-free-blanket --num 64 --views-per-scene 1 8

Settings: ``default`` is the embedded default config (Cycles 640x480, 16 samples, denoised; a
blanket on 35 % of the chair and bed scenes); ``no-blanket`` is the same with the blanket
probability 0; ``blanket`` with probability 1 (every chair and bed scene); ``render-free`` is
``no-blanket`` with ``sensors.rgb: false`` (``--no-rgb``), ``render-free-blanket`` the render-free
default (blankets on 35 % of chair and bed scenes). ``--views-per-scene`` runs each setting with
``camera.views_per_scene`` K (several views of one built scene); ``--render`` runs it once per Cycles
setting (samples, OpenImageDenoise's prefilter and quality: ``benchmarks/render_quality.py`` gives
each setting's PSNR against a 256-sample reference; default: the config's own). Each run makes samples
0..num-1 into a fresh folder with an empty blanket cache (so every cloth simulation is timed),
through the same driver and engine as the command line. samples/s counts the engine's wall time
(worker start-up included); s/sample is the median time a worker spent per sample; peak MB is the
largest resident set size of any worker process. CPU: the workers' CPU seconds per sample, all of
them (``RUSAGE_CHILDREN`` once the pool has exited: start-up and imports included) and the median
of each sample's own (``time.process_time`` in the worker); quote these beside the wall figures on
a loaded machine; and the driver's own CPU seconds per sample (it writes, hashes and verifies
every file and rebuilds the dataset files: COCO, labels.npz, the card's figures). Not a test: run it on demand and quote its figures.
"""
from __future__ import annotations

import argparse
import dataclasses
import os
import pathlib
import resource
import statistics
import sys
import tempfile
import time

sys.path.insert(0, str(pathlib.Path(__file__).resolve().parents[1]))

from studio.generate.config import load_config  # noqa: E402
from studio.generate.run import GenerateOptions, generate  # noqa: E402

sys.path.insert(0, str(pathlib.Path(__file__).resolve().parent))
from render_quality import denoiser_option  # noqa: E402  (benchmarks/render_quality.py: one parser of the options)


SETTINGS = ("no-blanket", "default", "blanket", "render-free", "render-free-blanket")


def render_override(text: str) -> dict:
    """``SAMPLES[:prefilter=P][:quality=Q]`` -> RenderSpec fields (ValueError naming the bad part)."""
    parts = text.split(":")
    try:
        out = {"samples": int(parts[0]), "denoise": True}
    except ValueError:
        raise ValueError(f"--render: {text!r}: the first part must be the sample count") from None
    for p in parts[1:]:
        opt = denoiser_option(p, text, "--render")
        if opt is None:
            raise ValueError(f"--render: {text!r}: unknown part {p!r} (prefilter=P, quality=Q)")
        out[opt[0]] = opt[1]
    return out


def setting_config(name: str, image_size, views_per_scene: int = 1, render: dict | None = None):
    cfg = load_config(None)
    if render:
        cfg = dataclasses.replace(cfg, sensors=dataclasses.replace(
            cfg.sensors, render=dataclasses.replace(cfg.sensors.render, **render)))
    if image_size:
        cfg = dataclasses.replace(cfg, camera=dataclasses.replace(cfg.camera, image_size=tuple(image_size)))
    if views_per_scene != 1:
        cfg = dataclasses.replace(cfg, camera=dataclasses.replace(cfg.camera, views_per_scene=views_per_scene))
    p = {"default": None, "no-blanket": 0.0, "blanket": 1.0, "render-free": 0.0, "render-free-blanket": None}[name]
    if p is not None:
        occ = cfg.occluders
        cfg = dataclasses.replace(cfg, occluders=dataclasses.replace(occ, blanket=dataclasses.replace(occ.blanket, probability=p)))
    if name.startswith("render-free"):
        cfg = dataclasses.replace(cfg, sensors=dataclasses.replace(cfg.sensors, rgb=False))
    return cfg


def main() -> None:
    ap = argparse.ArgumentParser()
    ap.add_argument("--num", type=int, default=8)
    ap.add_argument("--workers", type=int, nargs="+", default=[1, 2])
    ap.add_argument("--settings", nargs="+", default=["no-blanket", "default"], choices=SETTINGS)
    ap.add_argument("--engine", default="local", choices=("local", "ray"))
    ap.add_argument("--image-size", type=int, nargs=2, default=None)
    ap.add_argument("--seed", type=int, default=0)
    ap.add_argument("--views-per-scene", type=int, nargs="+", default=[1])
    ap.add_argument("--render", nargs="+", default=[None], metavar="SAMPLES[:prefilter=P][:quality=Q]")
    args = ap.parse_args()
    try:
        renders = [(r, render_override(r) if r else None) for r in args.render]
    except ValueError as e:
        ap.error(str(e))

    rows = []
    for setting, vps, (rname, rover) in [(s, v, r) for s in args.settings for v in args.views_per_scene
                                          for r in renders]:
        cfg = setting_config(setting, args.image_size, vps, rover)
        label = setting if vps == 1 else f"{setting} x{vps}"
        if rname:
            label += f" [{rname}]"
        for k in args.workers:
            with tempfile.TemporaryDirectory(prefix="hmr_bench_gen_") as tmp:
                os.environ["HMR_STUDIO_CACHE"] = str(pathlib.Path(tmp) / "cache")
                opts = GenerateOptions(out=pathlib.Path(tmp) / "ds", num=args.num, config=cfg, seed=args.seed,
                                       workers=k, engine=args.engine, progress=False)
                load = os.getloadavg()[0]
                cpu0, drv0 = resource.getrusage(resource.RUSAGE_CHILDREN), time.process_time()
                rep = generate(opts, log=lambda m: None)
                cpu1, drv = resource.getrusage(resource.RUSAGE_CHILDREN), time.process_time() - drv0
                blankets = 0
                import json

                for i in rep.summary.complete:
                    lab = json.loads((opts.out / "samples" / f"{i:08d}" / "labels.json").read_text())
                    blankets += bool(lab["occluders"]["blanket"])
            ok = [s for s in rep.stats if s.get("ok")]
            per = statistics.median(s["seconds"] for s in ok) if ok else float("nan")
            cpu_med = statistics.median(s.get("cpu_seconds", float("nan")) for s in ok) if ok else float("nan")
            cpu_all = (cpu1.ru_utime + cpu1.ru_stime - cpu0.ru_utime - cpu0.ru_stime) / max(rep.made, 1)
            drv /= max(rep.made, 1)
            row = (label, k, rep.made, rep.failed, blankets, rep.engine_seconds, rep.rate, per, cpu_all, cpu_med,
                   drv, rep.peak_rss_mb, load)
            rows.append(row)
            print(f"{label:10s} workers {k}: {rep.made} made, {rep.failed} failed, {blankets} with a blanket, "
                  f"{rep.engine_seconds:.1f} s, {rep.rate:.3f} samples/s, {per:.3f} s/sample/worker (median), "
                  f"CPU {cpu_all:.3f} s/sample (all, start-up included), {cpu_med:.3f} (median sample), "
                  f"driver {drv:.3f} CPU-s/sample (writing, verifying, dataset files), "
                  f"peak {rep.peak_rss_mb:.0f} MB per worker, load {load:.1f} at the start", flush=True)
    print()
    print("| config | workers | samples (blanket) | samples/s | s/sample/worker (median) | worker CPU-s/sample (all / median) "
          "| driver CPU-s/sample | peak MB per worker | load |")
    print("| --- | ---: | ---: | ---: | ---: | ---: | ---: | ---: | ---: |")
    for label, k, made, failed, bl, secs, rate, per, cpu_all, cpu_med, drv, peak, load in rows:
        print(f"| {label} | {k} | {made} ({bl}) | {rate:.3f} | {per:.3f} | {cpu_all:.3f} / {cpu_med:.3f} | {drv:.3f} "
              f"| {peak:.0f} | {load:.1f} |")
    print(f"\n{os.cpu_count()} CPUs; engine {args.engine}; seed {args.seed}; indices 0..{args.num - 1}")


if __name__ == "__main__":
    main()
