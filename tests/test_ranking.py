"""One ranking rule (regpipe/bench/ranking.py) for every table of a report, on hand-made summary rows and records."""

import pytest

from regpipe.bench.ranking import RankingRule
from regpipe.bench.report import best_pipelines
from regpipe.bench.summary import summarise
from regpipe.record import RunRecord


def row(pipeline, problem="p", success=1.0, error=0.1, to_success=1.0, total=2.0, trials=3):
    return {"problem": problem, "pipeline": pipeline, "trials": trials, "success_rate": success,
            "rotation_error_deg_median": error, "time_to_success_s_median": to_success, "total_s_median": total}


RULE = RankingRule.for_threshold(1.0)  # tolerance 0.1 deg


def test_more_success_ranks_first_whatever_the_time():
    """The quick sweep's contradiction: icp-plane succeeding on every trial 'won 0 of 3' against a pipeline at 33%
    that crossed the threshold sooner."""
    rows = [row("voxel-2mm", problem=p, success=1 / 3, error=2.0, to_success=0.1) for p in "abc"]
    rows += [row("icp-plane", problem=p, success=1.0, error=0.065, to_success=1.5) for p in "abc"]
    best = RULE.best(rows)
    assert {b["pipeline"] for b in best.values()} == {"icp-plane"}
    assert [r["pipeline"] for r in RULE.order(rows)][:3] == ["icp-plane"] * 3


def test_at_equal_success_the_lower_error_wins_unless_within_the_tolerance():
    """bun045: random-half at 0.992 deg crossed the 1 deg limit 0.5 s sooner than icp-plane at 0.065 deg."""
    rows = [row("random-half", error=0.992, to_success=1.0), row("icp-plane", error=0.065, to_success=1.5)]
    assert RULE.best(rows)["p"]["pipeline"] == "icp-plane"
    # errors in the same 0.1 deg step count as equal: then the faster wins
    close = [row("slow", error=0.061, to_success=1.5), row("fast", error=0.065, to_success=1.0)]
    assert RULE.best(close)["p"]["pipeline"] == "fast"
    assert RankingRule(error_tolerance_deg=0.001).best(close)["p"]["pipeline"] == "slow"


def test_without_a_success_the_total_time_decides_after_those_with_one():
    rows = [row("none-fast", success=0.0, error=5.0, to_success=None, total=0.1),
            row("none-slow", success=0.0, error=5.0, to_success=None, total=3.0),
            row("some", success=0.0, error=5.0, to_success=2.0, total=9.0)]
    assert [r["pipeline"] for r in RULE.order(rows)] == ["some", "none-fast", "none-slow"]


def test_the_report_uses_the_same_rule():
    rows = [row("random-half", error=0.992, to_success=1.0), row("icp-plane", error=0.065, to_success=1.5)]
    assert best_pipelines(rows)["p"]["pipeline"] == "icp-plane"
    assert "success rate" in RULE.describe() and "0.1 deg" in RULE.describe()
    with pytest.raises(ValueError):
        RankingRule(error_tolerance_deg=0.0)


def record(trial, success, total, register, accuracy):
    return RunRecord.from_dict({
        "problem": "p", "pipeline": "lloyd-half-warm", "trial": trial, "status": "ok", "success": success,
        "rotation_error_deg": 0.5 if success else 3.0, "translation_error_rel": 0.001, "iterations": 5,
        "time_to_accuracy_s": accuracy,
        "timings": {"sample_s": total - register, "index_build_s": 0.0, "register_s": register, "total_s": total},
        "history": []})


def test_time_to_success_and_total_time_are_over_the_same_trials():
    """lloyd-half-warm: median time to success 9.61 s above its median total time 8.55 s, the first over the
    successful trials, the second over all; the total beside it is now over the same trials."""
    records = [record(0, True, 10.0, 4.0, 3.5), record(1, True, 11.0, 4.0, 3.9),
               record(2, False, 5.0, 4.0, None), record(3, False, 5.5, 4.0, None), record(4, False, 6.0, 4.0, None)]
    (summary,) = summarise(records)
    assert summary["time_to_success_s_median"] == pytest.approx((9.5 + 10.9) / 2)
    assert summary["total_s_median"] == pytest.approx(6.0)  # all finished trials: below the time to success
    assert summary["success_total_s_median"] == pytest.approx(10.5)  # the same trials: never below it
    assert summary["success_total_s_median"] >= summary["time_to_success_s_median"]
