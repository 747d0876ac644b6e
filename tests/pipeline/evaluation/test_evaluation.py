"""Evaluation building blocks without Blender: bootstrap intervals, the case lists, AM's greedy
choice, the tables and the paper's findings checks."""
from __future__ import annotations

import numpy as np
import pytest

from pipeline.evaluation import cases, stats, tables
from pipeline.evaluation.occlusion import greedy_uncertain


def test_bootstrap_interval_covers_known_mean_with_the_right_width():
    rng = np.random.default_rng(0)
    x = rng.normal(50.0, 10.0, size=400)
    ci = stats.bootstrap_ci(x, num_resamples=4000, seed=1)
    assert ci.lo < 50.0 < ci.hi
    # the 95 % interval of a mean is about 2 x 1.96 sigma / sqrt(n) = 1.96 wide
    assert ci.hi - ci.lo == pytest.approx(2 * 1.96 * 10.0 / np.sqrt(400), rel=0.15)
    assert ci.mean == pytest.approx(float(x.mean()))
    assert stats.bootstrap_ci(x, num_resamples=4000, seed=1) == ci  # deterministic


def test_bootstrap_coverage_over_repeated_draws():
    rng = np.random.default_rng(3)
    hits = 0
    for k in range(200):
        x = rng.exponential(2.0, size=60)  # skewed, true mean 2
        ci = stats.bootstrap_ci(x, num_resamples=1000, seed=k)
        hits += ci.lo <= 2.0 <= ci.hi
    assert 0.88 <= hits / 200 <= 0.99


def test_bootstrap_degenerate_inputs():
    one = stats.bootstrap_ci([3.0])
    assert (one.mean, one.lo, one.hi, one.n) == (3.0, 3.0, 3.0, 1)
    none = stats.bootstrap_ci([np.nan])
    assert none.n == 0 and np.isnan(none.mean)
    assert stats.mean_std([1.0, 3.0]) == (2.0, pytest.approx(np.sqrt(2.0)), 2)


def test_occlusion_cases_are_seeded_and_varied():
    a, b = cases.occlusion_case(7), cases.occlusion_case(7)
    assert a == b
    assert cases.occlusion_case(7, attempt=1).spec.views[0] != a.spec.views[0]
    assert cases.occlusion_case(7, seed=1).spec.seed != a.spec.seed
    cs = [cases.occlusion_case(i) for i in range(100)]
    d = [c.spec.views[0].distance_m for c in cs]
    assert 0.4 <= min(d) and max(d) <= 1.5 and max(d) - min(d) > 0.8
    kinds = {(c.group, c.occluder) for c in cs}
    assert {("standing", "arm"), ("sitting", "furniture"), ("lying", "blanket"), ("standing", "none")} <= kinds
    assert sum(c.spec.blanket.enabled for c in cs) == 20
    assert len({c.spec.seed for c in cs}) == 100


def test_robot_suite_design():
    cs = [cases.robot_case(i) for i in range(cases.suite_size("robot", quick=False))]
    assert len(cs) == 160
    assert {c.group for c in cs} == {"standing", "sitting"}
    assert len({(c.subject, c.pose) for c in cs}) == 160
    starts = np.bincount([c.start for c in cs], minlength=8)
    assert (starts == 20).all()  # every start used equally
    for g in ("standing", "sitting"):  # ... within each pose group too
        assert (np.bincount([c.start for c in cs if c.group == g], minlength=8) == 10).all()
    assert cases.suite_indices("robot", quick=True) == [0, 85]
    assert {cases.robot_case(i).group for i in cases.suite_indices("robot", quick=True)} == {"standing", "sitting"}
    allst = [cases.robot_case(i, all_starts=True) for i in range(16)]
    assert [c.start for c in allst] == list(range(8)) * 2 and len({c.pose for c in allst}) == 2


def test_subjects_span_the_papers_range(body_model):
    import torch

    from pipeline.body.model import PHENOTYPE_NAMES
    from pipeline.body.samplers import measure_body

    subs = cases.subjects()
    assert len(subs) == cases.NUM_SUBJECTS
    ph = torch.tensor([[s["phenotype"][n] for n in PHENOTYPE_NAMES] for s in subs], dtype=torch.float64)
    h, m = measure_body(ph, body_model)
    assert np.allclose(h.numpy(), [s["height_m"] for s in subs], atol=2e-3)
    assert np.allclose(m.numpy(), [s["mass_kg"] for s in subs], atol=0.5)
    assert h.min() >= 1.63 and h.max() <= 1.87 and h.max() - h.min() > 0.18
    assert m.min() >= 60 and m.max() <= 110 and m.max() - m.min() > 35


def test_greedy_uncertain_takes_highest_sigma_and_spreads():
    v = np.array([[0, 0, 0], [0.01, 0, 0], [0.2, 0, 0], [0.4, 0, 0], [0.6, 0, 0]], dtype=float)
    sigma = np.array([5.0, 4.9, 1.0, 3.0, 0.1])
    assert greedy_uncertain(sigma, v, 3).tolist() == [0, 3, 2]  # vertex 1 lies within 5 cm of 0
    assert greedy_uncertain(sigma, v, 2, exclude_points=v[[3]]).tolist() == [0, 2]


def _occ_record(cam, vals):
    rows = {"camera": {"mpjpe_mm": cam, "pa_mpjpe_mm": cam / 2}}
    for m, base in vals.items():
        rows[m] = {str(n): {"mpjpe_mm": base - n, "pa_mpjpe_mm": (base - n) / 2} for n in (3, 5, 10, 30)}
    return {"status": "ok", "index": 0, "rows": rows, "case": {"group": "standing", "occluder": "none"},
            "image": {"truncation": 0.2}, "detection": {"person_found": True}, "timings": {"fusion_ms": [100.0]}}


def test_occlusion_table_and_findings():
    recs = [_occ_record(100.0 + k, {"RM+CS": 99 + k, "RM+SF": 90 + k, "AM+CS": 98 + k, "AM+SF": 80 + k}) for k in range(5)]
    s = tables.summarise("occlusion", {"simulated": recs})
    t1 = {(r["method"], r["n"]): r for r in s["tables"]["simulated"]["table1"]}
    assert t1[("camera", 0)]["mpjpe_mm"]["mean"] == pytest.approx(102.0)
    assert t1[("AM+SF", 30)]["mpjpe_mm"]["mean"] == pytest.approx(52.0)
    assert t1[("AM+SF", 30)]["paper_mpjpe_mm"] == 67.2
    f = {x["claim"]: x["holds"] for x in tables.findings("occlusion", s["tables"])}
    assert f["SF beats CS at every n"] and f["AM beats RM with SF"]
    worse = [_occ_record(100.0, {"RM+CS": 99, "RM+SF": 90, "AM+CS": 98, "AM+SF": 95})]
    f2 = {x["claim"]: x["holds"] for x in tables.findings("occlusion", tables.summarise("occlusion", {"d": worse})["tables"])}
    assert not f2["AM beats RM with SF"]


def test_paper_metric_columns_and_old_records():
    """Records written before the paper's metric existed tabulate with "—"; new ones carry it."""
    old = [_occ_record(100.0 + k, {"RM+CS": 99 + k, "RM+SF": 90 + k, "AM+CS": 98 + k, "AM+SF": 80 + k}) for k in range(3)]
    s = tables.summarise("occlusion", {"simulated": old})
    cam = next(r for r in s["tables"]["simulated"]["table1"] if r["method"] == "camera")
    assert cam["mpjpe_paper_metric_mm"]["n"] == 0 and cam["mpjpe_mm"]["mean"] == pytest.approx(101.0)
    assert s["calibration"]["simulated"]["camera"] is None
    assert s["cases"]["simulated"][0]["paper_metric"]["camera"] == [None, None]
    res = {**s, "settings": {"seed": 0, "quick": True, "num_samples": 16, "detectors": ["simulated"]},
           "versions": {}, "time": {"cases_total_s": 1.0, "this_run_s": 1.0}}
    md = tables.results_markdown("occlusion", res)
    assert "| MPJPE (14) |" in md and "| camera only | 0 | 101.0 [" in md and "| — | — | 92.9 | 62.2 |" in md
    assert "no case record holds calibration data" in md
    new = [dict(r) for r in old]
    for k, r in enumerate(new):
        r["rows"] = {m: ({n: {**x, "mpjpe_paper_mm": x["mpjpe_mm"] + 10, "pa_mpjpe_paper_mm": 1.0} for n, x in v.items()}
                         if m != "camera" else {**v, "mpjpe_paper_mm": v["mpjpe_mm"] + 10, "pa_mpjpe_paper_mm": 1.0})
                     for m, v in r["rows"].items()}
    s2 = tables.summarise("occlusion", {"simulated": new})
    cam2 = next(r for r in s2["tables"]["simulated"]["table1"] if r["method"] == "camera")
    assert cam2["mpjpe_paper_metric_mm"]["mean"] == pytest.approx(111.0) and cam2["mpjpe_paper_metric_mm"]["n"] == 3


def test_episode_table_recomputes_the_paper_all_from_per_joint_errors():
    from pipeline.body import skeleton
    from pipeline.evaluation.metrics import LSP14_JOINTS

    per_joint = {n: (100.0 if n in LSP14_JOINTS else 1000.0) for n in skeleton.EVAL_JOINT_NAMES}
    row = {"errors_mm": {c: 1.0 for c in tables.COLUMNS}, "per_joint_mm": per_joint, "mpjpe_mm": 5.0, "pa_mpjpe_mm": 4.0}
    rec = {"status": "ok", "index": 0, "case": {"group": "standing", "pose": "p", "subject": 0, "start": 0},
           "rows": {"camera_start": row}, "loop": {"chosen_view": "v", "num_contacts": 0, "legs": {"accepted": 0}}}
    t = tables.episode_table([rec], "standing")
    assert t[0]["all_paper_metric_ci"]["mean"] == pytest.approx(100.0)  # the pelvis, spine, thorax left out
    assert t[0]["mpjpe_paper_metric_mm"] != t[0]["mpjpe_paper_metric_mm"]  # NaN: not recomputable
    s = tables.summarise("robot", {"simulated": [rec]})
    assert s["cases"]["simulated"][0]["all_paper_metric"] == {"camera_start": 100.0}
    assert s["calibration"]["simulated"]["camera_start"] is None


def test_stage_calibration_and_the_figure(tmp_path):
    """A loop stage's samples against the truth, aggregated and drawn."""
    from pipeline.body import skeleton
    from pipeline.evaluation.calibration import summarise_calibration
    from pipeline.evaluation.episodes import stage_calibration
    from pipeline.evaluation.figures import calibration_figure
    from pipeline.loop.closed_loop import Stage

    J = len(skeleton.EVAL_JOINT_NAMES)
    rng = np.random.default_rng(0)
    recs = []
    for k in range(12):
        mode = rng.normal(0.0, 0.3, (J, 3))
        st = Stage("initial", None, mode, np.zeros((5, 3)), np.zeros(5),
                   sample_joints=(mode + 0.03 * rng.normal(size=(32, J, 3))).astype(np.float32))
        recs.append(stage_calibration(st, mode + 0.03 * rng.normal(size=(J, 3))))
    assert stage_calibration(Stage("x", None, np.zeros((J, 3)), np.zeros((5, 3)), np.zeros(5)), np.zeros((J, 3))) is None
    s = summarise_calibration(recs)
    assert 0.6 < s["relative"]["joints"]["z2_mean"] < 1.6
    path = calibration_figure(tmp_path / "cal.png", {"camera (start view)": s}, recs, "test")
    assert path.stat().st_size > 10_000


def test_touch_counts_sort_every_attempt():
    import numpy as np

    from pipeline.evaluation.episodes import touch_counts
    from pipeline.sensing.measurements import TouchContact
    from pipeline.visibility.ground_truth import INSTANCE_IDS

    nan = np.full(3, np.nan)
    pt = np.zeros(3)

    def c(success, reason, what=None, on_map=False):
        return {"contact": TouchContact(success, reason, pt if success else nan, nan, pt, 0.1, None, what),
                "on_map": on_map}

    contacts = [c(False, "IK: out of reach"), c(False, "nothing within reach along the approach (0.20 m)"),
                c(True, "contact", INSTANCE_IDS["human"]), c(True, "contact", INSTANCE_IDS["furniture"], on_map=True),
                c(True, "contact", INSTANCE_IDS["blanket"]), c(True, "contact", None)]
    contacts[2]["backed_off"] = "IK: collision: hand_palm_link with human"  # refused, then felt the person
    assert touch_counts(contacts) == {"attempts": 6, "ik_failures": 1, "misses": 1, "on_map": 1, "on_person": 2,
                                      "other": 1, "backed_off": 1}
    assert touch_counts([]) == {"attempts": 0, "ik_failures": 0, "misses": 0, "on_map": 0, "on_person": 0, "other": 0,
                                "backed_off": 0}
    # the suite's sums and its results.md table
    from pipeline.evaluation import tables

    recs = [{"status": "ok", "loop": {"touch_counts": touch_counts(contacts)}},
            {"status": "ok", "loop": {"touch_counts": touch_counts(contacts[:2])}}, {"status": "failed"}]
    t = tables.touch_summary(recs)
    assert t == {"attempts": 8, "on_person": 2, "on_map": 1, "other": 1, "misses": 2, "ik_failures": 2,
                 "backed_off": 1, "episodes": 2, "episodes_without_contact": 1}
    md = "\n".join(tables._touch_md({"simulated": {"touch": t}}))
    assert "| simulated | 2 | 8 | 2 | 1 | 1 | 2 | 2 | 1 | 25 % | 1 |" in md
