"""Smoke tests of ``hmr-studio demo``, ``validate`` and ``list``, in this process (``studio.cli.main``):
what each writes and prints, and the demo's errors pinned (seed 0, one torch thread, Workbench RGB,
S = 16, one touch: the small settings of a test; the README's table is the default run).

``demo --detector blazepose`` runs the real BlazePose on the Workbench renders of the robot's camera.
"""
from __future__ import annotations

import json
import re

import pins
from studio import cli

BAND = {"rel": 0.03, "abs": 1.0}
STAGES = ["initial", "camera", "touch", "lidar", "final"]
# all-joint error [mm] per stage of demo --engine workbench --num-samples 16 --touches 1
# the defaults (learned estimator, information rule) on honest masks: the simulated segmenter's
# degraded mask, mediapipe's selfie segmentation for BlazePose (with the exact mask, session 4:
# 25.9 -> 11.7 and 1301.8 -> 52.4)
# session 6 touches (guarded move, palm disc): the simulated demo's touch row 48.69 -> 47.21
# re-pinned session 7 (machine, not method: test_evaluate.py); one entry per kind of machine (tests/pins.py)
# session 15: the default estimator is learned-converged; the AMD pins (of `learned`: 62.67, 32.86, 35.11, 20.16;
# BlazePose 120.74, 205.63, 209.15, 198.52) are gone with it; pinned again there in session 18 (8a531d0)
# session 19: the default is learned-flowprior; pinned on the AMD EPYC (learned-converged there: 48.52, 38.67,
# 38.25, 29.92, 29.92; BlazePose 120.74, 301.19, 307.92, 264.08, 264.08); the Intel Xeon's entries of
# learned-converged are gone with it (git history at 5c8c3ce): an Intel machine warns until pinned there
# session 20, the upright hinge (EstimatorConfig.upright_free_deg): 68.18, 35.96, 35.49, 36.75, 36.75 -> below;
# BlazePose 120.74, 266.93, 267.14, 220.41, 220.41 -> below
# session 25, fusion holds the body to the map's support: 55.86, 34.37, 34.51, 35.10, 35.10 -> below;
# BlazePose 71.53, 71.53, 79.83, 78.30, 78.30 -> below
# session 26, an AVX-512 AMD EPYC (sessions 7-25: AVX2) rounds otherwise: its own entry
# session 28, the view score on the keypoints with a step back weighed every time (LoopConfig.view_points, step_back):
# (55.43, 19.01, 18.76, 16.72, 16.72) -> below (one episode: the suite's mean carries the claim, results/README.md
# session 28); the AVX2 entry is removed (not remeasured: it warns there)
DEMO_SIMULATED = pins.expected({"AuthenticAMD/AVX512": (55.43, 29.35, 29.56, 25.36, 25.36)})
# re-pinned session 14 on a new machine (the session-13 code gives 120.74 / 205.63 / 218.21 / 188.07 here:
# BlazePose's chosen view moved with the CPU, not the method), with the touch's spread x 6
# session 22: nobody seen, the estimator settles its priors' body at the localised place (the standing prior's
# mean pose, the feet on the floor) instead of returning the neutral body the loop placed: 120.74, 212.27, 212.18,
# 201.29, 201.29 -> below (the chosen view's BlazePose refit no longer makes it worse)
# session 26: nobody seen at the start, the robot steps back (LoopConfig.unseen_view_distances_m): on the AVX-512
# AMD 71.53, 71.53, 79.87, 71.27, 71.27 -> below (BlazePose finds the person from 2 m); the AVX2 machines' entry
# (the same before) is not remeasured: they warn until pinned
# session 27: the 2 m view's refit keeps the legs' place as the root's prior (LoopConfig.unseen_place_sigma_m):
# 71.53, 43.45, 43.16, 37.57, 37.57 -> below (AVX-512 AMD)
DEMO_BLAZEPOSE = pins.expected({"AuthenticAMD/AVX512": (71.53, 44.77, 43.95, 36.74, 36.74)})
FIGURES = {"errors.png", "lidar.png", "sigma.png", "skeletons.png", "view_scores.png", "views.png"}
SMALL = ["--engine", "workbench", "--num-samples", "16", "--touches", "1"]


def _demo(out, *extra) -> dict:
    assert cli.main(["demo", "--out", str(out), *SMALL, *extra]) == 0
    metrics = json.loads((out / "metrics.json").read_text())
    assert [s["name"] for s in metrics["stages"]] == STAGES
    assert {p.name for p in (out / "figures").iterdir()} == FIGURES
    for p in (out / "figures").iterdir():
        assert p.stat().st_size > 5_000, p
    report = (out / "report.md").read_text()
    assert "initial" in report and "final" in report
    return metrics


def _all(metrics: dict) -> list[float]:
    return [s["errors_mm"]["All"] for s in metrics["stages"]]


def test_demo_simulated(tmp_path, capsys):
    m = _demo(tmp_path / "demo")
    out = capsys.readouterr().out
    assert re.search(r"all-joint error: \d+ mm initial -> \d+ mm final \(MPJPE \d+ -> \d+ mm", out), out[-500:]
    assert m["meta"]["detector"] == "simulated" and m["meta"]["num_samples"] == 16
    errs = _all(m)
    pins.check("demo simulated", errs, DEMO_SIMULATED, BAND)
    assert errs[1] < errs[0] and errs[-1] < 0.7 * errs[0]  # the chosen view and the LiDAR lower it
    assert m["view_chosen"] is not None


def test_demo_blazepose(tmp_path, mediapipe):
    """At 0.7 m BlazePose finds no person: the loop localises the person by the LiDAR's legs first and
    the estimator settles its priors' body there (72 mm off instead of 1.3 m; 121 mm before session 22,
    when the refit of the chosen view made it worse, 212 mm); no stage ends more than 0.5 m off."""
    m = _demo(tmp_path / "demo_bp", "--detector", "blazepose")
    assert m["meta"]["detector"] == "blazepose"
    errs = _all(m)
    pins.check("demo blazepose", errs, DEMO_BLAZEPOSE, BAND)
    assert errs[0] < 200.0 and max(errs) < 500.0


def test_validate_presets_and_a_bad_file(tmp_path, capsys):
    for preset in ("standing", "blanket"):
        assert cli.main(["validate", "--scene", preset]) == 0
        assert capsys.readouterr().out.strip() == f"{preset}: ok"
    bad = tmp_path / "bad.yaml"
    bad.write_text("human: {pose: standing/moonwalk}\n")
    assert cli.main(["validate", "--scene", str(bad)]) == 2
    err = capsys.readouterr().err.strip().splitlines()
    assert len(err) == 1 and "human.pose" in err[0] and "standing/moonwalk" in err[0]


def test_list_names_the_presets_and_the_poses(capsys):
    from pipeline.body.pose_library import load_pose_library

    assert cli.main(["list"]) == 0
    lines = capsys.readouterr().out.splitlines()
    presets = lines[0].removeprefix("scene presets:").split(", ")
    assert {p.strip() for p in presets} >= {"standing", "sitting", "lying", "blanket", "standing-aid"}
    listed = [ln.split()[0] for ln in lines[1:] if ln.strip()]
    assert listed == list(load_pose_library())
    assert "standing/neutral" in listed and "sitting/upright" in listed and "lying/supine" in listed
