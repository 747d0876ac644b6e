"""The components of one closed-loop episode against their goals (issue 14), and the per-stage times
of one real episode (standing, start 0, simulated detector, ray casts only: ``SimWorld``).

Isolated components (one torch thread; mean ± std over repeats; CPU time = process time, which a
loaded machine inflates less than wall time; the table says whether the CPU time is within its goal
and, if not, by what factor it misses):

- view scoring: eq. 6 for the loop's 24 candidate cameras (z-buffer visibility + the σ sum), goal 10 ms;
- σ_mesh (eq. 4-5) at S = 64 (forward of 64 bodies + the positional variance), goal 30 ms;
- one fusion update (eq. 11-14) at S = 64, K = 10 touch points (``benchmarks/fusion.py``'s
  hand-made distribution), goal 250 ms;

then one episode, which gives the estimator fit, the touch choice (eq. 8-9 with the batched touch IK,
goal 100 ms), the loop's own fusion and view-scoring timings, each stage's seconds, and the time the
episode spends in the world's calls (capture = ground-truth ray casts, plan_view = camera IK, scan,
touch = touch IK + the palm's ray casts).

    OMP_NUM_THREADS=1 .venv/bin/python benchmarks/components.py [--repeats 10] [--no-episode]
"""
from __future__ import annotations

import argparse
import collections
import sys
import time

import numpy as np
import torch

GOALS_MS = {"view scoring, 24 candidates": 10.0, "sigma_mesh, S = 64": 30.0,
            "fusion update, S = 64, K = 10": 250.0, "touch choice": 100.0}


def timed(fn, repeats: int) -> tuple[np.ndarray, np.ndarray, object]:
    """(wall [s], cpu [s], last result) of ``repeats`` calls of ``fn``."""
    wall, cpu, out = [], [], None
    for _ in range(repeats):
        w, c = time.perf_counter(), time.process_time()
        out = fn()
        cpu.append(time.process_time() - c)
        wall.append(time.perf_counter() - w)
    return np.array(wall), np.array(cpu), out


def fmt(a: np.ndarray) -> str:
    a = np.asarray(a) * 1e3
    return f"{a.mean():.1f} ± {a.std():.1f}"


class TimedWorld:
    """Wraps a world; adds up the wall time of each ``pipeline.sensing.World`` call by name."""

    CALLS = ("capture", "plan_view", "scan", "touch", "observe", "obstacles", "map_meshes")

    def __init__(self, world):
        self._world = world
        self.seconds: dict = collections.defaultdict(float)
        self.calls: dict = collections.defaultdict(int)

    def __getattr__(self, name):
        attr = getattr(self._world, name)
        if name not in self.CALLS:
            return attr

        def call(*a, **k):
            t = time.perf_counter()
            try:
                return attr(*a, **k)
            finally:
                self.seconds[name] += time.perf_counter() - t
                self.calls[name] += 1
        return call


def main(argv=None) -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--repeats", type=int, default=10)
    ap.add_argument("--no-episode", action="store_true", help="the isolated components only")
    args = ap.parse_args(argv)
    torch.set_num_threads(1)
    sys.path.insert(0, str(__import__("pathlib").Path(__file__).resolve().parent))
    from fusion import distribution  # benchmarks/fusion.py: the hand-made distribution

    from pipeline.body import skeleton
    from pipeline.body.model import BodyModel
    from pipeline.estimation.fusion import fuse
    from pipeline.estimation.uncertainty import forward_samples, vertex_sigma
    from pipeline.loop import active_measurement as am
    from pipeline.sensing.measurements import SurfacePoints

    model = BodyModel()
    faces = np.asarray(model.faces)
    rows = []  # (name, wall ms, cpu ms, runs)

    dist = distribution(64, seed=100, depth_error_m=0.1)
    vertex_sigma(model, dist)  # warm-up
    w, c, sigma = timed(lambda: vertex_sigma(model, dist), args.repeats)
    rows.append(("sigma_mesh, S = 64", fmt(w), fmt(c), args.repeats))

    ml = forward_samples(model, dist.ml)
    V = ml.vertices[0].double().numpy()
    J = ml.joints[0].double().numpy()
    names = skeleton.EVAL_JOINT_NAMES
    cand = am.candidate_views(J[names.index("Pelvis")][:2], look_at=J[names.index("Spine")])
    cams = am.candidate_cameras(cand)
    am.score_views(V, faces, sigma, cams)
    w, c, _ = timed(lambda: am.score_views(V, faces, sigma, cams), args.repeats)
    rows.append((f"view scoring, {len(cams)} candidates", fmt(w), fmt(c), args.repeats))

    truth = forward_samples(model, distribution(1, seed=0).ml)  # the hand-made distribution's true body
    legs = np.flatnonzero(np.isin(model.vertex_parts, [skeleton.BODY_PART_IDS[n] for n in
                                                        ("thigh.L", "thigh.R", "shin.L", "shin.R")]))
    sel = np.random.default_rng(0).choice(legs, 10, replace=False)
    meas = SurfacePoints(truth.vertices[0].double().numpy()[sel], np.array(["touch"] * 10), np.full(10, 0.01))
    fuse(model, dist, meas, seed=0)  # warm-up (coarse surface cache)
    n = max(2, args.repeats // 4)
    w, c, _ = timed(lambda: fuse(model, dist, meas, seed=0), n)
    rows.append(("fusion update, S = 64, K = 10", fmt(w), fmt(c), n))
    for r in rows:
        print(r, flush=True)

    stage_rows = []
    if not args.no_episode:
        from pipeline.loop.episode import EpisodeOptions, episode_spec, set_up_episode
        from pipeline.scene.sim_world import SimWorld
        from pipeline.scene.spec import load_scene
        from studio.scene_build import build_resolved

        t = time.perf_counter()
        resolved = build_resolved(episode_spec(load_scene("standing"), 0), model, source="standing")
        build_s = time.perf_counter() - t
        setup = set_up_episode(resolved, model, EpisodeOptions())
        world = TimedWorld(SimWorld(resolved, model))
        w0, c0 = time.perf_counter(), time.process_time()
        ep = setup.run(world)
        ep_wall, ep_cpu = time.perf_counter() - w0, time.process_time() - c0
        tm = ep.timings
        rows.append(("estimator fit (the loop's, S = 64)", fmt(np.array(tm["fit_s"])), "-", len(tm["fit_s"])))
        rows.append(("touch choice (the loop's)", fmt(np.array(tm["active_touch_ms"]) / 1e3), "-",
                     len(tm["active_touch_ms"])))
        rows.append(("fusion update (the loop's)", fmt(np.array(tm["fusion_ms"]) / 1e3), "-", len(tm["fusion_ms"])))
        rows.append(("view scoring (the loop's)", fmt(np.array(tm["active_camera_ms"]) / 1e3), "-",
                     len(tm["active_camera_ms"])))
        stage_rows.append(("scene build (resolve + camera IK of the start view)", build_s))
        stage_rows += [(f"stage {s.name}", s.seconds) for s in ep.stages if s.name != "final"]
        stage_rows += [(f"  world.{k} ({world.calls[k]} calls)", v) for k, v in sorted(world.seconds.items())]
        stage_rows.append((f"episode total (CPU {ep_cpu:.1f} s)", ep_wall))
        errs = [(s.name, float(np.linalg.norm(s.joints - resolved.body.joints[0].double().numpy(), axis=1).mean() * 1e3))
                for s in ep.stages]
        print("all-joint error [mm]: " + ", ".join(f"{n} {e:.1f}" for n, e in errs))

    print()
    print(f"torch threads {torch.get_num_threads()}; wall and CPU (process) time; a loaded machine inflates wall time")
    print("| component | wall [ms] | CPU [ms] | runs | goal [ms] | CPU within goal |")
    print("|---|---|---|---|---|---|")
    for name, wall, cpu, runs in rows:
        goal = next((g for k, g in GOALS_MS.items() if name.startswith(k)), None)
        t = cpu if cpu != "-" else wall  # the loop's own timings are wall only
        within = "" if goal is None else ("yes" if float(t.split(" ")[0]) <= goal else
                                          f"no ({float(t.split(' ')[0]) / goal:.1f}x)")
        print(f"| {name} | {wall} | {cpu} | {runs} | {'' if goal is None else f'{goal:g}'} | {within} |")
    if stage_rows:
        print()
        print("| episode part | wall [s] |")
        print("|---|---|")
        for name, s in stage_rows:
            print(f"| {name} | {s:.2f} |")


if __name__ == "__main__":
    main()
