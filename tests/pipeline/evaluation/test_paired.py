"""pipeline.evaluation.paired: AM − RM case by case, on hand-made records whose answer is known."""
import pytest

from pipeline.evaluation.paired import below_zero, paired_table, rule_means, rules_of


def _row(mm):
    return {"mpjpe_mm": mm, "mpjpe_paper_mm": mm + 1.0}


def _rec(i, am, rm, other=None, found=True):
    rec = {"status": "ok", "index": i, "am_rule": "information", "detection": {"person_found": found},
           "rows": {"AM+SF": {"5": _row(am)}, "RM+SF": {"5": _row(rm)}, "AM+CS": {"5": _row(am)},
                    "RM+CS": {"5": _row(rm)}}}
    if other is not None:
        rec["rows_by_rule"] = {"argmax": {"AM+SF": {"5": _row(other)}, "AM+CS": {"5": _row(other)}}}
    return rec


def test_paired_differences_per_rule_and_subset():
    recs = [_rec(0, 90, 100, 110), _rec(1, 80, 95, 96), _rec(2, 70, 72, 60, found=False), _rec(3, 50, 58, 40)]
    assert rules_of(recs) == ("information", "argmax")
    rows = paired_table(recs, (5,))
    by = {(r["rule"], r["fusion"], r["subset"]): r for r in rows}
    det = by[("information", "SF", "detected")]
    assert det["cases"] == 3 and det["mean_mm"] == pytest.approx((-10 - 15 - 8) / 3) and det["am_better"] == 3
    assert det["hi_mm"] < 0 and below_zero(rows, "information", (5,))
    allc = by[("argmax", "SF", "all")]
    assert allc["cases"] == 4 and allc["mean_mm"] == pytest.approx((10 + 1 - 12 - 18) / 4) and allc["am_better"] == 2
    assert not below_zero(rows, "argmax", (5,), subset="all")
    assert by[("information", "SF", "all")]["mean_paper_mm"] == pytest.approx(by[("information", "SF", "all")]["mean_mm"])
    means = {(r["rule"], r["method"]): r["mpjpe_mm"] for r in rule_means(recs, (5,))}
    assert means[("argmax", "AM+SF")] == pytest.approx((110 + 96 + 60 + 40) / 4)


def test_records_without_a_rule_take_the_runs_rule():
    rec = _rec(0, 90, 100)
    del rec["am_rule"]
    rows = paired_table([rec, _rec(1, 80, 90) | {"am_rule": None}], (5,), primary="argmax")
    assert {r["rule"] for r in rows} == {"argmax"} and rows[0]["cases"] == 2
    assert not below_zero(rows, "argmax", (3, 5))  # no n = 3 rows: not shown below zero
