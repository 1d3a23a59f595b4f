"""The project's measured results (``results/`` beside the package in a checkout), and the paper's, read as tables.

``benchmarks/learning_curves.py`` writes ``results/learning_curves/``: ``curves.csv`` (one row per greedy
evaluation: agent, site, seed, seasons, minutes, return, ...) and ``references.csv`` (per site: the
baseline's return and the best open-loop schedule's, the lines a learning curve is read against).
:func:`run_curve` (:func:`run_curves`) reads any run folder's curve in the same columns (a short run in class has only its
training seasons). ``results/paper/`` holds the paper's reported Tables 2 and 3 (:func:`paper_tables`);
``lmag experiment table <grid>`` writes ``results/experiments/<grid>.csv`` (:func:`experiment_table`);
:func:`beside_paper` puts the paper's rows of a site and ours in one table.
"""

from __future__ import annotations

import json
from collections.abc import Iterable
from pathlib import Path

import pandas as pd

from . import runs, shipped
from .baselines import BASELINES
from .rewards import PRESETS

RESULTS = Path(__file__).resolve().parents[1] / "results"
LEARNING_CURVES = RESULTS / "learning_curves"
PAPER = RESULTS / "paper"
EXPERIMENTS = RESULTS / "experiments"  # lmag_core.experiments writes here (its RESULTS)
CURVE_COLUMNS = ("agent", "site", "seed", "seasons", "minutes", "return")
REFERENCE_COLUMNS = ("site", "reward", "baseline", "baseline_return", "best_schedule_return")
# results/paper/tables_2_3.csv: one row per policy the paper reports, scored under every preset
PAPER_COLUMNS = ("site", "policy", "reward_trained", "agent", "n_kg_ha", "irrigation_mm", "yield_kg_ha", *PRESETS)
# beside_paper: where a row comes from first, then the paper's columns (the paper reports no leaching)
COMPARISON_COLUMNS = ("source", "policy", "reward_trained", "agent", "n_kg_ha", "irrigation_mm", "yield_kg_ha",
                      *PRESETS)
PAPER_TABLE = {"florida-1982": "Table 2", "zaragoza-1995": "Table 3"}  # the paper's table of each case study
PAPER_SOURCE = "paper (Gym-DSSAT)"
LIVE_SOURCE = "ours: evaluated now"


def learning_curves(site: str | None = None) -> tuple[pd.DataFrame, pd.DataFrame]:
    """(curves, references) of the committed learning curves, optionally of one site; empty where none."""
    tables = {"curves.csv": CURVE_COLUMNS, "references.csv": REFERENCE_COLUMNS}
    curves, references = (pd.read_csv(LEARNING_CURVES / name) if (LEARNING_CURVES / name).is_file()
                          else pd.DataFrame(columns=list(columns)) for name, columns in tables.items())
    if site is not None:
        curves, references = curves[curves["site"] == site], references[references["site"] == site]
    return curves, references


def run_curve(run_dir: str | Path) -> pd.DataFrame:
    """A run folder's learning curve in :data:`CURVE_COLUMNS` plus ``curve``: what its ``return`` is.

    ``curve`` is ``"greedy"`` for the run's greedy evaluations (``evaluations.jsonl``, as in ``curves.csv``) or,
    for a run too short to have any, ``"training"``: the return of each training season (``episodes.jsonl``,
    ε-greedy, so not comparable point for point with a greedy curve). ``minutes`` is training wall time,
    ``seasons`` the seasons trained so far. Empty (with the columns) when the run has logged nothing yet.
    """
    run_dir = Path(run_dir)
    config = json.loads((run_dir / runs.CONFIG_FILE).read_text())
    rows, curve, seasons = runs.read_log(run_dir, runs.EVAL_LOG), "greedy", "episodes_done"
    if not rows:
        rows, curve = runs.read_log(run_dir, runs.EPISODE_LOG), "training"
    frame = pd.DataFrame(rows)
    columns = [*CURVE_COLUMNS, "curve"]
    if frame.empty:
        return pd.DataFrame(columns=columns)
    if curve == "training":
        # episode i is the (i+1)-th finished season; the training log's return is under the training reward
        frame = frame.sort_values("episode").assign(episodes_done=lambda f: f["episode"] + 1)
    return frame.assign(agent=config["agent"], site=config["site"], seed=config["seed"],
                        seasons=frame[seasons], minutes=frame["elapsed_s"] / 60, curve=curve)[columns]


def run_curves(run_dirs: Iterable[str | Path]) -> pd.DataFrame:
    """:func:`run_curve` of several run folders, in one table."""
    frames = [run_curve(d) for d in run_dirs]
    frames = [f for f in frames if len(f)]
    return pd.concat(frames, ignore_index=True) if frames else pd.DataFrame(columns=[*CURVE_COLUMNS, "curve"])


def paper_tables(site: str | None = None) -> pd.DataFrame:
    """The paper's Tables 2 (florida-1982) and 3 (zaragoza-1995) as reported (``results/paper/tables_2_3.csv``).

    Columns :data:`PAPER_COLUMNS`: ``policy`` is the paper's row label, ``reward_trained`` the preset it was
    trained on ("" for the empirical baseline), ``agent`` ``mlp``, ``lm`` or ``baseline``; irrigation in mm
    (the paper's L/m²). Measured on Gym-DSSAT's DSSAT build: see ``results/paper/README.md``.
    """
    table = pd.read_csv(PAPER / "tables_2_3.csv", dtype={"reward_trained": str}).fillna({"reward_trained": ""})
    if site is not None:
        table = table[table["site"] == site].reset_index(drop=True)
    return table[list(PAPER_COLUMNS)].astype({c: float for c in PAPER_COLUMNS[4:]})


def experiment_table(grid: str = "paper_tables", results_dir: str | Path = EXPERIMENTS) -> pd.DataFrame | None:
    """``results/experiments/<grid>.csv`` (``lmag experiment table <grid>``: one row per cell), or None if not written."""
    path = Path(results_dir) / f"{grid}.csv"
    return pd.read_csv(path) if path.is_file() else None


def _trained_as(label: str) -> tuple[str, str]:
    """(reward trained on, agent kind) of one of our table's row labels, as the paper's columns say them."""
    if shipped.looks_like_name(label):
        _, reward, agent = label.split("/")
        return reward, agent.split("-")[0]  # 'lm-topk' is an lm agent
    return ("", "baseline") if label in BASELINES else ("", "")


def beside_paper(site: str, ours: pd.DataFrame, experiment: pd.DataFrame | None = None,
                 grid: str = "paper_tables") -> pd.DataFrame:
    """The paper's rows of ``site`` and ours in one table (:data:`COMPARISON_COLUMNS`), ordered by reward trained.

    ``ours`` is a :func:`lmag_core.season.score_policies` table (its baseline and shipped names tell their
    reward and agent); ``experiment`` an :func:`experiment_table` (its done cells of ``site``). Rows are
    grouped as the paper's tables are: the baselines first, then per preset RF1..RF5 the paper's MLP and LM
    rows, then ours (MLP before LM, as the paper's).
    """
    frames = [paper_tables(site).assign(source=PAPER_SOURCE)]
    live = ours.assign(source=LIVE_SOURCE)
    trained = [_trained_as(str(label)) for label in live["policy"]]
    frames.append(live.assign(reward_trained=[r for r, _ in trained], agent=[a for _, a in trained]))
    if experiment is not None and len(experiment):
        done = experiment[(experiment["state"] == "done") & (experiment["site"] == site)]
        frames.append(done.assign(source=f"ours: {grid} grid", policy=done["cell"], reward_trained=done["reward"]))
    table = pd.concat([f.reindex(columns=list(COMPARISON_COLUMNS)) for f in frames], ignore_index=True)
    orders = {"reward_trained": ["", *PRESETS], "source": [PAPER_SOURCE, LIVE_SOURCE], "agent": ["baseline", "mlp", "lm"]}
    key = pd.DataFrame({column: table[column].map(lambda v, o=order: o.index(v) if v in o else len(o))
                        for column, order in orders.items()})
    return table.loc[key.sort_values(list(orders), kind="stable").index].reset_index(drop=True)
