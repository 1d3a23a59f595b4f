"""Property tests: gym.make("lmag/DSSATMaize-v0", ...) with every keyword it takes, and the environment's
lifecycle (step before reset, after the season's end, after close; reset after close), on real DSSAT."""

import warnings

import gymnasium as gym
import numpy as np
import pytest
from conftest import HAVE_DATA
from hypothesis import example, given, settings
from hypothesis import strategies as st
from properties import any_float, anything, assert_finite, check_refusal, outcome

import lmag_core  # noqa: F401  (registers the environment)
from lmag_core.env.baselines import BASELINES
from lmag_core.env.maize import MODES, OBSERVATIONS
from lmag_core.env.rewards import PRESETS
from lmag_core.env.simulator import LOOKAHEADS
from lmag_core.env.sites import WEATHER_MODES, available_sites
from lmag_core.errors import SeasonStateError

ENV_ID = "lmag/DSSATMaize-v0"
SITES = available_sites() if HAVE_DATA else ["florida"]  # the data sites need LMAG_DSSAT_DATA


def either(valid, other=anything):
    """A keyword's value: one the library lists as valid, or anything at all."""
    return st.one_of(valid, other)


KEYWORDS = {
    "site": either(st.sampled_from(SITES)),
    "weather": either(st.sampled_from([*WEATHER_MODES, None])),
    "mode": either(st.sampled_from(MODES)),
    "reward": either(st.sampled_from(list(PRESETS)), st.lists(any_float, min_size=3, max_size=4)),
    "action_format": either(st.sampled_from(["discrete", "dict"])),
    "baseline": either(st.sampled_from([*BASELINES, None])),
    "n_cap_kg_ha": either(st.floats(0, 1e4), any_float),
    "irrigation_cap_mm": either(st.floats(0, 2e3), any_float),
    "start_offset_days": either(st.integers(-3, 400)),
    "years": either(st.lists(st.integers(1950, 2030), min_size=1, max_size=3)),
    "lookahead": either(st.sampled_from(LOOKAHEADS)),
    "timeout_s": either(st.floats(0, 120), any_float),
    "observation": either(st.sampled_from(OBSERVATIONS)),
    "render_mode": either(st.sampled_from(["ansi", None])),
}
# mostly one bad keyword at a time (refused before DSSAT runs: cheap), now and then a whole valid set
kwargs_strategy = st.fixed_dictionaries({}, optional=KEYWORDS)


def play(env, rng: np.random.Generator, days: int) -> None:
    """reset and ``days`` steps of random actions; every number finite."""
    obs, info = env.reset(seed=int(rng.integers(0, 2**31)))
    assert_finite(obs, "obs")
    assert_finite(info, "info")
    env.action_space.seed(int(rng.integers(0, 2**31)))
    for _ in range(days):
        obs, reward, terminated, truncated, info = env.step(env.action_space.sample())
        assert_finite((obs, reward, info))
        if terminated:
            break
    text = env.render()
    assert text is None or isinstance(text, str)


@settings(max_examples=80)
@given(kwargs=kwargs_strategy)
@example(kwargs={"site": "florida", "weather": "generated", "mode": "fertilization", "reward": [0.2, 1.0, 0.5],
                 "action_format": "dict", "start_offset_days": 28, "observation": "vector", "render_mode": "ansi"})
def test_make_with_any_keywords_works_or_refuses_in_one_line(kwargs):
    with warnings.catch_warnings():
        warnings.simplefilter("ignore")  # data warnings, immature seasons: not what is tested here
        env = outcome(lambda: gym.make(ENV_ID, **kwargs), *kwargs.values(), about=tuple(kwargs))
        if env is None:
            return
        try:
            play(env, np.random.default_rng(0), days=3)
        finally:
            env.close()


OPERATIONS = st.lists(st.one_of(
    st.just(("reset",)), st.tuples(st.just("step"), st.one_of(st.integers(0, 24), st.integers(), anything)),
    st.just(("finish",)), st.just(("close",)), st.just(("render",))), min_size=1, max_size=7)


@pytest.fixture(scope="module")
def quiet():
    with warnings.catch_warnings():
        warnings.simplefilter("ignore")
        yield


@settings(max_examples=25)
@given(operations=OPERATIONS)
def test_lifecycle_in_any_order_works_or_says_what_to_call(quiet, operations):
    env = gym.make(ENV_ID)
    state = "new"  # new, open, over, closed: what the environment must allow next
    try:
        for op, *args in operations:
            if op == "reset":
                obs, info = env.reset(seed=0)
                assert_finite((obs, info))
                state = "open"
            elif op == "step" or op == "finish":
                action, before = (args[0] if op == "step" else 0), state
                try:
                    while True:
                        obs, reward, terminated, _, info = env.step(action)
                        assert_finite((obs, reward, info))
                        if terminated:
                            state = "over"
                        if op == "step" or terminated:
                            break
                except SeasonStateError as err:
                    assert before != "open", f"a season under way refused a step: {err}"
                    check_refusal(err, about=("reset",))
                    continue
                assert before == "open", f"step allowed in state {before}"
            elif op == "close":
                env.close()
                state = "closed"
            else:
                assert env.render() is None  # render_mode None
    except lmag_core.InvalidActionError as err:
        check_refusal(err, args[0])
    finally:
        env.close()


amounts = st.one_of(st.floats(0, 200), any_float, st.integers(-10, 10**6), anything)
dict_actions = st.one_of(st.fixed_dictionaries({"anfer": st.one_of(amounts, st.lists(amounts, max_size=2)),
                                                "amir": st.one_of(amounts, st.lists(amounts, max_size=2))}), anything)


@settings(max_examples=25)  # each applied amount is a DSSAT run
@given(actions=st.lists(dict_actions, min_size=1, max_size=4))
def test_dict_actions_of_any_amounts_are_applied_or_refused(quiet, actions):
    env = gym.make(ENV_ID, action_format="dict", n_cap_kg_ha=1e9, irrigation_cap_mm=1e9)  # no cap hides an amount
    try:
        env.reset(seed=0)
        for action in actions:
            try:
                obs, reward, terminated, _, info = env.step(action)
            except lmag_core.InvalidActionError as err:
                check_refusal(err, action)
                continue
            assert_finite((obs, reward, info))
            assert 0 <= info["n_kg_ha"] <= 200 and 0 <= info["irrigation_mm"] <= 200  # what DSSAT was given
    finally:
        env.close()
