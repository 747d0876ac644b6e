"""Robot-suite episodes replayed on ray casts with a detector that finds nobody: BlazePose's usual answer
at 0.7 m, without Cycles.

    .venv/bin/python scripts/replay_unseen.py --out out/unseen --indices 1:160:5 \
        [--only-unseen results/robot-blazepose-height] [--set touch_spread_scale=4.0 ...]
    .venv/bin/python scripts/compare_runs.py results/robot-blazepose-height out/unseen --detector blazepose

Each episode is the robot suite's (``hmr-studio evaluate robot --detector blazepose --estimator
learned-blazepose``: the same scene, start view, options and seeds) run on ``SimWorld`` (ray casts for the
depth, the LiDAR and the touches) with a detector that reports no person in any view. Where BlazePose
really found nobody in either view, the replay gives the BlazePose run's record bit for bit (checked on
rob0001 in session 26): 131 of the 160 episodes, at ~15-30 s each instead of ~60-140 s. ``--only-unseen
DIR`` keeps the indices whose records in that BlazePose run folder have no keypoint in either view (the
replay is exact only for those). ``--set`` overrides ``LoopConfig`` fields (Python literals) to measure a
variant. Each episode's record (``pipeline.evaluation.episodes.episode_record``, plus ``contacts_diagnosis``:
per touch the aimed vertex's body part, and for a contact on the person the true part it met and its
distance from the camera stage's estimated surface) is written to ``OUT/cases/blazepose/robNNNN.json``, as
``evaluate`` writes them; episodes already there are kept (resumable), and a folder of other settings is
refused. Nothing here feeds the estimator the ground truth: the diagnosis is computed after the episode.
"""
from __future__ import annotations

import argparse
import ast
import dataclasses
import json
import pathlib
import sys
import time

import numpy as np

sys.path.insert(0, str(pathlib.Path(__file__).resolve().parents[1]))

from pipeline.files import OutputDirError, atomic_write_text, claim_output_dir  # noqa: E402


class NobodyDetector:
    """Finds no one in any view (``Detection2D.empty``), named as the suite's detector."""

    name = "blazepose"

    def detect(self, observation):
        from pipeline.sensing.detections import Detection2D

        i = observation.camera.intrinsics
        return Detection2D.empty(self.name, (i.width, i.height), "no person found")


def _overrides(items: list[str]) -> dict:
    from pipeline.loop.closed_loop import LoopConfig

    fields = {f.name for f in dataclasses.fields(LoopConfig)}
    out = {}
    for item in items:
        key, sep, value = item.partition("=")
        if not sep or key not in fields:
            raise SystemExit(f"--set: expected FIELD=VALUE with a LoopConfig field (got {item!r})")
        try:
            out[key] = ast.literal_eval(value)
        except (ValueError, SyntaxError):
            raise SystemExit(f"--set {key}: not a Python literal (got {value!r})") from None
    return out


def _unseen(folder: pathlib.Path) -> set[int]:
    recs = sorted((folder / "cases" / "blazepose").glob("*.json"))
    if not recs:
        raise SystemExit(f"--only-unseen: {folder} has no cases/blazepose/*.json records")
    keep = set()
    for p in recs:
        r = json.loads(p.read_text())
        det = (r.get("loop") or {}).get("detections") or {}
        if r.get("status") == "ok" and sum(int(d.get("keypoints", 0)) for d in det.values()) == 0:
            keep.add(int(r["index"]))
    return keep


def _diagnosis(ep, resolved, model) -> list[dict]:
    from pipeline.body import skeleton

    names = ["-", *skeleton.BODY_PART_NAMES]
    parts = model.vertex_parts
    gt = np.asarray(resolved.human_vertices)
    est = ep.stage("camera").vertices
    out = []
    for c in ep.contacts:
        ct, v = c["contact"], int(c["vertex"])
        d = {"aimed_part": names[parts[v]] if v >= 0 else None, "reason": str(ct.reason), "on_map": bool(c["on_map"])}
        if ct.success and not c["on_map"]:
            p = np.asarray(ct.point)
            g, e = np.linalg.norm(gt - p, axis=1), np.linalg.norm(est - p, axis=1)
            d.update(true_part=names[parts[g.argmin()]], est_part=names[parts[e.argmin()]],
                     est_distance_mm=float(1000 * e.min()))
        out.append(d)
    return out


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    ap.add_argument("--out", required=True, help="the folder of the records (made; resumed if it holds this replay)")
    ap.add_argument("--indices", default="0:160", help="robot-suite episode indices (evaluate's --indices syntax)")
    ap.add_argument("--only-unseen", type=pathlib.Path, default=None, metavar="DIR",
                    help="only the indices whose BlazePose records in DIR found nobody in either view")
    ap.add_argument("--set", action="append", default=[], metavar="FIELD=VALUE", help="a LoopConfig override")
    args = ap.parse_args(argv)

    import torch

    from studio import evaluate as E

    torch.set_num_threads(1)
    over = _overrides(args.set)
    indices = E.parse_index_spec(args.indices)
    if args.only_unseen is not None:
        keep = _unseen(args.only_unseen)
        indices = [i for i in indices if i in keep]
    identity = json.dumps({"replay": "unseen", "estimator": "learned-blazepose", "set": over}, sort_keys=True)
    cfg = E.RunConfig(suite="robot", detectors=("blazepose",), estimator="learned-blazepose")
    from pipeline.evaluation.episodes import episode_record
    from pipeline.loop.episode import set_up_episode
    from pipeline.scene.sim_world import SimWorld

    try:
        claim = claim_output_dir(pathlib.Path(args.out), "replay-unseen", identity)
    except OutputDirError as e:
        raise SystemExit(str(e)) from None
    with claim:
        folder = claim.path / "cases" / "blazepose"
        folder.mkdir(parents=True, exist_ok=True)
        for i in indices:
            t0 = time.perf_counter()
            case, resolved, reasons = E._build(cfg, i)
            path = folder / f"{case.case_id}.json"
            if path.exists():
                continue
            if resolved is None:
                print(f"{case.case_id}: skipped ({reasons[-1]})", flush=True)
                continue
            setup = set_up_episode(resolved, E._model(), E.episode_options(cfg, "simulated"), cache=E._CACHE)
            setup = dataclasses.replace(setup, detector=NobodyDetector())
            if over:
                setup.loop.config = dataclasses.replace(setup.loop.config, **over)
            ep = setup.run(SimWorld(resolved, E._model()))
            rec = episode_record(ep, resolved.body.joints[0].double().numpy(), resolved.human_vertices,
                                 E._model().faces)
            rec = {"index": i, "detector": "blazepose", "case": case.to_dict(), "status": "ok", **rec,
                   "contacts_diagnosis": _diagnosis(ep, resolved, E._model()), "replay": json.loads(identity),
                   "seconds": time.perf_counter() - t0}
            atomic_write_text(path, json.dumps(rec))
            rows = rec["rows"]
            print(f"{case.case_id}: " + ", ".join(f"{k} {v['errors_mm']['All']:.1f}" for k, v in rows.items())
                  + f" ({rec['seconds']:.0f} s)", flush=True)
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
