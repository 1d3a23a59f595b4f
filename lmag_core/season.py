"""One season, day by day, with its history: what the UI's stepper and the notebooks drive.

A :class:`Season` owns a ``DSSATMaizeEnv`` (dict actions, so baselines' exact amounts and the 25 discrete
actions both apply) and a :class:`~lmag_core.policy.Policy`. Each day it asks the policy for a
:class:`~lmag_core.policy.Decision` (nitrogen kg N/ha, irrigation mm, and the policy's 25 Q-values when it
has them); a caller may override the decision for that day; :meth:`Season.step` applies it and records a
:class:`DayRecord`. The history answers "what did the crop, the agent and the reward look like on day t"
for any day so far, under any reward weights; its totals are a :class:`~lmag_core.totals.SeasonTotals`.

The policy is anything :func:`lmag_core.catalog.load_policy` accepts: a baseline name, ``"manual"``
(nothing unless overridden), a training run or agent folder, or a policy object.

:func:`score_policies` tabulates N, irrigation, yield and the return under every preset (the paper's
table, as numbers, through ``lmag_core.evaluation``); :func:`untrained_agent` makes a fresh agent to look at.

Nothing here imports Jupyter or plotting libraries.
"""

from __future__ import annotations

from collections.abc import Callable, Iterable, Mapping
from dataclasses import dataclass, field
from typing import Any

import numpy as np
import pandas as pd

from .catalog import load_policy
from .env import DSSATMaizeEnv
from .policy import MANUAL, Decision
from .rewards import RewardWeights, as_weights
from .totals import SeasonTotals
from .variables import scalar, variable


@dataclass
class DayRecord:
    """The state of day ``day`` and the step that led to it (day 0: the reset, nothing applied)."""

    day: int
    date: str
    obs: dict[str, np.ndarray]
    n_kg_ha: float  # applied on this day (decided the day before)
    irrigation_mm: float
    leached_kg_ha: float  # nitrate leached on this day
    grain_yield_kg_ha: float  # on the harvest day; 0 on every other day
    cumulative_n_kg_ha: float
    cumulative_irrigation_mm: float
    rewards: dict[str, float]  # this step's reward under each preset
    decision: Decision | None = None  # what was decided on this day for the next (None until then)

    def reward(self, weights: RewardWeights) -> float:
        """This step's reward under ``weights`` (recomputed from the recorded terms)."""
        return weights.reward(self.grain_yield_kg_ha, self.n_kg_ha, self.irrigation_mm, self.leached_kg_ha)


@dataclass
class Season:
    """A season stepped day by day; see the module docstring.

    ``policy`` is anything :func:`~lmag_core.catalog.load_policy` accepts; ``weights`` (a preset name or RewardWeights) is the
    reward the caller watches (every preset is recorded too).
    """

    site: str = "florida"
    weather: str | None = None
    seed: int = 0
    policy: Any = "florida-guideline"
    weights: Any = "RF1"
    env: DSSATMaizeEnv | None = None
    history: list[DayRecord] = field(default_factory=list, init=False)
    terminated: bool = field(default=False, init=False)

    def __post_init__(self):
        self.policy = load_policy(self.policy)
        self.weights = as_weights(self.weights)
        if self.env is None:
            self.env = DSSATMaizeEnv(site=self.site, weather=self.weather, action_format="dict")
        elif self.env.action_format != "dict" or self.env.observation_format != "dict":
            raise ValueError("a Season needs an environment with action_format='dict' and observation='dict'")
        self._pending: Decision | None = None
        self.reset()

    # -- stepping ---------------------------------------------------------------------------------
    def reset(self, seed: int | None = None) -> DayRecord:
        """Start the season again (same seed unless given) and the policy with it."""
        if seed is not None:
            self.seed = int(seed)
        obs, info = self.env.reset(seed=self.seed)
        self.policy.reset()
        self.history = []
        self.history.append(self._record(obs, info))
        self.totals = SeasonTotals()
        self.terminated = False
        self._pending = None
        return self.history[0]

    def set_policy(self, policy: Any) -> None:
        """Use another policy from the next decision on (the history so far is kept)."""
        self.policy = load_policy(policy)
        self.policy.reset()
        self._pending = None

    @property
    def day(self) -> int:
        return self.history[-1].day

    @property
    def obs(self) -> dict[str, np.ndarray]:
        return self.history[-1].obs

    def proposal(self) -> Decision:
        """The policy's decision for today (asked once per day, so stateful baselines stay in step)."""
        if self.terminated:
            raise RuntimeError("the season is over; reset() to start again")
        if self._pending is None:
            self._pending = self.policy.decide(self.obs)
        return self._pending

    def step(self, override: tuple[float, float] | None = None) -> DayRecord:
        """Apply today's decision (or ``override`` = (kg N/ha, mm)) and record the next day."""
        proposed = self.proposal()
        decision = proposed
        if override is not None:
            n, w = (float(x) for x in override)
            if not (np.isfinite(n) and np.isfinite(w)) or n < 0 or w < 0:
                raise ValueError(f"override amounts must be finite and >= 0, got N={n}, W={w}")
            decision = Decision(n, w, MANUAL, proposed.q_values)
        self.history[-1].decision = decision
        obs, _, terminated, truncated, info = self.env.step(decision.env_action())
        self._pending = None
        self.history.append(self._record(obs, info))
        self.totals.add(info, terminated)
        self.terminated = bool(terminated or truncated)
        return self.history[-1]

    def run(self, days: int | None = None, override: Callable[[int], tuple[float, float] | None] | None = None
            ) -> DayRecord:
        """Step ``days`` days (None: to harvest) or until the season ends."""
        n = 0
        while not self.terminated and (days is None or n < days):
            self.step(override(self.day) if override else None)
            n += 1
        return self.history[-1]

    def _record(self, obs, info) -> DayRecord:
        return DayRecord(
            day=len(self.history),
            date=info["date"],
            obs={k: np.array(v, copy=True) for k, v in obs.items()},
            n_kg_ha=float(info["n_kg_ha"]),
            irrigation_mm=float(info["irrigation_mm"]),
            leached_kg_ha=float(info["leached_kg_ha"]),
            grain_yield_kg_ha=info["grain_yield_kg_ha"],
            cumulative_n_kg_ha=float(info["cumulative_n_kg_ha"]),
            cumulative_irrigation_mm=float(info["cumulative_irrigation_mm"]),
            rewards=dict(info["rewards"]),
        )

    # -- reading the history ----------------------------------------------------------------------
    def cumulative_reward(self, weights: Any = None, day: int | None = None) -> float:
        """Return up to ``day`` (default today) under ``weights`` (default the season's)."""
        w = self.weights if weights is None else as_weights(weights)
        last = self.day if day is None else day
        return float(sum(r.reward(w) for r in self.history[1: last + 1]))

    def frame(self, weights: Any = None) -> pd.DataFrame:
        """One row per day so far: date, state variables (sw as mean and per layer), amounts, rewards."""
        w = self.weights if weights is None else as_weights(weights)
        rows = []
        total = 0.0
        for r in self.history:
            row: dict[str, Any] = {"day": r.day, "date": r.date}
            for name, value in r.obs.items():
                if variable(name).per_layer:
                    value = np.asarray(value)
                    row[f"{name}_mean"] = float(value.mean())
                    row.update({f"{name}{i + 1}": float(x) for i, x in enumerate(value)})
                else:
                    row[name] = scalar(r.obs, name)
            total += r.reward(w) if r.day else 0.0
            row.update(n_kg_ha=r.n_kg_ha, irrigation_mm=r.irrigation_mm, leached_kg_ha=r.leached_kg_ha,
                       cumulative_n_kg_ha=r.cumulative_n_kg_ha, cumulative_irrigation_mm=r.cumulative_irrigation_mm,
                       reward=r.reward(w) if r.day else 0.0, cumulative_reward=total)
            rows.append(row)
        return pd.DataFrame(rows)

    def summary(self, extra_weights: Mapping[str, Any] | None = None) -> dict[str, float]:
        """N, irrigation, yield (NaN before harvest) and the return under every preset (and ``extra_weights``)."""
        row = self.totals.row()
        out = {k: row[k] for k in ("n_kg_ha", "irrigation_mm", "yield_kg_ha")}
        out.update({k: float(v) for k, v in self.totals.returns.items()})
        for key, spec in (extra_weights or {}).items():
            out[key] = self.cumulative_reward(spec)
        return out

    def close(self) -> None:
        self.env.close()


def score_policies(policies: Mapping[str, Any] | Iterable[str], site: str = "florida", weather: str | None = None,
                   episodes: int = 1, seed: int = 0, reward: Any = None) -> pd.DataFrame:
    """The paper's table as numbers: one row per policy, mean over ``episodes`` seasons (seeds seed, seed+1, ...).

    ``policies`` maps a row label to a baseline name, an agent or a run/agent folder (a list of baseline
    names works too). Columns: ``policy`` and ``lmag_core.evaluation.METRICS`` (N kg/ha, irrigation mm, yield
    kg/ha, leaching kg N/ha, RF1–RF5 returns), plus ``return`` under ``reward`` when given (e.g. custom weights).
    Seasons are run by ``lmag_core.evaluation.evaluate``.
    """
    from .evaluation import evaluate

    if not isinstance(policies, Mapping):
        policies = {str(name): name for name in policies}
    rows = []
    for label, spec in policies.items():
        result = evaluate(load_policy(spec), site=site, weather=weather, episodes=episodes, seed=seed, reward=reward, name=label)
        rows.append({"policy": label, **result.summary.loc["mean"].to_dict()})
    return pd.DataFrame(rows)


def untrained_agent(kind: str = "lm", site: str = "florida", lm_mode: str = "frozen", seed: int = 0):
    """A fresh (untrained) agent for ``site``: ``lm`` (MiniLM Q-network reading compact text) or ``mlp``.

    Shows what an agent reads and how its Q-values look before any learning; ``lm_mode='frozen'`` keeps it
    cheap on a CPU.
    """
    from .agents.dqn import DQNConfig
    from .agents.policy import make_agent

    env = DSSATMaizeEnv(site=site)  # one probe season tells the soil layer count
    n_layers = env.n_layers
    env.close()
    return make_agent(DQNConfig.for_agent(kind, site=site, lm={"mode": lm_mode}, seed=seed), n_layers)


__all__ = ["MANUAL", "DayRecord", "Decision", "Season", "score_policies", "untrained_agent"]
