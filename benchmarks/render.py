"""Benchmark: seconds per view (RGB and ground-truth passes separately) and peak memory.

    .venv/bin/python benchmarks/render.py [--scene standing] [--views 5] [--engine cycles] [--samples 16]

Prints one line per view and the medians. Not a test: run it on demand and quote its figures.
"""
from __future__ import annotations

import argparse
import dataclasses
import resource
import statistics
import sys
import time

sys.path.insert(0, str(__import__("pathlib").Path(__file__).resolve().parents[1]))

from pipeline.body.model import BodyModel  # noqa: E402
from pipeline.scene.resolve import resolve_scene  # noqa: E402
from pipeline.scene.spec import ViewSpec, load_scene  # noqa: E402


def peak_rss_mib() -> float:
    return resource.getrusage(resource.RUSAGE_SELF).ru_maxrss / 1024.0


def main() -> None:
    ap = argparse.ArgumentParser()
    ap.add_argument("--scene", default="standing")
    ap.add_argument("--views", type=int, default=5, help="views around the person (45 degree steps)")
    ap.add_argument("--engine", default=None, choices=("cycles", "workbench"))
    ap.add_argument("--samples", type=int, default=None)
    args = ap.parse_args()

    spec = load_scene(args.scene)
    render = spec.render
    if args.engine:
        render = dataclasses.replace(render, engine=args.engine)
    if args.samples:
        render = dataclasses.replace(render, samples=args.samples)
    views = tuple(
        ViewSpec(name=f"v{i}", azimuth_deg=45.0 * i, height_m=(0.9, 1.1, 1.3)[i % 3], distance_m=0.7)
        for i in range(args.views)
    )
    spec = dataclasses.replace(spec, views=views, render=render)

    t0 = time.perf_counter()
    model = BodyModel()
    t_model = time.perf_counter() - t0
    t0 = time.perf_counter()
    resolved = resolve_scene(spec, model)
    t_resolve = time.perf_counter() - t0
    from studio.world import BlenderWorld

    t0 = time.perf_counter()
    world = BlenderWorld(resolved, model)
    t_build = time.perf_counter() - t0
    print(f"scene {spec.name}: engine {render.engine}, {render.samples} samples, "
          f"{spec.camera.image_size[0]}x{spec.camera.image_size[1]}")
    print(f"body model load {t_model:.2f} s, resolve {t_resolve:.2f} s, Blender build {t_build:.2f} s")
    rgb, gt = [], []
    for v in views:
        obs = world.observe(resolved.cameras[v.name])
        rgb.append(obs.timings["rgb"])
        gt.append(obs.timings["gt"])
        print(f"view {v.name}: rgb {rgb[-1]:.3f} s, gt passes {gt[-1]:.3f} s")
    print(f"median seconds per view: rgb {statistics.median(rgb):.3f}, gt {statistics.median(gt):.3f}, "
          f"total {statistics.median([a + b for a, b in zip(rgb, gt)]):.3f}")
    print(f"peak memory (max RSS): {peak_rss_mib():.0f} MiB")


if __name__ == "__main__":
    main()
