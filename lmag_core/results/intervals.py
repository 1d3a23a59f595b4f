"""Results over seeds, as a reviewer reads them: the interquartile mean (IQM) of a cell's seeds with a 95 %
stratified-bootstrap interval, and the probability that one agent beats another, with its interval.

These are rliable's estimators (Agarwal et al. 2021, "Deep RL at the edge of the statistical precipice"),
written out in numpy: rliable 1.2 imports ``arch``, whose releases that rliable accepts do not import with
pandas 3. As there:

* the IQM is the mean of the middle half: ``floor(n / 4)`` runs cut from each end (scipy's
  ``trim_mean(x, 0.25)``), so 3 seeds give their mean and 5 the mean of the middle three;
* an interval is the percentile interval of the statistic over bootstrap resamples drawn *within* each task
  (a task: one site and reward), every task keeping its number of runs;
* the probability of improvement P(X > Y) is the Mann-Whitney statistic per task (ties count half),
  averaged over tasks.

With 3 seeds a bootstrap interval is coarse (it can only take values made of those three runs): it says how
far the seeds disagree, not more.
"""

from __future__ import annotations

from collections.abc import Callable, Mapping, Sequence

import numpy as np
import pandas as pd

from lmag_core.report import short_commit

REPS = 20_000  # bootstrap resamples
CONFIDENCE = 0.95
SEED = 0  # the resampling's own seed: an interval reproduces


def iqm(scores: Sequence[float] | np.ndarray, axis: int | None = None) -> float | np.ndarray:
    """The interquartile mean: the mean after ``floor(n / 4)`` values are cut from each end (along ``axis``)."""
    x = np.sort(np.asarray(scores, dtype=float), axis=-1 if axis is not None else None)
    if axis is None:
        x = x.ravel()
        cut = len(x) // 4
        return float(x[cut: len(x) - cut].mean())
    cut = x.shape[-1] // 4
    return x[..., cut: x.shape[-1] - cut].mean(axis=-1)


def _resample(tasks: Sequence[np.ndarray], reps: int, rng: np.random.Generator) -> list[np.ndarray]:
    """Each task's runs drawn with replacement, ``reps`` times: one (reps, n_task) array per task."""
    return [t[rng.integers(0, len(t), size=(reps, len(t)))] for t in tasks]


def _percentile(values: np.ndarray) -> tuple[float, float]:
    tail = 100 * (1 - CONFIDENCE) / 2
    low, high = np.percentile(values, [tail, 100 - tail])
    return float(low), float(high)


def interval(tasks: Sequence[Sequence[float]], statistic: Callable[[np.ndarray], np.ndarray] = None,
             reps: int = REPS, seed: int = SEED) -> tuple[float, float, float]:
    """``(point, low, high)``: ``statistic`` (default the IQM) of all tasks' runs pooled, and its stratified
    bootstrap interval. ``tasks``: each task's per-run scores (one task: a cell's seeds)."""
    arrays = [np.asarray(t, dtype=float) for t in tasks]
    statistic = statistic or (lambda runs: iqm(runs, axis=-1))
    point = float(statistic(np.concatenate(arrays)[None, :])[0])
    draws = np.concatenate(_resample(arrays, reps, np.random.default_rng(seed)), axis=1)
    return (point, *_percentile(statistic(draws)))


def _improvement(x: np.ndarray, y: np.ndarray) -> np.ndarray:
    """P(X > Y) per resample (the last axis holds the runs): pairs where x wins, ties half."""
    wins = (x[..., :, None] > y[..., None, :]).mean(axis=(-2, -1))
    ties = (x[..., :, None] == y[..., None, :]).mean(axis=(-2, -1))
    return wins + 0.5 * ties


def probability_of_improvement(x_tasks: Sequence[Sequence[float]], y_tasks: Sequence[Sequence[float]],
                               reps: int = REPS, seed: int = SEED) -> tuple[float, float, float]:
    """``(P(X > Y), low, high)``: the chance that a run of X scores above a run of Y on the same task, averaged
    over tasks, with its stratified bootstrap interval (X's and Y's runs resampled apart, within each task)."""
    if len(x_tasks) != len(y_tasks) or not len(x_tasks):
        raise ValueError("probability_of_improvement needs the same tasks, at least one, for X and Y")
    xs = [np.asarray(t, dtype=float) for t in x_tasks]
    ys = [np.asarray(t, dtype=float) for t in y_tasks]
    point = float(np.mean([_improvement(x, y) for x, y in zip(xs, ys, strict=True)]))
    rng = np.random.default_rng(seed)
    draws = np.mean([_improvement(rx, ry) for rx, ry in zip(_resample(xs, reps, rng), _resample(ys, reps, rng),
                                                             strict=True)], axis=0)
    return (point, *_percentile(draws))


# -- a grid's cells over seeds ------------------------------------------------------------------------------
CELL_KEYS = ("site", "reward", "agent")
SEED_COLUMNS = ("site", "reward", "agent", "seeds", "returns", "iqm", "ci_low", "ci_high", "baseline",
                "baseline_return", "best_schedule_return", "beats_baseline", "pct_of_best_schedule", "median_seed",
                "n_kg_ha", "irrigation_mm", "yield_kg_ha", "leaching_kg_ha", "seasons", "commits")


def seed_table(cells: pd.DataFrame, references: Mapping[tuple[str, str], Mapping[str, object]],
               min_seeds: int = 1) -> pd.DataFrame:
    """One row per (site, reward, agent) of a grid's done cells (an :func:`experiment_table`): its seeds, each
    seed's greedy return under the cell's reward, their IQM with a 95 % bootstrap interval, the site's
    baseline and best schedule under that reward (``references[(site, reward)]``: ``baseline``,
    ``baseline_return``, ``best_schedule_return``), and the inputs, yield and leaching of the median seed (the
    seed whose return is the median, the lower one for an even count). Cells with fewer than ``min_seeds``
    seeds done are left out."""
    done = cells[cells["state"] == "done"]
    rows = []
    for (site, reward, agent), group in done.groupby(list(CELL_KEYS), sort=False):
        if len(group) < min_seeds:
            continue
        group = group.sort_values("seed")
        returns = group["return"].to_numpy(dtype=float)
        point, low, high = interval([returns])
        median = group.iloc[np.argsort(returns, kind="stable")[(len(returns) - 1) // 2]]
        ref = references[(site, reward)]
        rows.append({"site": site, "reward": reward, "agent": agent,
                     "seeds": " ".join(str(int(s)) for s in group["seed"]),
                     "returns": " ".join(f"{r:.1f}" for r in returns), "iqm": point, "ci_low": low, "ci_high": high,
                     "baseline": ref["baseline"], "baseline_return": ref["baseline_return"],
                     "best_schedule_return": ref["best_schedule_return"],
                     "beats_baseline": bool(point > ref["baseline_return"]),
                     "pct_of_best_schedule": 100 * point / ref["best_schedule_return"],
                     "median_seed": int(median["seed"]), **{k: float(median[k]) for k in SEED_COLUMNS[14:18]},
                     "seasons": " ".join(str(int(s)) for s in group["seasons"]),
                     "commits": " ".join(sorted({short_commit(str(c)) for c in group["commit"]}))})
    return pd.DataFrame(rows, columns=list(SEED_COLUMNS))
