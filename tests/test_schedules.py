"""Open-loop schedules: the data, one DSSAT run = stepping the env, the search, ``lmag optimise``, shipped ones."""

import json
import os
import signal

import pytest
from conftest import needs_data

from lmag_core.cli import main
from lmag_core.env.maize import DSSATMaizeEnv
from lmag_core.env.play import play_season
from lmag_core.errors import ConfigError
from lmag_core.evaluation import evaluate
from lmag_core.policies.catalog import load_policy
from lmag_core.policies.schedule import (
    Event,
    Outcome,
    Schedule,
    ScheduleEvaluator,
    SchedulePolicy,
    SearchRecord,
    evaluate_schedule,
    load_schedule,
    shipped_schedules,
)
from lmag_core.policies.schedule_search import optimise

# N and water on one day, an event on the first day after planting, one after maturity (never applied)
EVENTS = (Event(1, 40.0, 6.0), Event(20, 80.0, 0.0), Event(35, 0.0, 24.0), Event(45, 40.0, 12.0),
          Event(60, 40.0, 0.0), Event(200, 40.0, 24.0))
TALLY = ("n_kg_ha", "irrigation_mm", "yield_kg_ha", "leaching_kg_ha", "RF1", "RF2", "RF3", "RF4", "RF5",
         "return", "steps")


def test_schedule_json_round_trip(tmp_path):
    schedule = Schedule("florida-1982", "RF1", EVENTS[:3], "fixed", None,
                        Outcome(1500.5, 120.0, 30.0, 11000.0, 12.5),
                        SearchRecord("random+local", 100, 100, 3, 4.5, "abc123"))
    path = schedule.to_json(tmp_path / "s.json")
    data = json.loads(path.read_text())
    assert data["format_version"] == 1 and data["events"][0] == {"dap": 1, "n_kg_ha": 40.0, "irrigation_mm": 6.0}
    assert Schedule.from_json(path) == schedule
    assert schedule.n_kg_ha == 120.0 and schedule.irrigation_mm == 30.0
    assert schedule.describe() == "dap 1: N 40 W 6; dap 20: N 80; dap 35: W 24"


GOOD = {"site": "florida-1982", "reward": "RF1", "events": [{"dap": 5, "n_kg_ha": 40.0}]}


@pytest.mark.parametrize("change, message", [
    ({"events": [{"dap": 0, "n_kg_ha": 40.0}]}, "Event.dap=0: events fall on days after planting 1..300"),
    ({"events": [{"dap": 5, "n_kg_ha": 50.0}]}, "n_kg_ha=50 is not on the action grid; use one of 0/40/80/120/160"),
    ({"events": [{"dap": 5, "irrigation_mm": 10.0}]}, "irrigation_mm=10 is not on the action grid; use one of 0/6/"),
    ({"events": [{"dap": 5}]}, "Event(dap=5) applies nothing; drop it"),
    ({"events": [{"dap": 5, "n_kg_ha": 40.0}, {"dap": 5, "irrigation_mm": 6.0}]}, "two events on dap 5; merge"),
    ({"events": [{"dap": 9, "n_kg_ha": 40.0}, {"dap": 5, "irrigation_mm": 6.0}]}, "not in increasing dap"),
    ({"events": [[5, 40.0, 0.0]]}, "Schedule.events[0] must be a Event or a dict of its fields"),
    ({"site": "atlantis"}, "Schedule.site='atlantis' is not a site; use one of"),
    ({"reward": "RF9"}, "unknown reward preset 'RF9'"),
    ({"weather": "sunny"}, "Schedule.weather='sunny'; use one of fixed"),
    ({"evnets": []}, "unknown Schedule keys: evnets"),
])
def test_bad_schedules_say_what_is_wrong(change, message):
    with pytest.raises(ConfigError) as err:
        Schedule.from_dict({**GOOD, **change})
    assert message in str(err.value) and "\n" not in str(err.value)


def test_unknown_schedule_names_and_files_say_what_exists(tmp_path):
    with pytest.raises(ConfigError, match="no shipped schedule 'schedule:mars/RF1'; shipped: schedule:florida-1982/RF1"):
        load_policy("schedule:mars/RF1")
    with pytest.raises(FileNotFoundError, match="give a schedule's .json file"):
        load_policy(tmp_path / "missing.json")
    (tmp_path / "bad.json").write_text("{not json")
    with pytest.raises(ConfigError, match="bad.json: not a readable Schedule JSON file"):
        load_policy(tmp_path / "bad.json")


def stepped_and_one_run(site, start_offset_days=0, reward="RF1"):
    """The season of EVENTS stepped day by day in the env by SchedulePolicy, and as one DSSAT run."""
    schedule = Schedule(site, reward, EVENTS, "generated" if site == "florida" else "fixed")
    env = DSSATMaizeEnv(site=site, action_format="dict", start_offset_days=start_offset_days)
    try:
        stepped = play_season(SchedulePolicy(schedule), env, seed=0, reward=reward)
        setting = env.simulator.setting  # the env's weather seed (generated weather)
    finally:
        env.close()
    with ScheduleEvaluator(site, reward, start_offset_days=start_offset_days,
                           weather_seed=setting.seed) as evaluator:
        one_run = evaluator.evaluate(schedule).row()
        unmanaged = evaluator.evaluate([]).row()
        assert evaluator.runs == 2
    return stepped, one_run, unmanaged


def assert_same_tally(stepped, one_run, unmanaged):
    assert {k: stepped[k] for k in TALLY} == {k: one_run[k] for k in TALLY}
    assert one_run["dssat_runs"] == 1 < stepped["dssat_runs"]
    assert one_run["n_kg_ha"] == 200.0 and one_run["irrigation_mm"] == 42.0  # dap 200 is after harvest
    assert one_run["yield_kg_ha"] != unmanaged["yield_kg_ha"]  # the events were applied: the season differs


def test_one_run_equals_stepping_the_env_embedded_site():
    assert_same_tally(*stepped_and_one_run("florida"))


@needs_data
@pytest.mark.parametrize("site, start_offset_days", [("florida-1982", 0), ("florida-1982", 5), ("zaragoza-1995", 0)])
def test_one_run_equals_stepping_the_env(site, start_offset_days):
    """The key check of the search: a schedule's one-run season is the env's, to the last digit."""
    assert_same_tally(*stepped_and_one_run(site, start_offset_days, reward="RF5"))


def test_evaluate_schedule_takes_tuples_and_applies_the_caps():
    capped = evaluate_schedule([(10, 160.0, 0.0), (20, 160.0, 0.0), (30, 40.0, 0.0)], "florida",
                               n_cap_kg_ha=330.0)
    assert capped.n_kg_ha == 320.0  # 160 + 160; the third would pass the cap (as in the env: not applied)


def test_tiny_search_is_deterministic_and_keeps_its_best():
    lines = []
    first = optimise("florida", "RF1", budget=20, seed=0, progress=lines.append)
    again = optimise("florida", "RF1", budget=20, seed=0, progress=None)
    other = optimise("florida", "RF1", budget=20, seed=1, progress=None)
    assert first.schedule.events == again.schedule.events and first.history == again.history
    assert other.history != first.history  # the seed draws the schedules
    found = first.schedule
    assert len(first.history) == found.search.evaluations == 20 and found.search.seed == 0
    assert found.outcome.season_return == max(first.history) >= first.history[0]  # never worse than the first
    assert found.weather == "generated" and found.weather_seed == 2150  # the one WGEN weather it was found on
    assert found.outcome.season_return == evaluate_schedule(found).returns["return"]
    assert lines and lines[-1].startswith("optimise florida RF1: 20/20 evaluations, best ")
    assert found.search.commit != "" and not found.search.interrupted


def test_ctrl_c_ends_the_search_with_the_best_so_far():
    calls = []

    def interrupt_on_third_line(line):
        calls.append(line)
        if len(calls) == 3:
            os.kill(os.getpid(), signal.SIGINT)  # what Ctrl-C sends

    before = signal.getsignal(signal.SIGINT)
    result = optimise("florida", "RF1", budget=500, seed=0, progress=interrupt_on_third_line)
    assert result.schedule.search.interrupted and len(result.history) < 500
    assert result.schedule.outcome.season_return == max(result.history)
    assert calls[-1].startswith("interrupted after ")
    assert signal.getsignal(signal.SIGINT) is before  # the caller's handler is put back


@needs_data
def test_lmag_optimise_writes_a_schedule_that_evaluate_plays(tmp_path, capsys):
    shipped = load_schedule("schedule:zaragoza-1995/RF1")
    assert main(["optimise", "--site", "zaragoza-1995", "--budget", "3", "--out", f"{tmp_path}/found/",
                 "--start", "schedule:zaragoza-1995/RF1", "--quiet"]) == 0
    out = capsys.readouterr().out
    assert "| zaragoza-1995 | RF1 |" in out and "wrote " in out
    schedule = load_schedule(tmp_path / "found")  # a folder holding schedule.json
    assert schedule.search.budget == 3 and schedule.weather == "fixed" and schedule.weather_seed is None
    assert schedule.search.start == ("schedule:zaragoza-1995/RF1",)  # evaluated first: never worse than it
    assert schedule.outcome.season_return >= shipped.outcome.season_return
    policy = load_policy(tmp_path / "found" / "schedule.json")
    assert isinstance(policy, SchedulePolicy) and policy.schedule == schedule
    assert main(["evaluate", "--policy", str(tmp_path / "found"), "--reward", "RF1"]) == 0  # on its own site
    assert f"{schedule.outcome.season_return:.1f}" in capsys.readouterr().out


@pytest.mark.parametrize("args, message", [
    (["optimise", "--site", "atlantis"], "unknown site 'atlantis'"),
    (["optimise", "--reward", "RF9"], "unknown reward preset"),
    (["optimise", "--budget", "0"], "--budget must be a positive number"),
    (["optimise", "--out", "found.txt"], "give a .json file (e.g. found.txt.json) or a folder"),
    (["optimise", "--site", "zaragoza-1995", "--weather", "generated"], "offers weather fixed, not 'generated'"),
    (["optimise", "--weather", "historical"], "runs on one season's weather: use weather 'fixed'"),
    (["evaluate", "--policy", "schedule:mars/RF1"], "no shipped schedule 'schedule:mars/RF1'"),
    (["optimise", "--start", "schedule:mars/RF1"], "no shipped schedule 'schedule:mars/RF1'"),
])
def test_bad_optimise_arguments_exit_2(args, message, capsys):
    with pytest.raises(SystemExit) as exit_info:
        main(args)
    assert exit_info.value.code == 2
    assert message in capsys.readouterr().err


def test_optimise_refuses_to_overwrite(tmp_path, capsys):
    (tmp_path / "s.json").write_text("{}")
    with pytest.raises(SystemExit) as exit_info:
        main(["optimise", "--site", "florida", "--out", str(tmp_path / "s.json")])
    assert exit_info.value.code == 2 and "exists; give another file" in capsys.readouterr().err


@needs_data
def test_shipped_schedules_load_by_name_and_reproduce_their_return():
    names = shipped_schedules()
    assert {"schedule:florida-1982/RF1", "schedule:zaragoza-1995/RF1"} <= set(names)
    returns = {}  # site -> reward -> the returns of its schedule under every preset
    for name in names:
        policy = load_policy(name)
        schedule = policy.schedule
        assert isinstance(policy, SchedulePolicy) and policy.name == name == schedule.name
        assert schedule.search.budget >= schedule.search.evaluations > 0 and schedule.search.commit
        totals = evaluate_schedule(schedule, schedule.site, schedule.reward, schedule.weather)
        assert totals.returns["return"] == pytest.approx(schedule.outcome.season_return, rel=1e-6), name
        assert (totals.n_kg_ha, totals.irrigation_mm) == (schedule.outcome.n_kg_ha, schedule.outcome.irrigation_mm)
        returns.setdefault(schedule.site, {})[schedule.reward] = totals.returns
    for site, by_reward in returns.items():  # a reference no sibling beats under its own reward
        for reward, own in by_reward.items():
            best_other = max(other[reward] for other in by_reward.values())
            assert own[reward] >= best_other - 1e-9, f"schedule:{site}/{reward} is beaten by a sibling"
    # and played day by day in the env, by name, as `lmag evaluate --policy schedule:...` does
    best = load_schedule("schedule:florida-1982/RF1")
    result = evaluate("schedule:florida-1982/RF1", site="florida-1982", reward="RF1")
    assert result.episodes.loc[0, "return"] == pytest.approx(best.outcome.season_return, rel=1e-6)
