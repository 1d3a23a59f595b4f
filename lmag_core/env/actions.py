"""The paper's 25 discrete actions: nitrogen 0/40/80/120/160 kg N/ha × irrigation 0/6/12/18/24 mm."""

from __future__ import annotations

import numbers

import numpy as np

from lmag_core.errors import InvalidActionError

N_ACTIONS = 25
N_STEP_KG_HA = 40.0
IRRIGATION_STEP_MM = 6.0
N_LEVELS = (0.0, 40.0, 80.0, 120.0, 160.0)
IRRIGATION_LEVELS = (0.0, 6.0, 12.0, 18.0, 24.0)
# The most a dict action applies in a day (kg N/ha, mm): the bound of its action space. Beyond it DSSAT refuses
# the irrigation (error 5010 at 1000 mm) and FileX's 5-character fields cannot hold the amount.
MAX_AMOUNT = 200.0


def decode(action) -> tuple[float, float]:
    """(nitrogen kg N/ha, irrigation mm) of a discrete action: N = 40·(a mod 5), W = 6·(a div 5)."""
    if isinstance(action, np.ndarray) and action.shape == ():
        action = action.item()
    if isinstance(action, bool) or not isinstance(action, numbers.Integral) or not 0 <= action < N_ACTIONS:
        raise InvalidActionError(f"action {action!r} is not an integer in 0..{N_ACTIONS - 1}")
    return N_STEP_KG_HA * (action % 5), IRRIGATION_STEP_MM * (action // 5)


def levels(actions):
    """(N level, irrigation level), each 0..4, of discrete actions (ints or arrays): a = 5·W level + N level."""
    return actions % 5, actions // 5


def from_levels(n_level, w_level):
    """The discrete actions of N and irrigation levels 0..4 (ints or arrays); the inverse of ``levels``."""
    return 5 * w_level + n_level


def encode(n_kg_ha: float, irrigation_mm: float) -> int:
    """The discrete action nearest to the given amounts."""
    i = int(np.clip(round(n_kg_ha / N_STEP_KG_HA), 0, 4))
    j = int(np.clip(round(irrigation_mm / IRRIGATION_STEP_MM), 0, 4))
    return from_levels(i, j)


NOTHING = encode(0.0, 0.0)  # the action "no N, no water"

def decode_amounts(action) -> tuple[float, float]:
    """(nitrogen, irrigation) of a Gym-DSSAT-style dict action ``{'anfer': kg N/ha, 'amir': mm}``."""
    try:
        n = float(np.asarray(action["anfer"]).reshape(-1)[0])
        w = float(np.asarray(action["amir"]).reshape(-1)[0])
    except (KeyError, TypeError, IndexError, ValueError):
        raise InvalidActionError(f"action {action!r} must be a dict {{'anfer': kg N/ha, 'amir': mm}}") from None
    if not (np.isfinite(n) and np.isfinite(w)) or n < 0 or w < 0 or n > MAX_AMOUNT or w > MAX_AMOUNT:
        raise InvalidActionError(f"action amounts must be finite and in 0..{MAX_AMOUNT:g} (the dict action space), "
                                 f"got anfer={n}, amir={w}")
    return n, w
