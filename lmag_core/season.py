"""One season, day by day, with its history: what the UI's stepper and the notebooks drive.

A :class:`Season` owns a ``DSSATMaizeEnv`` (dict actions, so baselines' exact amounts and the 25 discrete
actions both apply) and a :class:`~lmag_core.env.policy.Policy`. Each day it asks the policy for a
:class:`~lmag_core.env.policy.Decision` (nitrogen kg N/ha, irrigation mm, and the policy's 25 Q-values when it
has them); a caller may override the decision for that day; :meth:`Season.step` applies it and records a
:class:`DayRecord`. The history answers "what did the crop, the agent and the reward look like on day t"
for any day so far, under any reward weights; its totals are a :class:`~lmag_core.env.totals.SeasonTotals`.

The policy is anything :func:`lmag_core.policies.catalog.load_policy` accepts: a baseline name, ``"manual"``
(nothing unless overridden), a training run or agent folder, or a policy object.

:func:`management_days` lists the days a season's policy fertilised or irrigated, with the Q-value margins
behind each choice; :func:`trained_reward_scale` gives the units of an agent's Q-values; :func:`untrained_agent`
makes a fresh agent to look at. Tables of whole seasons are :func:`lmag_core.evaluation.score_policies`.

Nothing here imports Jupyter or plotting libraries.
"""

from __future__ import annotations

import math
import os
from collections.abc import Callable, Mapping, Sequence
from dataclasses import dataclass, field
from typing import Any

import numpy as np
import pandas as pd

from lmag_core.arguments import integer, number, shown
from lmag_core.env.actions import MAX_AMOUNT, NOTHING
from lmag_core.env.maize import DSSATMaizeEnv
from lmag_core.env.policy import MANUAL, Decision
from lmag_core.env.rewards import RewardWeights, as_weights
from lmag_core.env.totals import SeasonTotals
from lmag_core.errors import ConfigError, InvalidWeightsError, SeasonStateError
from lmag_core.policies import shipped
from lmag_core.policies.catalog import load_policy
from lmag_core.training import runs
from lmag_core.variables import scalar, variable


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

    ``policy`` is anything :func:`~lmag_core.policies.catalog.load_policy` accepts; ``weights`` (a preset name or RewardWeights) is the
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
        self.seed = integer("seed", self.seed, 0)  # checked before the environment runs DSSAT
        self.policy = load_policy(self.policy)
        self.weights = as_weights(self.weights)
        if self.env is None:
            self.env = DSSATMaizeEnv(site=self.site, weather=self.weather, action_format="dict")
        elif not isinstance(self.env, DSSATMaizeEnv):
            raise ConfigError(f"env={shown(self.env)} is not a DSSATMaizeEnv; leave it out to make one")
        elif self.env.action_format != "dict" or self.env.observation_format != "dict":
            raise ConfigError("a Season needs an environment with action_format='dict' and observation='dict', "
                              f"not {self.env.action_format!r} and {self.env.observation_format!r}")
        self._pending: Decision | None = None
        self.reset()

    # -- stepping ---------------------------------------------------------------------------------
    def reset(self, seed: int | None = None) -> DayRecord:
        """Start the season again (same seed unless given) and the policy with it."""
        if seed is not None:
            self.seed = integer("seed", seed, 0)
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
            raise SeasonStateError("the season is over; reset() to start again")
        if self._pending is None:
            self._pending = self.policy.decide(self.obs)
        return self._pending

    def step(self, override: tuple[float, float] | None = None) -> DayRecord:
        """Apply today's decision (or ``override`` = (kg N/ha, mm)) and record the next day."""
        proposed = self.proposal()
        decision = proposed
        if override is not None:
            if isinstance(override, str | bytes | dict) or not isinstance(override, Sequence) or len(override) != 2:
                raise ConfigError(f"override={shown(override)} is not a pair (kg N/ha, mm); give e.g. (40, 6)")
            n = number("override N (kg N/ha)", override[0], 0.0, MAX_AMOUNT)  # the env's dict action space
            w = number("override irrigation (mm)", override[1], 0.0, MAX_AMOUNT)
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
        if days is not None:
            days = integer("days", days, 0)
        if override is not None and not callable(override):
            raise ConfigError(f"override={shown(override)} is not a function of the day; give one, or None")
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
        last = self.day if day is None else integer("day", day, 0, self.day)  # a day of the season so far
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
        if extra_weights is not None and not isinstance(extra_weights, Mapping):
            raise ConfigError(f"extra_weights={shown(extra_weights)} is not a dict of label: weights; give one")
        row = self.totals.row()
        out = {k: row[k] for k in ("n_kg_ha", "irrigation_mm", "yield_kg_ha")}
        out.update({k: float(v) for k, v in self.totals.returns.items()})
        for key, spec in (extra_weights or {}).items():
            try:
                out[key] = self.cumulative_reward(spec)
            except InvalidWeightsError as err:  # say which of the weights it was
                raise InvalidWeightsError(f"extra_weights[{key!r}]: {err}") from None
        return out

    def close(self) -> None:
        self.env.close()


# The columns of management_days: the decision day and its state's dap and date, the amounts, the margins.
MANAGEMENT_COLUMNS = ("day", "dap", "date", "n_kg_ha", "irrigation_mm", "q_margin_vs_nothing", "q_margin_vs_next_best")


def management_days(season: Season, reward_scale: float | None = None) -> pd.DataFrame:
    """The days on which ``season``'s policy chose to fertilise or irrigate, and by how much its Q-values preferred it.

    One row per decision with N > 0 or irrigation > 0 (columns :data:`MANAGEMENT_COLUMNS`): ``day`` is the
    day the policy decided on (its state is that day's, the one the stepper shows at *View day*); the amounts
    are what it chose and are applied on ``day + 1``. ``q_margin_vs_nothing`` is Q(chosen) − Q(no N, no
    water); ``q_margin_vs_next_best`` is Q(chosen) − the best other action's Q: positive for a greedy choice
    (how close the call was), negative on a day a caller overrode the policy against its Q-values.

    The margins are in the agent's Q units: return to go × the ``reward_scale`` it was trained with (the lab
    recipe's 1e-3: thousands of $/ha under RF1). With ``reward_scale`` (e.g. from :func:`trained_reward_scale`)
    two more columns, ``..._reward``, give them in the reward's own units (margin / reward_scale; $/ha under
    RF1). They are NaN when the policy has no Q-values (a baseline) or the amounts are off the 25-action grid.
    """
    rows = []
    for record in season.history:
        decision = record.decision
        if decision is None or (decision.n_kg_ha <= 0 and decision.irrigation_mm <= 0):
            continue
        vs_nothing = vs_next_best = math.nan
        chosen = decision.action
        if decision.q_values is not None and chosen is not None:
            q = np.asarray(decision.q_values, dtype=np.float64)
            vs_nothing = float(q[chosen] - q[NOTHING])
            vs_next_best = float(q[chosen] - np.delete(q, chosen).max())
        rows.append({"day": record.day, "dap": scalar(record.obs, "dap"), "date": record.date,
                     "n_kg_ha": decision.n_kg_ha, "irrigation_mm": decision.irrigation_mm,
                     "q_margin_vs_nothing": vs_nothing, "q_margin_vs_next_best": vs_next_best})
    frame = pd.DataFrame(rows, columns=list(MANAGEMENT_COLUMNS)).astype(
        {"day": int, "dap": float, "n_kg_ha": float, "irrigation_mm": float, "q_margin_vs_nothing": float,
         "q_margin_vs_next_best": float})
    if reward_scale is not None:
        for column in ("q_margin_vs_nothing", "q_margin_vs_next_best"):
            frame[f"{column}_reward"] = frame[column] / reward_scale
    return frame


def trained_reward_scale(spec: Any) -> float | None:
    """The ``reward_scale`` the agent ``spec`` was trained with, i.e. the units of its Q-values (reward × scale).

    Known for a shipped policy's name (its manifest) and a training run folder (its config); None for
    anything else (a baseline, an agent folder or object, whose config is not kept with it).
    """
    if isinstance(spec, str) and spec in shipped.names():
        return float(shipped.trained_on(spec).reward_scale)
    if isinstance(spec, str | os.PathLike) and runs.is_run_folder(spec):
        from lmag_core.training.loop import read_config

        return float(read_config(spec).reward_scale)
    return None


def untrained_agent(kind: str = "lm", site: str = "florida", lm_mode: str = "frozen", seed: int = 0):
    """A fresh (untrained) agent for ``site``: ``lm`` (MiniLM Q-network reading compact text) or ``mlp``.

    Shows what an agent reads and how its Q-values look before any learning; ``lm_mode='frozen'`` keeps it
    cheap on a CPU.
    """
    from lmag_core.agents.dqn import DQNConfig
    from lmag_core.agents.policy import make_agent

    env = DSSATMaizeEnv(site=site)  # one probe season tells the soil layer count
    n_layers = env.n_layers
    env.close()
    return make_agent(DQNConfig.for_agent(kind, site=site, lm={"mode": lm_mode}, seed=seed), n_layers)


__all__ = ["MANAGEMENT_COLUMNS", "MANUAL", "DayRecord", "Decision", "Season", "management_days",
           "trained_reward_scale", "untrained_agent"]
