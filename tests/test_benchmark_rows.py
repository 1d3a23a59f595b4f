"""benchmarks/learning_curves.py --rows-from: a grid cell's committed curve as the benchmark's rows of one cell."""

from __future__ import annotations

import importlib.util
import shutil
from pathlib import Path

import pandas as pd
import pytest

ROOT = Path(__file__).resolve().parents[1]
EXPERIMENTS, LEARNING_CURVES = ROOT / "results" / "experiments", ROOT / "results" / "learning_curves"
SOURCE, SOURCE_CELL = "ablations", "florida-1982__RF1__lm__seed0"  # a product grid's committed LM florida curve
# a grid that trains exactly what the benchmark trains (whatever the recipe's values are), with that curve
GRID_FILE = """description = "the benchmark's LM florida seed-0 cell"
seeds = [0]

[training]
recipe = "lab"
agent = "lm"
n_envs = 2
torch_threads = 1
episodes = 100000
minutes = 60.0
checkpoint_every = 10

[axes]
site = ["florida-1982"]
reward = ["RF1"]
"""
CELL = "florida-1982__RF1__seed0"


@pytest.fixture
def bench(tmp_path, monkeypatch):
    """The benchmark module, writing into copies of the committed curves under ``tmp_path``."""
    spec = importlib.util.spec_from_file_location("learning_curves_bench", ROOT / "benchmarks" / "learning_curves.py")
    module = importlib.util.module_from_spec(spec)
    spec.loader.exec_module(module)
    (tmp_path / "curves").mkdir()
    shutil.copy(LEARNING_CURVES / "curves.csv", tmp_path / "curves" / "curves.csv")
    experiments = tmp_path / "experiments"
    experiments.mkdir()
    for suffix in ("_curves.csv", ".csv"):
        table = pd.read_csv(EXPERIMENTS / f"{SOURCE}{suffix}")
        table = table[table["cell"] == SOURCE_CELL].assign(cell=CELL)
        table.to_csv(experiments / f"bench_copy{suffix}", index=False)
    (tmp_path / "bench_copy.toml").write_text(GRID_FILE)
    monkeypatch.setattr(module, "RESULTS", tmp_path / "curves")
    monkeypatch.setattr(module, "REPLACED", tmp_path / "replaced")
    monkeypatch.setattr(module, "RUNS", tmp_path / "runs")
    monkeypatch.setattr(module, "EXPERIMENTS", experiments)
    monkeypatch.setattr(module, "ROOT", tmp_path)  # paths are printed relative to it
    return module


def test_a_grid_cell_replaces_one_cell_in_place_cut_where_the_benchmark_stops(bench, tmp_path):
    before = pd.read_csv(tmp_path / "curves" / "curves.csv")
    seeded = pd.read_csv(tmp_path / "experiments" / "bench_copy_curves.csv")
    grid = str(tmp_path / "bench_copy.toml")
    target = 1200.0  # below the run's best: the curve must be cut at its first evaluation at the target
    line = bench.take_rows(grid, CELL, "old", target=target)
    after = pd.read_csv(tmp_path / "curves" / "curves.csv")
    mine = lambda df: (df["agent"] == "lm") & (df["site"] == "florida-1982") & (df["seed"] == 0)  # noqa: E731
    first = seeded.index[seeded["return"] >= target][0]
    expected = seeded.loc[:first].drop(columns=["cell", "curve"]).reset_index(drop=True)
    pd.testing.assert_frame_equal(after[mine(after)].reset_index(drop=True), expected[list(after.columns)])
    assert after[mine(after)]["return"].iloc[-1] >= target > after[mine(after)]["return"].iloc[:-1].max()
    assert first < seeded.index[-1]  # the grid's curve went on after the cut
    pd.testing.assert_frame_equal(after[~mine(after)].reset_index(drop=True),
                                  before[~mine(before)].reset_index(drop=True))
    assert list(after.index[mine(after)])[0] == list(before.index[mine(before)])[0]  # in the old rows' place
    kept = pd.read_csv(tmp_path / "replaced" / "old" / "curves.csv")
    pd.testing.assert_frame_equal(kept.reset_index(drop=True), before[mine(before)].reset_index(drop=True))
    assert line.startswith(f"lm florida-1982 seed 0: {len(expected)} rows from bench_copy {CELL} (trained at ")


def test_a_cell_that_trains_something_else_is_refused(bench, tmp_path):
    other = tmp_path / "other_rate.toml"
    other.write_text(GRID_FILE.replace('agent = "lm"', 'agent = "lm"\nlearning_rate = 3e-4'))
    with pytest.raises(SystemExit, match="learning_rate differ"):
        bench.take_rows(str(other), CELL, "old", target=1414.35)
    assert not (tmp_path / "replaced").exists()
    zaragoza1 = tmp_path / "zaragoza_seed1.toml"  # the benchmark runs one LM zaragoza seed, seed 0
    zaragoza1.write_text(GRID_FILE.replace("seeds = [0]", "seeds = [1]").replace("florida-1982", "zaragoza-1995"))
    with pytest.raises(SystemExit, match="not a benchmark cell"):
        bench.take_rows(str(zaragoza1), "zaragoza-1995__RF1__seed1", "old", target=1087.74)


def test_a_run_folder_of_that_cell_must_be_moved_away_first(bench, tmp_path):
    run_dir = tmp_path / "runs" / "florida-1982__lm__0"
    run_dir.mkdir(parents=True)
    bench.benchmark_config("lm", "florida-1982", 0).to_json(run_dir / "config.json")
    with pytest.raises(SystemExit, match="move it away first"):
        bench.take_rows(str(tmp_path / "bench_copy.toml"), CELL, "old", target=1414.35)
