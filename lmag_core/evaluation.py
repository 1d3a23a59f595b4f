"""Evaluate policies by name on DSSAT: the paper's Tables 2/3 (inputs, yield, RF1-RF5) and Table 6 (noise).

``evaluate(policy, site=..., episodes=n, seed=...)`` takes a policy or what
:func:`~lmag_core.policies.catalog.load_policy` accepts (a baseline name, a shipped policy, an agent or run
folder) and plays it with :func:`lmag_core.env.play.play`, which returns an
:class:`~lmag_core.env.play.EvaluationResult`. :func:`noise_study` is Table 6: the return under each
measurement-noise setting of :data:`TABLE6_NOISE` (the noise model: :mod:`lmag_core.env.play`).
"""

from __future__ import annotations

import math
import sys
from collections.abc import Iterable, Mapping, Sequence
from contextlib import nullcontext
from typing import Any

import numpy as np
import pandas as pd

from lmag_core.env.play import EvaluationResult, play, table_cells
from lmag_core.env.rewards import PRESETS
from lmag_core.errors import ConfigError
from lmag_core.policies.catalog import load_policy
from lmag_core.variables import STATE_VARIABLES

# The paper's Table 6 settings (Tao et al. 2022's noise levels), as data.
TABLE6_NOISE: dict[str, dict[str, dict[str, float]]] = {
    "no noise": {},
    "soil water ±0.02": {"sw": {"absolute": 0.02}},
    "soil water ±0.05": {"sw": {"absolute": 0.05}},
    "temperature ±1 °C": {"tmax": {"absolute": 1.0}, "tmin": {"absolute": 1.0}},
    "temperature ±2 °C": {"tmax": {"absolute": 2.0}, "tmin": {"absolute": 2.0}},
    "solar radiation ±2%": {"srad": {"relative": 0.02}},
    "solar radiation ±10%": {"srad": {"relative": 0.10}},
    "rainfall 90% accuracy": {"rain": {"relative": 0.10}},
    "LAI ±10%": {"xlai": {"relative": 0.10}},
    "LAI ±20%": {"xlai": {"relative": 0.20}},
    "combined": {
        "sw": {"absolute": 0.02}, "tmax": {"absolute": 2.0}, "tmin": {"absolute": 2.0},
        "srad": {"relative": 0.02}, "rain": {"relative": 0.10}, "xlai": {"relative": 0.20},
    },
}


def evaluate(policy, site: str = "florida-1982", weather: str | None = None, episodes: int = 1, seed: int = 0,
             reward=None, mode: str = "all", noise: Mapping | None = None, distribution: str = "uniform",
             max_episode_steps: int | None = None, name: str | None = None,
             years: list[int] | None = None, sensors: Mapping | None = None) -> EvaluationResult:
    """:func:`~lmag_core.env.play.play` for ``policy``: a Policy, or what ``load_policy`` accepts."""
    return play(load_policy(policy), site, weather, episodes, seed, reward, mode, noise, distribution,
                max_episode_steps, name, years, sensors)


def score_policies(policies: Mapping[str, Any] | Iterable[str], site: str = "florida", weather: str | None = None,
                   episodes: int = 1, seed: int = 0, reward: Any = None, mode: str = "all",
                   max_episode_steps: int | None = None, spread: bool = False) -> pd.DataFrame:
    """The one table of policies, as numbers: a row per policy, the mean over ``episodes`` seasons (seeds
    ``seed``, ``seed + 1``, ...) of N kg/ha, irrigation mm, yield kg/ha, leaching kg N/ha and the return under
    every preset (:data:`lmag_core.env.play.METRICS`), plus ``return`` under ``reward`` when given; ``spread``:
    each metric's ``<metric>_std`` too.

    ``policies`` maps a row label to anything :func:`~lmag_core.policies.catalog.load_policy` accepts: a baseline
    name, a shipped policy's name (``florida-1982/RF1/mlp``), an agent, a run or agent folder (a list of names
    works too, each its own label). Agents act on one torch thread, as the shipped rows were measured.
    """
    if not isinstance(policies, Mapping):
        policies = {str(name): name for name in policies}
    rows = []
    for label, spec in policies.items():
        policy = load_policy(spec)
        agents = sys.modules.get("lmag_core.agents.policy")  # loaded whenever an agent exists
        acting = agents.one_torch_thread() if agents and isinstance(policy, agents.Agent) else nullcontext()
        with acting:
            result = play(policy, site, weather, episodes, seed, reward, mode, max_episode_steps=max_episode_steps,
                          name=str(label))
        row = {"policy": label, **result.summary.loc["mean"].to_dict()}
        if spread:
            row |= {f"{k}_std": v for k, v in result.summary.loc["std"].to_dict().items()}
        rows.append(row)
    return pd.DataFrame(rows)


def compare(scores: pd.DataFrame) -> pd.DataFrame:
    """A :func:`score_policies` table (``spread=True``) as the paper prints Tables 2/3: 'mean ± std' per metric,
    one row per policy."""
    metrics = [c for c in scores.columns if c != "policy" and not c.endswith("_std")]
    return pd.DataFrame([table_cells({m: row[m] for m in metrics}, {m: row.get(f"{m}_std", math.nan) for m in metrics})
                         for _, row in scores.iterrows()], index=list(scores["policy"]))


def rewards_beaten(table: pd.DataFrame, baseline: str, columns: Sequence[str] = tuple(PRESETS)) -> dict[str, list[str]]:
    """For every policy of a :func:`score_policies` table but ``baseline``: the reward columns under which its
    return is higher than ``baseline``'s (a row of the same table)."""
    scores = table.set_index("policy")[list(columns)]
    if baseline not in scores.index:
        raise KeyError(f"{baseline!r} is not a row of the table (policies: {', '.join(map(str, scores.index))})")
    reference = scores.loc[baseline]
    return {str(policy): [c for c in columns if row[c] > reference[c]]
            for policy, row in scores.iterrows() if policy != baseline}


def noise_study(policy, settings: Mapping[str, Mapping] = TABLE6_NOISE, repeats: int = 3, site: str = "florida-1982",
                weather: str | None = None, seed: int = 0, reward="RF1", distribution: str = "uniform",
                max_episode_steps: int | None = None, mode: str = "all", years: list[int] | None = None
                ) -> pd.DataFrame:
    """Table 6: the policy's return under ``reward`` for each noise setting, ``repeats`` seasons each (``years``:
    with historical weather, the years drawn from).

    Columns: setting, mean, std, decrease_pct (versus the 'no noise' setting, evaluated first if absent).
    """
    settings = dict(settings)
    if "no noise" not in settings:
        settings = {"no noise": {}, **settings}
    rows = []
    for label, spec in settings.items():
        result = evaluate(policy, site, weather, repeats, seed, reward, mode=mode, noise=spec,
                          distribution=distribution, max_episode_steps=max_episode_steps, name=label, years=years)
        rows.append({"setting": label, "noise": _describe(spec), "mean": result.summary.loc["mean", "return"],
                     "std": result.summary.loc["std", "return"]})
    table = pd.DataFrame(rows).set_index("setting")
    clean = table.loc["no noise", "mean"]
    table["decrease_pct"] = 100.0 * (clean - table["mean"]) / abs(clean) if clean else np.nan
    return table


def missing_sensors_study(policy, k_values: Sequence[int] = (1, 2, 4), draws: int = 5, fill: str = "absent",
                          from_day: int = 0, site: str = "florida-1982", weather: str | None = None,
                          episodes: int = 1, seed: int = 0, reward="RF1", max_episode_steps: int | None = None,
                          variables: Sequence[str] = STATE_VARIABLES, years: list[int] | None = None) -> pd.DataFrame:
    """The policy's return under ``reward`` with ``k`` of the observed ``variables`` unavailable, for each ``k``
    in ``k_values``: ``draws`` sets of ``k`` drawn without repeats (seeded by ``seed``), each played for
    ``episodes`` seasons (``years``: with historical weather, the years drawn from), no retraining
    (:class:`~lmag_core.env.play.MissingSensors`: ``fill``, ``from_day``).

    One row per set: ``k``, ``missing`` (the names), ``return`` (mean over the seasons) and ``change_pct``
    against all sensors read (``k`` 0, played first on the same seasons).
    """
    policy = load_policy(policy)
    rng = np.random.default_rng([seed, 0x6D697373])
    sets: list[tuple[str, ...]] = [()]
    for k in k_values:
        if not 0 < k <= len(variables):
            raise ConfigError(f"k={k} missing sensors: choose 1..{len(variables)}")
        drawn: set[tuple[str, ...]] = set()
        for _ in range(draws):  # distinct sets while there are enough of them
            for _ in range(100):
                chosen = tuple(sorted(rng.choice(list(variables), size=k, replace=False).tolist()))
                if chosen not in drawn:
                    break
            drawn.add(chosen)
            sets.append(chosen)
    rows = []
    for missing in sets:
        sensors = {"missing": list(missing), "fill": fill, "from_day": from_day} if missing else None
        result = play(policy, site, weather, episodes, seed, reward, max_episode_steps=max_episode_steps,
                      sensors=sensors, name=" ".join(missing) or "all read", years=years)
        rows.append({"k": len(missing), "missing": " ".join(missing), "return": result.summary.loc["mean", "return"]})
    table = pd.DataFrame(rows)
    clean = table.loc[0, "return"]
    table["change_pct"] = 100.0 * (table["return"] - clean) / abs(clean) if clean else np.nan
    return table


def _describe(spec: Mapping) -> str:
    if not spec:
        return "N/A"
    parts = []
    for name, kinds in spec.items():
        for kind, scale in kinds.items():
            parts.append(f"{name} ±{scale * 100:g}%" if kind == "relative" else f"{name} ±{scale:g}")
    return ", ".join(parts)
