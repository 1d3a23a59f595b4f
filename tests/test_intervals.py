"""The over-seeds statistics: IQM, stratified bootstrap intervals and the probability of improvement."""

import numpy as np
import pandas as pd
import pytest

from lmag_core.results.intervals import interval, iqm, probability_of_improvement, seed_table


def test_iqm_is_the_mean_of_the_middle_half_as_rliable_cuts_it():
    assert iqm([3.0, 1.0, 2.0]) == 2.0  # 3 runs: nothing cut, the mean
    assert iqm([1.0, 2.0, 3.0, 4.0, 100.0]) == 3.0  # 5 runs: one cut from each end
    assert iqm(np.arange(8.0)) == pytest.approx(np.mean([2, 3, 4, 5]))
    rows = iqm(np.array([[1.0, 2.0, 3.0, 4.0, 100.0], [0.0, 0.0, 5.0, 9.0, 9.0]]), axis=-1)
    assert rows.tolist() == [3.0, pytest.approx(14 / 3)]


def test_an_interval_holds_its_point_reproduces_and_narrows_with_agreement():
    seeds = [1300.0, 1420.0, 1500.0]
    point, low, high = interval([seeds], reps=4000)
    assert point == pytest.approx(np.mean(seeds)) and low < point < high
    assert interval([seeds], reps=4000) == (point, low, high)  # its own seed: the same interval again
    assert low >= min(seeds) and high <= max(seeds)  # resamples of these runs cannot leave their range
    assert interval([[1400.0] * 3], reps=500) == (1400.0, 1400.0, 1400.0)
    wide = interval([[1000.0, 1400.0, 1800.0]], reps=4000)
    assert wide[2] - wide[1] > high - low


def test_probability_of_improvement_counts_wins_and_half_the_ties():
    assert probability_of_improvement([[3.0, 4.0]], [[1.0, 2.0]], reps=500) == (1.0, 1.0, 1.0)
    assert probability_of_improvement([[1.0, 2.0]], [[3.0, 4.0]], reps=500)[0] == 0.0
    assert probability_of_improvement([[2.0]], [[2.0]], reps=100)[0] == 0.5
    p, low, high = probability_of_improvement([[1.0, 3.0, 5.0], [10.0, 10.0]], [[2.0, 4.0, 6.0], [0.0, 20.0]],
                                              reps=4000)
    assert p == pytest.approx(((0 + 1 + 2) / 9 + 0.5) / 2) and 0.0 <= low <= p <= high <= 1.0
    with pytest.raises(ValueError, match="same tasks"):
        probability_of_improvement([[1.0]], [[1.0], [2.0]])


def test_a_seed_table_row_per_cell_with_the_median_seeds_inputs():
    cells = pd.DataFrame([
        {"site": "s", "reward": "RF1", "agent": "mlp", "seed": seed, "state": state, "return": ret, "seasons": 500,
         "n_kg_ha": n, "irrigation_mm": 10.0 * seed, "yield_kg_ha": 9000.0, "leaching_kg_ha": 1.0, "commit": "abcdef123"}
        for seed, state, ret, n in [(10, "done", 1400.0, 200.0), (11, "done", 1200.0, 160.0),
                                    (12, "done", 1500.0, 240.0), (13, "running", 9999.0, 0.0)]])
    refs = {("s", "RF1"): {"baseline": "guide", "baseline_return": 1300.0, "best_schedule_return": 1600.0}}
    table = seed_table(cells, refs)
    (row,) = table.to_dict("records")
    assert row["seeds"] == "10 11 12" and row["returns"] == "1400.0 1200.0 1500.0"  # the running one is out
    assert row["iqm"] == pytest.approx(1366.667, abs=1e-3) and row["ci_low"] < row["iqm"] < row["ci_high"]
    assert row["median_seed"] == 10 and row["n_kg_ha"] == 200.0 and row["irrigation_mm"] == 100.0
    assert row["beats_baseline"] and row["pct_of_best_schedule"] == pytest.approx(100 * 1366.667 / 1600, abs=1e-3)
    assert row["commits"] == "abcdef1"
    assert seed_table(cells, refs, min_seeds=4).empty
