"""``hmr-studio evaluate``: quick suites end to end (real ray casts, real Anny fits, real fusion),
resumed after a kill to the same numbers, with 1 or 2 workers; bad input refused."""
from __future__ import annotations

import json
import os
import signal
import subprocess
import sys
import time

import pytest

ENV = {**os.environ, "PYTHONUNBUFFERED": "1"}


def _cmd(*args):
    return [sys.executable, "-m", "studio.cli", "evaluate", *args]


def _run(*args, timeout=900):
    return subprocess.run(_cmd(*args), capture_output=True, text=True, env=ENV, timeout=timeout)


@pytest.fixture(scope="module")
def occlusion_quick(tmp_path_factory):
    out = tmp_path_factory.mktemp("occ") / "run"
    p = _run("occlusion", "--quick", "--out", str(out))
    assert p.returncode == 0, p.stderr[-3000:]
    return out, p


def test_quick_occlusion_end_to_end(occlusion_quick):
    out, p = occlusion_quick
    res = json.loads((out / "results.json").read_text())
    assert res["counts"]["simulated"]["ok"] + res["counts"]["simulated"]["skipped"] == 3
    t1 = {(r["method"], r["n"]): r for r in res["tables"]["simulated"]["table1"]}
    assert set(t1) == {("camera", 0)} | {(m, n) for m in ("RM+CS", "RM+SF", "AM+CS", "AM+SF") for n in (3, 5, 10, 30)}
    cam = t1[("camera", 0)]["mpjpe_mm"]
    assert cam["n"] >= 2 and 5.0 < cam["mean"] < 1000.0 and cam["lo"] <= cam["mean"] <= cam["hi"]
    assert res["versions"]["torch"] and res["versions"]["bpy"] and res["settings"]["seed"] == 0
    assert res["timing"]["simulated"]["sensor_fusion_ms"]["n"] >= 8
    md = (out / "results.md").read_text()
    assert "Table I analogue" in md and "paper MPJPE" in md and "67.2" in md
    assert "The paper's findings" in md
    figs = res["figures"]
    assert "figures/error_vs_n_simulated.png" in figs
    assert any(f.startswith("figures/best_") for f in figs) and any(f.startswith("figures/worst_") for f in figs)
    for f in figs:
        assert (out / f).stat().st_size > 10_000
    # every case record names its case and the view actually used
    rec = json.loads((out / "cases" / "simulated" / "occ0000.json").read_text())
    assert rec["status"] == "ok" and rec["case"]["view"]["distance_m"] >= 0.4
    assert 0.0 <= rec["image"]["truncation"] <= 1.0


def test_rerun_skips_finished_cases_and_gives_identical_numbers(occlusion_quick):
    out, _ = occlusion_quick
    before = json.loads((out / "results.json").read_text())
    p = _run("occlusion", "--quick", "--out", str(out), "--no-figures")
    assert p.returncode == 0, p.stderr[-2000:]
    assert "3 cases already done, 0 to run" in p.stdout
    after = json.loads((out / "results.json").read_text())
    assert after["tables"] == before["tables"] and after["cases"] == before["cases"]


def test_killed_run_with_two_workers_resumes_to_the_same_result(occlusion_quick, tmp_path):
    ref, _ = occlusion_quick
    out = tmp_path / "killed"
    proc = subprocess.Popen(_cmd("occlusion", "--quick", "--out", str(out), "--workers", "2", "--no-figures"),
                            stdout=subprocess.DEVNULL, stderr=subprocess.DEVNULL, env=ENV, start_new_session=True)
    cases_dir = out / "cases" / "simulated"
    t0 = time.time()
    while time.time() - t0 < 600 and not (cases_dir.exists() and any(cases_dir.glob("occ*.json"))):
        time.sleep(0.2)
    os.killpg(proc.pid, signal.SIGKILL)
    proc.wait()
    done = sorted(p.name for p in cases_dir.glob("occ*.json"))
    assert 1 <= len(done) <= 3
    for f in done:  # whatever is there is whole
        assert json.loads((cases_dir / f).read_text())["status"] in ("ok", "skipped")
    assert not (out / "results.json").exists() or len(done) == 3
    p = _run("occlusion", "--quick", "--out", str(out), "--no-figures")
    assert p.returncode == 0, p.stderr[-2000:]
    a = json.loads((ref / "results.json").read_text())
    b = json.loads((out / "results.json").read_text())
    assert b["tables"] == a["tables"] and b["cases"] == a["cases"]


def test_episode_suites_quick(tmp_path):
    out = tmp_path / "aid"
    p = _run("standing-aid", "--quick", "--out", str(out), "--no-figures")
    assert p.returncode == 0, p.stderr[-3000:]
    res = json.loads((out / "results.json").read_text())
    rows = {r["row"]: r for r in res["tables"]["simulated"]["sitting"]}
    assert list(rows) == ["camera_start", "active_camera", "touch", "lidar", "touch_lidar"]
    sc = res["tables"]["simulated"]["scenario"]
    assert sc["episodes"] == 1 and 1 <= sc["contacts_tried"] <= 3
    rec = json.loads((out / "cases" / "simulated" / "aid0000.json").read_text())
    assert rec["loop"]["trajectory_waypoints"] == 9
    md = (out / "results.md").read_text()
    assert "standing-aid: sitting poses" in md and "Scenario facts" in md

    out = tmp_path / "robot"
    p = _run("robot", "--quick", "--limit", "1", "--out", str(out), "--no-figures")
    assert p.returncode == 0, p.stderr[-3000:]
    res = json.loads((out / "results.json").read_text())
    rows = res["tables"]["simulated"]["standing"]
    assert [r["row"] for r in rows] == ["camera_start", "active_camera", "touch", "lidar", "touch_lidar"]
    assert rows[0]["paper_mm"]["All"] == 418.1
    assert all(0.0 < r["errors_mm"]["All"] < 2000.0 for r in rows)
    assert "(418.1)" in (out / "results.md").read_text()


def test_blanket_suite_quick(tmp_path):
    out = tmp_path / "blanket"
    p = _run("blanket", "--quick", "--out", str(out), "--no-figures")
    assert p.returncode == 0, p.stderr[-3000:]
    res = json.loads((out / "results.json").read_text())
    sc = res["tables"]["simulated"]["scenario"]
    assert sc["episodes"] == 1
    assert sc["blanket_clusters_accepted"] == 0  # the leg detector rejects the blanket
    rec = json.loads((out / "cases" / "simulated" / "bla0000.json").read_text())
    assert rec["blanket"]["max_penetration_mm"] < 5.0


@pytest.mark.parametrize("args, needle", [
    (("nosuch", "--out", "X"), "unknown suite 'nosuch'"),
    (("occlusion", "--out", "X", "--workers", "0"), "--workers: must be >= 1 (got 0)"),
    (("occlusion", "--out", "X", "--limit", "0"), "--limit: must be >= 1 (got 0)"),
])
def test_bad_arguments(args, needle, tmp_path):
    args = tuple(str(tmp_path / a) if a == "X" else a for a in args)
    p = _run(*args)
    assert p.returncode == 2 and needle in p.stderr
    assert len(p.stderr.strip().splitlines()) == 1
    assert not (tmp_path / "X").exists()


def test_directory_of_another_run_is_refused(occlusion_quick):
    out, _ = occlusion_quick
    p = _run("occlusion", "--quick", "--out", str(out), "--seed", "3")
    assert p.returncode == 2
    assert "seed was 0, now 3" in p.stderr
