"""lmag_core.results: the paper's tables, experiment tables and run curves, read from real files and real runs."""

from __future__ import annotations

import numpy as np
import pandas as pd
import pytest
from conftest import needs_data

from lab.plots import learning_curves_figure
from lmag_core.agents.dqn import DQNConfig
from lmag_core.env.rewards import PRESETS
from lmag_core.evaluation import score_policies
from lmag_core.grid.runner import write_table
from lmag_core.grid.spec import load_grid
from lmag_core.policies.schedule import shipped_schedules
from lmag_core.policies.shipped import shipped_policies
from lmag_core.results import (
    COMPARISON_COLUMNS,
    CURVE_COLUMNS,
    CURVE_TOTALS,
    KINDS,
    LIVE_SOURCE,
    NOT_IN_PAPER,
    NOT_TRAINED,
    PAPER_COLUMNS,
    PAPER_SOURCE,
    PAPER_TABLE,
    TABLE_COLUMNS,
    TABLE_SOURCE,
    ablation_rows,
    ablation_tables,
    beside_paper,
    evaluate_policy_table,
    experiment_table,
    generalisation,
    generalisation_summary,
    learning_curves,
    paper_tables,
    policy_tables,
    results_folder,
    run_curve,
    run_curves,
    table_baselines,
    table_policies,
    table_summary,
    write_policy_table,
)
from lmag_core.training.loop import train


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
    assert experiment_table("paper_tables", results=tmp_path) is None
    grid = load_grid("paper_tables")
    csv, _ = write_table(grid, runs_dir=tmp_path / "runs", results_dir=tmp_path / "experiments")  # no cell run: all pending
    table = experiment_table("paper_tables", results=tmp_path)
    assert table.equals(pd.read_csv(csv)) and len(table) == len(grid.cells)
    assert set(table["state"]) == {"pending"}


@needs_data
def test_beside_paper_groups_the_papers_rows_and_ours_by_reward(tmp_path):
    ours = score_policies(["null", "florida-guideline"], site="florida-1982")
    write_table(load_grid("paper_tables"), runs_dir=tmp_path / "runs", results_dir=tmp_path / "experiments")
    experiment = experiment_table("paper_tables", results=tmp_path)
    assert len(beside_paper("florida-1982", ours, experiment)) == 11 + 2  # pending cells are not shown

    # a done cell (its metrics as the grid's table writes them) joins its reward's group, after the paper's rows
    done = ((experiment["site"] == "florida-1982") & (experiment["reward"] == "RF2") & (experiment["agent"] == "mlp")
            & experiment["cell"].str.endswith("__seed10"))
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
        assert tuple(curve.columns) == (*CURVE_COLUMNS, *CURVE_TOTALS, "curve") and len(curve) == 1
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


# -- results/tables: the paper's Tables 2 and 3 from our policies (benchmarks/paper_tables.py) -------------
NUMBERS = list(TABLE_COLUMNS[3:])
STALE = "results/tables is stale: run python benchmarks/paper_tables.py and commit results/tables"


@pytest.mark.parametrize("site", list(PAPER_TABLE))
def test_the_committed_policy_table_holds_every_policy_of_its_site(site):
    table = policy_tables(site)
    assert tuple(table.columns) == TABLE_COLUMNS
    # the rows a fresh run writes, in its order: a policy shipped since the table was written fails here
    assert list(table["policy"]) == [p.name for p in table_policies(site)], STALE
    baselines = table_baselines(site)
    head = table.iloc[:len(baselines)]
    assert list(head["policy"]) == baselines and set(head["kind"]) == {"baseline"} and set(head["trained_on"]) == {""}
    assert set(table["kind"]) <= set(KINDS)
    schedules = table[table["kind"] == "schedule-search"]
    assert list(schedules["policy"]) == [n for n in shipped_schedules() if n.startswith(f"schedule:{site}/")]
    assert list(schedules["trained_on"]) == list(PRESETS)
    trained = table[table["kind"].isin(["mlp", "lm"])]
    assert sorted(trained["policy"]) == shipped_policies(site)
    assert [name.split("/")[1] for name in trained["policy"]] == list(trained["trained_on"])
    assert np.isfinite(table[NUMBERS].to_numpy(dtype=float)).all()
    markdown = (results_folder() / "tables" / f"{site}.md").read_text()
    assert all(f"| {name} |" in markdown for name in table["policy"]), STALE
    assert all(f"- {key}: " in markdown for key in ("command", "commit", "date", "wall time", "seeds"))


def test_gym_dssat_expert_is_a_row_only_where_its_dates_were_made():
    # the expert replays UFGA8201's treatment dates: the Florida 1982 experiment's, not Zaragoza's
    assert table_baselines("florida-1982") == ["florida-guideline", "gym-dssat-expert", "null"]
    assert table_baselines("zaragoza-1995") == ["zaragoza-survey", "null"]


@needs_data
@pytest.mark.parametrize("site", list(PAPER_TABLE))
def test_a_fresh_season_reproduces_the_committed_rows(site):
    """The empirical baseline and the RF1 schedule (a few seconds): a DSSAT or set-up change makes them stale."""
    cheap = [table_baselines(site)[0], f"schedule:{site}/RF1"]
    fresh = evaluate_policy_table(site, only=cheap).set_index("policy")
    committed = policy_tables(site).set_index("policy").loc[cheap]
    assert list(fresh.index) == cheap and fresh[["kind", "trained_on"]].equals(committed[["kind", "trained_on"]])
    # the committed file is rounded to 3 decimals
    np.testing.assert_allclose(fresh[NUMBERS].to_numpy(dtype=float), committed[NUMBERS].to_numpy(dtype=float),
                               rtol=0, atol=1e-3, err_msg=STALE)


def test_writing_a_policy_table_again_gives_the_same_file(tmp_path):
    table = policy_tables("florida-1982")
    about = {"command": "`python benchmarks/paper_tables.py`", "commit": "abc1234", "date": "2026-12-15"}
    csv, md = write_policy_table("florida-1982", table, about, tmp_path)
    first = csv.read_text()
    assert write_policy_table("florida-1982", policy_tables("florida-1982", results=tmp_path), about, tmp_path)[0] == csv
    assert csv.read_text() == first and policy_tables("florida-1982", results=tmp_path).equals(table)
    text = md.read_text()
    assert "- commit: abc1234" in text and "## How each policy was made" in text
    with pytest.raises(FileNotFoundError, match="benchmarks/paper_tables.py"):
        policy_tables("zaragoza-1995", results=tmp_path)


def test_beside_paper_marks_the_papers_cells_we_have_no_policy_for():
    table = policy_tables("florida-1982")
    no_lm = table[table["kind"] != "lm"]  # so every preset has at least its LM cell missing
    side = beside_paper("florida-1982", no_lm, source=TABLE_SOURCE, mark_missing=True)
    missing = side[side["policy"] == NOT_TRAINED]
    have = set(zip(no_lm["trained_on"], no_lm["kind"], strict=True))
    expected = {(r, a) for r in PRESETS for a in ("mlp", "lm")} - have
    assert {("RF1", "lm"), ("RF5", "lm")} <= expected
    assert sorted(zip(missing["reward_trained"], missing["agent"], strict=True)) == sorted(expected)
    assert set(missing["source"]) == {TABLE_SOURCE} and missing[list(PRESETS)].isna().all().all()
    assert len(side) == len(paper_tables("florida-1982")) + len(no_lm) + len(expected)
    assert list(side["reward_trained"]) == sorted(side["reward_trained"], key=["", *PRESETS].index)
    rf1 = side[side["reward_trained"] == "RF1"]  # the paper's two rows, then ours: MLPs, LM, schedule-search
    assert list(rf1["source"][:2]) == [PAPER_SOURCE] * 2
    n_mlp = int(((no_lm["trained_on"] == "RF1") & (no_lm["kind"] == "mlp")).sum())  # 1982 and generated weather
    assert n_mlp >= 1 and list(rf1["agent"][2:]) == ["mlp"] * n_mlp + ["lm", "schedule-search"]
    assert NOT_TRAINED not in set(beside_paper("florida-1982", no_lm)["policy"])


def test_the_summary_says_per_preset_what_beats_the_baseline():
    table = policy_tables("florida-1982").reset_index(drop=True)
    baseline = table.iloc[0]
    rf1 = table.index[table["policy"] == "schedule:florida-1982/RF1"][0]
    rf2 = table.index[table["policy"] == "schedule:florida-1982/RF2"][0]
    table.loc[rf1, "RF1"], table.loc[rf2, "RF2"] = baseline["RF1"] + 1.0, baseline["RF2"] - 1.0
    lines = table_summary(table[table["kind"] != "lm"])
    assert len(lines) == len(PRESETS) + 1
    assert lines[0].startswith(f"RF1: {baseline['policy']} {baseline['RF1']:.1f}; ")
    assert f"schedule:florida-1982/RF1 {baseline['RF1'] + 1:.1f} (beats)" in lines[0]
    assert f"schedule:florida-1982/RF2 {baseline['RF2'] - 1:.1f} (does not beat)" in lines[1]
    assert all("lm not trained yet" in line for line in lines)
    assert lines[-1].startswith("RF1 return, trained for RF1: lm not trained yet, mlp ")


def test_the_generalisation_study_covers_every_held_out_season_and_its_summary_is_its_seasons():
    """results/generalisation/: each policy plays each UFGA year once and the same 20 generated seeds."""
    study = generalisation()
    if study is None:
        pytest.skip(f"{results_folder() / 'generalisation'} is not written yet (python benchmarks/generalisation.py)")
    seasons, summary = study
    policies = list(dict.fromkeys(seasons["policy"]))
    assert {"guideline", "1982 schedule"} <= set(policies) and any("generated weather" in p for p in policies)
    for _, group in seasons.groupby("policy"):
        years = group.loc[group["weather"] == "historical", "year"]
        assert years.is_unique and 1982 in set(years) and len(years) >= 20
        generated = group.loc[group["weather"] == "generated", "seed"]
        assert list(generated) == list(seasons.loc[(seasons["policy"] == policies[0])
                                                   & (seasons["weather"] == "generated"), "seed"])
        assert len(generated) == 20
    again = generalisation_summary(seasons)
    pd.testing.assert_frame_equal(again.reset_index(drop=True), summary, check_dtype=False, atol=1e-6)


def test_ablation_tables_put_our_cells_and_florida_rows_beside_the_papers_rf1():
    ours = policy_tables("florida-1982").set_index("policy")
    done = {"cell": "florida-1982__RF1__lm-irrigation__seed0", "state": "done", "seasons": 150, "n_kg_ha": 360.0,
            "irrigation_mm": 120.0, "yield_kg_ha": 11000.0, "RF1": 1234.5}
    running = {**done, "cell": "florida-1982__RF1__lm__seed0", "state": "running", "RF1": 999.0}
    random_lm = {**done, "cell": "florida-1982__RF1__lm-random__seed0", "seasons": 400, "RF1": 654.0}
    mlp = {**done, "cell": "florida-1982__RF1__mlp-3layer__seed0", "seasons": 500, "RF1": 1400.0}
    old_mlp = {**done, "cell": "florida-1982__RF1__mlp-irrigation__seed0", "RF1": 1111.0}
    old_random = {**done, "cell": "florida-1982__RF1__lm-random__seed0", "RF1": 321.0}
    table4, table5 = ablation_tables(experiments={"ablations": pd.DataFrame([done, running, random_lm, mlp]),
                                                  "ablations_mlp": pd.DataFrame([old_mlp, old_random])})
    rows = table4.set_index(["agent", "fertilization", "irrigation"])
    assert rows.loc[("guideline", "baseline", "baseline"), "RF1"] == ours.loc["florida-guideline", "RF1"]
    assert rows.loc[("LM", "baseline", "trained"), "RF1"] == 1234.5 and rows.loc[("LM", "baseline", "trained"), "seasons"] == 150
    assert rows.loc[[("LM", "trained", "trained"), ("LM", "trained", "baseline")], "RF1"].isna().all()  # not done
    old = "MLP (recipe before demonstrations)"
    assert rows.loc[(old, "baseline", "trained"), "RF1"] == 1111.0 and pd.isna(rows.loc[(old, "trained", "trained"), "RF1"])
    assert list(table4["paper_RF1"]) == [984, 1376, 1157, 1464, 1376, 1157, 1464]  # lmag_core/results/reported/table4_ablation.csv
    by_arch = table5.set_index("paper_architecture")
    assert by_arch.loc["Three-layer MLP", "RF1"] == 1400.0 and by_arch.loc["Three-layer MLP", "paper_RF1"] == 1425
    assert pd.isna(by_arch.loc["DistilBERT", "RF1"]) and by_arch.loc["DistilBERT", "paper_RF1"] == 1464  # running
    unpretrained = table5.loc[table5["paper_architecture"] == NOT_IN_PAPER]  # the paper has no such rows
    assert list(unpretrained["RF1"]) == [654.0, 321.0] and list(unpretrained["seasons"]) == [400, 150]
    assert unpretrained["paper_RF1"].isna().all() and unpretrained["agent"].str.contains("random weights").all()
    committed4, _ = ablation_tables()  # the committed grid tables, where they are written
    for (_, _, _, source), rf1 in zip(ablation_rows()[0], committed4["RF1"], strict=True):
        grid = experiment_table(source[1]) if source[0] == "cell" else None
        if grid is not None and source[2] in set(grid.loc[grid["state"] == "done", "cell"]):
            assert rf1 == grid.set_index("cell").loc[source[2], "RF1"]
