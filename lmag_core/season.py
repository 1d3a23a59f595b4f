"""One season, day by day, with its history: what the UI's stepper and the notebooks drive.

A :class:`Season` owns a ``DSSATMaizeEnv`` (dict actions, so baselines' exact amounts and the 25 discrete
actions both apply) and a policy. Each day it asks the policy for a :class:`Decision` (nitrogen kg N/ha,
irrigation mm, and the policy's 25 Q-values when it has them); a caller may override the decision for that
day; :meth:`Season.step` applies it and records a :class:`DayRecord`. The history answers "what did the
crop, the agent and the reward look like on day t" for any day so far, under any reward weights.

Policies are adapted by :func:`as_policy` from
- a baseline name (``lmag_core.baselines``) or a ``RulePolicy``,
- ``"manual"`` (nothing unless overridden),
- a training run or agent folder (loaded by ``lmag_core.agents.policy.load_policy``),
- any agent with ``q_values(obs)`` (25 values), e.g. ``lmag_core.agents`` MLP and LM agents; greedy.

:func:`score_policies` tabulates N, irrigation, yield and the return under every preset (the paper's
table, as numbers, through ``lmag_core.evaluation``); :func:`untrained_agent` makes a fresh agent to look at.

Nothing here imports Jupyter or plotting libraries.
"""

from __future__ import annotations

import os
from collections.abc import Callable, Iterable, Mapping
from dataclasses import dataclass, field
from typing import Any, Protocol

import numpy as np
import pandas as pd

from .actions import IRRIGATION_LEVELS, N_ACTIONS, N_LEVELS, decode, encode
from .baselines import RulePolicy, available_baselines, make_baseline
from .env import DSSATMaizeEnv
from .rewards import PRESETS, RewardWeights, as_weights

MANUAL = "manual"


@dataclass(frozen=True)
class Decision:
    """Amounts chosen on a day (applied on the next day) and where they came from."""

    n_kg_ha: float
    irrigation_mm: float
    source: str  # the policy's name, or "manual" for an override
    q_values: np.ndarray | None = None  # the policy's 25 Q-values on that day's observation, if it has them

    @property
    def action(self) -> int | None:
        """The discrete action (0..24) when the amounts lie on the paper's grid, else None."""
        a = encode(self.n_kg_ha, self.irrigation_mm)
        n, w = decode(a)
        return a if np.isclose(n, self.n_kg_ha) and np.isclose(w, self.irrigation_mm) else None

    @property
    def greedy_action(self) -> int | None:
        return None if self.q_values is None else int(np.argmax(self.q_values))


class Policy(Protocol):
    """What a Season needs from a policy."""

    name: str

    def reset(self) -> None: ...

    def decide(self, obs: Mapping[str, np.ndarray]) -> Decision: ...


class BaselinePolicy:
    """A rule-based baseline (``lmag_core.baselines``) as a Season policy."""

    def __init__(self, rule: str | RulePolicy):
        self.rule = make_baseline(rule) if isinstance(rule, str) else rule
        self.name = self.rule.name

    def reset(self) -> None:
        self.rule.reset()

    def decide(self, obs):
        n, w = self.rule.amounts(obs)
        return Decision(float(n), float(w), self.name)


class ManualPolicy:
    """Applies nothing unless a caller overrides the day (the stepper's 'manual' mode)."""

    name = MANUAL

    def reset(self) -> None:
        pass

    def decide(self, obs):
        return Decision(0.0, 0.0, self.name)


class QPolicy:
    """Any agent with ``q_values(obs)`` (25 values, e.g. ``lmag_core.agents.policy.Agent``), acting greedily.

    The action is the argmax of the Q-values shown (one forward pass per day; an agent's ``act`` is greedy too).
    """

    def __init__(self, agent: Any, name: str | None = None):
        self.agent = agent
        self.name = name or getattr(agent, "name", None) or type(agent).__name__

    def reset(self) -> None:
        if callable(getattr(self.agent, "reset", None)):
            self.agent.reset()

    def decide(self, obs):
        q = np.asarray(self.agent.q_values(obs), dtype=np.float64).reshape(-1)
        if q.size != N_ACTIONS:
            raise ValueError(f"{self.name}: q_values returned {q.size} values, expected {N_ACTIONS}")
        n, w = decode(int(np.argmax(q)))
        return Decision(n, w, self.name, q)


def as_policy(spec: Any, name: str | None = None) -> Policy:
    """A Season policy from a baseline name, ``"manual"``, a run or agent folder, a RulePolicy or a Q-agent."""
    if isinstance(spec, str) and spec == MANUAL:
        return ManualPolicy()
    if isinstance(spec, str) and spec in available_baselines():
        return BaselinePolicy(spec)
    if isinstance(spec, str | os.PathLike):
        if not os.path.isdir(spec):
            raise KeyError(f"unknown policy {spec!r}: not a baseline ({', '.join(available_baselines())}), "
                           f"{MANUAL!r}, or a run/agent folder")
        from .agents.policy import load_policy

        return QPolicy(load_policy(spec), name or os.path.basename(os.fspath(spec).rstrip("/")))
    if isinstance(spec, RulePolicy):
        return BaselinePolicy(spec)
    if callable(getattr(spec, "decide", None)):
        return spec
    if callable(getattr(spec, "q_values", None)):
        return QPolicy(spec, name)
    raise TypeError(f"cannot use {type(spec).__name__} as a policy: give a baseline name, 'manual', "
                    "a run/agent folder, or an object with decide(obs) or q_values(obs)")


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

    ``policy`` is anything :func:`as_policy` accepts; ``weights`` (a preset name or RewardWeights) is the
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
        self.policy = as_policy(self.policy)
        self.weights = as_weights(self.weights)
        if self.env is None:
            self.env = DSSATMaizeEnv(site=self.site, weather=self.weather, action_format="dict")
        elif self.env.action_format != "dict":
            raise ValueError("a Season needs an environment with action_format='dict'")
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
        self.history.append(self._record(obs, info, 0.0))
        self.terminated = False
        self._pending = None
        return self.history[0]

    def set_policy(self, policy: Any) -> None:
        """Use another policy from the next decision on (the history so far is kept)."""
        self.policy = as_policy(policy)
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
        action = {"anfer": np.array([decision.n_kg_ha], np.float32), "amir": np.array([decision.irrigation_mm], np.float32)}
        obs, _, terminated, truncated, info = self.env.step(action)
        self._pending = None
        self.history.append(self._record(obs, info, float(obs["tleachd"])))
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

    def _record(self, obs, info, leached: float) -> DayRecord:
        first = not self.history
        return DayRecord(
            day=len(self.history),
            date=info["date"],
            obs={k: np.array(v, copy=True) for k, v in obs.items()},
            n_kg_ha=float(info["n_kg_ha"]),
            irrigation_mm=float(info["irrigation_mm"]),
            leached_kg_ha=0.0 if first else leached,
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
                value = np.asarray(value)
                if value.ndim:
                    row[f"{name}_mean"] = float(value.mean())
                    row.update({f"{name}{i + 1}": float(x) for i, x in enumerate(value)})
                else:
                    row[name] = float(value)
            total += r.reward(w) if r.day else 0.0
            row.update(n_kg_ha=r.n_kg_ha, irrigation_mm=r.irrigation_mm, leached_kg_ha=r.leached_kg_ha,
                       cumulative_n_kg_ha=r.cumulative_n_kg_ha, cumulative_irrigation_mm=r.cumulative_irrigation_mm,
                       reward=r.reward(w) if r.day else 0.0, cumulative_reward=total)
            rows.append(row)
        return pd.DataFrame(rows)

    def summary(self, extra_weights: Mapping[str, Any] | None = None) -> dict[str, float]:
        """N, irrigation, yield and the return under every preset (and ``extra_weights``) so far."""
        last = self.history[-1]
        out = {
            "n_kg_ha": last.cumulative_n_kg_ha,
            "irrigation_mm": last.cumulative_irrigation_mm,
            "yield_kg_ha": float(last.grain_yield_kg_ha) if self.terminated else float("nan"),
        }
        for key in PRESETS:
            out[key] = float(sum(r.rewards[key] for r in self.history[1:]))
        for key, spec in (extra_weights or {}).items():
            out[key] = self.cumulative_reward(spec)
        return out

    def close(self) -> None:
        self.env.close()


RESULT_COLUMNS = ("policy", "n_kg_ha", "irrigation_mm", "yield_kg_ha", "leaching_kg_ha", *PRESETS)


def score_policies(policies: Mapping[str, Any] | Iterable[str], site: str = "florida", weather: str | None = None,
                   episodes: int = 1, seed: int = 0, reward: Any = None) -> pd.DataFrame:
    """The paper's table as numbers: one row per policy, mean over ``episodes`` seasons (seeds seed, seed+1, ...).

    ``policies`` maps a row label to a baseline name, an agent or a run/agent folder (a list of baseline
    names works too). Columns: ``RESULT_COLUMNS`` (N kg/ha, irrigation mm, yield kg/ha, leaching kg N/ha,
    RF1–RF5 returns), plus ``return`` under ``reward`` when given (e.g. custom RewardWeights).
    Seasons are run by ``lmag_core.evaluation.evaluate``.
    """
    from .agents.policy import load_policy
    from .evaluation import evaluate

    if not isinstance(policies, Mapping):
        policies = {str(name): name for name in policies}
    rows = []
    for label, spec in policies.items():
        policy = load_policy(spec) if isinstance(spec, str | os.PathLike) else spec
        result = evaluate(policy, site=site, weather=weather, episodes=episodes, seed=seed, reward=reward, name=label)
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
    return make_agent(DQNConfig.for_agent(kind, site=site, lm_mode=lm_mode, seed=seed), n_layers)


__all__ = [
    "IRRIGATION_LEVELS", "MANUAL", "N_LEVELS", "RESULT_COLUMNS", "BaselinePolicy", "DayRecord", "Decision",
    "ManualPolicy", "Policy", "QPolicy", "Season", "as_policy", "score_policies", "untrained_agent",
]
