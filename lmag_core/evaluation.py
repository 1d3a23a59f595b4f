"""Evaluate policies by name on DSSAT: the paper's Tables 2/3 (inputs, yield, RF1-RF5) and Table 6 (noise).

``evaluate(policy, site=..., episodes=n, seed=...)`` takes a policy or what
:func:`~lmag_core.policies.catalog.load_policy` accepts (a baseline name, a shipped policy, an agent or run
folder) and plays it with :func:`lmag_core.env.play.play`, which returns an
:class:`~lmag_core.env.play.EvaluationResult`. :func:`noise_study` is Table 6: the return under each
measurement-noise setting of :data:`TABLE6_NOISE` (the noise model: :mod:`lmag_core.env.play`).
"""

from __future__ import annotations

from collections.abc import Mapping

import numpy as np
import pandas as pd

from lmag_core.env.play import EvaluationResult, play
from lmag_core.policies.catalog import load_policy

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
             years: list[int] | None = None) -> EvaluationResult:
    """:func:`~lmag_core.env.play.play` for ``policy``: a Policy, or what ``load_policy`` accepts."""
    return play(load_policy(policy), site, weather, episodes, seed, reward, mode, noise, distribution,
                max_episode_steps, name, years)


def compare(results: list[EvaluationResult]) -> pd.DataFrame:
    """Several policies' table rows stacked: the paper's Tables 2/3."""
    return pd.concat([r.table_row() for r in results])


def noise_study(policy, settings: Mapping[str, Mapping] = TABLE6_NOISE, repeats: int = 3, site: str = "florida-1982",
                weather: str | None = None, seed: int = 0, reward="RF1", distribution: str = "uniform",
                max_episode_steps: int | None = None, mode: str = "all") -> pd.DataFrame:
    """Table 6: the policy's return under ``reward`` for each noise setting, ``repeats`` seasons each.

    Columns: setting, mean, std, decrease_pct (versus the 'no noise' setting, evaluated first if absent).
    """
    settings = dict(settings)
    if "no noise" not in settings:
        settings = {"no noise": {}, **settings}
    rows = []
    for label, spec in settings.items():
        result = evaluate(policy, site, weather, repeats, seed, reward, mode=mode, noise=spec,
                          distribution=distribution, max_episode_steps=max_episode_steps, name=label)
        rows.append({"setting": label, "noise": _describe(spec), "mean": result.summary.loc["mean", "return"],
                     "std": result.summary.loc["std", "return"]})
    table = pd.DataFrame(rows).set_index("setting")
    clean = table.loc["no noise", "mean"]
    table["decrease_pct"] = 100.0 * (clean - table["mean"]) / abs(clean) if clean else np.nan
    return table


def _describe(spec: Mapping) -> str:
    if not spec:
        return "N/A"
    parts = []
    for name, kinds in spec.items():
        for kind, scale in kinds.items():
            parts.append(f"{name} ±{scale * 100:g}%" if kind == "relative" else f"{name} ±{scale:g}")
    return ", ".join(parts)
