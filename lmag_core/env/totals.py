"""One season's tally: N, irrigation, yield, nitrate leaching and the return under every reward.

:class:`SeasonTotals` is fed the environment's ``info`` after each step (``n_kg_ha``, ``irrigation_mm``,
``leached_kg_ha``, ``grain_yield_kg_ha``, ``matured``, ``dssat_runs``), so it needs no observation and is the same under
measurement noise. Returns are recomputed from those terms under every preset RF1–RF5 and under any extra
named weights, exactly as the environment computes its reward. Training, evaluation and the stepped
:class:`~lmag_core.season.Season` all use it.
"""

from __future__ import annotations

import math
from collections.abc import Mapping
from dataclasses import dataclass, field
from typing import Any

from lmag_core.env.rewards import PRESETS, RewardWeights, as_weights

TOTAL_FIELDS = ("n_kg_ha", "irrigation_mm", "yield_kg_ha", "leaching_kg_ha")


def info_at(infos: Mapping[str, Any], i: int) -> dict[str, Any]:
    """Env ``i``'s info from a vector environment's batched info dict (nested dicts included)."""
    return {k: info_at(v, i) if isinstance(v, Mapping) else v[i] for k, v in infos.items() if not k.startswith("_")}


@dataclass
class SeasonTotals:
    """Running totals of one season; ``extra`` names further reward weights to tally (e.g. ``{"return": w}``)."""

    extra: Mapping[str, Any] = field(default_factory=dict)
    n_kg_ha: float = 0.0
    irrigation_mm: float = 0.0
    leaching_kg_ha: float = 0.0
    yield_kg_ha: float = math.nan  # grain yield at harvest; NaN until the season terminates
    steps: int = 0
    dssat_runs: int = 0
    returns: dict[str, float] = field(default_factory=dict)

    def __post_init__(self) -> None:
        self._weights: dict[str, RewardWeights] = {**PRESETS, **{k: as_weights(v) for k, v in self.extra.items()}}
        self.returns = dict.fromkeys(self._weights, 0.0)

    def add(self, info: Mapping[str, Any], terminated: bool) -> None:
        """Count one step from its ``info``; ``terminated`` marks the harvest step."""
        n, w = float(info["n_kg_ha"]), float(info["irrigation_mm"])
        leached, grain = float(info["leached_kg_ha"]), float(info["grain_yield_kg_ha"])
        self.n_kg_ha += n
        self.irrigation_mm += w
        self.leaching_kg_ha += leached
        for key, weights in self._weights.items():
            self.returns[key] += weights.reward(grain, n, w, leached)
        if terminated:  # a season that stopped without physiological maturity is no harvest
            self.yield_kg_ha = grain if info["matured"] else math.nan
        self.steps += 1
        self.dssat_runs = int(info["dssat_runs"])  # the env counts this episode's runs

    def row(self) -> dict[str, float]:
        """N, irrigation, yield, leaching, the return under each preset and extra name, steps, DSSAT runs."""
        return {**{k: getattr(self, k) for k in TOTAL_FIELDS}, **self.returns, "steps": self.steps,
                "dssat_runs": self.dssat_runs}
