"""The best schedule for any reward weights, found live: a schedule search with a time budget.

``lmag optimise`` (:func:`~lmag_core.policies.schedule_search.optimise`) spends a number of DSSAT evaluations from
nothing; a question asked in a lesson ("what is best for the weights I just typed?") needs an answer in
seconds. :func:`find_best_schedule` runs the same search for a time budget instead:

* warm-started from the schedules lmag ships (the site's own five first, then the other sites'), which
  were searched for nearby weights, so the first seconds already give a good schedule, and with no random
  phase (the local search starts from the best of them at once);
* it calls ``progress(evaluations, best return so far)`` after every evaluation; a True return cancels,
  and a cancelled or timed-out search keeps the best found so far;
* answers are cached per (site, weather, weights) for the process, so a repeated question answers at once
  (a cancelled answer is not final: asking again continues from it).

No Jupyter here: ``lab/best_schedule.py`` runs this in a thread and draws the result.
"""

from __future__ import annotations

import dataclasses
import math
import threading
import time
from collections.abc import Callable
from dataclasses import dataclass, field

from lmag_core.env.rewards import as_weights
from lmag_core.env.sites import get_site
from lmag_core.env.totals import SeasonTotals
from lmag_core.errors import ConfigError
from lmag_core.policies.schedule import Schedule, load_schedule, shipped_schedules
from lmag_core.policies.schedule_search import METHOD, check_weather, optimise

DEFAULT_TIME_BUDGET_S = 60.0  # the benchmark's budget (benchmarks/live_optimise.py)
MAX_EVALUATIONS = 1_000_000  # no evaluation limit in practice: time ends a live search
LIVE_METHOD = f"{METHOD}, warm-started from the shipped schedules, time budget"

Progress = Callable[[int, float], bool | None]  # (evaluations, best return so far) -> True to cancel


@dataclass(frozen=True)
class LiveResult:
    """A live search's best schedule, its season, and how the best grew over the seconds of the search."""

    schedule: Schedule  # outcome and search record included (search.interrupted: cancelled or out of time)
    totals: SeasonTotals
    evaluations: int  # DSSAT evaluations of this search (of all its searches, for a continued one)
    wall_s: float  # seconds the search ran, the evaluator's start included
    best_at: tuple[tuple[float, float], ...] = field(default=())  # (seconds, best return) at each new best
    cancelled: bool = False  # progress returned True
    cached: bool = False  # answered from the cache, without a search

    @property
    def season_return(self) -> float:
        return float(self.totals.returns["return"])

    def seconds_to(self, value: float) -> float | None:
        """Seconds the search needed for a best of at least ``value`` (None: it never got there)."""
        return next((s for s, best in self.best_at if best >= value), None)


_CACHE: dict[tuple, LiveResult] = {}
_CACHE_LOCK = threading.Lock()


def cache_key(site: str, weather: str | None, reward) -> tuple:
    """The cache's key of a question: site, weather and the four weights (a preset is its weights)."""
    spec = get_site(site)
    return spec.name, check_weather(spec, weather), as_weights(reward).as_tuple()


def cached_result(site: str, reward, weather: str | None = None) -> LiveResult | None:
    """The answer already found in this process for (site, weather, weights), or None."""
    with _CACHE_LOCK:
        return _CACHE.get(cache_key(site, weather, reward))


def clear_cache() -> None:
    """Forget every answer (the next question searches again)."""
    with _CACHE_LOCK:
        _CACHE.clear()


def warm_starts(site: str) -> list[Schedule]:
    """The shipped schedules, the site's own first: found for the presets, each a good start for nearby weights."""
    schedules = [load_schedule(name) for name in shipped_schedules()]
    return sorted(schedules, key=lambda s: s.site != site)


def find_best_schedule(site: str = "florida-1982", reward="RF1", weather: str | None = None,
                       time_budget_s: float = DEFAULT_TIME_BUDGET_S, progress: Progress | None = None,
                       seed: int = 0, use_cache: bool = True) -> LiveResult:
    """The best open-loop schedule found for ``reward`` (a preset or weights) within ``time_budget_s`` seconds.

    ``progress(evaluations, best_return)`` is called after every DSSAT evaluation (and once for a cached
    answer); returning True cancels the search, which then returns the best so far (``cancelled``).
    ``use_cache``: answer a question already answered in this process at once, and remember this answer.
    """
    if isinstance(time_budget_s, bool) or not isinstance(time_budget_s, int | float) \
            or not math.isfinite(time_budget_s) or time_budget_s <= 0:
        raise ConfigError(f"time_budget_s={time_budget_s!r} must be a positive number of seconds, e.g. 60")
    if progress is not None and not callable(progress):
        raise ConfigError(f"progress={progress!r} must be a function (evaluations, best_return) -> bool, or None")
    key = cache_key(site, weather, reward)
    reward = _preset_name(reward) or reward  # a preset's weights, however given, are recorded by its name
    before = cached_result(site, reward, weather) if use_cache else None
    if before is not None and not before.cancelled:
        if progress is not None:
            progress(before.evaluations, before.season_return)
        return dataclasses.replace(before, cached=True)
    starts = ([before.schedule] if before is not None else []) + warm_starts(key[0])
    started = time.perf_counter()
    best_at: list[tuple[float, float]] = []
    cancelled = [False]

    def stop(evaluations: int, best: float) -> bool:
        elapsed = time.perf_counter() - started
        if not best_at or best > best_at[-1][1]:
            best_at.append((round(elapsed, 3), best))
        if progress is not None and progress(evaluations, best):
            cancelled[0] = True
            return True
        return elapsed >= time_budget_s

    found = optimise(key[0], reward, MAX_EVALUATIONS, seed, key[1], progress=None, start=starts, stop=stop,
                     n_random=0)
    wall_s = time.perf_counter() - started
    evaluations = found.schedule.search.evaluations + (before.evaluations if before is not None else 0)
    record = dataclasses.replace(found.schedule.search, method=LIVE_METHOD, budget=evaluations,
                                 evaluations=evaluations, wall_s=round(wall_s, 3))
    result = LiveResult(dataclasses.replace(found.schedule, search=record), found.totals, evaluations, wall_s,
                        tuple(best_at), cancelled[0])
    if use_cache:
        with _CACHE_LOCK:
            _CACHE[key] = result
    return result


def training_references(site: str, reward="RF1", weather: str | None = None, eval_seed: int = 10_000,
                        eval_episodes: int = 1, time_budget_s: float = 10.0) -> dict[str, float]:
    """The returns a training run's greedy curve is read against, on its evaluation seasons (``eval_seed``).

    ``"<baseline> (baseline)"``: the site's own rule; ``"best schedule"``, on fixed weather only (one season, so
    one schedule is the best any policy can do): the shipped schedule for a preset, else one searched live for
    ``time_budget_s``. On generated or historical weather each season differs and no one schedule is a bound.
    """
    from lmag_core.env.baselines import make_baseline
    from lmag_core.env.play import play

    spec = get_site(site)
    weather = weather or spec.default_weather
    baseline = play(make_baseline(spec.baseline), site=spec.name, weather=weather, episodes=eval_episodes, seed=eval_seed,
                        reward=reward).summary.loc["mean", "return"]
    out = {f"{spec.baseline} (baseline)": float(baseline)}
    if weather == "fixed":
        label = _preset_name(reward)
        name = f"schedule:{spec.name}/{label}"
        if label and name in shipped_schedules():
            out["best schedule"] = float(load_schedule(name).outcome.season_return)
        else:
            out["best schedule"] = find_best_schedule(spec.name, reward, weather, time_budget_s).season_return
    return out


def _preset_name(reward) -> str | None:
    from lmag_core.env.rewards import PRESETS

    weights = as_weights(reward)
    return next((name for name, preset in PRESETS.items() if preset == weights), None)
