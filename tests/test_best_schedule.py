"""The live best schedule (lmag_core.policies.best_schedule) and its lab action, on the real DSSAT."""

from __future__ import annotations

import time

import pandas as pd
import pytest

from lab import RewardWeightsWidget
from lab.best_schedule import BestScheduleAction
from lmag_core.errors import ConfigError, InvalidWeightsError, LmagError
from lmag_core.policies.best_schedule import clear_cache, find_best_schedule, warm_starts
from lmag_core.policies.schedule import evaluate_schedule

WEIGHTS = "0.2,1.0,0.5,2.0"


@pytest.fixture(autouse=True)
def _fresh_cache():
    clear_cache()
    yield
    clear_cache()


def test_live_search_beats_every_warm_start_and_keeps_to_its_time_budget():
    calls = []
    result = find_best_schedule("florida-1982", WEIGHTS, time_budget_s=3, progress=lambda n, best: calls.append((n, best)))
    assert 2.5 <= result.wall_s < 6 and not result.cancelled
    assert [n for n, _ in calls] == list(range(1, len(calls) + 1))  # one call per evaluation
    assert all(a[1] <= b[1] for a, b in zip(calls, calls[1:], strict=False))  # the best so far never drops
    starts = max(evaluate_schedule(s.events, "florida-1982", WEIGHTS).returns["return"]
                 for s in warm_starts("florida-1982"))
    assert result.season_return >= starts
    again = evaluate_schedule(result.schedule)  # the schedule found gives the return it reports
    assert again.returns["return"] == pytest.approx(result.season_return)
    assert result.seconds_to(result.season_return) is not None


def test_a_repeated_question_answers_from_the_cache_and_a_cancelled_one_continues():
    first = find_best_schedule("florida-1982", WEIGHTS, time_budget_s=30, progress=lambda n, best: n >= 5)
    assert first.cancelled and first.evaluations == 5  # cancelled: the best of five kept
    second = find_best_schedule("florida-1982", WEIGHTS, time_budget_s=1.5)
    assert not second.cached and second.evaluations > first.evaluations  # continued from the cancelled one
    assert second.season_return >= first.season_return
    started = time.perf_counter()
    third = find_best_schedule("florida-1982", "0.2, 1, 0.5, 2", time_budget_s=60)  # the same weights
    assert third.cached and time.perf_counter() - started < 0.5
    assert third.schedule == second.schedule
    preset = find_best_schedule("florida-1982", "0.2,1,1,5", time_budget_s=0.5)  # RF5's weights
    assert preset.schedule.reward == "RF5"


@pytest.mark.parametrize("kwargs, match", [
    ({"time_budget_s": 0}, "time_budget_s=0 must be a positive number"),
    ({"time_budget_s": float("nan")}, "time_budget_s=nan"),
    ({"progress": 3}, "progress=3 must be a function"),
    ({"weather": "historical"}, "not 'historical'"),
])
def test_bad_input_is_refused_in_one_line(kwargs, match):
    with pytest.raises(ConfigError, match=match):
        find_best_schedule("florida-1982", WEIGHTS, **kwargs)


def test_bad_weights_are_refused():
    with pytest.raises(InvalidWeightsError, match="negative"):
        find_best_schedule("florida-1982", "0.2,-1,0.5", time_budget_s=1)


def test_the_action_searches_in_the_background_draws_the_timeline_and_adds_a_row():
    weights = RewardWeightsWidget("RF1")
    assert weights.on_apply_text(WEIGHTS)
    table = pd.DataFrame([{"policy": "florida-guideline", "custom": 1.0}])
    action = BestScheduleAction(weights, "florida-1982", time_budget_s=20, table=table, return_column="custom")
    assert action.on_run() is not None and action.running  # the cell returns while the search runs
    assert action.on_run() is None  # one search at a time
    time.sleep(1.0)
    action.on_cancel()
    result = action.wait(60)
    assert action.error is None and result.cancelled and result.wall_s < 10
    assert list(action.timeline.data[0].x) == [e.dap for e in result.schedule.events if e.n_kg_ha]
    assert sum(action.timeline.data[1].y) == result.schedule.irrigation_mm > 0
    assert list(action.table["policy"]) == ["florida-guideline", f"best schedule {result.schedule.reward}"]
    assert action.table["custom"].iloc[1] == pytest.approx(result.season_return)
    assert "cancelled" in action.status.value and not action.run_button.disabled
    weights.set_weights("RF5")  # a second question: its row's `custom` is still under the table's weights
    fixed = BestScheduleAction(weights, "florida-1982", time_budget_s=1, table=table, return_column="custom",
                               table_weights=WEIGHTS)
    fixed.on_run()
    rf5 = fixed.wait(60)
    assert rf5.schedule.reward == "RF5"
    row = fixed.table.iloc[-1]
    assert row["RF5"] == pytest.approx(rf5.season_return)
    assert row["custom"] == pytest.approx(evaluate_schedule(rf5.schedule.events, "florida-1982", WEIGHTS)
                                          .returns["return"])


def test_the_action_refuses_a_bad_budget_site_or_weather():
    with pytest.raises(ConfigError, match="time_budget_s=-1"):
        BestScheduleAction(RewardWeightsWidget("RF1"), time_budget_s=-1)
    with pytest.raises(ConfigError, match="not 'historical'"):
        BestScheduleAction(RewardWeightsWidget("RF1"), "florida-1982", weather="historical")
    with pytest.raises(LmagError, match="nowhere"):
        BestScheduleAction(RewardWeightsWidget("RF1"), "nowhere")
