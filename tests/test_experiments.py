"""Experiment grids: the TOML format and its cells; tiny.toml on a local Ray on real DSSAT; kills and resumes."""

import json
import os
import shutil
import signal
import subprocess
import sys
import threading
import time
from pathlib import Path

import pandas as pd
import pytest

from lmag_core.agents.dqn import DQNConfig
from lmag_core.cli import main
from lmag_core.env.rewards import PRESETS
from lmag_core.errors import ConfigError
from lmag_core.grid.cell import FAILED_FILE, RESULT_FILE, cell_status, run_cell
from lmag_core.grid.runner import cell_dir, grid_status, run_grid, write_table
from lmag_core.grid.spec import SHIPPED_GRIDS, grid_names, load_grid
from lmag_core.training import runs

TINY = ("florida__RF1__mlp__seed0", "florida__RF1__mlp__seed1")
EPISODES = 6  # experiments/tiny.toml


def write_grid(tmp_path: Path, text: str, name: str = "g") -> Path:
    path = tmp_path / f"{name}.toml"
    path.write_text(text)
    return path


MINIMAL = 'description = "d"\n[training]\nminutes = 1.0\n'


# -- the file format ------------------------------------------------------------------------------------
def test_tiny_grid_expands_into_its_cells_with_the_recipe_under_the_overrides():
    grid = load_grid("tiny")
    assert grid.name == "tiny" and grid.cell_ids == TINY and grid.axes == ("site", "reward", "agent")
    for cell, seed in zip(grid.cells, (0, 1), strict=True):
        c = cell.config
        assert isinstance(c, DQNConfig) and c.seed == cell.seed == seed
        assert (c.site, c.reward, c.agent, c.recipe, c.episodes, c.n_envs) == ("florida", "RF1", "mlp", "lab", 6, 1)
        assert c.learning_rate == 5e-4 and c.dueling and c.n_step == 8  # the lab recipe's MLP values ...
        assert c.batch_size == 32 and c.learning_starts == 64  # ... under the grid's overrides
        assert c.extra == {"experiment": "tiny", "cell": cell.id}
        assert (cell.minutes, cell.num_cpus, cell.evaluation.episodes) == (5.0, 1.0, 1)
        assert DQNConfig.from_dict(json.loads(json.dumps(c.to_dict()))) == c  # what config.json holds
    assert grid.command == "lmag experiment run tiny"


def test_paper_and_ablation_grids_hold_the_papers_cells():
    paper = load_grid("paper_tables")
    assert len(paper.cells) == 2 * 5 * 2 * 5  # sites x rewards x agents x held-out seeds
    assert paper.seeds == (10, 11, 12, 13, 14)
    assert {c.id for c in paper.cells} >= {"florida-1982__RF1__mlp__seed10", "zaragoza-1995__RF5__lm__seed14"}
    assert {(c.config.agent, c.config.episodes, c.minutes) for c in paper.cells} == {("mlp", 500, None),
                                                                                    ("lm", 650, None)}
    assert {c.config.reward for c in paper.cells} == set(PRESETS) and {c.config.recipe for c in paper.cells} == {"lab"}
    ablations = {c.values["variant"]: c.config for c in load_grid("ablations").cells}
    assert set(ablations) == {"lm", "lm-fertilization", "lm-irrigation", "mlp-3layer", "mlp-5layer", "lm-random"}
    assert ablations["lm-irrigation"].env_mode == "irrigation" and ablations["lm"].env_mode == "all"
    assert ablations["mlp-5layer"].mlp_hidden_sizes == (256,) * 5
    assert ablations["mlp-3layer"].mlp_hidden_sizes == (256,) * 3
    # the random encoder is merged into the recipe's LM settings, not in place of them
    assert ablations["lm-random"].lm.encoder == "random-minilm" and ablations["lm-random"].lm.mode == "frozen"
    assert ablations["lm"].lm.encoder == "all-MiniLM-L6-v2"


def test_axes_multiply_and_nested_tables_merge(tmp_path):
    path = write_grid(tmp_path, """
description = "two agents x two seeds"
seeds = [3, 4]
[training]
minutes = 2.5
recipe = "lab"
lm = { cache_size = 123 }
[axes]
reward = ["RF2"]
[axes.net]
small = { agent = "mlp", mlp_hidden_sizes = [8, 8], num_cpus = 2 }
rand = { agent = "lm", lm = { encoder = "random-distilbert" } }
""")
    grid = load_grid(path)
    assert grid.cell_ids == ("RF2__small__seed3", "RF2__small__seed4", "RF2__rand__seed3", "RF2__rand__seed4")
    small, rand = grid.cell("RF2__small__seed4"), grid.cell("RF2__rand__seed3")
    assert small.config.mlp_hidden_sizes == (8, 8) and small.num_cpus == 2.0 and small.config.seed == 4
    assert (rand.config.lm.encoder, rand.config.lm.cache_size, rand.config.lm.mode) == ("random-distilbert", 123, "frozen")
    assert rand.num_cpus == 1.0 and rand.minutes == 2.5 and rand.values == {"reward": "RF2", "net": "rand"}
    assert grid.command == f"lmag experiment run {path}"


@pytest.mark.parametrize("text, message", [
    ('descriptin = "d"\n[training]\nminutes = 1.0\n', "unknown GridFile keys: descriptin"),
    (MINIMAL + "learning_rat = 1e-3\n", "[training]: unknown key 'learning_rat'; a cell takes minutes, num_cpus"),
    (MINIMAL + "[axes.agent]\nmlp = { agnt = 'mlp' }\n", "[axes.agent] mlp: unknown key 'agnt'"),
    (MINIMAL + "lm = { encodr = 'x' }\n", "unknown LMQNetworkConfig keys: encodr"),
    (MINIMAL + "batch_size = 'abc'\n", "cell seed0: DQNConfig.batch_size must be an integer, got 'abc'"),
    (MINIMAL + "[axes.s]\nx = { seed = 3 }\n", "'seed' is set per cell by the grid's seeds list"),
    ('description = "d"\n[training]\nminutes = -1\n', "minutes (the cell's time cap) must be a positive number"),
    (MINIMAL + "[axes]\nflavour = ['a', 'b']\n", "a list of values needs a DQNConfig field as the axis name"),
    (MINIMAL + "[axes.agent]\n'a__b' = { agent = 'mlp' }\n", "cannot be part of a cell id"),
    (MINIMAL + "[evaluation]\nepisods = 2\n", "unknown Evaluation keys: episods"),
    ('description = "d"\nseeds = 1\n[training]\nminutes = 1.0\n', "GridFile.seeds must be a list"),
    ('description = "d\n', "not a readable TOML grid file"),
])
def test_bad_grid_files_are_refused_naming_file_and_place(tmp_path, text, message):
    path = write_grid(tmp_path, text)
    with pytest.raises(ConfigError) as err:
        load_grid(path)
    assert str(err.value).startswith(f"{path}: ") and message in str(err.value)
    assert "\n" not in str(err.value)


def test_the_example_in_the_docs_is_a_valid_grid(tmp_path):
    doc = (Path(__file__).resolve().parents[1] / "docs" / "experiments.md").read_text()
    example = doc.split("```toml\n")[1].split("```")[0]
    grid = load_grid(write_grid(tmp_path, example, "example"))
    assert len(grid.cells) == 1 * 2 * 3 * 2 and grid.cells[0].id == "florida-1982__RF1__mlp__seed0"


def test_help_says_where_run_folders_must_live_on_a_cluster(capsys):
    with pytest.raises(SystemExit) as exit_info:
        main(["experiment", "run", "--help"])
    assert exit_info.value.code == 0
    out = " ".join(capsys.readouterr().out.split())
    assert "--address RAY_ADDRESS" in out and "storage every node sees" in out and "--runs-dir" in out


def test_unknown_grid_is_a_one_line_usage_error_listing_the_grids(capsys):
    with pytest.raises(SystemExit) as exit_info:
        main(["experiment", "status", "no-such-grid"])
    assert exit_info.value.code == 2
    err = capsys.readouterr().err
    assert err.count("\n") == 1 and "unknown grid 'no-such-grid'" in err
    names = grid_names()
    assert {p.stem for p in SHIPPED_GRIDS.glob("*.toml")} <= set(names) and ", ".join(names) in err  # every grid, sorted


def test_a_users_grid_in_experiments_is_found_by_name_before_a_shipped_one(tmp_path, monkeypatch):
    monkeypatch.chdir(tmp_path)
    (tmp_path / "experiments").mkdir()
    mine = (SHIPPED_GRIDS / "tiny.toml").read_text().replace("seeds = [", "seeds = [7, ", 1)
    (tmp_path / "experiments" / "tiny.toml").write_text(mine)
    assert load_grid("tiny").path == tmp_path / "experiments" / "tiny.toml" and 7 in load_grid("tiny").seeds
    assert load_grid("paper_tables").path == SHIPPED_GRIDS / "paper_tables.toml"  # still found: shipped
    assert grid_command_runs_by_name(load_grid("tiny"))


def grid_command_runs_by_name(grid) -> bool:
    return grid.command == f"lmag experiment run {grid.name}"
    with pytest.raises(ConfigError, match="no grid file"):
        load_grid("somewhere/else.toml")


def test_a_cell_that_raises_is_recorded_as_failed_and_tried_again(tmp_path):
    """The Ray task's body on its own: a training error becomes failed.json and 'failed' in the status."""
    # a weather mode the embedded site does not offer: a valid DQNConfig, refused when training builds the env
    path = write_grid(tmp_path, MINIMAL + 'site = "florida"\nweather = "fixed"\nagent = "mlp"\nepisodes = 1\n')
    grid = load_grid(path)
    (cell,) = grid.cells
    folder = cell_dir(tmp_path / "runs", cell)
    outcome = run_cell(cell, folder)
    assert outcome["state"] == "failed" and "offers weather generated" in outcome["error"]
    assert json.loads((folder / FAILED_FILE).read_text())["error"] == outcome["error"]
    assert cell_status(folder).state == "failed"
    (line,) = grid_status(grid, tmp_path / "runs")
    assert line.startswith("failed   seed0") and "offers weather generated" in line
    assert not runs.is_run_folder(folder)  # the bad setting wrote no run


# -- running on Ray, real DSSAT -------------------------------------------------------------------------
def _latest_episodes(folder: Path) -> int:
    pointer = folder / runs.POINTERS["latest"]
    try:
        return json.loads(pointer.read_text())["episodes_done"]
    except (OSError, ValueError, KeyError):
        return 0


def _holder_pid(folder: Path) -> int | None:
    try:
        return json.loads((folder / runs.LOCK_FILE).read_text())["pid"]
    except (OSError, ValueError, KeyError):
        return None


def _check_done(folder: Path, seed: int) -> dict:
    result = json.loads((folder / RESULT_FILE).read_text())
    m = result["metrics"]
    assert result["seed"] == seed and result["seasons"] == EPISODES and result["stopped"] == "episodes"
    assert m["n_kg_ha"] >= 0 and m["irrigation_mm"] >= 0 and m["yield_kg_ha"] > 0  # a whole season, harvested
    assert m["return"] == pytest.approx(m["RF1"]) and set(PRESETS) <= set(m)
    assert m["RF1"] == pytest.approx(0.158 * m["yield_kg_ha"] - 0.79 * m["n_kg_ha"] - 1.1 * m["irrigation_mm"])
    assert 0 < result["train_s"] < result["wall_s"] and len(result["commit"]) == 40
    episodes = runs.read_log(folder)
    assert [r["episode"] for r in episodes] == list(range(EPISODES))  # each season logged once
    return result


def _sessions(folder: Path) -> int:
    return json.loads((runs.checkpoint_dir(folder, "latest") / "state.json").read_text())["counters"]["sessions"]


@pytest.mark.slow
def test_tiny_grid_on_local_ray_a_killed_worker_is_run_again_and_resumes(tmp_path):
    grid = load_grid("tiny")
    runs_dir, results_dir = tmp_path / "runs", tmp_path / "results"
    watched = cell_dir(runs_dir, grid.cells[0])
    killed = {}

    def kill_worker_once() -> None:  # SIGKILL the Ray worker training cell 0 after its second checkpoint
        deadline = time.time() + 300
        while time.time() < deadline and not killed:
            pid = _holder_pid(watched)
            done = _latest_episodes(watched)
            if pid is not None and 2 <= done < EPISODES and runs.is_locked(watched):
                before = runs.read_log(watched)[:done]
                os.kill(pid, signal.SIGKILL)
                killed.update(pid=pid, episodes=done, before=before)
            time.sleep(0.05)

    watcher = threading.Thread(target=kill_worker_once, daemon=True)
    watcher.start()
    lines = []
    outcomes = run_grid(grid, runs_dir, cpus=2, results_dir=results_dir, echo=lines.append)
    watcher.join(timeout=5)
    assert killed, "the watched cell finished before it could be killed"
    assert {o["state"] for o in outcomes.values()} == {"done"}, lines
    for cell in grid.cells:
        _check_done(cell_dir(runs_dir, cell), cell.seed)
    assert _sessions(watched) == 2  # Ray ran the task again and it resumed: a second session, not a new run
    assert runs.read_log(watched)[: killed["episodes"]] == killed["before"]  # the seasons before the kill stay
    table = pd.read_csv(results_dir / "tiny.csv")
    assert list(table["cell"]) == list(TINY) and set(table["state"]) == {"done"}
    assert list(table["seed"]) == [0, 1] and list(table["seasons"]) == [EPISODES, EPISODES]
    assert (table["wall_minutes"] > 0).all() and table["commit"].str.len().min() >= 12
    assert set(table["command"]) == {"lmag experiment run tiny"}
    md = (results_dir / "tiny.md").read_text()
    assert "`lmag experiment run tiny`" in md and "seeds: 0, 1" in md and TINY[1] in md


def test_cells_runs_only_the_named_cells_and_an_unknown_one_is_refused(tmp_path, capsys):
    runs_dir, results_dir = tmp_path / "runs", tmp_path / "results"
    with pytest.raises(SystemExit) as exit_info:
        main(["experiment", "run", "tiny", "--cells", TINY[1], "florida__RF1__lm__seed0", "--runs-dir", str(runs_dir)])
    assert exit_info.value.code == 2
    err = capsys.readouterr().err
    assert err.count("\n") == 1 and "tiny has no cell 'florida__RF1__lm__seed0'" in err and TINY[0] in err
    assert not runs_dir.exists()  # refused before anything started
    lines = []
    outcomes = run_grid(load_grid("tiny"), runs_dir, cpus=1, results_dir=results_dir, cells=[TINY[1]],
                        echo=lines.append)
    assert list(outcomes) == [TINY[1]] and outcomes[TINY[1]]["state"] == "done", lines
    assert lines[0].startswith("tiny: 1 of 2 cells, 0 done, 1 to run")
    _check_done(runs_dir / "tiny" / TINY[1], 1)
    assert _lmag_status(runs_dir, capsys) == {TINY[0]: "pending", TINY[1]: "done"}
    assert not results_dir.exists()  # the grid's table waits for all of its cells

    # a fresh clone has the committed table but no runs/: writing the table again keeps the done row
    write_table(load_grid("tiny"), runs_dir, results_dir)
    written = pd.read_csv(results_dir / "tiny.csv")
    assert list(written["state"]) == ["pending", "done"]
    curves = pd.read_csv(results_dir / "tiny_curves.csv")  # the done cell's curve; the pending one has none
    assert set(curves["cell"]) == {TINY[1]} and curves["seasons"].max() <= EPISODES and curves["return"].notna().all()
    shutil.move(runs_dir / "tiny" / TINY[1], tmp_path / "moved")
    assert _lmag_status(runs_dir, capsys, results_dir) == {TINY[0]: "pending", TINY[1]: "done"}
    write_table(load_grid("tiny"), runs_dir, results_dir)
    pd.testing.assert_frame_equal(pd.read_csv(results_dir / "tiny.csv"), written)
    pd.testing.assert_frame_equal(pd.read_csv(results_dir / "tiny_curves.csv"), curves)
    assert f"kept from the table written before (no run folder in {runs_dir}): {TINY[1]}\n" in (
        results_dir / "tiny.md").read_text()
    assert _lmag_status(runs_dir, capsys, tmp_path / "elsewhere")[TINY[1]] == "pending"  # no table there
    # ... and running it again does not train the recorded cell a second time
    lines.clear()
    outcomes = run_grid(load_grid("tiny"), runs_dir, cpus=1, results_dir=results_dir, cells=[TINY[1]],
                        echo=lines.append)
    assert outcomes == {TINY[1]: {"state": "done"}} and not (runs_dir / "tiny" / TINY[1]).exists()
    assert lines[0].startswith("tiny: 1 of 2 cells, 1 done, 0 to run") and TINY[1] in lines[1], lines


def _lmag_status(runs_dir: Path, capsys, results_dir: Path | None = None) -> dict[str, str]:
    capsys.readouterr()
    where = ["--results-dir", str(results_dir)] if results_dir is not None else []
    assert main(["experiment", "status", "tiny", "--runs-dir", str(runs_dir), *where]) == 0
    lines = capsys.readouterr().out.splitlines()
    return {line.split()[1]: line.split()[0] for line in lines}


@pytest.mark.slow
def test_grid_killed_as_a_whole_resumes_with_the_next_run(tmp_path, capsys):
    runs_dir, results_dir = tmp_path / "runs", tmp_path / "results"
    args = ["experiment", "run", "tiny", "--cpus", "2", "--runs-dir", str(runs_dir), "--results-dir", str(results_dir)]
    watched = runs_dir / "tiny" / TINY[0]
    proc = subprocess.Popen([sys.executable, "-m", "lmag_core.cli", *args], stdout=subprocess.PIPE,
                            stderr=subprocess.STDOUT, start_new_session=True)  # its own process group
    try:
        deadline = time.time() + 300
        while time.time() < deadline and _latest_episodes(watched) < 2 and proc.poll() is None:
            time.sleep(0.05)
        assert _latest_episodes(watched) < EPISODES and proc.poll() is None, proc.communicate()[0]
        assert _lmag_status(runs_dir, capsys)[TINY[0]] == "running"
    finally:
        os.killpg(proc.pid, signal.SIGKILL)  # the driver, Ray's head processes; the workers follow
        proc.wait()
    deadline = time.time() + 60
    while time.time() < deadline and any(runs.is_locked(runs_dir / "tiny" / c) for c in TINY):
        time.sleep(0.1)
    states = _lmag_status(runs_dir, capsys)
    assert states[TINY[0]] == "pending" and "running" not in states.values()
    assert not (watched / RESULT_FILE).exists()
    resumed_from = _latest_episodes(watched)
    before = runs.read_log(watched)[:resumed_from]
    assert resumed_from >= 2 and len(before) == resumed_from

    again = subprocess.run([sys.executable, "-m", "lmag_core.cli", *args], capture_output=True, text=True,
                           timeout=400)
    assert again.returncode == 0, again.stdout + again.stderr
    assert f"done     {TINY[0]}" in again.stdout and "table: " in again.stdout
    after = runs.read_log(watched)
    assert after[:resumed_from] == before  # continued from the checkpoint, not restarted
    assert _sessions(watched) == 2
    for cell, seed in zip(TINY, (0, 1), strict=True):
        _check_done(runs_dir / "tiny" / cell, seed)
    assert set(_lmag_status(runs_dir, capsys).values()) == {"done"}
    assert (results_dir / "tiny.csv").is_file() and (results_dir / "tiny.md").is_file()
