"""What the property tests ask of every public entry point, and the strategies of values they throw at it.

The rule (issue 37): a call works and returns finite numbers, or raises an ``LmagError`` whose message is one
line naming the value it refuses. Anything else (a foreign exception, nan or inf in a result) fails the test.
"""

from __future__ import annotations

import math
from collections.abc import Callable, Mapping
from typing import Any

import numpy as np
from hypothesis import strategies as st

from lmag_core.arguments import shown
from lmag_core.errors import LmagError

# Values of every kind a caller may pass where a name, a number or a list is expected.
scalars = st.one_of(
    st.none(), st.booleans(), st.integers(-10**6, 10**6), st.integers(), st.floats(allow_nan=True, allow_infinity=True),
    st.text(max_size=12), st.binary(max_size=4),
)
anything = st.one_of(scalars, st.lists(scalars, max_size=4), st.dictionaries(st.text(max_size=4), scalars, max_size=2))
# What a JSON file can hold (no bytes).
json_scalars = st.one_of(st.none(), st.booleans(), st.integers(), st.floats(allow_nan=True, allow_infinity=True),
                         st.text(max_size=12))
json_anything = st.one_of(json_scalars, st.lists(json_scalars, max_size=4),
                          st.dictionaries(st.text(max_size=4), json_scalars, max_size=2))
# Floats of every size and kind, as weights, caps and budgets.
any_float = st.floats(allow_nan=True, allow_infinity=True)


def flatten(values, depth: int = 3) -> list:
    """``values`` and, ``depth`` levels down, the items of the lists, tuples and dicts (keys too) among them."""
    out = list(values)
    for value in values:
        inner = [*value] if isinstance(value, list | tuple) else [*value.keys(), *value.values()] \
            if isinstance(value, dict) else []
        if inner and depth:
            out += flatten(inner, depth - 1)
    return out


def named(message: str, values: tuple) -> bool:
    """Whether ``message`` names one of ``values`` or of their items (as repr, str, or the shortened repr)."""
    for value in flatten(values):
        forms = {repr(value), shown(value)[:70], str(value)}
        if isinstance(value, float) and math.isfinite(value):
            forms.add(f"{value:g}")
        if any(form and form in message for form in forms):
            return True
    return False


def check_refusal(err: BaseException, *values: Any, about: tuple[str, ...] = ()) -> None:
    """``err`` is an LmagError, one line, naming one of ``values`` or one of the words in ``about``."""
    assert isinstance(err, LmagError), f"foreign exception {type(err).__name__}: {err}"
    message = str(err)
    assert message and "\n" not in message, f"not one line: {message!r}"
    assert named(message, values) or any(word in message for word in about), \
        f"{type(err).__name__} names none of {values!r}: {message}"


def outcome(call: Callable[[], Any], *values: Any, about: tuple[str, ...] = ()) -> Any:
    """``call()``'s result, or None when it raised a well-formed refusal (see check_refusal)."""
    try:
        result = call()
    except LmagError as err:
        check_refusal(err, *values, about=about)
        return None
    assert_finite(result)
    return result


def assert_finite(value: Any, where: str = "result") -> None:
    """Every number in ``value`` (nested dicts, lists, arrays, dataclass-free objects skipped) is finite."""
    if isinstance(value, bool) or value is None or isinstance(value, str):
        return
    if isinstance(value, int | float | np.number):
        assert math.isfinite(float(value)), f"{where} is {value}"
    elif isinstance(value, np.ndarray):
        if value.dtype.kind in "fiu":
            assert np.isfinite(value).all(), f"{where} holds {value}"
    elif isinstance(value, Mapping):
        for key, item in value.items():
            assert_finite(item, f"{where}[{key!r}]")
    elif isinstance(value, list | tuple):
        for i, item in enumerate(value):
            assert_finite(item, f"{where}[{i}]")
