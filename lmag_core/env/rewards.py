"""The paper's reward: r_t = w1·Y·[harvest at t] − w2·N_t − w3·W_t − w4·L_t.

Y is grain yield at harvest (kg/ha dry), N_t nitrogen applied on the day (kg N/ha), W_t irrigation
(mm) and L_t nitrate leached on the day (kg N/ha). Presets are data; RF1 is economic profit in $/ha.
"""

from __future__ import annotations

import math
from collections.abc import Iterable
from dataclasses import dataclass

from lmag_core.errors import InvalidWeightsError

# A weight above this is no price (the presets' are below 10): beyond it a season's return (yields up to ~3e4
# kg/ha, amounts up to the caps) would leave the range a Q-network can square in float32 (the TD loss).
MAX_WEIGHT = 1e6
# What one season can hold at most, per reward term (kg/ha of grain, kg N/ha, mm, kg N/ha leached): bounds a
# return, so that a config can refuse weights whose returns cannot be finite before anything runs.
SEASON_TERM_BOUND = 1e5
# The largest scaled return a run may train on: its square (the TD loss) stays far inside float32 (3.4e38).
TRAINABLE_RETURN = 1e15


@dataclass(frozen=True)
class RewardWeights:
    """Weights of the reward terms: w1 per kg/ha of yield, w2 per kg N/ha, w3 per mm, w4 per kg N/ha leached (all >= 0)."""

    w1: float
    w2: float
    w3: float
    w4: float = 0.0

    def __post_init__(self):
        for name in ("w1", "w2", "w3", "w4"):
            value = getattr(self, name)
            try:  # a bool or a string is no price, even where float() would read one
                ok = not isinstance(value, bool | str | bytes) and math.isfinite(float(value))
            except (TypeError, ValueError, OverflowError):
                ok = False
            if not ok:
                raise InvalidWeightsError(f"reward weight {name}={value!r} is not a finite number; give a price >= 0")
            if float(value) < 0:  # a negative price would reward applying nitrogen or water for its own sake
                raise InvalidWeightsError(f"reward weight {name}={value!r} is negative; weights are prices, >= 0")
            if float(value) > MAX_WEIGHT:
                raise InvalidWeightsError(f"reward weight {name}={value!r} is larger than {MAX_WEIGHT:g}, where a "
                                          "season's return cannot stay finite in training; give a price per kg or mm")
            object.__setattr__(self, name, float(value))  # stored as a float: reward() does arithmetic on it

    def reward(self, yield_kg_ha: float, n_kg_ha: float, irrigation_mm: float, leached_kg_ha: float) -> float:
        """The reward of one day; pass yield_kg_ha=0 on every day but harvest."""
        return self.w1 * yield_kg_ha - self.w2 * n_kg_ha - self.w3 * irrigation_mm - self.w4 * leached_kg_ha

    def as_tuple(self) -> tuple[float, float, float, float]:
        return (self.w1, self.w2, self.w3, self.w4)

    def return_bound(self) -> float:
        """An upper bound of a season's |return| (each term at most SEASON_TERM_BOUND units)."""
        return sum(self.as_tuple()) * SEASON_TERM_BOUND


PRESETS: dict[str, RewardWeights] = {
    "RF1": RewardWeights(0.158, 0.79, 1.1, 0.0),  # economic profit, $/ha
    "RF2": RewardWeights(0.158, 0.79, 0.0, 0.0),  # free water
    "RF3": RewardWeights(0.158, 0.0, 1.1, 0.0),  # free nitrogen
    "RF4": RewardWeights(0.158, 1.58, 1.1, 0.0),  # doubled nitrogen price
    "RF5": RewardWeights(0.2, 1.0, 1.0, 5.0),  # with nitrate leaching
}
PRESET_DESCRIPTIONS = {
    "RF1": "economic profit ($/ha): maize price, N price, water price",
    "RF2": "free water",
    "RF3": "free nitrogen",
    "RF4": "doubled nitrogen price",
    "RF5": "with a penalty on nitrate leaching",
}


def as_weights(spec: str | RewardWeights | Iterable[float]) -> RewardWeights:
    """RewardWeights from a preset name, a RewardWeights, or 3–4 numbers (e.g. ``"0.158,0.79,1.1,0"``)."""
    if isinstance(spec, RewardWeights):
        return spec
    text = spec if isinstance(spec, str) else None
    if isinstance(spec, str):
        key = spec.strip().upper()
        if key in PRESETS:
            return PRESETS[key]
        if "," not in spec:
            raise InvalidWeightsError(f"unknown reward preset {spec!r}; presets: {', '.join(PRESETS)} or 'w1,w2,w3,w4'")
        try:
            spec = [float(x) for x in spec.split(",")]
        except ValueError:
            raise InvalidWeightsError(f"reward weights {text!r} must be numbers like '0.158,0.79,1.1,0'") from None
    if isinstance(spec, bytes | dict) or not isinstance(spec, Iterable):
        raise InvalidWeightsError(f"reward weights {spec!r} are not a preset name ({', '.join(PRESETS)}), "
                                  "a RewardWeights or 3-4 numbers (w1, w2, w3[, w4])")
    values = list(spec)
    if len(values) not in (3, 4):
        raise InvalidWeightsError(f"reward weights {text or values!r} need 3 or 4 numbers (w1, w2, w3[, w4]), "
                                  f"got {len(values)}")
    try:
        return RewardWeights(*values)
    except InvalidWeightsError as err:
        if text is None:
            raise
        raise InvalidWeightsError(f"reward weights {text!r}: {err}") from None
