"""Two seasons side by side (lab/two_seasons.py) and the training monitor's greedy curve and reference lines."""

from __future__ import annotations

import json

import pytest

from lab import PolicyComparison, TrainingMonitor
from lab.two_seasons import PANELS, compare_seasons
from lmag_core.errors import ConfigError
from lmag_core.policies.best_schedule import training_references
from lmag_core.policies.schedule import load_schedule


def test_two_policies_on_one_season_by_day_after_planting():
    schedule = load_schedule("schedule:florida-1982/RF1")
    fig = compare_seasons("florida-guideline", "schedule:florida-1982/RF1", "florida-1982", weights="RF1")
    assert len(fig.data) == 2 * len(PANELS)
    guideline, found = fig.data[:len(PANELS)], fig.data[len(PANELS):]
    n_days = [int(x) for x, y in zip(found[0].x, found[0].y, strict=True) if y > 0]
    assert n_days == [e.dap for e in schedule.events if e.n_kg_ha]  # the schedule's N events, on their dap
    assert sum(found[1].y) == pytest.approx(schedule.irrigation_mm)
    assert found[-1].y[-1] == pytest.approx(schedule.outcome.season_return, abs=0.05)  # cumulative reward
    assert guideline[-1].y[-1] < found[-1].y[-1]  # what the schedule gained over the guideline, under RF1
    assert "florida-guideline: 1,051.6" in fig.layout.title.text


def test_policy_comparison_draws_two_of_its_policies_side_by_side():
    pc = PolicyComparison(site="florida-1982", policies=["florida-guideline", "null"])
    fig = pc.side_by_side("florida-guideline", "null", weights="0.2,1,0.5,2")
    assert [t.name for t in fig.data[::len(PANELS)]] == ["florida-guideline", "null"]
    assert sum(fig.data[len(PANELS)].y) == 0  # the null policy applies no nitrogen


def test_only_two_policies():
    from lab.two_seasons import season_frames

    with pytest.raises(ConfigError, match="compare two policies, got 1"):
        season_frames({"a": "null"})


def test_monitor_draws_the_greedy_curve_and_the_reference_lines(tmp_path):
    run = tmp_path / "run"
    run.mkdir()
    (run / "episodes.jsonl").write_text("".join(json.dumps({"episode": i, "return": -100.0 + 50 * i, "epsilon": 0.5,
                                                            "yield_kg_ha": 5000.0}) + "\n" for i in range(10)))
    (run / "evaluations.jsonl").write_text("".join(json.dumps({"episodes_done": n, "elapsed_s": 6.0 * n,
                                                               "return": r}) + "\n"
                                                   for n, r in ((5, 900.0), (10, 1100.0))))
    references = training_references("florida-1982", "RF1")
    assert references["best schedule"] == load_schedule("schedule:florida-1982/RF1").outcome.season_return
    baseline = references["florida-guideline (baseline)"]
    assert baseline == pytest.approx(1051.6, abs=0.1)
    monitor = TrainingMonitor(run, references=references)
    assert list(monitor.figure.data[3].y) == [900.0, 1100.0] and list(monitor.figure.data[3].x) == [4, 9]
    assert sorted(s.y0 for s in monitor.figure.layout.shapes) == sorted(references.values())
    assert monitor.first_above(baseline)["episodes_done"] == 10
    assert monitor.first_above(references["best schedule"]) is None


def test_monitor_refuses_references_that_are_not_returns():
    with pytest.raises(ConfigError, match="references=.*must be a dict of label: return"):
        TrainingMonitor(references={"baseline": "high"})
