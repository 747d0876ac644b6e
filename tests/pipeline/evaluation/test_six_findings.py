"""``pipeline.evaluation.six_findings`` and ``scripts/six_findings.py`` on hand-made records whose
paired differences are known."""
from __future__ import annotations

import json
import pathlib
import sys

import numpy as np
import pytest

from pipeline.evaluation import six_findings as sf
from pipeline.evaluation.occlusion import MEASURED_NS

sys.path.insert(0, str(pathlib.Path(__file__).resolve().parents[3] / "scripts"))
import six_findings as script  # noqa: E402


def _row(mm, pa=50.0):
    return {"mpjpe_mm": float(mm), "pa_mpjpe_mm": float(pa)}


def _occ(i, found=True, am_gain=5.0, sf_gain=3.0):
    """An occlusion record: camera 200 (+ noise), RM+SF 180, AM = RM − am_gain, CS = SF + sf_gain."""
    rng = np.random.default_rng(i)
    base = 180.0 + rng.normal(0, 30)
    rows = {"camera": _row(base + 20, 60.0)}
    for sel, off in (("RM", 0.0), ("AM", -am_gain + rng.normal(0, 1))):
        rows[f"{sel}+SF"] = {str(n): _row(base + off, 55.0) for n in MEASURED_NS}
        rows[f"{sel}+CS"] = {str(n): _row(base + off + sf_gain, 55.0) for n in MEASURED_NS}
    return {"status": "ok", "index": i, "rows": rows, "detection": {"person_found": found}}


def _errors(all_mm, ankle=100.0):
    e = {c: float(all_mm) for c in sf.JOINT_COLUMNS}
    e["R Ankle"] = e["L Ankle"] = float(ankle)
    return {"errors_mm": e}


def _ep(i, group):
    start = 200.0 + 10 * (i % 3)
    return {"status": "ok", "index": i, "case": {"group": group},
            "rows": {"camera_start": _errors(start), "active_camera": _errors(start - 100, 100.0),
                     "touch": _errors(start - 104, 98.0), "lidar": _errors(start - 100, 50.0 + i % 2)}}


def test_occlusion_findings_are_the_paired_differences():
    recs = [_occ(i) for i in range(30)] + [_occ(30 + i, found=False, am_gain=-40.0) for i in range(5)]
    recs.append({"status": "failed", "index": 99})
    rows = sf.occlusion_rows(recs, "simulated")
    one = [r for r in rows if r["finding"] == 1]
    assert len(one) == 2 * len(MEASURED_NS) and all(r["holds"] and r["cases"] == 35 for r in one)
    assert all(r["mean"] == pytest.approx(-3.0) for r in one)
    two = [r for r in rows if r["finding"] == 2]
    # only the cases with a detection (the 5 without one, where AM is 40 mm worse, are left out)
    assert all(r["cases"] == 30 and r["holds"] and -6.0 < r["mean"] < -4.0 for r in two)
    three = {r["quantity"].split(", ")[1]: r for r in rows if r["finding"] == 3}
    assert three["MPJPE"]["holds"] and three["PA-MPJPE"]["mean"] == pytest.approx(-5.0)


def test_no_effect_does_not_hold():
    recs = [_occ(i, am_gain=0.0) for i in range(20)]
    for r in recs:  # AM = RM exactly: a zero difference is no finding
        r["rows"]["AM+SF"] = r["rows"]["RM+SF"]
    two = [r for r in sf.occlusion_rows(recs, "d") if r["finding"] == 2]
    assert not any(r["holds"] for r in two) and all(r["mean"] == 0.0 for r in two)


def test_episode_findings_by_group_joint_and_the_ankle_ratio():
    recs = [_ep(i, "standing") for i in range(10)] + [_ep(10 + i, "sitting") for i in range(10)]
    rows = sf.episode_rows(recs, "robot", "simulated")
    four = {r["group"]: r for r in rows if r["finding"] == 4}
    assert set(four) == {"all", "sitting", "standing"} and four["all"]["cases"] == 20
    assert all(r["mean"] == pytest.approx(-100.0) and r["holds"] for r in four.values())
    five = {r["quantity"].split(", ")[1]: r for r in rows if r["finding"] == 5}
    assert set(five) == set(sf.JOINT_COLUMNS)
    assert five["All"]["mean"] == pytest.approx(-4.0) and five["R Ankle"]["mean"] == pytest.approx(-2.0)
    six = [r for r in rows if r["finding"] == 6]
    assert len(six) == 2 and all(r["cases"] == 10 and r["holds"] for r in six)
    assert six[0]["mean"] == pytest.approx(50.5 / 100.0)
    # one group only: no "all" row; the LiDAR ratio only in the robot suite
    aid = sf.episode_rows([_ep(i, "sitting") for i in range(4)], "standing-aid", "simulated")
    assert {r["group"] for r in aid if r["finding"] == 4} == {"sitting"} and not [r for r in aid if r["finding"] == 6]


def test_verdicts_and_markdown():
    rows = sf.occlusion_rows([_occ(i) for i in range(10)], "simulated") + \
        sf.episode_rows([_ep(i, "standing") for i in range(6)], "robot", "simulated")
    v = {x["finding"]: x for x in sf.verdicts(rows)}
    assert v[1]["rows"] == 8 and v[1]["holding"] == 8 and v[5]["rows"] == len(sf.JOINT_COLUMNS)
    md = sf.markdown(rows)
    assert "### 2. AM beats RM (with SF) at every n" in md and "| 1. SF beats CS at every n | simulated | 8 of 8 |" in md
    assert "0.51 |" in md or "0.50 |" in md  # the ankle ratio printed as a ratio


def _folder(root, suite, det, recs, prefix):
    d = root / suite / "cases" / det
    d.mkdir(parents=True)
    for r in recs:
        (d / f"{prefix}{r['index']:04d}.json").write_text(json.dumps(r))
    return root / suite


def test_the_script_reads_folders_and_refuses_bad_input(tmp_path, capsys):
    occ = _folder(tmp_path, "occ", "simulated", [_occ(i) for i in range(6)], "occ")
    rob = _folder(tmp_path, "rob", "simulated", [_ep(i, "standing") for i in range(6)], "rob")
    out = tmp_path / "rows.json"
    assert script.main(["--occlusion", str(occ), "--robot", str(rob), "--json", str(out)]) == 0
    assert "### 6. the LiDAR" in capsys.readouterr().out
    saved = json.loads(out.read_text())
    assert {r["finding"] for r in saved["rows"]} == {1, 2, 3, 4, 5, 6}
    with pytest.raises(SystemExit, match="exists"):
        script.main(["--robot", str(rob), "--json", str(out)])
    with pytest.raises(SystemExit, match="in both"):
        script.main(["--robot", str(rob), str(rob)])
    with pytest.raises(SystemExit, match="no cases/"):
        script.main(["--robot", str(tmp_path)])
    with pytest.raises(SystemExit, match="no robot records"):
        script.main(["--robot", str(occ)])
