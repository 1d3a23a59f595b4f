"""Playing a policy for whole seasons and tallying them: the mechanics of every evaluation.

:func:`play` runs a :class:`~lmag_core.env.policy.Policy` for ``n`` seasons greedily and returns an
:class:`EvaluationResult`: one row per season and a summary (mean and std) of N input (kg/ha), irrigation (mm),
grain yield (kg/ha), nitrate leaching (kg N/ha) and the return under each preset RF1-RF5 (and under ``reward``,
as ``return``). :func:`lmag_core.evaluation.evaluate` takes a policy by name and calls it.

Measurement noise (Table 6) perturbs what the policy *observes*, never the simulation: an
:class:`ObservationNoise` wrapper adds noise to the observation dict each day, while rewards, yield and
leaching come from the noise-free simulation (``info``). A noise setting is data, ``{variable: {kind: scale}}``:

* ``{"absolute": a}``: x + a·u (soil water ±0.02 cm³/cm³, temperature ±1 °C);
* ``{"relative": a}``: x·(1 + a·u) (solar radiation ±2 %, LAI ±10 %, rainfall at 90 % accuracy = ±10 %).

u is drawn independently per value and day, uniform on [-1, 1] (default, the table's "±") or standard
normal (``distribution="gaussian"``, the scale is then one standard deviation). Variables whose schema range
starts at 0 are kept non-negative. Rainfall is not part of the paper's 'all'-mode state, so rainfall noise
changes nothing for agents that read only that state (it does for a policy that reads ``rain``).
"""

from __future__ import annotations

from collections.abc import Mapping, Sequence
from dataclasses import dataclass
from pathlib import Path

import gymnasium as gym
import numpy as np
import pandas as pd

from lmag_core.env.policy import Policy
from lmag_core.env.rewards import PRESETS, as_weights
from lmag_core.env.totals import TOTAL_FIELDS, SeasonTotals
from lmag_core.errors import ConfigError
from lmag_core.report import to_markdown
from lmag_core.variables import variable

METRICS = (*TOTAL_FIELDS, *PRESETS)
METRIC_LABELS = {
    "n_kg_ha": "N input (kg/ha)", "irrigation_mm": "Irrigation (mm)", "yield_kg_ha": "Yield (kg/ha)",
    "leaching_kg_ha": "N leaching (kg/ha)", "return": "Return",
}
LOWER_IS_BETTER = ("n_kg_ha", "irrigation_mm", "leaching_kg_ha")  # inputs and losses; for the rest, higher
DISTRIBUTIONS = ("uniform", "gaussian")


class ObservationNoise(gym.ObservationWrapper):
    """Adds measurement noise to the observed variables (``info`` keeps the noise-free quantities)."""

    def __init__(self, env: gym.Env, noise: Mapping[str, Mapping[str, float]], distribution: str = "uniform",
                 seed: int | None = None) -> None:
        super().__init__(env)
        if not isinstance(env.observation_space, gym.spaces.Dict):
            raise ValueError("ObservationNoise perturbs variables by name: it needs observation='dict'")
        if distribution not in DISTRIBUTIONS:
            raise ValueError(f"distribution must be one of {DISTRIBUTIONS}, not {distribution!r}")
        for name, spec in noise.items():
            variable(name)  # unknown variables raise
            if set(spec) - {"absolute", "relative"} or not spec:
                raise ValueError(f"noise of {name!r} must be {{'absolute': a}} and/or {{'relative': a}}, got {spec}")
        self.noise = {k: dict(v) for k, v in noise.items()}
        self.distribution = distribution
        self.rng = np.random.default_rng(seed)

    def reset(self, *, seed: int | None = None, options: dict | None = None):
        if seed is not None:
            self.rng = np.random.default_rng([seed, 0x6E6F697365])  # noise stream apart from the env's
        return super().reset(seed=seed, options=options)

    def _draw(self, shape) -> np.ndarray:
        if self.distribution == "uniform":
            return self.rng.uniform(-1.0, 1.0, size=shape)
        return self.rng.standard_normal(size=shape)

    def observation(self, obs: dict) -> dict:
        noisy = dict(obs)
        for name, spec in self.noise.items():
            x = np.asarray(obs[name], dtype=np.float64)
            if "relative" in spec:
                x = x * (1.0 + spec["relative"] * self._draw(x.shape))
            if "absolute" in spec:
                x = x + spec["absolute"] * self._draw(x.shape)
            if variable(name).low == 0:
                x = np.maximum(x, 0.0)
            noisy[name] = x.astype(np.float32)
        return noisy


FILLS = ("absent", "mid", "last")  # what a missing sensor's value becomes (MissingSensors)


class MissingSensors(gym.ObservationWrapper):
    """Some observed variables unavailable from day ``from_day`` of the season on (``info`` keeps the truth).

    ``fill``: ``"absent"`` gives NaN, which the LM agent reads as a sentence without the value (a [PAD] token,
    masked out) and the MLP agent refuses; ``"mid"`` gives the middle of the variable's normalisation range;
    ``"last"`` the last value read before ``from_day`` (so ``from_day`` ≥ 1). Evaluation only: the agents are
    not retrained.
    """

    def __init__(self, env: gym.Env, missing: Sequence[str], fill: str = "absent", from_day: int = 0) -> None:
        super().__init__(env)
        if not isinstance(env.observation_space, gym.spaces.Dict):
            raise ConfigError("MissingSensors hides variables by name: it needs observation='dict'")
        unknown = [n for n in missing if n not in env.observation_space.spaces]
        if unknown or not missing:
            raise ConfigError(f"missing sensors {unknown or list(missing)} are not observed variables; choose from "
                              f"{', '.join(env.observation_space.spaces)}")
        if fill not in FILLS:
            raise ConfigError(f"fill={fill!r}: a missing sensor's value is one of {', '.join(FILLS)}")
        if fill == "last" and from_day < 1:
            raise ConfigError("fill='last' needs a value read before the sensor goes: give from_day >= 1")
        self.missing, self.fill, self.from_day = tuple(missing), fill, int(from_day)
        self._day, self._last = 0, {}

    def reset(self, *, seed: int | None = None, options: dict | None = None):
        self._day, self._last = 0, {}
        return super().reset(seed=seed, options=options)

    def step(self, action):
        self._day += 1
        return super().step(action)

    def observation(self, obs: dict) -> dict:
        if self._day < self.from_day:
            self._last = {name: np.array(obs[name]) for name in self.missing}
            return obs
        shown = dict(obs)
        for name in self.missing:
            shape = np.shape(obs[name])
            if self.fill == "absent":
                shown[name] = np.full(shape, np.nan, dtype=np.float32)
            elif self.fill == "mid":
                var = variable(name)
                shown[name] = np.full(shape, (var.low + var.high) / 2, dtype=np.float32)
            else:
                shown[name] = self._last[name].astype(np.float32)
        return shown


@dataclass
class EvaluationResult:
    """Per-season rows and their summary (index 'mean', 'std') for one policy."""

    policy: str
    episodes: pd.DataFrame
    summary: pd.DataFrame

    def table_row(self) -> pd.DataFrame:
        """One row of the paper's Tables 2/3: 'mean ± std' per metric."""
        return pd.DataFrame([table_cells(self.summary.loc["mean"], self.summary.loc["std"])], index=[self.policy])

    def to_csv(self, path: str | Path) -> Path:
        """Per-season rows to ``path``; the summary beside it as ``<stem>_summary.csv``."""
        path = Path(path)
        self.episodes.to_csv(path, index=False)
        self.summary.to_csv(path.with_name(f"{path.stem}_summary.csv"))
        return path

    def to_markdown(self) -> str:
        return to_markdown(self.table_row())



def table_cells(means: Mapping[str, float], stds: Mapping[str, float]) -> dict[str, str]:
    """A row of the paper's Tables 2/3: 'mean ± std' per metric, headed by its label (the mean alone without a
    finite std)."""
    return {METRIC_LABELS.get(k, k): f"{m:.1f} ± {stds[k]:.1f}" if np.isfinite(stds[k]) else f"{m:.1f}"
            for k, m in means.items()}


def make_eval_env(site: str = "florida-1982", weather: str | None = None, mode: str = "all",
                  noise: Mapping | None = None, distribution: str = "uniform", max_episode_steps: int | None = None,
                  noise_seed: int | None = None, years: list[int] | None = None,
                  sensors: Mapping | None = None) -> gym.Env:
    """The environment a policy is evaluated in (dict actions: a Decision's amounts); optional observation noise
    and missing sensors (``sensors``: :class:`MissingSensors`' keywords, e.g. ``{"missing": ["sw"], "fill": "mid"}``)."""
    from lmag_core.env.maize import DSSATMaizeEnv

    env: gym.Env = DSSATMaizeEnv(site=site, weather=weather, mode=mode, action_format="dict", years=years)
    if max_episode_steps is not None:
        env = gym.wrappers.TimeLimit(env, max_episode_steps=max_episode_steps)
    if noise:
        env = ObservationNoise(env, noise, distribution, seed=noise_seed)
    if sensors:
        env = MissingSensors(env, **sensors)
    return env


def play_season(policy: Policy, env: gym.Env, seed: int, reward=None) -> dict:
    """One season of ``policy`` in ``env``; its totals (and the return under ``reward`` as ``return``)."""
    obs, info = env.reset(seed=seed)
    policy.reset()
    totals = SeasonTotals(extra={"return": reward} if reward is not None else {})
    done = False
    while not done:
        obs, _, terminated, truncated, info = env.step(policy.decide(obs).env_action())
        totals.add(info, terminated)
        done = terminated or truncated
    return {"seed": seed, **totals.row()}


def check_soil_layers(policy, site: str, n_layers: int) -> None:
    """An agent reads a fixed number of soil layers: refuse a site with another number, in words."""
    expected = getattr(policy, "n_layers", None)
    if expected is not None and expected != n_layers:
        raise ConfigError(f"{getattr(policy, 'name', 'the agent')} reads a soil of {expected} layers, but site "
                          f"{site!r} has {n_layers}: evaluate it on a site with {expected} soil layers, "
                          f"or train an agent on {site}")


def play(policy: Policy, site: str = "florida-1982", weather: str | None = None, episodes: int = 1, seed: int = 0,
             reward=None, mode: str = "all", noise: Mapping | None = None, distribution: str = "uniform",
             max_episode_steps: int | None = None, name: str | None = None,
             years: list[int] | None = None, sensors: Mapping | None = None) -> EvaluationResult:
    """Play ``policy`` greedily for ``episodes`` seasons (seeds ``seed``, ``seed + 1``, ...) and summarise them.

    ``reward`` (a preset name, weights or 'w1,w2,w3,w4') adds a ``return`` column under that reward. ``years``:
    with ``weather="historical"``, the years a season's weather is drawn from (``[1990]``: that year's weather).
    ``noise`` and ``sensors`` change what the policy observes (:class:`ObservationNoise`, :class:`MissingSensors`).
    """
    weights = as_weights(reward) if reward is not None else None
    env = make_eval_env(site, weather, mode, noise, distribution, max_episode_steps, noise_seed=seed, years=years,
                        sensors=sensors)
    try:
        check_soil_layers(policy, site, env.unwrapped.n_layers)
        rows = [{"episode": i, **play_season(policy, env, seed + i, weights)} for i in range(episodes)]
    finally:
        env.close()
    frame = pd.DataFrame(rows)
    metrics = [*METRICS, *(["return"] if weights is not None else [])]
    summary = frame[metrics].agg(["mean", "std"])
    if episodes == 1:
        summary.loc["std"] = 0.0
    label = name or getattr(policy, "name", None) or type(policy).__name__
    return EvaluationResult(str(label), frame, summary)

