"""One cell of an experiment grid, run where Ray puts it: train to its budget (or resume), evaluate, record.

A cell's folder is a run folder (:mod:`lmag_core.training.runs`) with three files of the cell's own::

    trained.json    training is over: why it stopped ('budget' or 'episodes'), seasons, training seconds
    result.json     the cell is done: the greedy evaluation's metrics, seasons, wall time, seed, commit
    failed.json     the last attempt raised: the one-line error (and the traceback), until the next attempt

:func:`run_cell` is the Ray task. A cell with ``result.json`` is done and left alone; one whose run folder
holds progress resumes its training from the latest checkpoint (its time budget counts every session); one
with ``trained.json`` only is evaluated again. Each file is written atomically, so a worker killed at any
moment leaves a cell that the next attempt continues. :func:`cell_status` reads a cell's state from its
folder alone: done, running (a process holds the run's lock), failed or pending.
"""

from __future__ import annotations

import json
import math
import socket
import time
import traceback
from dataclasses import asdict, dataclass
from pathlib import Path

from lmag_core.errors import ConfigError
from lmag_core.evaluation import evaluate
from lmag_core.grid.spec import Cell
from lmag_core.policies.catalog import load_policy
from lmag_core.report import commit_stamp, fmt
from lmag_core.training import runs
from lmag_core.training.loop import read_config, train
from lmag_core.training.runs import EVAL_LOG, RunLockedError, read_log, write_atomic

RESULT_FILE = "result.json"
TRAINED_FILE = "trained.json"
FAILED_FILE = "failed.json"
STATES = ("done", "running", "failed", "pending")
LOCKED_RETRIES = 3  # a lock held for an instant (another process's status probe) is tried again


def run_cell(cell: Cell, run_dir: str | Path) -> dict:
    """Train, evaluate and record one cell in ``run_dir``; returns its outcome (``state``, and ``error``).

    Never raises for the cell's own faults: a failed attempt writes ``failed.json`` and returns
    ``state='failed'``; a run folder held by another process returns ``state='running'``.
    """
    run_dir = Path(run_dir)
    if (run_dir / RESULT_FILE).is_file():
        return {"state": "done", **read_result(run_dir)}
    run_dir.mkdir(parents=True, exist_ok=True)
    (run_dir / FAILED_FILE).unlink(missing_ok=True)
    attempt = 1
    while True:
        try:
            trained = train_cell(cell, run_dir)
            return {"state": "done", **evaluate_cell(cell, run_dir, trained)}
        except RunLockedError as err:
            if attempt == LOCKED_RETRIES:
                return {"state": "running", "error": str(err)}
            attempt += 1
            time.sleep(1.0)
        except Exception as err:  # the cell's fault, recorded for status; the grid goes on
            return {"state": "failed", "error": record_failure(run_dir, err)}


def train_cell(cell: Cell, run_dir: Path) -> dict:
    """Train (or resume) until the cell's seasons are done (or its time cap is spent); writes trained.json."""
    path = run_dir / TRAINED_FILE
    if path.is_file():
        return json.loads(path.read_text())
    budget_s = float("inf") if cell.minutes is None else 60.0 * cell.minutes
    stopped = {"stopped": "episodes"}

    def stop(event: str, row: dict) -> bool:  # elapsed_s counts every session of the run
        if row["elapsed_s"] >= budget_s:
            stopped["stopped"] = "budget"
            return True
        return False

    if runs.holds_run(run_dir):
        check_same_config(cell, run_dir)
        train(resume=run_dir, progress=False, callback=stop)
    else:
        train(cell.config, run_dir, progress=False, callback=stop)
    log = read_log(run_dir)
    trained = {**stopped, "seasons": len(log), "train_s": float(log[-1]["elapsed_s"]) if log else 0.0,
               "minutes": cell.minutes}
    write_atomic(path, json.dumps(trained) + "\n")
    return trained


def check_same_config(cell: Cell, run_dir: Path) -> None:
    """A run folder made by other settings (the grid file was edited) must not be resumed as this cell."""
    saved, wanted = read_config(run_dir).to_dict(), cell.config.to_dict()
    differ = sorted(k for k in wanted if saved.get(k) != wanted[k])
    if differ:
        raise ConfigError(f"{run_dir} was trained with other settings than cell {cell.id} of grid {cell.grid} "
                          f"({', '.join(differ)} differ): move the folder away to start the cell over, "
                          "or restore the grid file")


def evaluate_cell(cell: Cell, run_dir: Path, trained: dict) -> dict:
    """Greedy evaluation of the run's checkpoint under the cell's reward and RF1..RF5; writes result.json."""
    e, c = cell.evaluation, cell.config
    start = time.time()
    result = evaluate(load_policy(run_dir, which=e.checkpoint), site=c.site, weather=e.weather,
                      episodes=e.episodes, seed=e.seed, reward=c.reward, mode=c.env_mode,
                      max_episode_steps=e.max_episode_steps)
    eval_s = time.time() - start
    greedy = [r["return"] for r in read_log(run_dir, EVAL_LOG)]
    record = {
        "grid": cell.grid, "cell": cell.id, "values": cell.values, "seed": cell.seed,
        "site": c.site, "reward": c.reward, "agent": c.agent_label, "env_mode": c.env_mode, "recipe": c.recipe,
        # mean over the evaluation seasons; 'return' is under the cell's reward, RF1..RF5 under each preset
        "metrics": {k: _number(v) for k, v in result.summary.loc["mean"].items()},
        "metrics_std": {k: _number(v) for k, v in result.summary.loc["std"].items()},
        "evaluation": asdict(e),
        "best_training_greedy_return": max(greedy) if greedy else None,
        **trained,
        "eval_s": eval_s, "wall_s": trained["train_s"] + eval_s,
        **commit_stamp(), "host": socket.gethostname(), "finished": time.strftime("%Y-%m-%dT%H:%M:%S"),
    }
    write_atomic(run_dir / RESULT_FILE, json.dumps(record, indent=1) + "\n")
    return record


def _number(value) -> float | None:
    value = float(value)
    return value if math.isfinite(value) else None  # JSON has no NaN: a season without harvest has no yield


def one_line(err: BaseException) -> str:
    text = str(err).strip().splitlines()
    return f"{type(err).__name__}: {text[0] if text else ''}".rstrip(": ")


def record_failure(run_dir: Path, err: BaseException) -> str:
    """Write failed.json (the one-line error, the traceback); returns the line."""
    line = one_line(err)
    write_atomic(run_dir / FAILED_FILE, json.dumps({
        "error": line, "traceback": "".join(traceback.format_exception(err)),
        "host": socket.gethostname(), "time": time.strftime("%Y-%m-%dT%H:%M:%S")}, indent=1) + "\n")
    return line


def read_result(run_dir: str | Path) -> dict:
    path = Path(run_dir) / RESULT_FILE
    try:
        return json.loads(path.read_text())
    except (OSError, json.JSONDecodeError) as err:
        raise runs.damaged(path, err, "remove it to evaluate the cell again (lmag experiment run)") from None



@dataclass(frozen=True)
class CellStatus:
    """What a cell's folder says about it."""

    state: str  # one of STATES
    seasons: int  # training seasons logged so far
    best_return: float | None  # best greedy return during training (the training return without evaluations)
    detail: str  # done: the evaluation; failed: the error; running/pending: ''


def cell_status(run_dir: str | Path) -> CellStatus:
    run_dir = Path(run_dir)
    episodes, evaluations = read_log(run_dir), read_log(run_dir, EVAL_LOG)
    scores = [r["return"] for r in (evaluations or episodes)]
    best = max(scores) if scores else None
    if (run_dir / RESULT_FILE).is_file():
        result = read_result(run_dir)
        ret, seasons = result["metrics"].get("return"), result["seasons"]
        return CellStatus("done", seasons, best, f"evaluation return {fmt(ret)} after {seasons} seasons, "
                                                 f"{result['wall_s'] / 60:.1f} min")
    if runs.is_locked(run_dir):
        return CellStatus("running", len(episodes), best, "")
    if (run_dir / FAILED_FILE).is_file():
        try:
            error = json.loads((run_dir / FAILED_FILE).read_text())["error"]
        except (OSError, ValueError, KeyError, TypeError):
            error = f"{run_dir / FAILED_FILE} (unreadable)"
        return CellStatus("failed", len(episodes), best, error)
    return CellStatus("pending", len(episodes), best, "")

