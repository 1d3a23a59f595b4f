"""Run an experiment grid on Ray, one task per cell; read its state; write its table (``lmag experiment``).

The grid is data (:mod:`lmag_core.grid.spec`: a shipped grid or ``./experiments/<name>.toml``); one cell's work is
:func:`lmag_core.grid.cell.run_cell`. :func:`run_grid` sends every cell that has no ``result.json`` as a Ray task
(``num_cpus`` each, one by default) to a local Ray started with this machine's CPUs, or to a running cluster
(``address``). A task whose worker dies is run again once (Ray's ``max_retries``) and resumes from the
cell's latest checkpoint; a grid killed as a whole is continued by the next ``run``. Run folders are
``runs/experiments/<grid>/<cell>/`` under the current folder (``--runs-dir``); on a cluster they must be on
storage that every node sees at the same path, since each task writes its cell's folder where it runs.

When every cell is done, ``run`` (and ``lmag experiment table`` at any time) writes
``results/experiments/<grid>.csv`` and ``.md``: one row per cell with its metrics, seeds, seasons, wall time,
commit and the command that made it.
"""

from __future__ import annotations

import argparse
import logging
import os
import socket
from collections.abc import Sequence
from pathlib import Path

import pandas as pd

from lmag_core.env.rewards import PRESETS
from lmag_core.errors import ConfigError, LmagError
from lmag_core.grid.cell import (
    RESULT_FILE,
    STATES,
    CellStatus,
    cell_status,
    read_result,
    record_failure,
    run_cell,
)
from lmag_core.grid.spec import Cell, Grid, load_grid
from lmag_core.report import fmt, short_commit, to_markdown
from lmag_core.results import results_folder, run_curve
from lmag_core.training import runs

RUNS = Path("runs") / "experiments"  # relative: under the folder lmag runs in
RESULTS = results_folder() / "experiments"  # $LMAG_RESULTS or ./results, as the tables are read
TASK_RETRIES = 1  # a cell whose worker died is run once more in the same `run` (it resumes)
FORWARDED_ENV = ("HF_HUB_OFFLINE", "TRANSFORMERS_OFFLINE")  # and every LMAG_* variable: the workers' set-up
LOCAL_OBJECT_STORE_BYTES = 200 * 2**20  # tasks exchange a config and a small dict: keep /dev/shm free
METRIC_COLUMNS = ("n_kg_ha", "irrigation_mm", "yield_kg_ha", "leaching_kg_ha", "return", *PRESETS)
CLUSTER_NOTE = ("On a cluster (ray start --head on one machine, ray start --address=HEAD:6379 on the others, "
                "then --address HEAD:6379 here), every node needs this checkout installed at the same path, "
                "the DSSAT data (LMAG_DSSAT_DATA) and the run folders (--runs-dir) on storage every node sees at "
                "the same path. Ray (2.61 and later) asks for a token: `ray get-auth-token --generate` on the head, "
                "the same ~/.ray/auth_token (or RAY_AUTH_TOKEN) on every node and here.")


class RayClusterError(LmagError):
    """Ray could not be started or reached."""


def cell_dir(runs_dir: str | Path, cell: Cell) -> Path:
    return Path(runs_dir) / cell.grid / cell.id


# -- run ------------------------------------------------------------------------------------------------
def run_grid(grid: Grid, runs_dir: str | Path = RUNS, *, address: str | None = None, cpus: int | None = None,
             results_dir: str | Path | None = RESULTS, cells: Sequence[str] | None = None,
             echo=print) -> dict[str, dict]:
    """Run every cell of ``grid`` (or of ``cells``, by id) that is not done; returns each one's outcome
    (``state``, ``error``).

    Writes the grid's table to ``results_dir`` when every cell of the grid is done (None: no table). The grid's
    folder is locked for the whole run (:func:`lmag_core.training.runs.lock`): a second run of the grid while this one runs
    is refused with a RunLockedError naming this one's process and command.
    """
    runs_dir = Path(runs_dir).resolve()  # a worker's working folder is not ours
    if cells is not None:
        _chosen_cells(grid, cells)  # an unknown cell is refused before any folder is made
    folder = runs_dir / grid.name
    folder.mkdir(parents=True, exist_ok=True)
    with runs.lock(folder):
        return _run_grid(grid, runs_dir, address, cpus, results_dir, cells, echo)


def _run_grid(grid: Grid, runs_dir: Path, address: str | None, cpus: int | None, results_dir: str | Path | None,
              cells: Sequence[str] | None, echo) -> dict[str, dict]:
    chosen = grid.cells if cells is None else _chosen_cells(grid, cells)
    kept = kept_cells(grid, runs_dir, recorded_rows(grid, results_dir)) if results_dir is not None else {}

    def done(c: Cell) -> bool:
        return c.id in kept or (cell_dir(runs_dir, c) / RESULT_FILE).is_file()

    todo = [c for c in chosen if not done(c)]
    outcomes = {c.id: {"state": "done"} for c in chosen if done(c)}
    shown_kept = [c.id for c in chosen if c.id in kept]
    where = f"the Ray cluster at {address}" if address else f"a local Ray (CPUs: {cpus or os.cpu_count()})"
    of = "" if cells is None else f" of {len(grid.cells)}"
    echo(f"{grid.name}: {len(chosen)}{of} cells, {len(outcomes)} done, {len(todo)} to run on {where}; "
         f"run folders in {runs_dir / grid.name}")
    if shown_kept:
        echo(f"done as recorded in {_shown_path(Path(results_dir) / (grid.name + '.csv'))} (no run folder here; "
             f"delete a row to train that cell again): {', '.join(shown_kept)}")
    if todo:
        outcomes.update(_run_on_ray(todo, runs_dir, address, cpus, echo))
    every_cell_done = all(done(c) for c in grid.cells)
    if results_dir is not None and every_cell_done:
        csv, md = write_table(grid, runs_dir, results_dir)
        echo(f"table: {csv} and {md.name}")
    return {c.id: outcomes[c.id] for c in chosen}


def _chosen_cells(grid: Grid, ids: Sequence[str]) -> list[Cell]:
    """The cells of ``grid`` named by ``ids``, in the grid's order; an unknown id fails, listing the grid's."""
    known, wanted = {c.id for c in grid.cells}, set(ids)
    unknown = [i for i in ids if i not in known]
    if unknown or not ids:
        raise ConfigError(f"{grid.name} has no cell {', '.join(map(repr, unknown)) or '(none given)'}; its cells: "
                          f"{', '.join(c.id for c in grid.cells)} (`lmag experiment status {grid.name}`)")
    return [c for c in grid.cells if c.id in wanted]


def _run_on_ray(cells: list[Cell], runs_dir: Path, address: str | None, cpus: int | None, echo) -> dict:
    try:
        import ray
    except ImportError:
        raise RayClusterError("Ray is not installed: pip install 'lmag[cluster]' (make lab and make test install "
                              "it) to run a grid's cells") from None

    env_vars = {k: v for k, v in os.environ.items() if k in FORWARDED_ENV or k.startswith("LMAG_")}
    options = {"logging_level": logging.WARNING, "runtime_env": {"env_vars": env_vars}}
    try:
        if address:
            _check_reachable(address)
            ray.init(address=address, **options)
        else:
            # 'local': a new Ray of our own, never a cluster that RAY_ADDRESS or an earlier `ray start` left named
            ray.init(address="local", num_cpus=cpus or os.cpu_count(), include_dashboard=False,
                     object_store_memory=LOCAL_OBJECT_STORE_BYTES, **options)
    except (ConnectionError, RuntimeError, ValueError) as err:
        todo = ("start one with `ray start --head` and pass the address it prints, or leave out --address "
                "for a local Ray") if address else "check the Ray installation (python -c 'import ray; ray.init()')"
        raise RayClusterError(f"Ray could not start{f' at {address}' if address else ''}: {err}; {todo}") from None
    outcomes = {}
    try:
        task = ray.remote(max_retries=TASK_RETRIES)(run_cell)
        pending = {task.options(num_cpus=c.num_cpus, name=c.id).remote(c, str(cell_dir(runs_dir, c))): c
                   for c in cells}
        while pending:
            (ready,), _ = ray.wait(list(pending), num_returns=1)
            cell = pending.pop(ready)
            try:
                outcome = ray.get(ready)
            except ray.exceptions.RayError as err:
                if isinstance(err, ray.exceptions.RayTaskError):  # outside run_cell's care: lmag missing on a node
                    problem = getattr(err, "cause", None) or err
                else:  # the worker died TASK_RETRIES + 1 times, or Ray lost the task
                    problem = RayClusterError(f"the cell's Ray task died {TASK_RETRIES + 1} times "
                                              f"({type(err).__name__}); the next `lmag experiment run` resumes it")
                folder = cell_dir(runs_dir, cell)
                folder.mkdir(parents=True, exist_ok=True)
                outcome = {"state": "failed", "error": record_failure(folder, problem)}
            outcomes[cell.id] = outcome
            echo(_outcome_line(cell, outcome))
    finally:
        ray.shutdown()
    return outcomes


def _check_reachable(address: str, timeout_s: float = 10.0) -> None:
    """A HOST:PORT that nothing answers at fails now, in words (ray.init would retry it for minutes)."""
    host, _, port = address.removeprefix("ray://").rpartition(":")
    if not host or not port.isdigit():
        return  # 'auto' and other forms Ray resolves itself
    try:
        socket.create_connection((host, int(port)), timeout=timeout_s).close()
    except OSError as err:
        raise ConnectionError(f"nothing answers at {host}:{port} ({err.strerror or err})") from None


def _outcome_line(cell: Cell, outcome: dict) -> str:
    if outcome["state"] == "done":
        m = outcome["metrics"]
        return (f"done     {cell.id}: return {fmt(m['return'])}, yield {fmt(m['yield_kg_ha'])} kg/ha, "
                f"{outcome['seasons']} seasons, {outcome['wall_s'] / 60:.1f} min")
    return f"{outcome['state']:<8} {cell.id}: {outcome.get('error', '')}"



# -- status ---------------------------------------------------------------------------------------------
def grid_status(grid: Grid, runs_dir: str | Path = RUNS, results_dir: str | Path = RESULTS) -> list[str]:
    """One line per cell: state, seasons, best return so far, and the evaluation or the error.

    A cell with no run folder here but a done row in the grid's table in ``results_dir`` is done (recorded).
    """
    width = max(len(c.id) for c in grid.cells)
    kept = kept_cells(grid, runs_dir, recorded_rows(grid, results_dir))
    lines = []
    for cell in grid.cells:
        folder = cell_dir(runs_dir, cell)
        if cell.id in kept:
            row = kept[cell.id]
            s = CellStatus("done", int(row["seasons"]), None,
                           f"evaluation return {fmt(row['return'])} after {int(row['seasons'])} seasons, "
                           f"recorded in {_shown_path(Path(results_dir) / (grid.name + '.csv'))} (no run folder here)")
        else:
            s = cell_status(folder)
        lines.append(f"{s.state:<8} {cell.id:<{width}}  {s.seasons:>5} seasons  best return {fmt(s.best_return):>8}"
                     + (f"  {s.detail}" if s.detail else ""))
    return lines


# -- table ----------------------------------------------------------------------------------------------
def recorded_rows(grid: Grid, results_dir: str | Path = RESULTS) -> dict[str, dict]:
    """The done rows of the grid's table already in ``results_dir`` (cell id -> row), this grid's command only."""
    path = Path(results_dir) / f"{grid.name}.csv"
    if not path.is_file():
        return {}
    table = pd.read_csv(path)
    if not {"cell", "state", "command"} <= set(table.columns):
        return {}
    done = table[(table["state"] == "done") & (table["command"] == grid.command)]
    return {row["cell"]: row for row in done.to_dict("records")}


def kept_cells(grid: Grid, runs_dir: str | Path, recorded: dict[str, dict]) -> dict[str, dict]:
    """The cells whose row comes from ``recorded`` (:func:`recorded_rows`): done there, and no run folder here
    (a fresh clone has the committed results/ but no runs/). A run folder that is here always wins."""
    return {c.id: recorded[c.id] for c in grid.cells if c.id in recorded and not cell_dir(runs_dir, c).exists()}


def grid_table(grid: Grid, runs_dir: str | Path = RUNS, recorded: dict[str, dict] | None = None) -> pd.DataFrame:
    """One row per cell: its axis values, seed, state, seasons, minutes, metrics, commit and command.

    A cell whose run folder is not here (a fresh clone: ``runs/`` is not committed) keeps its row from
    ``recorded`` (:func:`recorded_rows`), so writing the table again does not lose cells run in earlier sittings;
    a run folder that is here always wins.
    """
    rows = []
    kept = kept_cells(grid, runs_dir, recorded or {})
    for cell in grid.cells:
        folder = cell_dir(runs_dir, cell)
        if cell.id in kept:
            rows.append(kept[cell.id])
            continue
        status = cell_status(folder)
        row = {"cell": cell.id, **cell.values, "seed": cell.seed, "state": status.state, "seasons": status.seasons}
        if status.state == "done":
            result = read_result(folder)
            row.update(seasons=result["seasons"], stopped=result["stopped"], train_minutes=result["train_s"] / 60,
                       wall_minutes=result["wall_s"] / 60, **{k: result["metrics"].get(k) for k in METRIC_COLUMNS},
                       commit=(result["commit"] or "") + ("+dirty" if result.get("dirty") else ""))
        rows.append(row)
    table = pd.DataFrame(rows)
    columns = ["cell", *grid.axes, "seed", "state", "seasons", "stopped", "train_minutes", "wall_minutes",
               *METRIC_COLUMNS, "commit"]
    return table.reindex(columns=columns).assign(command=grid.command)


def write_table(grid: Grid, runs_dir: str | Path = RUNS, results_dir: str | Path = RESULTS) -> tuple[Path, Path]:
    """``<results_dir>/<grid>.csv`` and ``.md`` (the command, commits, seeds and evaluation above the table)."""
    results_dir = Path(results_dir)
    results_dir.mkdir(parents=True, exist_ok=True)
    recorded = recorded_rows(grid, results_dir)
    table = grid_table(grid, runs_dir, recorded)
    kept = list(kept_cells(grid, runs_dir, recorded))
    csv, md = results_dir / f"{grid.name}.csv", results_dir / f"{grid.name}.md"
    table.to_csv(csv, index=False)
    curves = write_curves(grid, runs_dir, results_dir)
    e = grid.cells[0].evaluation
    commits = sorted({short_commit(c) for c in table["commit"].dropna() if c})
    shown = table.drop(columns=["command", "stopped", "train_minutes"]).rename(columns={
        "wall_minutes": "minutes", "n_kg_ha": "N (kg/ha)", "irrigation_mm": "W (mm)", "yield_kg_ha": "yield (kg/ha)",
        "leaching_kg_ha": "leaching (kg/ha)"})
    shown["commit"] = shown["commit"].map(lambda c: short_commit(c) if isinstance(c, str) and c else c)
    shown = shown.astype(object).where(shown.notna(), "-")  # a cell not done has no metrics yet
    done = int((table["state"] == "done").sum())
    weather = e.weather or "the site's default"
    kept_line = (f"- kept from the table written before (no run folder in {_shown_path(Path(runs_dir))}): "
                 f"{', '.join(kept)}\n" if kept else "")
    md.write_text(
        f"# Experiment grid `{grid.name}`\n\n{grid.description}\n\n"
        f"- command: `{grid.command}` (grid file `{_shown_path(grid.path)}`)\n"
        f"- commit: {', '.join(f'`{c}`' for c in commits) or 'not recorded'}\n"
        f"- seeds: {', '.join(map(str, grid.seeds))}\n"
        f"- cells: {len(table)} ({done} done)\n{kept_line}"
        f"- evaluation: greedy, the {e.checkpoint} checkpoint, {e.episodes} season(s) from seed {e.seed}, "
        f"{weather} weather; `return` is under the cell's reward, RF1-RF5 under each "
        "preset; minutes: training and evaluation wall clock\n"
        f"- learning curves (greedy return by season and minute, one row per evaluation): `{curves.name}`\n\n"
        + to_markdown(shown.set_index("cell")))
    return csv, md


def write_curves(grid: Grid, runs_dir: str | Path = RUNS, results_dir: str | Path = RESULTS) -> Path:
    """``<results_dir>/<grid>_curves.csv``: each cell's learning curve (:func:`lmag_core.results.run_curve`)
    with its ``cell`` id; a cell with no run folder here keeps the rows the file already had, as the table does."""

    path = Path(results_dir) / f"{grid.name}_curves.csv"
    before = pd.read_csv(path) if path.is_file() else pd.DataFrame(columns=["cell"])
    frames = []
    for cell in grid.cells:
        folder = cell_dir(runs_dir, cell)
        curve = run_curve(folder) if (folder / runs.CONFIG_FILE).is_file() else before[before["cell"] == cell.id]
        if len(curve):
            frames.append(curve.assign(cell=cell.id))
    table = pd.concat(frames, ignore_index=True) if frames else pd.DataFrame(columns=["cell"])
    table[["cell", *(c for c in table.columns if c != "cell")]].to_csv(path, index=False)
    return path



def _shown_path(path: Path) -> str:
    try:
        return str(path.resolve().relative_to(Path.cwd()))
    except ValueError:
        return str(path)


# -- the command ----------------------------------------------------------------------------------------
def add_experiment_parser(commands) -> None:
    """``lmag experiment run|status|table`` into the ``lmag`` subparsers (handler: :func:`experiment_command`)."""
    parser = commands.add_parser("experiment", help="run a grid of training cells on Ray (a shipped grid, or ./experiments/<name>.toml)",
                                 description="Experiment grids as data (docs/experiments.md): run their cells "
                                             "on Ray, see their state, write their table.", epilog=CLUSTER_NOTE)
    sub = parser.add_subparsers(dest="action", required=True, metavar="{run,status,table}")
    grid_help = "a grid name (./experiments/<name>.toml, else a shipped grid: lmag_core/grid/grids/) or a .toml path"
    runs_help = f"the folder of the grids' run folders (default {_shown_path(RUNS)}; on a cluster: shared storage)"
    results_help = f"where the table goes (default {_shown_path(RESULTS)})"
    r = sub.add_parser("run", help="train and evaluate every cell that is not done, one Ray task each",
                       description="Run a grid's cells on Ray: done cells are skipped, interrupted ones resume.",
                       epilog=CLUSTER_NOTE)
    r.add_argument("grid", help=grid_help)
    r.add_argument("--address", metavar="RAY_ADDRESS",
                   help="a running Ray cluster (ray start --head prints it); the run folders must then be on "
                        "storage every node sees at the same path. Default: a local Ray, stopped afterwards")
    r.add_argument("--cpus", type=int, default=None, help="CPUs of the local Ray (default: this machine's)")
    r.add_argument("--cells", nargs="+", metavar="CELL", default=None,
                   help="run only these cells (ids as `lmag experiment status` lists them); default: every cell")
    r.add_argument("--runs-dir", default=str(RUNS), help=runs_help)
    r.add_argument("--results-dir", default=str(RESULTS), help=results_help)
    s = sub.add_parser("status", help="one line per cell: done, running, failed or pending",
                       description="The state of each cell, read from its run folder.")
    s.add_argument("grid", help=grid_help)
    s.add_argument("--runs-dir", default=str(RUNS), help=runs_help)
    s.add_argument("--results-dir", default=str(RESULTS), help=results_help)
    t = sub.add_parser("table", help="write results/experiments/<grid>.csv and .md from the cells done so far",
                       description="The grid's table from the cells' result.json files.")
    t.add_argument("grid", help=grid_help)
    t.add_argument("--runs-dir", default=str(RUNS), help=runs_help)
    t.add_argument("--results-dir", default=str(RESULTS), help=results_help)


def experiment_command(args: argparse.Namespace) -> int:
    """The handler of ``lmag experiment``: 0 when the asked-for cells are done (run) or always (status, table)."""
    grid = load_grid(args.grid)
    if args.action == "run":
        if args.cpus is not None and (args.cpus < 1 or args.address):
            raise ConfigError("--cpus must be a positive integer, and only for a local Ray (not with --address)")
        outcomes = run_grid(grid, args.runs_dir, address=args.address, cpus=args.cpus, results_dir=args.results_dir,
                            cells=args.cells)
        return 0 if all(o["state"] == "done" for o in outcomes.values()) else 1
    if args.action == "status":
        print("\n".join(grid_status(grid, args.runs_dir, args.results_dir)))
        return 0
    csv, md = write_table(grid, args.runs_dir, args.results_dir)
    print(f"table: {csv} and {md.name}")
    return 0


__all__ = ["RESULTS", "RUNS", "STATES", "RayClusterError", "add_experiment_parser", "cell_dir", "experiment_command",
           "grid_status", "grid_table", "kept_cells", "recorded_rows", "run_grid", "write_curves", "write_table"]
