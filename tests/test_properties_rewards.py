"""Property tests: reward weights wherever they are accepted (as_weights, RewardWeights, the env's reward step,
RewardWeightsWidget's constructor and handlers): any float, any text, any preset name."""

import math

import pytest
from hypothesis import given, settings
from hypothesis import strategies as st
from properties import any_float, anything, check_refusal, outcome

from lmag_core.env.rewards import MAX_WEIGHT, PRESETS, RewardWeights, as_weights
from lmag_core.errors import InvalidWeightsError

weights_lists = st.lists(st.one_of(any_float, st.integers(), anything), min_size=0, max_size=6)
# typed weights: numbers in any spelling, separated as a user would, or a preset name in any case
typed = st.one_of(
    st.lists(st.one_of(any_float.map(repr), st.integers().map(str), st.text(max_size=5)), max_size=6)
    .flatmap(lambda parts: st.sampled_from([",", ";", " ", ", "]).map(lambda sep: sep.join(parts))),
    st.sampled_from(list(PRESETS)).flatmap(lambda p: st.sampled_from([p, p.lower(), f" {p} "])),
    st.text(max_size=30),
)


def check_weights(w: RewardWeights) -> None:
    values = w.as_tuple()
    assert all(isinstance(x, float) and math.isfinite(x) and 0 <= x <= MAX_WEIGHT for x in values)
    # the largest season a reward can see stays finite: every term at its bound
    assert math.isfinite(w.reward(1e5, 1e5, 1e5, 1e5)) and math.isfinite(w.return_bound())


@given(spec=st.one_of(weights_lists, typed, anything))
def test_as_weights_gives_finite_prices_or_one_line_refusal(spec):
    w = outcome(lambda: as_weights(spec), spec, *(spec if isinstance(spec, list) else ()))
    if w is not None:
        check_weights(w)
        if isinstance(spec, str) and spec.strip().upper() in PRESETS:
            assert w == PRESETS[spec.strip().upper()]  # a preset is that preset, never a default


@given(values=st.lists(any_float, min_size=3, max_size=4))
def test_any_float_weights_are_taken_exactly_or_refused(values):
    w = outcome(lambda: RewardWeights(*values), *values)
    fine = all(math.isfinite(x) and 0 <= x <= MAX_WEIGHT for x in values)
    assert (w is not None) == fine  # refused exactly when a value is no price
    if w is not None:
        assert w.as_tuple()[: len(values)] == tuple(values)  # nothing rounded or replaced
        check_weights(w)


# -- the widget ------------------------------------------------------------------------------------------------
@pytest.fixture(scope="module")
def widget():
    pytest.importorskip("ipywidgets")
    from lab.reward_weights import RewardWeightsWidget

    return RewardWeightsWidget()


@settings(max_examples=60)
@given(preset=st.one_of(typed, anything))
def test_widget_constructor_takes_a_preset_or_weights_or_refuses(preset):
    from lab.reward_weights import RewardWeightsWidget

    w = outcome(lambda: RewardWeightsWidget(preset), preset)
    if w is not None:
        check_weights(w.weights)
        assert w.weights == as_weights(preset)  # what was asked for, not RF1 in its place


@settings(max_examples=80)
@given(text=st.one_of(typed, anything), name=st.one_of(st.sampled_from([*PRESETS, "custom"]), anything))
def test_widget_handlers_keep_finite_weights(widget, text, name):
    before = widget.weights
    applied = outcome(lambda: widget.on_apply_text(text), text)
    if applied is False or applied is None:
        assert widget.weights == before  # a refused text changes nothing
    check_weights(widget.weights)
    outcome(lambda: widget.on_preset(name), name)
    outcome(lambda: widget.set_weights(text), text)
    check_weights(widget.weights)
    for slider in widget.sliders.values():
        assert math.isfinite(slider.value) and slider.value <= slider.max


def test_a_refused_typed_text_says_why_in_the_widget(widget):
    assert widget.on_apply_text("1, nan, 2") is False
    assert "nan" in widget.message.value
    with pytest.raises(InvalidWeightsError) as err:
        as_weights("0.1,0.2,1e7")
    check_refusal(err.value, "1e7", about=("1e+07",))
