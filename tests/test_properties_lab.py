"""Property tests: the lab's SeasonStepper and PolicyComparison with any constructor arguments and any handler
calls (day numbers, labels, agents, metrics): they work with finite numbers shown, or refuse in one line, and
never leak a widget's TraitError or clamp a value silently."""

import math
import warnings

import pytest
from hypothesis import example, given, settings
from hypothesis import strategies as st
from properties import anything, check_refusal, outcome

pytest.importorskip("ipywidgets")

from lab.policy_comparison import PolicyComparison  # noqa: E402
from lab.season_stepper import SeasonStepper  # noqa: E402
from lmag_core.env.baselines import BASELINES  # noqa: E402
from lmag_core.env.play import METRICS  # noqa: E402
from lmag_core.env.policy import MANUAL  # noqa: E402
from lmag_core.env.rewards import PRESETS  # noqa: E402
from lmag_core.env.sites import WEATHER_MODES, available_sites  # noqa: E402
from lmag_core.errors import LmagError  # noqa: E402

sites = st.one_of(st.just("florida"), st.sampled_from(available_sites()), anything)
weathers = st.one_of(st.sampled_from([*WEATHER_MODES, None]), anything)
seeds = st.one_of(st.integers(0, 2**31 - 1), st.integers(), anything)
policy_names = st.one_of(st.sampled_from([*BASELINES, MANUAL]), st.text(max_size=8), anything)
agents = st.one_of(st.none(), st.dictionaries(st.text(min_size=1, max_size=5), st.sampled_from(list(BASELINES)), max_size=2),
                   anything)


@pytest.fixture(scope="module", autouse=True)
def quiet():
    with warnings.catch_warnings():
        warnings.simplefilter("ignore")
        yield


@settings(max_examples=40)
@given(site=sites, weather=weathers, seed=seeds, policy=st.one_of(st.none(), policy_names), agents=agents,
       reward=st.one_of(st.sampled_from(list(PRESETS)), anything))
@example(site="florida", weather=None, seed=5, policy=None, agents={"mine": "null"}, reward="RF3")
def test_stepper_with_any_arguments_opens_or_refuses(site, weather, seed, policy, agents, reward):
    stepper = outcome(lambda: SeasonStepper(site=site, weather=weather, seed=seed, policy=policy, agents=agents,
                                            reward=reward), site, weather, seed, policy, agents, reward)
    if stepper is not None:
        assert stepper.seed.value == seed and stepper.site.value == site  # as given, not clamped or defaulted
        stepper.season.close()


@pytest.fixture(scope="module")
def stepper():
    s = SeasonStepper(site="florida", policy="florida-guideline")
    yield s
    s.season.close()


OPERATIONS = st.lists(st.one_of(
    st.tuples(st.just("step")), st.tuples(st.just("week")), st.tuples(st.just("reset")),
    st.tuples(st.just("view"), st.one_of(st.integers(-3, 30), anything)),
    st.tuples(st.just("agent"), st.one_of(st.text(max_size=5), anything), policy_names),
    st.tuples(st.just("override"), st.booleans()),
), min_size=1, max_size=6)


def apply(stepper: SeasonStepper, op: str, args: list) -> None:
    """One handler call (or a click on the override checkbox) of the operations list."""
    if op == "view":
        stepper.on_view_day(args[0])
    elif op == "agent":
        stepper.add_agent(args[0], args[1], select=False)
    elif op == "override":
        stepper.override.value = args[0]
    else:
        {"step": stepper.on_step, "week": stepper.on_step_week, "reset": stepper.on_reset}[op]()


@settings(max_examples=25)
@given(operations=OPERATIONS)
def test_stepper_handlers_in_any_order(stepper, operations):
    stepper.on_reset()
    for op, *args in operations:
        try:
            apply(stepper, op, args)
        except LmagError as err:
            check_refusal(err, *args)
            continue
        assert "Error" not in stepper.status.value, stepper.status.value  # the stepper's own moves never fail
        assert 0 <= stepper.viewed_day <= stepper.day
        assert math.isfinite(stepper.season.cumulative_reward())


metrics = st.one_of(st.sampled_from([*PRESETS, *METRICS]), anything)


@settings(max_examples=60)
@given(site=sites, agents=agents, policies=st.one_of(st.none(), st.lists(policy_names, max_size=3), anything),
       episodes=st.one_of(st.integers(-2, 500), anything), seed=seeds, weather=weathers, metric=metrics)
@example(site="florida", agents=None, policies=["null"], episodes=1, seed=0, weather=None, metric="RF2")
def test_comparison_with_any_arguments_opens_or_refuses(site, agents, policies, episodes, seed, weather, metric):
    values = (site, agents, policies, episodes, seed, weather)
    widget = outcome(lambda: PolicyComparison(site=site, agents=agents, policies=policies, episodes=episodes,
                                              seed=seed, weather=weather), *values)
    if widget is None:
        return
    assert (widget.episodes.value, widget.seed.value) == (episodes, seed)  # not clamped
    outcome(lambda: widget.on_metric(metric), metric)


def test_comparison_runs_and_shows_finite_numbers():
    widget = PolicyComparison(site="florida", policies=["null"], episodes=1)
    table = widget.on_run()
    numbers = table.drop(columns=["policy"]).to_numpy(dtype=float)
    assert len(table) == 1 and math.isfinite(abs(numbers).max())
