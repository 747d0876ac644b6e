"""scripts/replay_unseen.py: robot-suite episodes on ray casts with a detector that finds nobody."""
from __future__ import annotations

import importlib.util
import json
import pathlib

import numpy as np
import pytest

ROOT = pathlib.Path(__file__).resolve().parents[2]


@pytest.fixture(scope="module")
def replay():
    spec = importlib.util.spec_from_file_location("replay_unseen", ROOT / "scripts" / "replay_unseen.py")
    mod = importlib.util.module_from_spec(spec)
    spec.loader.exec_module(mod)
    return mod


def test_a_bad_override_is_one_clear_error_and_writes_nothing(replay, tmp_path):
    out = tmp_path / "r"
    with pytest.raises(SystemExit, match="--set: expected FIELD=VALUE with a LoopConfig field"):
        replay.main(["--out", str(out), "--indices", "1", "--set", "no_such_field=1"])
    with pytest.raises(SystemExit, match="--set touch_spread_scale: not a Python literal"):
        replay.main(["--out", str(out), "--indices", "1", "--set", "touch_spread_scale=six"])
    assert not out.exists()


def test_only_unseen_keeps_the_episodes_without_a_keypoint(replay, tmp_path):
    folder = tmp_path / "run" / "cases" / "blazepose"
    folder.mkdir(parents=True)
    for i, kps in ((1, (0, 0)), (2, (0, 12)), (3, (5, 0))):
        rec = {"index": i, "status": "ok", "loop": {"detections": {"initial": {"keypoints": kps[0]},
                                                                   "camera": {"keypoints": kps[1]}}}}
        (folder / f"rob{i:04d}.json").write_text(json.dumps(rec))
    assert replay._unseen(tmp_path / "run") == {1}
    with pytest.raises(SystemExit, match="has no cases/blazepose"):
        replay._unseen(tmp_path)


def test_an_episode_replays_with_nobody_found_and_resumes(replay, tmp_path, capsys):
    """One episode, no touch (fast): every view reports nobody, the record has the suite's rows and
    the touch diagnosis; a second call keeps it (resumable); other settings are refused."""
    out = tmp_path / "r"
    args = ["--out", str(out), "--indices", "1", "--set", "num_touches=0"]
    assert replay.main(args) == 0
    path = out / "cases" / "blazepose" / "rob0001.json"
    rec = json.loads(path.read_text())
    assert rec["status"] == "ok" and rec["index"] == 1 and rec["replay"]["set"] == {"num_touches": 0}
    assert all(not d["person_found"] and d["keypoints"] == 0 for d in rec["loop"]["detections"].values())
    assert {"camera_start", "active_camera", "touch", "lidar", "touch_lidar"} <= set(rec["rows"])
    assert all(np.isfinite(r["errors_mm"]["All"]) for r in rec["rows"].values())
    assert rec["contacts_diagnosis"] == [] and rec["loop"]["contacts"] == []
    before = path.stat().st_mtime_ns
    assert replay.main(args) == 0 and path.stat().st_mtime_ns == before
    with pytest.raises(SystemExit, match="holds the output of another replay-unseen"):
        replay.main(["--out", str(out), "--indices", "1", "--set", "num_touches=1"])
