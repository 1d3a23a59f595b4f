"""The project's measured results (``results/`` beside the package in a checkout), read as tables.

``benchmarks/learning_curves.py`` writes ``results/learning_curves/``: ``curves.csv`` (one row per greedy
evaluation: agent, site, seed, seasons, minutes, return, ...) and ``references.csv`` (per site: the
baseline's return and the best open-loop schedule's, the lines a learning curve is read against).
"""

from __future__ import annotations

from pathlib import Path

import pandas as pd

RESULTS = Path(__file__).resolve().parents[1] / "results"
LEARNING_CURVES = RESULTS / "learning_curves"
CURVE_COLUMNS = ("agent", "site", "seed", "seasons", "minutes", "return")
REFERENCE_COLUMNS = ("site", "reward", "baseline", "baseline_return", "best_schedule_return")


def learning_curves(site: str | None = None) -> tuple[pd.DataFrame, pd.DataFrame]:
    """(curves, references) of the committed learning curves, optionally of one site; empty where none."""
    tables = {"curves.csv": CURVE_COLUMNS, "references.csv": REFERENCE_COLUMNS}
    curves, references = (pd.read_csv(LEARNING_CURVES / name) if (LEARNING_CURVES / name).is_file()
                          else pd.DataFrame(columns=list(columns)) for name, columns in tables.items())
    if site is not None:
        curves, references = curves[curves["site"] == site], references[references["site"] == site]
    return curves, references
