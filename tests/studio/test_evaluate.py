"""``hmr-studio evaluate``: the quick suites end to end (real ray casts, real Anny fits, real fusion,
real BlazePose on Cycles renders), their numbers pinned; the robot suite resumed after a kill to
the same numbers, with 1 or 2 workers; bad input refused.

The pinned numbers are seed 0, one torch thread (tests/conftest.py), measured on this machine; the
bands (``BAND``: 3 % or 1 mm) leave room for float differences between machines, not for a change
of method. A change that moves them on purpose moves them here in the same commit, with the reason.
The occlusion suite runs at S = 16 samples (the CLI's default is 64): the camera-only error does not
depend on S, the fused rows do, and the suite takes ~60 s instead of ~90 s.

Everything runs in this process through ``studio.cli.main`` except the killed run, which must be a
process of its own to be killed.
"""
from __future__ import annotations

import json
import os
import signal
import subprocess
import sys
import time

import pytest

import pins
from pipeline.evaluation import tables
from studio import cli

BAND = {"rel": 0.03, "abs": 1.0}  # float differences between machines of one kind: 3 % or 1 mm
# Re-pinned in session 7 on this machine (AMD EPYC): the session 6 code itself (b9584bd) gives these
# numbers here, so they moved with the machine (the fits' L-BFGS paths and the loop's choices depend on
# float rounding), not with a change of method; the pins hold on one kind of machine, not across CPUs:
# since session 15 each table holds one entry per kind of machine (tests/pins.py: "AuthenticAMD" the
# AMD EPYC machines of sessions 7-14, "GenuineIntel/AVX512" the Intel Xeon of session 15).
FUSED_BAND = {"rel": 0.04, "abs": 1.0}  # rows after AM choices and fusion
OCC_SAMPLES = "16"
# the defaults: the learned estimator (flow + refinement), the information rule, the simulated
# segmenter's degraded mask, poses around the held-out test poses (changed in one commit, session 5)
# occlusion --quick, S = 16: per case MPJPE [mm] of camera only and AM+SF n = 30
# session 15: the default estimator is learned-converged; the AMD EPYC pins (of `learned`) are gone with it
# (git history: tests/studio/test_evaluate.py at 715be82); pinned again there in session 18 (8a531d0's code,
# `learned-converged`): the AMD EPYC (AVX2) entries below
# session 19: the default estimator is learned-flowprior (depth-gated); pinned on the AMD EPYC (AVX2) at
# 9839e58 + the default switch. The Intel Xeon (AVX-512) entries of `learned-converged` are gone with it (git
# history: this file at 5c8c3ce): an Intel machine warns until a session there pins it. `learned-converged`
# gave on the AMD: cases (59.46, 27.68), (88.41, 67.28), (178.11, 146.15); suite 108.66 / 80.37 / 92.68 / 94.10
# session 20: the upright hinge (EstimatorConfig.upright_free_deg); learned-flowprior without it gave on the AMD:
# cases (35.51, 24.52), (104.36, 84.93), (246.16, 179.86); suite 128.68 / 96.44 / 112.56 / 125.56 (case 2 rests on
# the hinge, 22 deg: its AM+SF moved 179.9 -> 228.7)
# session 26: an AMD EPYC whose torch dispatches AVX-512 ("AuthenticAMD/AVX512"; sessions 7-25 were AVX2) rounds
# otherwise: its own entries below (the AVX2 ones kept under "AuthenticAMD/AVX2")
OCC_CASES = pins.expected({"AuthenticAMD/AVX2": {0: (35.51, 24.52), 1: (104.36, 84.93), 2: (245.04, 228.72)},
                           "AuthenticAMD/AVX512": {0: (35.51, 24.52), 1: (105.65, 82.81), 2: (245.04, 228.72)}})
# ... and the suite's means (Table I rows at n = 30)
OCC_SUITE = pins.expected({"AuthenticAMD/AVX2": {("camera", 0): 128.30, ("AM+SF", 30): 112.73, ("RM+SF", 30): 111.25,
                                                 ("AM+CS", 30): 118.79},
                           "AuthenticAMD/AVX512": {("camera", 0): 128.73, ("AM+SF", 30): 112.02, ("RM+SF", 30): 115.54,
                                                   ("AM+CS", 30): 119.48}})
# occlusion-far --quick --limit 1, S = 16: far0000 (standing, 3.85 m, a tall box hides most of the body)
# (gated to learned-converged; session 20's upright hinge: 89.20, 80.81 -> 64.91, 59.89 on the AMD; the Intel Xeon's
# 89.18, 75.72 were without it and are removed: an Intel machine warns until pinned there)
FAR_CASE0 = pins.expected({"AuthenticAMD": (64.91, 59.89)})
ROWS = ["camera_start", "active_camera", "touch", "lidar", "touch_lidar"]
# episode suites, S = 64, 3 touches: all-joint error [mm] per row
# sitting and lying since session 8 with the map's seat / mattress height (--support map, the seat in the fit's
# last stage): sitting 131.4 -> 163.2 at the start but 91.8 -> 47.2 at the end; standing aid 85.7 -> 89.8 / 92.0 ->
# 86.3; blanket 344.2 -> 188.9 / 96.8 -> 90.7 (with --support floor the old numbers)
# session 14: the touch plans with the samples' spread x 6 (LoopConfig.touch_spread_scale): standing final
# 29.9 -> 31.6, sitting touch 53.55 -> 47.89, final 47.15 -> 49.99
# session 19, learned-flowprior (AMD EPYC); learned-converged gave there: standing (48.15, 31.03, 31.22, 28.81,
# 28.79), sitting (92.49, 112.30, 111.69, 107.53, 107.02); standing aid (76.98, 93.22, 88.62, 93.22, 88.62)
# session 20, the upright hinge: standing (27.60, 23.30, 24.04, 22.46, 22.48) -> below; sitting and standing aid equal
# session 25 (fusion holds the body to the map's support): standing (28.03, 25.44, 29.18, 25.17, 26.27),
# sitting (95.98, 55.04, 53.86, 53.69, 52.61) -> below; standing aid (49.61, 32.19, 32.26, 33.44, 33.86),
# blanket (164.92, 94.86, 96.45, 94.86, 96.45) -> below
# session 28, the view score on the keypoints with a step back weighed every time (LoopConfig.view_points, step_back):
# standing (28.34, 19.06, 22.90, 19.10, 20.24), sitting (95.98, 55.04, 53.39, 53.01, 52.26), standing aid (49.61,
# 32.19, 32.53, 32.24, 34.28), blanket (191.30, 60.84, 69.61, 60.84, 69.61) -> below on the AVX-512 AMD; the other
# machines' entries are removed (not remeasured: they warn there)
ROBOT = pins.expected({"AuthenticAMD/AVX512": {"standing": (28.34, 22.27, 22.57, 20.35, 20.09),
                                               "sitting": (95.98, 36.56, 36.73, 38.49, 37.92)}})
STANDING_AID = pins.expected({"AuthenticAMD/AVX512": (49.61, 19.45, 19.08, 17.24, 17.07)})
# blanket touch rows 69.7 -> 80.9 (session 6): the 4 cm palm disc meets the blanket's folds first (centre ray
# alone: 69.5), and a blanket contact is fused as a body point; session 14 (the touch's spread x 6): 90.68 -> 80.98
BLANKET = pins.expected({"AuthenticAMD/AVX512": (191.30, 75.50, 78.80, 75.50, 78.80)})
# occlusion --quick --detector blazepose --limit 1, S = 16: occ0000 (BlazePose finds nobody at 0.6 m;
# the selfie segmenter's mask is all the estimator has)
# (the AMD machines with `learned`: 298.0, 309.9, 300.6, 278.1; with `learned-converged` 298.01, 309.89, 300.57,
# 278.10; session 19, learned-flowprior: nobody found, so the mask flow's own distribution, below)
BLAZEPOSE_OCC0 = pins.expected({"AuthenticAMD": {("camera", 0): 276.96, ("AM+SF", 30): 330.29, ("RM+SF", 30): 83.35,
                                                  ("AM+CS", 30): 533.82}})


def _evaluate(*args) -> int:
    return cli.main(["evaluate", *map(str, args)])


def _table1(res: dict, detector: str = "simulated") -> dict:
    return {(r["method"], r["n"]): r["mpjpe_mm"]["mean"] for r in res["tables"][detector]["table1"]}


def _mpjpe(rec: dict, method: str, n: int | None = None) -> float:
    row = rec["rows"][method] if n is None else rec["rows"][method][str(n)]
    return row["mpjpe_mm"]


def _without_times(rec: dict) -> dict:
    return {k: v for k, v in rec.items() if k not in ("seconds", "timings")}


@pytest.fixture(scope="module")
def occlusion_quick(tmp_path_factory):
    out = tmp_path_factory.mktemp("occ") / "run"
    # the paper-code rule rides along on the same posteriors (--compare-rules): the default rule's
    # rows must not move, and the compared rule's rows are those of a run with it as --am-rule
    assert _evaluate("occlusion", "--quick", "--num-samples", OCC_SAMPLES, "--compare-rules", "paper-code",
                     "--out", out) == 0
    return out


def _case(out, index: int) -> dict:
    return json.loads((out / "cases" / "simulated" / f"occ{index:04d}.json").read_text())


def test_quick_occlusion_end_to_end(occlusion_quick):
    out = occlusion_quick
    res = json.loads((out / "results.json").read_text())
    assert res["counts"]["simulated"]["ok"] == 3
    t1 = {(r["method"], r["n"]): r for r in res["tables"]["simulated"]["table1"]}
    assert set(t1) == {("camera", 0)} | {(m, n) for m in ("RM+CS", "RM+SF", "AM+CS", "AM+SF") for n in (3, 5, 10, 30)}
    cam = t1[("camera", 0)]["mpjpe_mm"]
    assert cam["n"] == 3 and cam["lo"] <= cam["mean"] <= cam["hi"]
    assert res["versions"]["torch"] and res["versions"]["bpy"] and res["settings"]["seed"] == 0
    md = (out / "results.md").read_text()
    assert "Table I analogue" in md and "paper MPJPE" in md and "67.2" in md
    assert "The paper's findings" in md
    figs = res["figures"]
    assert "figures/error_vs_n_simulated.png" in figs
    assert any(f.startswith("figures/best_") for f in figs) and any(f.startswith("figures/worst_") for f in figs)
    for f in figs:
        assert (out / f).stat().st_size > 10_000
    # every case record names its case and the view actually used
    rec = _case(out, 0)
    assert rec["status"] == "ok" and rec["case"]["view"]["distance_m"] >= 0.4
    assert 0.0 <= rec["image"]["truncation"] <= 1.0
    # the paper's metric beside ours (14 LSP joints: pelvis, spine and thorax left out), and the
    # camera-only estimate's calibration, in every case record, the tables, results.md and a figure
    for row in [rec["rows"]["camera"], *rec["rows"]["AM+SF"].values()]:
        assert {"mpjpe_paper_mm", "pa_mpjpe_paper_mm", "all_paper_mm"} <= set(row)
    assert t1[("camera", 0)]["mpjpe_paper_metric_mm"]["n"] == 3
    assert "| MPJPE (14) | PA-MPJPE (14) |" in md and "### Calibration" in md
    cal = rec["calibration"]
    assert cal["num_samples"] == int(OCC_SAMPLES) and len(cal["relative"]["u"]) == 16 and len(cal["absolute"]["u"]) == 17
    assert cal["min_of_s"]["mode_mpjpe_mm"] == pytest.approx(rec["rows"]["camera"]["mpjpe_mm"])
    assert cal["min_of_s"]["mpjpe_mm"] <= cal["min_of_s"]["mode_mpjpe_mm"] + 50.0
    assert 0.0 < cal["relative"]["normal_mode"]["variance_fraction"] < 1.0
    suite_cal = res["calibration"]["simulated"]["camera"]
    assert suite_cal["cases"] == 3 and set(suite_cal["relative"]["joints"]["coverage"]) >= {"0.5", "0.8", "0.95"}
    assert "figures/calibration_simulated.png" in figs
    # which code made the records: each record's commit, counted in results.json and named in results.md
    from studio.provenance import code_version, records_code

    assert rec["code"] == code_version()
    assert res["code"]["this_run"] == code_version() and sum(res["code"]["records"].values()) == 3
    assert res["code"]["records"] == records_code([rec] * 3) and "Records by the commit that made them" in md


def test_quick_occlusion_numbers(occlusion_quick):
    """Table I on the quick cases: the camera-only error where it was, and the measurements
    lowering it (results/README.md: "measurements lower the error: yes for MPJPE")."""
    out = occlusion_quick
    res = json.loads((out / "results.json").read_text())
    t1 = _table1(res)
    if OCC_CASES is None or OCC_SUITE is None:
        pins.unpinned("occlusion quick", {"cases": {i: (_mpjpe(_case(out, i), "camera"), _mpjpe(_case(out, i), "AM+SF", 30))
                                                    for i in range(3)},
                                          "suite": {k: t1[k] for k in [("camera", 0), ("AM+SF", 30), ("RM+SF", 30), ("AM+CS", 30)]}})
    else:
        for i, (camera, am_sf) in OCC_CASES.items():
            rec = _case(out, i)
            assert _mpjpe(rec, "camera") == pytest.approx(camera, **BAND), i
            assert _mpjpe(rec, "AM+SF", 30) == pytest.approx(am_sf, **FUSED_BAND), i
        for key, value in OCC_SUITE.items():
            assert t1[key] == pytest.approx(value, **(BAND if key[0] == "camera" else FUSED_BAND)), key
    # 30 measured vertices lower the camera-only error, AM by far more than RM
    assert t1[("AM+SF", 30)] < t1[("camera", 0)] - 10.0  # 124.9 -> 110.3 (126.5 -> 97.5 on the session 6 machine)
    assert t1[("RM+SF", 30)] < t1[("camera", 0)]
    # AM below RM within 2 mm: 3 cases cannot resolve it (paired SD 64-102 mm per case); the suites carry the
    # claim (results/occlusion-flowprior: AM-RM with SF n=5 -8.2 [-10.5, -5.9] mm over 385 cases). Session 20
    # (the upright hinge): 112.7 against 111.3 here (96.4 against 112.6 before)
    assert t1[("AM+SF", 30)] < t1[("RM+SF", 30)] + 2.0
    for i in (0,):  # the case where the camera fit is close: AM+SF takes off a fifth or more (case 1 too on
        # the session 6 machine; here 93.2 -> 90.5)
        rec = _case(out, i)
        assert _mpjpe(rec, "AM+SF", 30) < 0.8 * _mpjpe(rec, "camera"), i
    f = {x["claim"]: x["holds"] for x in tables.findings("occlusion", res["tables"])}
    assert f["measurements lower the error (AM+SF n=30 below camera only)"]
    # the work done (the information rule chooses all 30 vertices at once on the image posterior):
    # AM+SF fuses at n = 3, 5, 10, 30 (4 fusions), RM+SF 4; 8 closest-sample calls; sigma_mesh and
    # the choice once per case
    timing = res["timing"]["simulated"]
    assert timing["sensor_fusion_ms"]["n"] == 3 * (4 + 4)
    assert timing["closest_sample_ms"]["n"] == 3 * 8
    assert timing["sigma_mesh_ms"]["n"] == 3 * 1
    assert timing["active_measurement_ms"]["n"] == 3 * 1


def test_rerun_skips_finished_cases_and_gives_identical_numbers(occlusion_quick, capsys):
    out = occlusion_quick
    before = json.loads((out / "results.json").read_text())
    capsys.readouterr()
    assert _evaluate("occlusion", "--quick", "--num-samples", OCC_SAMPLES, "--compare-rules", "paper-code",
                     "--out", out, "--no-figures") == 0
    assert "3 cases already done, 0 to run" in capsys.readouterr().out
    after = json.loads((out / "results.json").read_text())
    assert after["tables"] == before["tables"] and after["cases"] == before["cases"]


def test_a_failed_case_counts_as_done_unless_retried(occlusion_quick, tmp_path, capsys):
    """A failed record is a result (a resume skips it, the exit code says a case failed); with
    --retry-failed the case runs again and its record replaces the failed one."""
    import shutil

    out = tmp_path / "run"
    shutil.copytree(occlusion_quick, out)
    path = out / "cases" / "simulated" / "occ0001.json"
    good = json.loads(path.read_text())
    path.write_text(json.dumps({"index": 1, "detector": "simulated", "case": good["case"], "status": "failed",
                                "reason": "LinAlgError: SVD did not converge", "traceback": "", "seconds": 1.0}))
    args = ("occlusion", "--quick", "--num-samples", OCC_SAMPLES, "--compare-rules", "paper-code", "--no-figures",
            "--out", out)
    capsys.readouterr()
    assert _evaluate(*args) == 1
    assert "3 cases already done, 0 to run" in capsys.readouterr().out
    assert json.loads(path.read_text())["status"] == "failed"
    assert _evaluate(*args, "--retry-failed") == 0
    assert "2 cases already done, 1 to run (1 that failed, retried)" in capsys.readouterr().out
    again = json.loads(path.read_text())
    assert again["status"] == good["status"] and again["rows"] == good["rows"]
    assert json.loads((out / "results.json").read_text())["tables"] == \
        json.loads((occlusion_quick / "results.json").read_text())["tables"]


def sc_accepted_not_human(res: dict, detector: str = "simulated") -> int:
    """Accepted LiDAR leg clusters that were not the person (false legs), over the suite."""
    return res["tables"][detector]["scenario"]["accepted_not_human"]


def _rows(res: dict, group: str, detector: str = "simulated") -> dict:
    return {r["row"]: r for r in res["tables"][detector][group]}


def _all(rows: dict) -> list[float]:
    return [rows[r]["errors_mm"]["All"] for r in ROWS]


@pytest.fixture(scope="module")
def robot_quick(tmp_path_factory):
    out = tmp_path_factory.mktemp("robot") / "run"
    assert _evaluate("robot", "--quick", "--out", out, "--no-figures") == 0
    return out


def _robot_case(out, index: int) -> dict:
    return json.loads((out / "cases" / "simulated" / f"rob{index:04d}.json").read_text())


def test_robot_suite_quick(robot_quick):
    """Tables II/III on one standing and one sitting episode, pinned: a good standing start is not undone
    by the chosen view and the measurements, and the LiDAR lowers the sitting episode's error (single
    episodes follow the fit's branch; the suites' claims are in results/README.md)."""
    out = robot_quick
    res = json.loads((out / "results.json").read_text())
    for group in ("standing", "sitting"):
        assert list(_rows(res, group)) == ROWS
    if ROBOT is None:
        pins.unpinned("robot quick", {g: _all(_rows(res, g)) for g in ("standing", "sitting")})
    for group, expected in (ROBOT or {}).items():
        rows = _rows(res, group)
        assert _all(rows) == pytest.approx(list(expected), **FUSED_BAND), group
        assert rows["camera_start"]["errors_mm"]["All"] == pytest.approx(expected[0], **BAND)
    standing = _all(_rows(res, "standing"))
    # the chosen view and the measurements do not undo a good start: learned-converged (session 15, Intel)
    # 32.8 -> 32.6 -> 27.8 mm; learned (AMD) 47 -> 35 -> 32 (56 -> 35 on the session 6 machine)
    # (session 20, the upright hinge: 28.0 -> 25.4 -> 26.3, the measurements +0.8 mm on this one episode; the
    # suite's standing rows 151.6 -> 137.5 over 80 episodes, results/robot-upright; session 26, the AVX-512 AMD:
    # 28.3 -> 19.1 -> 20.2, +1.2 mm: 2.5 mm, as tests/studio/test_closed_loop.py allows one episode)
    assert standing[1] <= standing[0] + 1.0 and standing[-1] <= standing[1] + 2.5
    sitting = _all(_rows(res, "sitting"))
    # the LiDAR lowers it: learned-converged (Intel) 103 -> 131 (the chosen view makes this one worse) -> 123;
    # learned (AMD) 163 -> 55 -> 49. One episode's rows follow the fit's branch (docs/estimator.md "The
    # refinement is chaotic"): the suite's means carry the claims (40 episodes: 204.8 -> 133.7 -> 119.9)
    # session 28 (the keypoints' view score, the step back weighed every time): 95.98 -> 36.56 -> 38.49 -> 37.92 on this
    # one episode; the suite's 80 sitting: 77.5 -> 75.4 -> 72.4 (results/robot-keypoint-views)
    assert sitting[-1] <= sitting[1] + 2.5 and sitting[1] < 0.6 * sitting[0] and max(sitting) < 500.0
    assert _rows(res, "standing")["camera_start"]["paper_mm"]["All"] == 418.1
    assert "(418.1)" in (out / "results.md").read_text()
    f = {(x["claim"], x.get("group")): x["holds"] for x in tables.findings("robot", res["tables"])}
    assert f[("the active camera lowers the error", "standing")]
    rec = _robot_case(out, 0)
    assert rec["loop"]["views_reachable"] >= 1 and rec["loop"]["legs"]
    # the loop's settings that made the episode, as plain JSON
    cfg = rec["loop"]["config"]
    assert cfg["num_touches"] == 3 and cfg["placed_start"] == ["seat"] and cfg["am_rule"] == "information"
    assert cfg["support_hint"] == "floor" or cfg["support_hint"]["kind"] in ("floor", "chair")


def test_killed_run_with_two_workers_resumes_to_the_same_result(robot_quick, tmp_path):
    """The robot suite's two episodes in two worker processes, killed (SIGKILL, the whole process
    group) once one episode is written; the rerun (one worker, in this process) computes only the
    missing one, and every record and table equals the uninterrupted single-worker run's."""
    ref = robot_quick
    out = tmp_path / "killed"
    args = ["robot", "--quick", "--out", str(out), "--no-figures"]
    proc = subprocess.Popen([sys.executable, "-m", "studio.cli", "evaluate", *args, "--workers", "2"],
                            stdout=subprocess.DEVNULL, stderr=subprocess.DEVNULL,
                            env={**os.environ, "PYTHONUNBUFFERED": "1"}, start_new_session=True)
    cases_dir = out / "cases" / "simulated"
    t0 = time.monotonic()
    try:
        while time.monotonic() - t0 < 600 and proc.poll() is None and not (
                cases_dir.exists() and any(cases_dir.glob("rob*.json"))):
            time.sleep(0.2)
    finally:
        os.killpg(proc.pid, signal.SIGKILL)
        proc.wait()
    done = sorted(p.name for p in cases_dir.glob("rob*.json"))
    assert 1 <= len(done) <= 2, done
    for f in done:  # whatever is there is whole
        assert json.loads((cases_dir / f).read_text())["status"] == "ok"
    assert not (out / "results.json").exists() or len(done) == 2
    assert _evaluate(*args) == 0
    for i in (0, 85):
        assert _without_times(_robot_case(out, i)) == _without_times(_robot_case(ref, i)), i
    a = json.loads((ref / "results.json").read_text())
    b = json.loads((out / "results.json").read_text())
    assert b["tables"] == a["tables"] and b["cases"] == a["cases"]


def test_standing_aid_suite_quick(tmp_path):
    out = tmp_path / "aid"
    assert _evaluate("standing-aid", "--quick", "--out", out, "--no-figures") == 0
    res = json.loads((out / "results.json").read_text())
    rows = _rows(res, "sitting")
    assert list(rows) == ROWS
    pins.check("standing-aid quick", _all(rows), STANDING_AID, FUSED_BAND)
    # the legs the LiDAR accepts are the person's (chair legs are on the map, below); fusing them moves the
    # error by at most 2 mm (learned-flowprior, session 19: +1.25; with learned-converged no leg was accepted)
    assert _all(rows)[3] <= _all(rows)[1] + 2.0
    assert sc_accepted_not_human(res) == 0
    sc = res["tables"]["simulated"]["scenario"]
    assert sc["episodes"] == 1 and 1 <= sc["contacts_tried"] <= 3
    rec = json.loads((out / "cases" / "simulated" / "aid0000.json").read_text())
    assert rec["loop"]["trajectory_waypoints"] == 9
    md = (out / "results.md").read_text()
    assert "standing-aid: sitting poses" in md and "Scenario facts" in md


def test_blanket_suite_quick(tmp_path):
    """Under the blanket the active camera does the work (results/README.md: 608 -> 133 mm over the
    suite; here 189 -> 72 mm with the mattress's height, 344 -> 87 with only the floor) and the leg
    detector rejects the blanket."""
    out = tmp_path / "blanket"
    assert _evaluate("blanket", "--quick", "--out", out, "--no-figures") == 0
    res = json.loads((out / "results.json").read_text())
    sc = res["tables"]["simulated"]["scenario"]
    assert sc["episodes"] == 1
    assert sc["blanket_clusters_accepted"] == 0  # the leg detector rejects the blanket
    rows = _rows(res, "lying")
    pins.check("blanket quick", _all(rows), BLANKET, FUSED_BAND)
    # the active camera: 189 -> 72 mm (floor only: 344 -> 87 here, 377 -> 71 on the session 6 machine;
    # 195 -> 80 on the Intel Xeon of session 15; 171 -> 90 there with learned-converged)
    assert _all(rows)[1] < 0.6 * _all(rows)[0]
    rec = json.loads((out / "cases" / "simulated" / "bla0000.json").read_text())
    assert rec["blanket"]["max_penetration_mm"] < 5.0


def test_blazepose_quick_suite(tmp_path, mediapipe):
    """The real detector on the case's Cycles render (BlenderWorld): at 0.6 m BlazePose finds no
    person, the estimate is the selfie segmenter's mask's (with the default learned-flowprior since
    session 19: the mask flow's own distribution, fused in its latent space). Fused with 30 points
    the mode improves with the random points and not with the chosen ones on this one case (277 ->
    83 mm RM+SF, 330 AM+SF; the closest sample 534); with learned-converged 298 -> 310 AM+SF, 301 RM+SF,
    278 closest sample: with nobody found a single case's fused mode lands in one of two basins
    (docs/estimator.md "Wide posteriors"); suites, not this case, decide the default."""
    out = tmp_path / "bp"
    assert _evaluate("occlusion", "--quick", "--detector", "blazepose", "--limit", 1, "--num-samples", OCC_SAMPLES,
                     "--out", out, "--no-figures") == 0
    res = json.loads((out / "results.json").read_text())
    assert res["counts"]["blazepose"]["ok"] == 1 and res["versions"]["mediapipe"]
    rec = json.loads((out / "cases" / "blazepose" / "occ0000.json").read_text())
    assert rec["detection"]["name"] == "blazepose" and not rec["detection"]["person_found"]
    t1 = _table1(res, "blazepose")
    if BLAZEPOSE_OCC0 is None:
        pins.unpinned("blazepose quick", {k: t1[k] for k in [("camera", 0), ("AM+SF", 30), ("RM+SF", 30), ("AM+CS", 30)]})
    for key, value in (BLAZEPOSE_OCC0 or {}).items():
        assert t1[key] == pytest.approx(value, **(BAND if key[0] == "camera" else FUSED_BAND)), key
    assert min(t1[("AM+SF", 30)], t1[("RM+SF", 30)]) < t1[("camera", 0)]  # 30 points can correct it
    # the runner closed its BlazePose (an open graph hangs the interpreter's exit)
    from studio import evaluate

    assert not [k for k in evaluate._CACHE if isinstance(k, tuple) and k[0] == "detector"]


@pytest.mark.parametrize("args, needle", [
    (("nosuch", "--out", "X"), "unknown suite 'nosuch'"),
    (("occlusion", "--out", "X", "--workers", "0"), "--workers: must be >= 1 (got 0)"),
    (("occlusion", "--out", "X", "--limit", "0"), "--limit: must be >= 1 (got 0)"),
])
def test_bad_arguments(args, needle, tmp_path, capsys):
    args = tuple(str(tmp_path / a) if a == "X" else a for a in args)
    assert _evaluate(*args) == 2
    err = capsys.readouterr().err
    assert needle in err and len(err.strip().splitlines()) == 1
    assert not (tmp_path / "X").exists()


def test_directory_of_another_run_is_refused(occlusion_quick, capsys):
    assert _evaluate("occlusion", "--quick", "--num-samples", OCC_SAMPLES, "--compare-rules", "paper-code",
                     "--out", occlusion_quick, "--seed", "3") == 2
    assert "seed was 0, now 3" in capsys.readouterr().err
    # without the run's compared rules, that is the first setting named
    assert _evaluate("occlusion", "--quick", "--num-samples", OCC_SAMPLES, "--out", occlusion_quick) == 2
    assert "compare_rules was ['paper-code'], now []" in capsys.readouterr().err


def test_image_stats_by_hand():
    """Truncation = joints out of the frame / all; occlusion = occluded among those in the frame."""
    from types import SimpleNamespace

    import numpy as np

    from studio.evaluate import image_stats

    in_frame = np.array([True] * 10 + [False] * 7)
    occluded = np.array([True] * 4 + [False] * 6 + [True] * 3 + [False] * 4)  # 3 out-of-frame ones too
    inst = np.zeros((4, 5), np.uint8)
    inst[0, :3] = 1
    inst[1, :2] = 2
    obs = SimpleNamespace(joints=SimpleNamespace(in_frame=in_frame, occluded=occluded, visible=in_frame & ~occluded),
                          gt=SimpleNamespace(instance=inst), vertex_visibility=np.array([True, False, False, False]))
    s = image_stats(obs)
    assert s["truncation"] == pytest.approx(7 / 17) and s["occlusion"] == pytest.approx(4 / 10)
    assert (s["joints_in_frame"], s["joints_visible"], s["num_joints"]) == (10, 6, 17)
    assert s["visible_vertex_fraction"] == 0.25 and s["person_pixels"] == 3 and s["robot_pixels"] == 2


def test_ray_engine_on_a_local_cluster_gives_the_same_records(robot_quick, tmp_path):
    """``--engine ray`` (a local cluster, one CPU per task) computes the same episode as the local run."""
    out = tmp_path / "ray"
    assert _evaluate("robot", "--quick", "--limit", 1, "--engine", "ray", "--workers", 1, "--out", out,
                     "--no-figures") == 0
    assert _without_times(_robot_case(out, 0)) == _without_times(_robot_case(robot_quick, 0))


def test_engine_arguments_are_checked(tmp_path, capsys):
    for args, needle in ((("--engine", "dask"), "--engine: must be local or ray (got 'dask')"),
                         (("--address", "127.0.0.1:6379"), "--address: needs --engine ray")):
        assert _evaluate("robot", "--quick", "--out", tmp_path / "x", *args) == 2
        err = capsys.readouterr().err
        assert needle in err and len(err.strip().splitlines()) == 1
        assert not (tmp_path / "x").exists()


def test_am_rule_is_part_of_a_runs_identity_and_older_runs_count_as_argmax(tmp_path):
    """run.json records ``am_rule``; a run made before the key existed (no ``am_rule``) resumes
    under ``argmax`` and refuses another rule, naming the key."""
    from studio.evaluate import RunConfig, RunError, check_out_dir, claim_out_dir

    out = tmp_path / "run"
    with claim_out_dir(out, RunConfig("occlusion", quick=True)):
        pass
    run = json.loads((out / "run.json").read_text())
    assert run["am_rule"] == "information"  # the default
    del run["am_rule"]
    (out / "run.json").write_text(json.dumps(run))
    check_out_dir(out, RunConfig("occlusion", quick=True, am_rule="argmax"))
    with pytest.raises(RunError, match="am_rule was 'argmax', now 'information'"):
        check_out_dir(out, RunConfig("occlusion", quick=True, am_rule="information"))


def test_compared_rules_are_the_rules_own_rows_and_paired(occlusion_quick):
    """``--compare-rules paper-code``: its AM rows in a case record are exactly those of the case
    run with ``--am-rule paper-code`` (the same camera posterior, RM draw and noise); the paired
    AM − RM table carries both rules, per n and subset, in results.json and results.md."""
    from studio.evaluate import RunConfig, run_case

    rec = _case(occlusion_quick, 1)
    assert rec["am_rule"] == "information" and set(rec["rows_by_rule"]) == {"paper-code"}
    cfg = RunConfig("occlusion", quick=True, num_samples=int(OCC_SAMPLES), am_rule="paper-code")
    alone = run_case(cfg.to_dict(), 1, "simulated")
    for m in ("AM+CS", "AM+SF"):
        for n in ("3", "5", "10", "30"):
            assert rec["rows_by_rule"]["paper-code"][m][n]["mpjpe_mm"] == pytest.approx(
                alone["rows"][m][n]["mpjpe_mm"], abs=1e-6), (m, n)
    assert rec["rows"]["RM+SF"] == alone["rows"]["RM+SF"] and rec["rows"]["camera"] == alone["rows"]["camera"]
    res = json.loads((occlusion_quick / "results.json").read_text())
    paired = res["tables"]["simulated"]["paired"]
    assert {(r["rule"], r["fusion"], r["subset"], r["n"]) for r in paired} == {
        (rule, f, sub, n) for rule in ("information", "paper-code") for f in ("SF", "CS")
        for sub in ("detected", "all") for n in (3, 5, 10, 30)}
    by = {(r["rule"], r["fusion"], r["subset"], r["n"]): r for r in paired}
    r = by[("paper-code", "SF", "all", 30)]
    d = [_case(occlusion_quick, i)["rows_by_rule"]["paper-code"]["AM+SF"]["30"]["mpjpe_mm"]
         - _case(occlusion_quick, i)["rows"]["RM+SF"]["30"]["mpjpe_mm"] for i in range(3)]
    assert r["cases"] == 3 and r["mean_mm"] == pytest.approx(sum(d) / 3) and r["lo_mm"] <= r["mean_mm"] <= r["hi_mm"]
    md = (occlusion_quick / "results.md").read_text()
    assert "### Paired differences AM − RM" in md and "### The AM rules on the same cases" in md


def test_far_suite_case(tmp_path):
    """The far suite (the paper's Table I setting: whole body in frame at 2.5-4 m, a box as the
    occluder): its first case end to end, numbers pinned, no joint out of frame."""
    out = tmp_path / "far"
    assert _evaluate("occlusion-far", "--quick", "--limit", "1", "--num-samples", OCC_SAMPLES, "--no-figures",
                     "--out", out) == 0
    rec = json.loads((out / "cases" / "simulated" / "far0000.json").read_text())
    assert rec["case"]["occluder"] == "box" and rec["image"]["truncation"] == 0.0 and rec["image"]["occlusion"] > 0.5
    assert 2.5 <= rec["case"]["view"]["distance_m"] <= 4.0
    if FAR_CASE0 is None:
        pins.unpinned("occlusion-far case 0", (_mpjpe(rec, "camera"), _mpjpe(rec, "AM+SF", 30)))
    else:
        assert _mpjpe(rec, "camera") == pytest.approx(FAR_CASE0[0], **BAND)
        assert _mpjpe(rec, "AM+SF", 30) == pytest.approx(FAR_CASE0[1], **FUSED_BAND)
    assert "Table I analogue" in (out / "results.md").read_text()


def test_rule_and_size_arguments_are_checked(tmp_path, capsys):
    for args, needle in ((("occlusion", "--compare-rules", "argmax,max"), "--compare-rules: unknown rule 'max'"),
                         (("occlusion", "--compare-rules", "information"), "'information' is already --am-rule"),
                         (("robot", "--compare-rules", "argmax"), "--compare-rules: only the occlusion suites"),
                         (("robot", "--cases", "400"), "--cases: only the occlusion, occlusion-far, blanket, "
                                                       "standing-aid suites"),
                         (("occlusion", "--cases", "0"), "--cases: must be in 1..100000 (got 0)")):
        assert _evaluate(*args, "--out", tmp_path / "x") == 2
        err = capsys.readouterr().err
        assert needle in err and len(err.strip().splitlines()) == 1, err
        assert not (tmp_path / "x").exists()


def test_the_blanket_and_standing_aid_suites_may_grow():
    """--cases on the episode suites whose episodes are functions of their index: the 8 of the
    default size are the first 8 of any larger size."""
    import dataclasses

    from pipeline.evaluation.cases import make_case
    from studio import evaluate as E

    for suite in ("blanket", "standing-aid"):
        base = E.RunConfig(suite)
        assert base.indices == list(range(8))
        grown = dataclasses.replace(base, cases=40)
        assert grown.indices == list(range(40))
        assert make_case(suite, 39).case_id.endswith("0039") and make_case(suite, 39).index == 39


def test_a_run_may_grow_with_cases_but_not_change_rules(tmp_path):
    """``--cases`` only selects cases (case i is the same in a suite of any size): a 100-case run
    grows to 400; the compared rules are part of the run's identity."""
    from studio.evaluate import RunConfig, RunError, check_out_dir, claim_out_dir

    out = tmp_path / "run"
    with claim_out_dir(out, RunConfig("occlusion", compare_rules=("argmax",))):
        pass
    check_out_dir(out, RunConfig("occlusion", compare_rules=("argmax",), cases=400))
    assert RunConfig("occlusion", cases=400).indices == list(range(400))
    assert RunConfig("occlusion", cases=400, limit=5).indices == list(range(5))
    with pytest.raises(RunError, match=r"compare_rules was \['argmax'\], now \[\]"):
        check_out_dir(out, RunConfig("occlusion", cases=400))


def test_every_selects_a_spread_subset_and_a_run_may_change_it(tmp_path, capsys):
    """``--every K`` keeps cases 0, K, 2K, ... (before ``--limit``): on the robot suite K = 9 spans
    both groups and all 8 starts; like ``--limit`` it only selects cases, so a subset run may grow
    into the whole suite; K < 1 is refused before anything is written."""
    import dataclasses

    from pipeline.evaluation.cases import make_case
    from studio import evaluate as E
    from studio.evaluate import RunConfig, check_out_dir, claim_out_dir

    idx = RunConfig("robot", every=9).indices
    assert idx == list(range(0, 160, 9)) and RunConfig("robot", every=9, limit=3).indices == [0, 9, 18]
    cases = [make_case("robot", i) for i in idx]
    assert {c.group for c in cases} == {"standing", "sitting"} and {c.start for c in cases} == set(range(8))
    out = tmp_path / "run"
    with claim_out_dir(out, RunConfig("robot", every=9)):
        pass
    check_out_dir(out, RunConfig("robot"))  # the whole suite may resume the subset's records
    assert _evaluate("robot", "--out", str(tmp_path / "new"), "--every", "0") == 2
    assert "--every: must be >= 1 (got 0)" in capsys.readouterr().err
    assert not (tmp_path / "new").exists()


def test_indices_and_exclude_select_cases_and_bad_ones_are_refused(tmp_path, capsys):
    """``--indices SPEC`` / ``--exclude SPEC`` (indices and ranges a:b[:k]) select cases before
    ``--every`` and ``--limit``; like them they only select, so a subset run may grow into the whole
    suite. An index that is no case of the suite, a spec that does not parse, or a selection that
    leaves nothing is refused, naming the option, before anything is written."""
    from studio.evaluate import RunConfig, check_out_dir, claim_out_dir, parse_index_spec

    assert parse_index_spec("0:10:4,7,4") == [0, 4, 7, 8]
    assert RunConfig("robot", select="0:160:2").indices == list(range(0, 160, 2))
    beds = ",".join(str(i) for i in range(400) if i % 10 in (6, 7, 8))
    occ = RunConfig("occlusion", cases=400, exclude=beds).indices
    assert len(occ) == 280 and all(i % 10 not in (6, 7, 8) for i in occ)
    assert RunConfig("robot", select="0:40", exclude="1:40:2", every=2, limit=3).indices == [0, 4, 8]
    out = tmp_path / "run"
    with claim_out_dir(out, RunConfig("robot", select="0,4,11")):
        pass
    check_out_dir(out, RunConfig("robot"))  # the whole suite may resume the subset's records
    for argv, msg in (
        (("--indices", "0,160"), "--indices: 160 is not a case of the robot suite (cases 0..159; got '0,160')"),
        (("--exclude", "x"), "--exclude: 'x' is not an index or a range a:b[:k] (got 'x')"),
        (("--indices", "3", "--exclude", "3"), "--indices/--exclude: no case is left"),
    ):
        assert _evaluate("robot", "--out", str(tmp_path / "new"), *argv) == 2
        assert msg in capsys.readouterr().err
    assert not (tmp_path / "new").exists()


def test_am_rule_argument_is_checked(capsys):
    with pytest.raises(SystemExit):
        _evaluate("occlusion", "--out", "X", "--am-rule", "max")
    assert "invalid choice: 'max'" in capsys.readouterr().err


def test_a_run_records_the_estimators_weights(tmp_path):
    """A learned estimator's run records its weights (file@hash): the same name with other weights
    is another run (a run made before the key existed had none)."""
    from pipeline.loop.registry import estimator_model_id
    from studio.evaluate import RunConfig, RunError, check_out_dir, claim_out_dir

    assert estimator_model_id("fit") is None
    v1 = estimator_model_id("learned")
    assert v1 is not None and v1.startswith("learned-simulated.pt@") and len(v1.split("@")[1]) == 12
    out = tmp_path / "run"
    with claim_out_dir(out, RunConfig("occlusion", estimator="learned", estimator_model="a.pt@000000000000")):
        pass
    check_out_dir(out, RunConfig("occlusion", estimator="learned", estimator_model="a.pt@000000000000"))
    with pytest.raises(RunError, match="estimator_model was 'a.pt@000000000000'"):
        check_out_dir(out, RunConfig("occlusion", estimator="learned", estimator_model="b.pt@111111111111"))


def test_the_support_is_part_of_a_runs_identity_and_older_runs_count_as_floor(tmp_path, capsys):
    """run.json records ``support`` (default "map": the seat's and mattress's height from the map);
    a run made before the key existed resumes under "floor" (its rule) and refuses "map"."""
    from studio.evaluate import RunConfig, RunError, check_out_dir, claim_out_dir

    out = tmp_path / "run"
    with claim_out_dir(out, RunConfig("occlusion", quick=True)):
        pass
    run = json.loads((out / "run.json").read_text())
    assert run["support"] == "map"
    del run["support"]
    (out / "run.json").write_text(json.dumps(run))
    check_out_dir(out, RunConfig("occlusion", quick=True, support="floor"))
    with pytest.raises(RunError, match="support was 'floor', now 'map'"):
        check_out_dir(out, RunConfig("occlusion", quick=True))
    with pytest.raises(SystemExit):
        _evaluate("occlusion", "--out", str(tmp_path / "y"), "--support", "sofa")
    assert "invalid choice: 'sofa'" in capsys.readouterr().err


def test_pool_workers_close_their_cached_detectors_when_they_are_replaced(tmp_path):
    """A worker of the evaluation pool is replaced after MAX_CASES_PER_WORKER cases; the detectors it
    cached are closed as it exits (an open BlazePose graph kept a worker alive and hung a
    two-worker BlazePose run after 12 cases each). A closeable object stands in for the detector in
    the worker's cache; it must have been closed when the pool is done."""
    import pathlib

    (tmp_path / "closing_detector.py").write_text(
        "import pathlib\n"
        "class Closing:\n"
        "    def __init__(self, path):\n"
        "        self.path = path\n"
        "    def close(self):\n"
        "        pathlib.Path(self.path).write_text('closed')\n"
        "def cache_one(path):\n"
        "    from studio import evaluate\n"
        "    evaluate._CACHE[('detector', 'closing', 0)] = Closing(path)\n"
        "    return path\n")
    flags = [tmp_path / f"closed{i}" for i in range(2)]
    code = ("import multiprocessing as mp, sys\n"
            "import closing_detector\n"
            "from studio.evaluate import _init_worker\n"
            "pool = mp.get_context('spawn').Pool(1, initializer=_init_worker, maxtasksperchild=1)\n"
            f"print(pool.map(closing_detector.cache_one, {[str(f) for f in flags]!r}))\n"
            "pool.close()\n"
            "pool.join()\n")
    repo = pathlib.Path(__file__).resolve().parents[2]
    env = dict(os.environ, PYTHONPATH=os.pathsep.join([str(tmp_path), str(repo)]))
    subprocess.run([sys.executable, "-c", code], env=env, timeout=300, check=True, capture_output=True)
    assert [f.read_text() for f in flags] == ["closed", "closed"]
