"""Checks of the values a caller hands the public API: each refusal is one ConfigError line naming the
argument, the value given and what to give instead. Used by the environment, ``Season`` and the lab widgets,
so that a bad value is refused before DSSAT runs, and never becomes a foreign exception or a default.
"""

from __future__ import annotations

import math
import numbers
from collections.abc import Iterable
from typing import Any

from lmag_core.errors import ConfigError


def shown(value: Any) -> str:
    """``repr(value)``, cut to one short line (a huge string or list stays readable)."""
    text = repr(value)
    return text if len(text) <= 80 else text[:77] + "..."


def choice(name: str, value: Any, choices: Iterable[str], allow_none: bool = False) -> Any:
    """``value`` if it is one of ``choices`` (or None when allowed)."""
    choices = tuple(choices)
    if value is None and allow_none:
        return None
    if not isinstance(value, str) or value not in choices:
        also = " or None" if allow_none else ""
        raise ConfigError(f"{name} must be one of {', '.join(map(repr, choices))}{also}, not {shown(value)}")
    return value


def number(name: str, value: Any, low: float = -math.inf, high: float = math.inf) -> float:
    """``value`` as a float if it is a real number (not a bool) in [low, high]."""
    ok = isinstance(value, numbers.Real) and not isinstance(value, bool)
    x = float(value) if ok else math.nan
    inside = math.isfinite(x) and low <= x <= high
    if not inside:
        bound = f">= {low:g}" if math.isfinite(low) else ""
        bound += (" and " if bound and math.isfinite(high) else "") + (f"<= {high:g}" if math.isfinite(high) else "")
        raise ConfigError(f"{name}={shown(value)} is not a finite number{' ' + bound if bound else ''}; give one")
    return x


def integer(name: str, value: Any, low: int | None = None, high: int | None = None) -> int:
    """``value`` as an int if it is an integer (not a bool, not a float) in [low, high]."""
    ok = isinstance(value, numbers.Integral) and not isinstance(value, bool)
    if not ok or (low is not None and value < low) or (high is not None and value > high):
        span = f" in {low}..{high}" if low is not None and high is not None else (f" >= {low}" if low is not None else "")
        raise ConfigError(f"{name}={shown(value)} is not an integer{span}; give one")
    return int(value)
