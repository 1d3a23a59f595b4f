"""lmag_core.season's readings of a season and of a policy table, on real DSSAT seasons and a real shipped agent."""

from __future__ import annotations

import numpy as np
import pytest
from conftest import needs_data

from lmag_core.env.actions import NOTHING, decode
from lmag_core.evaluation import rewards_beaten, score_policies
from lmag_core.policies import shipped
from lmag_core.policies.shipped import shipped_policies
from lmag_core.season import MANAGEMENT_COLUMNS, Season, management_days, trained_reward_scale

MLP = "florida-1982/RF1/mlp"  # the shipped MLP: a trained agent that is quick on a CPU


@pytest.fixture(scope="module")
def mlp_season():
    season = Season(site="florida-1982", policy=MLP)
    season.run()
    yield season
    season.close()


@needs_data
def test_management_days_of_a_trained_agent(mlp_season):
    scale = trained_reward_scale(MLP)
    days = management_days(mlp_season, reward_scale=scale)
    assert tuple(days.columns[: len(MANAGEMENT_COLUMNS)]) == MANAGEMENT_COLUMNS
    # every decision with N or water is a row, and only those
    acting = [r for r in mlp_season.history if r.decision and (r.decision.n_kg_ha > 0 or r.decision.irrigation_mm > 0)]
    assert list(days["day"]) == [r.day for r in acting] and len(days) > 0
    # the amounts are the decision's, applied on the next day (no cap is reached in this season)
    for row in days.itertuples():
        applied = mlp_season.history[row.day + 1]
        assert (row.n_kg_ha, row.irrigation_mm) == (applied.n_kg_ha, applied.irrigation_mm)
    assert days["n_kg_ha"].sum() == mlp_season.totals.n_kg_ha > 0
    # the margins, recomputed from one day's 25 Q-values
    row = days.iloc[0]
    q = mlp_season.history[int(row["day"])].decision.q_values.astype(np.float64)
    chosen = int(np.argmax(q))
    assert decode(chosen) == (row["n_kg_ha"], row["irrigation_mm"])
    assert row["q_margin_vs_nothing"] == pytest.approx(q[chosen] - q[NOTHING])
    assert row["q_margin_vs_next_best"] == pytest.approx(q[chosen] - np.sort(q)[-2])
    # greedy choices: never worse than another action; "nothing" is one of the others
    assert (days["q_margin_vs_next_best"] >= 0).all()
    assert (days["q_margin_vs_nothing"] >= days["q_margin_vs_next_best"]).all()
    # in the reward's units: the lab recipe learned in k$/ha
    assert scale == shipped.trained_on(MLP).reward_scale == 1e-3
    assert np.allclose(days["q_margin_vs_nothing_reward"], days["q_margin_vs_nothing"] / scale)


@needs_data
def test_an_override_against_the_agent_has_a_negative_margin():
    season = Season(site="florida-1982", policy=MLP)
    greedy = season.proposal().greedy_action
    other = (160.0, 24.0) if decode(greedy) != (160.0, 24.0) else (40.0, 0.0)
    season.step(override=other)
    days = management_days(season)
    season.close()
    assert list(days["day"]) == [0] and (days.loc[0, "n_kg_ha"], days.loc[0, "irrigation_mm"]) == other
    assert days.loc[0, "q_margin_vs_next_best"] < 0
    assert "q_margin_vs_nothing_reward" not in days  # no reward_scale given


def test_a_baseline_has_no_q_values_so_its_margins_are_nan():
    season = Season(site="florida", policy="florida-guideline")
    season.run()
    days = management_days(season, reward_scale=trained_reward_scale("florida-guideline"))
    season.close()
    assert len(days) > 0 and days["n_kg_ha"].sum() == season.totals.n_kg_ha
    assert days[["q_margin_vs_nothing", "q_margin_vs_next_best"]].isna().all().all()
    assert trained_reward_scale("florida-guideline") is None


def test_a_policy_that_does_nothing_has_no_management_days():
    season = Season(site="florida", policy="null")
    season.run()
    days = management_days(season)
    season.close()
    assert days.empty and tuple(days.columns) == MANAGEMENT_COLUMNS


def test_shipped_policies_filter_by_site_and_reward():
    names = shipped.names()
    assert shipped_policies() == names and MLP in names
    assert shipped_policies("florida-1982") == [n for n in names if n.startswith("florida-1982/")]
    assert MLP in shipped_policies("florida-1982", "RF1") and MLP in shipped_policies(reward="RF1")
    assert shipped_policies("nowhere") == [] and shipped_policies(reward="RF9") == []


@needs_data
def test_score_policies_takes_shipped_names_and_reads_against_a_baseline():
    table = score_policies(["florida-guideline", "null", MLP], site="florida-1982")
    assert list(table["policy"]) == ["florida-guideline", "null", MLP]
    assert np.isfinite(table[["yield_kg_ha", "RF1", "RF5"]].to_numpy(dtype=float)).all()
    beaten = rewards_beaten(table, "florida-guideline")
    assert set(beaten) == {"null", MLP}
    assert beaten["null"] == []  # no N, no water: ~600 kg/ha of grain
    rf1 = table.set_index("policy")["RF1"]
    assert ("RF1" in beaten[MLP]) == (rf1[MLP] > rf1["florida-guideline"])
    with pytest.raises(KeyError, match="zaragoza-survey"):
        rewards_beaten(table, "zaragoza-survey")
