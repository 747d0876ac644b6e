"""End-to-end times of the commands issue 14 sets goals for, run exactly as a user runs them
(``python -m studio.cli ...`` in a child process, one torch thread):

- ``demo`` (standing, simulated detector, the defaults): wall and CPU time of the whole command, and
  its parts from the command's own progress lines: set-up (imports, Anny, scene, estimator) → the
  loop (initial fit, active camera, touches, LiDAR) → the report's RGB renders → the report
  (figures, metrics); then the loop's stages from ``metrics.json``. Goal: 15 s wall on an idle machine.
- ``evaluate occlusion --quick`` / ``evaluate robot --quick`` (``--suite``, one worker): CPU seconds
  per case (the child's CPU time over the suite's cases; set-up included) beside the cases' wall
  seconds from ``results.json``. Goals: occlusion 15 CPU-s per case, robot 20 CPU-s per episode.

CPU time is the child's user + system time (``RUSAGE_CHILDREN``): on a loaded machine it is the
better figure; wall time is an upper bound there.

    OMP_NUM_THREADS=1 PYTHONPATH=. .venv/bin/python benchmarks/episode.py [--suite occlusion|robot ...] [--no-demo]
"""
from __future__ import annotations

import argparse
import json
import os
import pathlib
import re
import resource
import subprocess
import sys
import tempfile
import time

GOALS = {"demo_wall_s": 15.0, "occlusion_cpu_s_per_case": 15.0, "robot_cpu_s_per_case": 20.0}
_PROGRESS = re.compile(r"^\[\s*([0-9.]+) s\] (.*)$")


def run_child(argv: list[str]) -> tuple[float, float, list[tuple[float, str]]]:
    """(wall [s], CPU [s] = user + system of the child, [(arrival [s after the start], line)]) of
    ``python -m studio.cli argv``; each stdout line is stamped when it arrives (the CLI flushes them)."""
    env = dict(os.environ, OMP_NUM_THREADS="1")
    before = resource.getrusage(resource.RUSAGE_CHILDREN)
    t = time.perf_counter()
    proc = subprocess.Popen([sys.executable, "-m", "studio.cli", *argv], env=env, stdout=subprocess.PIPE,
                            stderr=subprocess.PIPE, text=True, bufsize=1)
    lines = [(time.perf_counter() - t, line.rstrip("\n")) for line in proc.stdout]
    err = proc.stderr.read()
    rc = proc.wait()
    wall = time.perf_counter() - t
    after = resource.getrusage(resource.RUSAGE_CHILDREN)
    if rc != 0:
        tail = "\n".join(line for _, line in lines[-20:])
        raise SystemExit(f"hmr-studio {' '.join(argv)} failed (exit {rc}):\n{tail}\n{err[-2000:]}")
    cpu = (after.ru_utime - before.ru_utime) + (after.ru_stime - before.ru_stime)
    return wall, cpu, lines


def demo(out: pathlib.Path, extra: tuple[str, ...] = ()) -> dict:
    """Run the demo once; print its parts; return the figures."""
    wall, cpu, lines = run_child(["demo", "--out", str(out), *extra])
    marks = [(at, float(m.group(1)), m.group(2)) for at, m in ((at, _PROGRESS.match(x)) for at, x in lines) if m]
    if not marks:
        raise SystemExit("demo printed no progress lines")
    # the progress clock's zero, on the parent's clock: where the loop's set-up (detector, estimator) begins
    zero = marks[0][0] - marks[0][1]

    def arrival(prefix: str) -> float | None:
        return next((at for at, _, msg in marks if msg.startswith(prefix)), None)

    loop_end = arrival("rendering the report") or arrival("collecting the report") or arrival("writing the report")
    background = arrival("collecting the report") is not None
    report = arrival("writing the report")
    metrics = json.loads((out / "metrics.json").read_text())
    loop = sum(s["seconds"] for s in metrics["stages"] if s["name"] != "final")
    rows = [("start-up: interpreter, imports, Anny, scene build (before the progress clock)", zero),
            ("episode set-up and loop (progress clock 0 to the loop's end)", loop_end - zero),
            ("  of which the loop's stages (metrics.json)", loop)]
    rows += [(f"    stage {s['name']}", s["seconds"]) for s in metrics["stages"] if s["name"] != "final"]
    if report is not None and loop_end != report:
        rows.append(("the report's RGB renders (Blender workbench)" if not background else
                     "waiting for the report's RGB (rendered in a child process during the loop)", report - loop_end))
    done = next((at for at, line in lines if line.startswith("all-joint error")), None)
    if report is not None and done is not None:
        rows.append(("the report: figures, metrics", done - report))
        rows.append(("after the report: interpreter exit (Blender, warp, torch teardown)", wall - done))
    print(f"demo (standing, simulated detector, defaults{' ' + ' '.join(extra) if extra else ''}): wall {wall:.1f} s, CPU {cpu:.1f} s "
          f"(goal {GOALS['demo_wall_s']:g} s wall on an idle machine)")
    print("| part | wall [s] |")
    print("|---|---|")
    for name, sec in rows:
        print(f"| {name} | {sec:.1f} |")
    for k, v in metrics.get("timings_ms", {}).items():
        print(f"| loop's {k} (mean of {v['n']}) | {v['mean']:.4g} {'s' if k.endswith('_s') else 'ms'} |")
    first, final = metrics["stages"][0], metrics["stages"][-1]
    print(f"all-joint error {first['errors_mm']['All']:.1f} mm initial -> {final['errors_mm']['All']:.1f} mm final")
    return {"wall_s": wall, "cpu_s": cpu, "loop_s": loop}


def suite(name: str, root: pathlib.Path) -> dict:
    """Run ``evaluate NAME --quick`` on one worker; print CPU-s per case against the goal."""
    out = root / f"{name}-quick"
    wall, cpu, _ = run_child(["evaluate", name, "--quick", "--workers", "1", "--out", str(out)])
    res = json.loads((out / "results.json").read_text())
    n = sum(int(c["ok"]) for c in res["counts"].values())  # cases run, over the detectors
    cases_s = float(res["time"]["cases_total_s"])
    goal = GOALS[f"{name}_cpu_s_per_case"]
    print(f"evaluate {name} --quick, 1 worker: {n} cases, wall {wall:.0f} s, CPU {cpu:.0f} s -> "
          f"{cpu / max(n, 1):.1f} CPU-s per case, set-up included (goal {goal:g}); the cases' own wall "
          f"{cases_s / max(n, 1):.1f} s per case")
    return {"cases": n, "wall_s": wall, "cpu_s": cpu}


def main(argv=None) -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--suite", action="append", choices=("occlusion", "robot"), default=[],
                    help="also time this quick suite (repeatable)")
    ap.add_argument("--no-demo", action="store_true")
    ap.add_argument("--compare-background", action="store_true",
                    help="also run the demo with --no-background-render (the report's RGB after the loop)")
    ap.add_argument("--out", type=pathlib.Path, default=None, help="keep the outputs here (default: a temp folder)")
    args = ap.parse_args(argv)
    with tempfile.TemporaryDirectory(prefix="hmr-episode-bench-") as tmp:
        root = args.out or pathlib.Path(tmp)
        root.mkdir(parents=True, exist_ok=True)
        print(f"os.cpu_count() {os.cpu_count()}, load average {os.getloadavg()[0]:.2f} at the start "
              f"(a loaded machine inflates wall time; CPU time less)")
        if not args.no_demo:
            demo(root / "demo")
            if args.compare_background:
                demo(root / "demo-after-loop", ("--no-background-render",))
        for name in args.suite:
            suite(name, root)


if __name__ == "__main__":
    main()
