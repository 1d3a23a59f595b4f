"""Evaluation on the real DSSAT: the baselines' table row, the metrics' bookkeeping, measurement noise."""

import numpy as np
import pandas as pd
import pytest
from conftest import needs_data

from lmag_core import DSSATMaizeEnv, make_baseline
from lmag_core.agents.policy import MLPAgent
from lmag_core.env.play import METRICS, ObservationNoise
from lmag_core.evaluation import TABLE6_NOISE, compare, evaluate, noise_study, score_policies


@needs_data
def test_florida_guideline_row_of_table2(tmp_path):
    result = evaluate(make_baseline("florida-guideline"), site="florida-1982", episodes=1, seed=0, reward="RF1")
    row = result.episodes.iloc[0]
    assert row["n_kg_ha"] == 360 and row["irrigation_mm"] == pytest.approx(368.3, abs=0.1)
    assert row["yield_kg_ha"] == pytest.approx(11020, abs=1)
    assert row["RF1"] == pytest.approx(1051.63, abs=0.1) and row["return"] == pytest.approx(row["RF1"])
    # every reward is the season's totals weighted by its preset
    y, n, w, leach = row["yield_kg_ha"], row["n_kg_ha"], row["irrigation_mm"], row["leaching_kg_ha"]
    assert row["RF2"] == pytest.approx(0.158 * y - 0.79 * n)
    assert row["RF3"] == pytest.approx(0.158 * y - 1.1 * w)
    assert row["RF5"] == pytest.approx(0.2 * y - n - w - 5 * leach, abs=0.01)
    assert list(result.summary.index) == ["mean", "std"] and set(METRICS) <= set(result.summary.columns)
    path = result.to_csv(tmp_path / "guideline.csv")
    assert pd.read_csv(path).shape[0] == 1 and (tmp_path / "guideline_summary.csv").is_file()
    md = result.to_markdown()
    assert md.startswith("| ") and "RF5" in md and "1051.6 ± 0.0" in md


@needs_data
def test_lean_baseline_irrigates_on_water_stress_on_the_action_grid():
    """`lean` (a demonstrator): 200 kg N in grid doses, and 24 mm only the day after stress shows, >= 5 d apart."""
    from lmag_core.env.play import make_eval_env, play_season
    from lmag_core.variables import scalar

    class Recording:  # `lean`, noting the stress each day's decision saw
        def __init__(self):
            self.policy, self.days = make_baseline("lean"), []

        def reset(self):
            self.policy.reset()

        def decide(self, obs):
            self.days.append((scalar(obs, "swfac"), self.policy.decide(obs)))
            return self.days[-1][1]

    recording, env = Recording(), make_eval_env("florida-1982")
    try:
        row = play_season(recording, env, seed=0)
    finally:
        env.close()
    decisions = recording.days
    irrigated = [day for day, (_, d) in enumerate(decisions) if d.irrigation_mm > 0]
    assert irrigated and all(decisions[day][0] < 0.95 and decisions[day][1].irrigation_mm == 24 for day in irrigated)
    assert min(np.diff(irrigated)) >= 5 and any(swfac < 0.95 for swfac, d in decisions if d.irrigation_mm == 0)
    assert all(d.action is not None for _, d in decisions)  # every day on the 25-action grid
    assert row["n_kg_ha"] == 200 and row["irrigation_mm"] == 24 * len(irrigated)
    assert row["RF1"] == pytest.approx(1139.76, abs=0.1)  # above the guideline's 1051.6 with 45 % less N


def test_generated_weather_varies_and_summarises():
    null = make_baseline("null")
    result = evaluate(null, site="florida", episodes=2, seed=3)
    frame = result.episodes
    assert list(frame["seed"]) == [3, 4] and (frame["n_kg_ha"] == 0).all()
    assert result.summary.loc["mean", "yield_kg_ha"] == pytest.approx(frame["yield_kg_ha"].mean())
    assert result.summary.loc["std", "RF1"] == pytest.approx(frame["RF1"].std())
    scores = pd.concat([score_policies({"null": null}, site="florida", episodes=2, seed=3, spread=True),
                        score_policies({"again": "null"}, site="florida", episodes=1, seed=3, spread=True)])
    assert scores.iloc[0]["RF1"] == result.summary.loc["mean", "RF1"]  # the same seasons, tabulated
    table = compare(scores)
    assert list(table.index) == ["null", "again"] and table.loc["again", "RF1"].endswith("± 0.0")
    assert table.loc["null", "RF1"] == result.table_row().loc["null", "RF1"]  # one format for both


def test_observation_noise_perturbs_only_what_is_observed():
    env = ObservationNoise(DSSATMaizeEnv(site="florida"), TABLE6_NOISE["combined"], seed=0)
    clean = DSSATMaizeEnv(site="florida")  # the same season without noise: what is true
    obs, _ = env.reset(seed=1)
    true, _ = clean.reset(seed=1)
    for _ in range(3):
        obs, _, _, _, info = env.step(5)
        true, _, _, _, clean_info = clean.step(5)
    assert info == clean_info  # rewards, amounts and leaching come from the noise-free simulation
    assert np.all(np.abs(obs["sw"] - true["sw"]) <= 0.02 + 1e-6) and not np.allclose(obs["sw"], true["sw"])
    assert abs(obs["tmax"] - true["tmax"]) <= 2 + 1e-5 and obs["tmax"] != true["tmax"]
    assert abs(obs["srad"] / true["srad"] - 1) <= 0.02 + 1e-6
    for name in ("dap", "vstage", "cumsumfert", "grnwt"):  # untouched variables
        assert obs[name] == true[name]
    again = ObservationNoise(DSSATMaizeEnv(site="florida"), TABLE6_NOISE["combined"])
    obs2, _ = again.reset(seed=1)
    for _ in range(3):
        obs2, *_ = again.step(5)
    assert np.array_equal(obs2["sw"], obs["sw"])  # the noise is seeded by reset
    with pytest.raises(ValueError):
        ObservationNoise(DSSATMaizeEnv(site="florida"), {"sw": {"percent": 2}})
    with pytest.raises(KeyError):
        ObservationNoise(DSSATMaizeEnv(site="florida"), {"soil_water": {"absolute": 0.02}})


def test_noise_study_table6_shape_and_clean_reference():
    agent = MLPAgent(9, seed=0)
    settings = {k: TABLE6_NOISE[k] for k in ("soil water ±0.05", "LAI ±20%", "combined")}
    table = noise_study(agent, settings, repeats=2, site="florida", seed=0, max_episode_steps=15)
    assert list(table.index) == ["no noise", *settings]
    assert list(table.columns) == ["noise", "mean", "std", "decrease_pct"]
    assert table.loc["no noise", "decrease_pct"] == 0.0
    clean = table.loc["no noise", "mean"]
    for label in settings:
        assert table.loc[label, "decrease_pct"] == pytest.approx(100 * (clean - table.loc[label, "mean"]) / abs(clean))
    assert table.loc["combined", "noise"].startswith("sw ±0.02")


@needs_data
@pytest.mark.parametrize("site", ["florida-1982", "zaragoza-1995"])
def test_every_baseline_has_finite_rewards_on_both_sites(site):
    from lmag_core import available_baselines

    for name in available_baselines():
        row = evaluate(make_baseline(name), site=site, episodes=1, seed=0).episodes.iloc[0]
        for column in ("RF1", "RF2", "RF3", "RF4", "RF5", "n_kg_ha", "irrigation_mm", "yield_kg_ha", "leaching_kg_ha"):
            assert np.isfinite(row[column]), (site, name, column)
        assert row["yield_kg_ha"] > 0, (site, name)
