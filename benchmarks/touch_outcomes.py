"""Why touches miss: the robot suite's episodes (simulated detector, ray casts: ``SimWorld``) run as
``hmr-studio evaluate robot`` runs them, with each touch attempt classified by what an unlimited
palm sweep from the same start along the same axis would have met (ground truth, read only here):

- ``person``: the palm felt the person; ``blanket``: it felt the blanket (``--suite blanket``; fused as the
  person's surface; ``body_distance_m``, the felt point's distance to the true skin, says how far off);
  ``map``: it felt the floor or furniture (not fused);
- ``short``: it met nothing within its travel, but the person (or the blanket on them) lies further
  along the same line (the guarded move stopped short: the samples put the surface nearer than it is);
- ``lateral``: nothing along the line at all (the palm's path passes the person);
- ``ik``: the world's touch IK refused the pre-touch pose (no move).

Also per attempt: the target's distance to the true surface and the palm line's closest approach
to the true body [m]. Per episode: the suite's rows (camera, + touch, + touch + LiDAR). Run it with
``--suite blanket`` runs the blanket suite's 8 episodes instead (Blender's cloth, cached after the first
build). ``--scale`` (``LoopConfig.touch_spread_scale``: the touch plans with the samples' spread about the
ML times this) to compare settings on the same episodes; ``--part i/m`` runs every m-th of the
episodes from the i-th, so that m processes share the cores.

    OMP_NUM_THREADS=1 PYTHONPATH=. .venv/bin/python benchmarks/touch_outcomes.py --every 10 --scale 1 \\
        [--estimator learned] [--max-travel 0.45] [--ik-retries 2] [--part 0/2] [--jsonl NEW_FILE]
    .venv/bin/python benchmarks/touch_outcomes.py --summarise A.jsonl [B.jsonl ...]   # one table per file
"""
from __future__ import annotations

import argparse
import collections
import functools
import json
import pathlib
import sys
import time

import numpy as np


def make_world_class():
    from pipeline.scene.robot_views import scene_with_robot
    from pipeline.scene.sensors import simulate_touch
    from pipeline.scene.sim_world import SimWorld
    from pipeline.visibility.ground_truth import INSTANCE_IDS

    class OutcomeWorld(SimWorld):
        """A SimWorld that classifies each of its touches (``log``)."""

        log: list

        def touch(self, point, approach, rng, state=None, free_joints=None, standoff_m=None, travel_m=None):
            contact, ik = super().touch(point, approach, rng, state=state, free_joints=free_joints,
                                        standoff_m=standoff_m, travel_m=travel_m)
            rec = {"standoff_m": standoff_m, "travel_m": travel_m}
            if not ik.success:
                rec["outcome"] = "ik"
            else:
                palm = self.robot.world_from_palm(ik.state)[:3, 3]
                axis = self.robot.palm_approach(ik.state)
                geo = scene_with_robot(self.resolved, ik.state, exclude_links=self.robot.hand_links)
                far = simulate_touch(geo.caster, geo.instance_ids, palm, axis, self.resolved.spec.touch,
                                     np.random.default_rng(0), max_travel_m=3.0)
                V = self.resolved.human_vertices
                d = V - palm
                t = d @ axis
                ahead = t > -0.05
                perp = np.linalg.norm(d - t[:, None] * axis, axis=1)
                rec["line_distance_m"] = float(perp[ahead].min()) if ahead.any() else None
                rec["target_error_m"] = float(np.linalg.norm(V - np.asarray(point, dtype=np.float64), axis=1).min())
                if contact.success:
                    rec["outcome"] = {INSTANCE_IDS["human"]: "person", INSTANCE_IDS["blanket"]: "blanket"}.get(
                        contact.hit_instance, "map")
                    # how far the felt point lies from the true skin (through a blanket: the cloth's gap)
                    rec["body_distance_m"] = float(np.linalg.norm(V - contact.point_true, axis=1).min())
                    if rec["outcome"] in ("person", "blanket") and getattr(self, "plan", None) is not None:
                        rec.update(correspondence(self.plan, V, self.part_of, contact.point))
                elif far.success and far.hit_instance in (INSTANCE_IDS["human"], INSTANCE_IDS["blanket"]):
                    rec["outcome"] = "short"
                    rec["needed_travel_m"] = float(far.travel_m)
                else:
                    rec["outcome"] = "lateral"
            self.log.append(rec)
            return contact, ik

    return OutcomeWorld


def correspondence(plan: tuple, true_vertices: np.ndarray, parts: np.ndarray, point) -> dict:
    """Where a contact on the person lies on the true body and on the estimate the touch planned
    with (``plan`` = (ML vertices (V, 3), target vertex)): the parts (``skeleton.BODY_PART_IDS``)
    of the true surface at the contact, of the target and of the ML's nearest vertex, and the
    contact's distance to the ML's nearest vertex overall, on the target's part and on the true
    part [m] (what a nearest-surface correspondence would pull, against the part it should)."""
    ml, vertex = plan
    p = np.asarray(point, dtype=np.float64)
    true_part = int(parts[np.argmin(np.linalg.norm(true_vertices - p, axis=1))])
    d = np.linalg.norm(ml - p, axis=1)
    target_part = int(parts[vertex])
    return {"true_part": true_part, "target_part": target_part, "nearest_part": int(parts[np.argmin(d)]),
            "d_nearest_m": float(d.min()), "d_target_part_m": float(d[parts == target_part].min()),
            "d_true_part_m": float(d[parts == true_part].min()),
            "d_target_vertex_m": float(d[vertex])}


def robot_episodes(cfg, part: tuple[int, int]):
    """(index, case, resolved scene) of the suite's episodes ``cfg.indices[i::m]`` (``part`` = (i, m))
    that build, as ``hmr-studio evaluate`` builds them."""
    from studio import evaluate as E

    i, m = part
    for index in cfg.indices[i::m]:
        case, resolved, _ = E._build(cfg, index)
        if resolved is not None:
            yield index, case, resolved


def run(every: int, scale: float, part: tuple[int, int], jsonl: pathlib.Path | None,
        max_travel: float | None = None, ik_retries: int | None = None, estimator: str | None = None,
        suite: str = "robot") -> list[dict]:
    import torch

    import pipeline.loop.episode as episode_module
    from studio import evaluate as E

    torch.set_num_threads(1)
    base = episode_module.LoopConfig
    extra = {} if max_travel is None else {"touch_max_travel_m": max_travel}
    if ik_retries is not None:
        extra["touch_ik_retries"] = ik_retries
    episode_module.LoopConfig = functools.partial(base, touch_spread_scale=scale, **extra)
    World = make_world_class()
    from pipeline.loop.closed_loop import ClosedLoop

    guarded = ClosedLoop._guarded_move

    def planned(self, world, cur, choice, *a, **k):  # the estimate each touch is planned with
        world.plan = (np.asarray(cur.vertices, dtype=np.float64), int(choice.vertex))
        return guarded(self, world, cur, choice, *a, **k)

    ClosedLoop._guarded_move = planned
    cfg = E.RunConfig(suite=suite, every=every, **({} if estimator is None else {"estimator": estimator}))
    out = []
    for index, case, resolved in robot_episodes(cfg, part):
        world = World(resolved, E._model())
        world.log = []
        world.part_of = np.asarray(E._model().vertex_parts)
        t = time.perf_counter()
        body = E._run_episode(case, resolved, world, "simulated", cfg)
        rows = {k: {"All": v["errors_mm"]["All"], "per_joint_mm": v["per_joint_mm"]} for k, v in body["rows"].items()}
        rec = {"index": index, "group": case.group, "scale": scale, "max_travel_m": max_travel, "ik_retries": ik_retries, "estimator": cfg.estimator, "touches": world.log, "rows": rows,
               "seconds": time.perf_counter() - t}
        out.append(rec)
        print(index, case.group, f"{rec['seconds']:.0f} s", [r["outcome"] for r in world.log],
              f"camera {rows['active_camera']['All']:.0f} touch {rows['touch']['All']:.0f} "
              f"final {rows['touch_lidar']['All']:.0f}", flush=True)
        if jsonl is not None:
            with open(jsonl, "a") as f:
                f.write(json.dumps(rec) + "\n")
    episode_module.LoopConfig = base
    ClosedLoop._guarded_move = guarded
    return out


def summary(recs: list[dict]) -> list[str]:
    cats = collections.Counter(t["outcome"] for r in recs for t in r["touches"])
    n = sum(cats.values())
    mean = lambda k: float(np.mean([r["rows"][k]["All"] for r in recs]))  # noqa: E731
    cam = np.array([r["rows"]["active_camera"]["All"] for r in recs])
    touch = np.array([r["rows"]["touch"]["All"] for r in recs])
    joints = list(recs[0]["rows"]["touch"]["per_joint_mm"])
    lowered = sum(np.mean([r["rows"]["touch"]["per_joint_mm"][j] - r["rows"]["active_camera"]["per_joint_mm"][j]
                           for r in recs]) < 0 for j in joints)
    return [f"{len(recs)} episodes, {n} touch attempts: " + ", ".join(f"{k} {v} ({100 * v / max(n, 1):.0f} %)"
                                                                     for k, v in cats.most_common()),
            f"All [mm]: + active camera {mean('active_camera'):.1f}, + touch {mean('touch'):.1f} "
            f"(touch - camera {float(np.mean(touch - cam)):+.1f}; {lowered} of {len(joints)} joints lowered), "
            f"+ touch + LiDAR {mean('touch_lidar'):.1f}"] + correspondence_summary(recs)


def correspondence_summary(recs: list[dict]) -> list[str]:
    """The person contacts' correspondences (records with ``true_part``)."""
    lines = []
    d = [t["body_distance_m"] for r in recs for t in r["touches"] if t["outcome"] == "blanket"]
    if d:
        lines.append(f"{len(d)} blanket contacts: the felt point's distance to the true skin [cm] median "
                     f"{100 * np.median(d):.1f}, 90 % {100 * np.percentile(d, 90):.1f}, max {100 * max(d):.1f}")
    c = [t for r in recs for t in r["touches"] if "true_part" in t]
    if not c:
        return lines
    frac = lambda f: 100.0 * float(np.mean([f(t) for t in c]))  # noqa: E731
    med = lambda k: 100.0 * float(np.median([t[k] for t in c]))  # noqa: E731
    return lines + [f"{len(c)} person or blanket contacts: on the target's part {frac(lambda t: t['true_part'] == t['target_part']):.0f} %, "
            f"the ML's nearest vertex on the true part {frac(lambda t: t['nearest_part'] == t['true_part']):.0f} %; "
            f"median distance [cm] to the ML's nearest vertex {med('d_nearest_m'):.1f}, to its true part "
            f"{med('d_true_part_m'):.1f}, to its target's part {med('d_target_part_m'):.1f}, "
            f"to the target vertex {med('d_target_vertex_m'):.1f}"]


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    ap.add_argument("--suite", choices=("robot", "blanket"), default="robot", help="the episodes' suite")
    ap.add_argument("--every", type=int, default=10, help="every k-th episode of the suite (robot: its pose and start are both "
                    "index %% 8, so an even k sees only some poses (10: the even ones); an odd k sees all)")
    ap.add_argument("--scale", type=float, default=None, help="LoopConfig.touch_spread_scale (default: the loop's)")
    ap.add_argument("--max-travel", type=float, default=None,
                    help="LoopConfig.touch_max_travel_m [m] (default: the loop's, 0.35)")
    ap.add_argument("--estimator", default=None, help="the estimator by name (default: evaluate's, learned-flowprior)")
    ap.add_argument("--ik-retries", type=int, default=None,
                    help="LoopConfig.touch_ik_retries (default: the loop's, 0)")
    ap.add_argument("--part", default="0/1", help="i/m: every m-th of the episodes, from the i-th")
    ap.add_argument("--jsonl", type=pathlib.Path, default=None, help="also append the records to this NEW file")
    ap.add_argument("--summarise", nargs="*", type=pathlib.Path, default=None, help="only summarise these files")
    args = ap.parse_args()
    here = pathlib.Path(__file__).resolve()
    sys.path.insert(0, str(here.parents[1]))
    if args.summarise is not None:
        for f in args.summarise:
            recs = [json.loads(line) for line in f.read_text().splitlines() if line.strip()]
            print(f"## {f}")
            print("\n".join(summary(recs)))
        return
    if args.jsonl is not None and args.jsonl.exists():
        raise SystemExit(f"--jsonl: {args.jsonl} exists; this script writes only a new file")
    i, _, m = args.part.partition("/")
    from pipeline.loop.closed_loop import LoopConfig

    scale = LoopConfig().touch_spread_scale if args.scale is None else args.scale
    recs = run(args.every, scale, (int(i), int(m or 1)), args.jsonl, args.max_travel, args.ik_retries, args.estimator,
               args.suite)
    print("\n".join(summary(recs)))


if __name__ == "__main__":
    main()
