"""lmag_core.results: the paper's tables, experiment tables and run curves, read from real files and real runs."""

from __future__ import annotations

import numpy as np
import pandas as pd
import pytest
from conftest import needs_data

from lab.plots import learning_curves_figure
from lmag_core.agents.dqn import DQNConfig
from lmag_core.experiments import write_table
from lmag_core.grid import load_grid
from lmag_core.results import (
    COMPARISON_COLUMNS,
    CURVE_COLUMNS,
    LIVE_SOURCE,
    PAPER_COLUMNS,
    PAPER_SOURCE,
    beside_paper,
    experiment_table,
    learning_curves,
    paper_tables,
    run_curve,
    run_curves,
)
from lmag_core.rewards import PRESETS
from lmag_core.season import score_policies
from lmag_core.training import train


def test_paper_tables_hold_tables_2_and_3_as_reported():
    table = paper_tables()
    assert tuple(table.columns) == PAPER_COLUMNS
    for site in ("florida-1982", "zaragoza-1995"):
        rows = paper_tables(site)
        assert set(rows["site"]) == {site} and len(rows) == 11  # the baseline, then MLP and LM per preset
        assert list(rows["agent"]) == ["baseline", *["mlp", "lm"] * len(PRESETS)]
        assert list(rows["reward_trained"]) == ["", *[p for p in PRESETS for _ in range(2)]]
        assert np.isfinite(rows[list(PAPER_COLUMNS[4:])].to_numpy()).all()
    florida = paper_tables("florida-1982").set_index("policy")
    assert florida.loc["Empirical Baseline", "RF1"] == 984  # ours scores 1051.6: another DSSAT set-up
    assert florida.loc["Policy1: LM-based Agent", "n_kg_ha"] == 122


def test_an_experiment_table_is_none_until_written_then_read_back(tmp_path):
    assert experiment_table("paper_tables", results_dir=tmp_path) is None
    grid = load_grid("paper_tables")
    csv, _ = write_table(grid, runs_dir=tmp_path / "runs", results_dir=tmp_path)  # no cell run: all pending
    table = experiment_table("paper_tables", results_dir=tmp_path)
    assert table.equals(pd.read_csv(csv)) and len(table) == len(grid.cells)
    assert set(table["state"]) == {"pending"}


@needs_data
def test_beside_paper_groups_the_papers_rows_and_ours_by_reward(tmp_path):
    ours = score_policies(["null", "florida-guideline"], site="florida-1982")
    write_table(load_grid("paper_tables"), runs_dir=tmp_path / "runs", results_dir=tmp_path)
    experiment = experiment_table("paper_tables", results_dir=tmp_path)
    assert len(beside_paper("florida-1982", ours, experiment)) == 11 + 2  # pending cells are not shown

    # a done cell (its metrics as the grid's table writes them) joins its reward's group, after the paper's rows
    done = (experiment["site"] == "florida-1982") & (experiment["reward"] == "RF2") & (experiment["agent"] == "mlp")
    experiment.loc[done, ["state", "n_kg_ha", "irrigation_mm", "yield_kg_ha", *PRESETS]] = \
        ["done", 200.0, 300.0, 11000.0, 1200.0, 1500.0, 1300.0, 1000.0, 900.0]
    table = beside_paper("florida-1982", ours, experiment)
    assert tuple(table.columns) == COMPARISON_COLUMNS and len(table) == 11 + 2 + 1
    assert list(table["source"][:3]) == [PAPER_SOURCE, LIVE_SOURCE, LIVE_SOURCE]  # the baselines first
    assert set(table["agent"][:3]) == {"baseline"}
    rf2 = table[table["reward_trained"] == "RF2"]
    assert list(rf2["source"]) == [PAPER_SOURCE, PAPER_SOURCE, "ours: paper_tables grid"]
    assert rf2["policy"].iloc[-1] == experiment.loc[done, "cell"].iloc[0] and rf2["RF2"].iloc[-1] == 1500.0
    assert list(table["reward_trained"]) == sorted(table["reward_trained"], key=["", *PRESETS].index)


@pytest.fixture(scope="module")
def short_runs(tmp_path_factory):
    """Two real one-season MLP runs on the embedded site: one with a greedy evaluation, one without."""
    folder = tmp_path_factory.mktemp("runs")
    common = dict(site="florida", episodes=1, max_episode_steps=8, checkpoint_every=1, seed=0)
    greedy = train(DQNConfig.for_agent("mlp", eval_every=1, **common), out=folder / "greedy", progress=False)
    plain = train(DQNConfig.for_agent("mlp", **common), out=folder / "plain", progress=False)
    return greedy, plain


def test_run_curve_reads_greedy_evaluations_or_else_the_training_seasons(short_runs):
    greedy, plain = short_runs
    for run, kind in ((greedy, "greedy"), (plain, "training")):
        curve = run_curve(run)
        assert tuple(curve.columns) == (*CURVE_COLUMNS, "curve") and len(curve) == 1
        row = curve.iloc[0]
        assert (row["agent"], row["site"], row["seed"], row["seasons"], row["curve"]) == ("mlp", "florida", 0, 1, kind)
        assert row["minutes"] > 0 and np.isfinite(row["return"])
    both = run_curves([greedy, plain])
    assert list(both["curve"]) == ["greedy", "training"]


def test_the_learning_curves_figure_overlays_class_runs_on_the_full_curves(short_runs):
    curves, references = learning_curves("florida-1982")
    class_runs = run_curves(short_runs)
    fig = learning_curves_figure(curves, references, class_runs=class_runs)
    groups = [t.meta for t in fig.data]
    assert groups.count("full run") == curves.groupby(["agent", "seed"]).ngroups > 0
    names = [t.name for t in fig.data if t.meta == "this class"]
    assert names == ["mlp florida seed 0: this class, greedy evaluations",
                     "mlp florida seed 0: this class, training seasons' returns (ε-greedy)"]
    assert "class runs on florida, full runs on florida-1982" in fig.layout.title.text  # not the same set-up
    # every point is on the axes: returns below the floor are drawn on it (their value in the hover text)
    low = min(trace.y.min() for trace in fig.data)
    assert low >= fig.layout.yaxis.range[0]
    assert learning_curves_figure(curves, references).layout.title.text == "Greedy return while training"
