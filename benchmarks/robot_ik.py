"""Touch reachability of the whole body from the robot's first view (pipeline.robot.ik).

For each scene preset: the robot state of the first view (camera IK) is the start; every body vertex
is a touch target with approach = minus its vertex normal. Reports the success rate and the time of
``touch_reachability`` for several sets of free joints and approach cones.

    .venv/bin/python benchmarks/robot_ik.py [--scenes standing sitting] [--max-vertices N]
"""
from __future__ import annotations

import argparse
import math
import time

import numpy as np
import trimesh

from pipeline.robot.ik import APPROACH_CONE_RAD, touch_reachability
from pipeline.scene.resolve import resolve_scene
from pipeline.scene.robot_views import attach_robot, obstacles_for
from pipeline.scene.spec import load_scene

ARM = ("arm_lift_joint", "arm_flex_joint", "arm_roll_joint", "wrist_flex_joint", "wrist_roll_joint")
CASES = (
    ("arm", ARM, 0.0),
    ("arm", ARM, APPROACH_CONE_RAD),
    ("arm + base_yaw", ARM + ("base_yaw",), 0.0),
    ("arm + base_yaw", ARM + ("base_yaw",), APPROACH_CONE_RAD),
    ("arm + base x/y/yaw", ARM + ("base_x", "base_y", "base_yaw"), 0.0),
    ("arm + base x/y/yaw", ARM + ("base_x", "base_y", "base_yaw"), APPROACH_CONE_RAD),
)


def scene_targets(name: str):
    resolved = attach_robot(resolve_scene(load_scene(name)))
    human = resolved.meshes[resolved.human_index]
    verts = np.asarray(resolved.human_vertices, dtype=np.float64)
    normals = trimesh.Trimesh(verts, human.faces, process=False).vertex_normals
    view = resolved.spec.views[0].name
    return resolved, view, resolved.robot_states[view], verts, -np.asarray(normals, dtype=np.float64)


def main(argv=None) -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--scenes", nargs="+", default=["standing", "sitting"])
    ap.add_argument("--max-vertices", type=int, default=0, help="every k-th vertex so that at most N remain (0: all)")
    ap.add_argument("--standoff", type=float, default=0.10)
    args = ap.parse_args(argv)
    rows = []
    for scene in args.scenes:
        t0 = time.perf_counter()
        resolved, view, start, P, A = scene_targets(scene)
        obstacles = obstacles_for(resolved)
        if args.max_vertices and len(P) > args.max_vertices:
            step = math.ceil(len(P) / args.max_vertices)
            P, A = P[::step], A[::step]
        print(f"{scene}: view {view!r}, base {tuple(round(v, 3) for v in start.base)}, {len(P)} targets "
              f"(scene + camera IK {time.perf_counter() - t0:.1f} s)", flush=True)
        for label, free, cone in CASES:
            t = time.perf_counter()
            succ, states = touch_reachability(resolved.robot, start, P, A, obstacles, args.standoff, free,
                                              approach_cone_rad=cone)
            dt = time.perf_counter() - t
            ang = [math.degrees(math.acos(np.clip(resolved.robot.palm_approach(s) @ a, -1, 1)))
                   for s, a in zip(states, A) if s is not None]
            rows.append((scene, label, cone, int(succ.sum()), len(P), dt, float(np.median(ang)) if ang else float("nan")))
            print(f"  {label:<20} cone {math.degrees(cone):4.1f} deg: {succ.mean() * 100:5.1f} % "
                  f"({succ.sum()}/{len(P)}) in {dt:6.1f} s", flush=True)
    print()
    print(f"| scene | free joints | cone [deg] | reachable | time [s] | ms / target | median angle [deg] |")
    print(f"|---|---|---|---|---|---|---|")
    for scene, label, cone, k, n, dt, med in rows:
        print(f"| {scene} | {label} | {math.degrees(cone):.1f} | {100 * k / n:.1f} % ({k}/{n}) | {dt:.1f} | "
              f"{1000 * dt / n:.2f} | {med:.1f} |")


if __name__ == "__main__":
    main()
