"""Benchmark: seconds per blanket (Blender cloth drop, baked) and its penetration figures.

    .venv/bin/python benchmarks/blanket.py [--scenes lying sitting] [--resolution 60] [--frames 40]

Two scenes at the default BlanketSpec: lying on the bed (cover "lower_body") and sitting on a
chair (cover "legs"). Not a test: run it on demand and quote its figures.
"""
from __future__ import annotations

import argparse
import dataclasses
import sys
import time

sys.path.insert(0, str(__import__("pathlib").Path(__file__).resolve().parents[1]))

from pipeline.body import skeleton  # noqa: E402
from pipeline.body.model import BodyModel  # noqa: E402
from pipeline.scene.resolve import resolve_scene  # noqa: E402
from pipeline.scene.spec import BlanketSpec, load_scene  # noqa: E402

COVER = {"lying": "lower_body", "sitting": "legs"}


def main() -> None:
    ap = argparse.ArgumentParser()
    ap.add_argument("--scenes", nargs="+", default=["lying", "sitting"])
    ap.add_argument("--resolution", type=int, default=None)
    ap.add_argument("--frames", type=int, default=None)
    args = ap.parse_args()
    from studio.blanket import simulate_blanket

    model = BodyModel()
    for name in args.scenes:
        resolved = resolve_scene(load_scene(name), model)
        human = resolved.meshes[resolved.human_index]
        joints = skeleton.joints_by_name(resolved.body.joints[0])
        colliders = [(m.name, m.vertices, m.faces) for m in resolved.meshes if m.kind == "furniture" or m.name == "floor"]
        spec = BlanketSpec(enabled=True, cover=COVER.get(name, "lower_body"))
        if args.resolution:
            spec = dataclasses.replace(spec, resolution=args.resolution)
        if args.frames:
            spec = dataclasses.replace(spec, frames=args.frames)
        t0 = time.perf_counter()
        r = simulate_blanket(spec, human.vertices, human.faces, joints, colliders, seed=resolved.spec.seed)
        wall = time.perf_counter() - t0
        s = r.stats
        print(f"{name} ({spec.cover}, {spec.resolution}x{spec.resolution}, {spec.frames} frames, quality {spec.quality}): "
              f"{wall:.2f} s (simulate {s['seconds']['simulate']:.2f}, check+fix {s['seconds']['check']:.2f})")
        for when in ("before_fix", "after_fix"):
            st = s[when]
            print(f"  {when:10s}: max penetration {1000 * st['max_penetration_m']:.1f} mm, "
                  f"inside {st['inside_count']} ({100 * st['inside_fraction']:.2f} %), "
                  f"body vertices poking through {st['body_vertices_through']}, "
                  f"min clearance {1000 * st['min_clearance_m']:.1f} mm, "
                  f"median clearance over body {1000 * st['median_clearance_over_body_m']:.1f} mm "
                  f"({st['over_body_count']} vertices), lowest z {st['lowest_z_m']:.3f} m")
        print(f"  start z {s['start_z_m']:.3f} m; vertices inside furniture/floor: "
              f"{s['inside_colliders_before_fix']} -> {s['inside_colliders_after_fix']}")


if __name__ == "__main__":
    main()
