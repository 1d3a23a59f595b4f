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


def learning_curves(site: str | None = None) -> tuple[pd.DataFrame, pd.DataFrame]:
    """(curves, references) of the committed learning curves, optionally of one site; empty where none."""
    paths = LEARNING_CURVES / "curves.csv", LEARNING_CURVES / "references.csv"
    curves, references = (pd.read_csv(p) if p.is_file() else pd.DataFrame(columns=["site"]) for p in paths)
    if site is not None:
        curves, references = curves[curves["site"] == site], references[references["site"] == site]
    return curves, references
