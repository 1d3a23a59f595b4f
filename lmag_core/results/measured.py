"""The project's measured results, read as tables: learning curves, generalisation, ablations, run curves.

``benchmarks/learning_curves.py`` writes ``results/learning_curves/``: ``curves.csv`` (one row per greedy
evaluation: agent, site, seed, seasons, minutes, return, ...) and ``references.csv`` (per site: the
baseline's return and the best open-loop schedule's, the lines a learning curve is read against).
:func:`run_curve` (:func:`run_curves`) reads any run folder's curve in the same columns (a short run in class has
only its training seasons).
"""

from __future__ import annotations

import json
import os
from collections.abc import Iterable
from pathlib import Path

import pandas as pd

from lmag_core.env.rewards import PRESETS
from lmag_core.training import runs

RESULTS_ENV = "LMAG_RESULTS"  # the results folder when a call names none (default: ./results)
PAPER = Path(__file__).resolve().parent / "reported"  # package data: the paper's tables as reported
CURVE_COLUMNS = ("agent", "site", "seed", "seasons", "minutes", "return")
CURVE_TOTALS = ("n_kg_ha", "irrigation_mm", "yield_kg_ha")  # also in a run's curve when its log has them
REFERENCE_COLUMNS = ("site", "reward", "baseline", "baseline_return", "best_schedule_return")
GENERALISATION_METRICS = ("return", "n_kg_ha", "irrigation_mm", "yield_kg_ha")
# reported/tables_2_3.csv: one row per policy the paper reports, scored under every preset
PAPER_COLUMNS = ("site", "policy", "reward_trained", "agent", "n_kg_ha", "irrigation_mm", "yield_kg_ha", *PRESETS)
# beside_paper: where a row comes from first, then the paper's columns (the paper reports no leaching)
COMPARISON_COLUMNS = ("source", "policy", "reward_trained", "agent", "n_kg_ha", "irrigation_mm", "yield_kg_ha",
                      *PRESETS)
PAPER_TABLE = {"florida-1982": "Table 2", "zaragoza-1995": "Table 3"}  # the paper's table of each case study
PAPER_SOURCE = "paper (Gym-DSSAT)"
LIVE_SOURCE = "ours: evaluated now"
TABLE_SOURCE = "ours: results/tables"  # the committed tables benchmarks/paper_tables.py writes
# results/tables/<site>.csv: one row per policy; trained_on is "" for a baseline
TABLE_COLUMNS = ("policy", "kind", "trained_on", "n_kg_ha", "irrigation_mm", "yield_kg_ha", "leaching_kg_ha",
                 *PRESETS)
KINDS = ("baseline", "mlp", "lm", "schedule-search")
NOT_TRAINED = "not trained yet"  # beside_paper's row for a paper cell we have no policy of
# gym-dssat-expert replays the dates of UFGA8201's irrigated high-N treatment: a Gainesville 1982 calendar,
# no management for another experiment's planting date and climate (Zaragoza plants in May, on a dry site)
BASELINE_EXPERIMENTS = {"gym-dssat-expert": "UFGA8201"}


def results_folder(results: str | Path | None = None) -> Path:
    """The results folder read and written: ``results``, else ``$LMAG_RESULTS``, else ``./results``. Its parts:
    ``learning_curves/``, ``tables/``, ``experiments/`` (grids' tables), ``generalisation/``."""
    return Path(results or os.environ.get(RESULTS_ENV) or "results")


def learning_curves(site: str | None = None, results: str | Path | None = None
                    ) -> tuple[pd.DataFrame, pd.DataFrame]:
    """(curves, references) of the learning curves in ``results`` (:func:`results_folder`), optionally of one
    site; empty where none."""
    folder = results_folder(results) / "learning_curves"
    tables = {"curves.csv": CURVE_COLUMNS, "references.csv": REFERENCE_COLUMNS}
    curves, references = (pd.read_csv(folder / name) if (folder / name).is_file()
                          else pd.DataFrame(columns=list(columns)) for name, columns in tables.items())
    if site is not None:
        curves, references = curves[curves["site"] == site], references[references["site"] == site]
    return curves, references


def generalisation_summary(seasons: pd.DataFrame, training_year: int = 1982) -> pd.DataFrame:
    """Mean and std (population) of return, N, W and yield per policy on each weather set of ``seasons``.

    ``seasons``: one row per policy and greedy season (``benchmarks/generalisation.py``'s ``seasons.csv``:
    policy, weather ``historical`` or ``generated``, year, return, n_kg_ha, ...). The sets: ``held-out
    years`` (historical years but ``training_year``), ``generated (N)`` and ``training_year`` itself.
    """
    generated = seasons[seasons["weather"] == "generated"]
    n_generated = generated.groupby("policy").size().max() if len(generated) else 0
    sets = {
        "held-out years": seasons[(seasons["weather"] == "historical") & (seasons["year"] != training_year)],
        f"generated ({n_generated})": generated,
        str(training_year): seasons[(seasons["weather"] == "historical") & (seasons["year"] == training_year)],
    }
    rows = []
    for set_name, frame in sets.items():
        for policy, group in frame.groupby("policy", sort=False):
            row = {"weather": set_name, "policy": policy, "seasons": len(group)}
            for col in GENERALISATION_METRICS:
                row[col] = float(group[col].mean())
                row[f"{col}_std"] = float(group[col].std(ddof=0))
            rows.append(row)
    return pd.DataFrame(rows)


def generalisation(results: str | Path | None = None) -> tuple[pd.DataFrame, pd.DataFrame] | None:
    """(seasons, summary) of the committed generalisation study, or None when it is not written."""
    folder = results_folder(results) / "generalisation"
    if not (folder / "seasons.csv").is_file():
        return None
    return pd.read_csv(folder / "seasons.csv"), pd.read_csv(folder / "summary.csv")


def run_curve(run_dir: str | Path) -> pd.DataFrame:
    """A run folder's learning curve in :data:`CURVE_COLUMNS` plus ``curve``: what its ``return`` is.

    ``curve`` is ``"greedy"`` for the run's greedy evaluations (``evaluations.jsonl``, as in ``curves.csv``) or,
    for a run too short to have any, ``"training"``: the return of each training season (``episodes.jsonl``,
    ε-greedy, so not comparable point for point with a greedy curve). ``minutes`` is training wall time,
    ``seasons`` the seasons trained so far; :data:`CURVE_TOTALS` follow ``return`` where the log has them.
    Empty (with the columns) when the run has logged nothing yet.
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
    columns[-1:-1] = [c for c in CURVE_TOTALS if c in frame]  # the season's inputs and yield, where logged
    return frame.assign(agent=config["agent"], site=config["site"], seed=config["seed"],
                        seasons=frame[seasons], minutes=frame["elapsed_s"] / 60, curve=curve)[columns]


def run_curves(run_dirs: Iterable[str | Path]) -> pd.DataFrame:
    """:func:`run_curve` of several run folders, in one table."""
    frames = [run_curve(d) for d in run_dirs]
    frames = [f for f in frames if len(f)]
    return pd.concat(frames, ignore_index=True) if frames else pd.DataFrame(columns=[*CURVE_COLUMNS, "curve"])


def paper_tables(site: str | None = None) -> pd.DataFrame:
    """The paper's Tables 2 (florida-1982) and 3 (zaragoza-1995) as reported (``lmag_core/results/reported/tables_2_3.csv``).

    Columns :data:`PAPER_COLUMNS`: ``policy`` is the paper's row label, ``reward_trained`` the preset it was
    trained on ("" for the empirical baseline), ``agent`` ``mlp``, ``lm`` or ``baseline``; irrigation in mm
    (the paper's L/m²). Measured on Gym-DSSAT's DSSAT build: see ``lmag_core/results/reported/README.md``.
    """
    table = pd.read_csv(PAPER / "tables_2_3.csv", dtype={"reward_trained": str}).fillna({"reward_trained": ""})
    if site is not None:
        table = table[table["site"] == site].reset_index(drop=True)
    return table[list(PAPER_COLUMNS)].astype({c: float for c in PAPER_COLUMNS[4:]})


def experiment_table(grid: str = "paper_tables", results: str | Path | None = None) -> pd.DataFrame | None:
    """``results/experiments/<grid>.csv`` (``lmag experiment table <grid>``: one row per cell), or None if not written."""
    path = results_folder(results) / "experiments" / f"{grid}.csv"
    return pd.read_csv(path) if path.is_file() else None


SEED_TABLE, CLAIMS_TABLE = "tables_2_3_seeds.csv", "claims.csv"  # in tables/: benchmarks/paper_grid.py writes them


def seed_tables(results: str | Path | None = None) -> tuple[pd.DataFrame, pd.DataFrame] | None:
    """(Tables 2-3 over seeds, the paper's claims) as ``benchmarks/paper_grid.py`` wrote them in ``results``'s
    ``tables/`` (:mod:`lmag_core.results.intervals`: one row per site, reward and agent; a claim's probability of
    improvement); None if not written."""
    folder = results_folder(results) / "tables"
    if not (folder / SEED_TABLE).is_file():
        return None
    return pd.read_csv(folder / SEED_TABLE, dtype={"seeds": str, "returns": str, "seasons": str}), \
        pd.read_csv(folder / CLAIMS_TABLE, dtype={"seeds_x": str, "seeds_y": str})
