"""Property tests: Season (lmag_core.season) with any constructor arguments, and any sequence of its handlers
(step with any override, run any number of days, rewards of any day under any weights, reset any seed, any
policy), on real DSSAT."""

import warnings

import pandas as pd
import pytest
from conftest import HAVE_DATA
from hypothesis import example, given, settings
from hypothesis import strategies as st
from properties import any_float, anything, assert_finite, check_refusal, outcome

from lmag_core.env.baselines import BASELINES
from lmag_core.env.policy import MANUAL
from lmag_core.env.rewards import PRESETS
from lmag_core.env.sites import WEATHER_MODES, available_sites
from lmag_core.errors import LmagError
from lmag_core.season import Season

SITES = available_sites() if HAVE_DATA else ["florida"]
policies = st.one_of(st.sampled_from([*BASELINES, MANUAL]), st.text(max_size=10), anything)
weights = st.one_of(st.sampled_from(list(PRESETS)), st.lists(any_float, min_size=3, max_size=4), anything)
seeds = st.one_of(st.integers(0, 2**31 - 1), st.integers(), anything)


@pytest.fixture(scope="module", autouse=True)
def quiet():
    with warnings.catch_warnings():
        warnings.simplefilter("ignore")  # immature seasons, data-file notes: not what is tested here
        yield


def check_season(season: Season) -> None:
    """What a Season shows is finite: today's record, its frame, its summary (yield only once harvested)."""
    assert_finite(season.history[-1].obs, "obs")
    assert_finite(season.cumulative_reward(), "cumulative reward")
    frame = season.frame()
    numeric = frame.drop(columns=["date"]).to_numpy(dtype=float)
    assert pd.notna(numeric).all() and abs(numeric).max() < float("inf")
    summary = season.summary()
    if not season.terminated:
        summary.pop("yield_kg_ha")  # NaN by design until harvest: no yield yet (documented in Season.summary)
    assert_finite(summary, "summary")


@settings(max_examples=40)
@given(site=st.one_of(st.sampled_from(SITES), anything), weather=st.one_of(st.sampled_from([*WEATHER_MODES, None]), anything),
       seed=seeds, policy=policies, weights=weights)
@example(site="florida", weather=None, seed=3, policy=MANUAL, weights=[0.2, 1.0, 1.0, 5.0])
@example(site="florida", weather="generated", seed=0, policy="null", weights="rf5")
def test_season_with_any_arguments_works_or_refuses(site, weather, seed, policy, weights):
    season = outcome(lambda: Season(site=site, weather=weather, seed=seed, policy=policy, weights=weights),
                     site, weather, seed, policy, weights)
    if season is not None:
        try:
            season.run(3)
            check_season(season)
        finally:
            season.close()


@pytest.fixture(scope="module")
def season():
    s = Season(site="florida", policy="florida-guideline")
    yield s
    s.close()


days = st.one_of(st.integers(-3, 40), st.none(), anything)
amounts = st.one_of(st.floats(0, 200), any_float, st.integers(-5, 300), anything)
OPERATIONS = st.lists(st.one_of(
    st.tuples(st.just("step"), st.one_of(st.none(), st.tuples(amounts, amounts), st.lists(amounts, max_size=3), anything)),
    st.tuples(st.just("run"), days),
    st.tuples(st.just("reward"), weights, days),
    st.tuples(st.just("frame"), weights),
    st.tuples(st.just("summary"), st.one_of(st.none(), st.dictionaries(st.text(max_size=3), weights, max_size=2), anything)),
    st.tuples(st.just("reset"), seeds),
    st.tuples(st.just("policy"), policies),
), min_size=1, max_size=6)


def apply(season: Season, op: str, args: list):
    """One handler call of the operations list."""
    if op == "step":
        return season.step(args[0])
    if op == "run":
        return season.run(args[0])
    if op == "reward":
        return season.cumulative_reward(args[0], args[1])
    if op == "frame":
        return season.frame(args[0])
    if op == "summary":
        return season.summary(args[0])
    if op == "reset":
        return season.reset(args[0])
    return season.set_policy(args[0])


@settings(max_examples=30)
@given(operations=OPERATIONS)
def test_season_handlers_in_any_order_work_or_refuse(season, operations):
    season.set_policy("florida-guideline")
    season.reset(seed=0)
    for op, *args in operations:
        try:
            result = apply(season, op, args)
        except LmagError as err:
            check_refusal(err, *args, about=("season is over",))
            continue
        if op == "reward":
            assert_finite(result)
        check_season(season)
