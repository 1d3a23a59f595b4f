"""The schedule-search baseline (``lmag optimise``): the best open-loop schedule a black-box search finds.

On fixed weather a season is deterministic, so the best open-loop schedule is the best any policy can do on
it: a closed-loop agent sees nothing a schedule cannot be written for in advance. The schedule a search
finds is therefore a reference an agent trained on that weather should approach (docs/schedule_search.md).

:func:`optimise` spends ``budget`` DSSAT evaluations, each one run of a whole season
(:class:`~lmag_core.policies.schedule.ScheduleEvaluator`), on schedules of the paper's 25-action grid:

1. ``RANDOM_SHARE`` of the budget on random schedules from a prior: a few N events of 40–80 kg N/ha in the
   first three quarters of the season, a few irrigations of 6–24 mm anywhere in it;
2. the rest on local search: one to three moves of an event's N or water by up to ``MAX_SHIFT_DAYS``
   days, an amount one grid step up or down, an event added or removed; a neighbour that returns more is
   the new point. After ``STALL_EVALUATIONS`` without one, the search restarts from the best moved by
   ``KICK_MOVES`` neighbour steps (iterated local search: a hill climb alone stops in the first optimum).

Schedules given as ``start`` (e.g. the site's schedules for the other rewards) are evaluated first, so the
result is at least as good as the best of them. A schedule already evaluated is not run again (it costs no
budget). The search is deterministic for a seed, prints its progress, and Ctrl-C stops it after the running
evaluation with the best schedule so far.
"""

from __future__ import annotations

import argparse
import contextlib
import os
import signal
import threading
import time
from collections.abc import Callable, Iterable, Iterator
from dataclasses import dataclass, field
from pathlib import Path

import numpy as np

from lmag_core.env.actions import IRRIGATION_LEVELS, IRRIGATION_STEP_MM, N_LEVELS, N_STEP_KG_HA
from lmag_core.env.rewards import PRESETS, as_weights
from lmag_core.env.sites import Site, available_sites, get_site
from lmag_core.env.totals import SeasonTotals
from lmag_core.errors import ConfigError, LmagError
from lmag_core.policies.schedule import (
    FIXED_WEATHER_SEED,
    SCHEDULE_FILE,
    Event,
    Outcome,
    Schedule,
    ScheduleEvaluator,
    SearchRecord,
    load_schedule,
)
from lmag_core.report import full_commit, to_markdown

METHOD = "random+iterated-local"  # random schedules, then iterated local search
RANDOM_SHARE = 0.1  # of the budget on random schedules first (0.2 found less in 1,000: docs/schedule_search.md)
N_EVENTS = (2, 5)  # N events of a random schedule (inclusive range)
N_PRIOR_KG_HA = (40.0, 80.0)  # the amounts of a random schedule's N events
N_WINDOW = 0.75  # random N falls in the first 3/4 of the season: N taken up during grain fill is little
IRRIGATIONS = (0, 12)  # irrigation events of a random schedule (inclusive range)
MAX_SHIFT_DAYS = 7  # how far one move shifts an event
EXTRA_MOVE_P = (0.3, 0.1)  # chance of a second, and of a third, move in one neighbour (to leave local optima)
STALL_EVALUATIONS = 80  # evaluations without a better neighbour before the search restarts near the best
KICK_MOVES = 3  # neighbour steps from the best to the restart point (far enough to leave its basin)
PROPOSALS_PER_EVALUATION = 50  # a search that proposes only schedules already run stops after this many
PROGRESS_EVERY = 100  # evaluations between progress lines (a new best is always printed)


@dataclass
class SearchResult:
    """The best schedule found (with its outcome and search record), its season, and every evaluation's return."""

    schedule: Schedule
    totals: SeasonTotals
    history: list[float] = field(default_factory=list)  # the return of each evaluation, in order

    def best_so_far(self) -> list[float]:
        """The best return after each evaluation (the search's progress curve)."""
        return list(np.maximum.accumulate(self.history)) if self.history else []


Days = dict[int, list[float]]  # dap -> [n_kg_ha, irrigation_mm]: a schedule while it is being changed


def _events(days: Days) -> tuple[Event, ...]:
    return tuple(Event(d, n, w) for d, (n, w) in sorted(days.items()) if n or w)


def random_schedule(rng: np.random.Generator, season_days: int) -> tuple[Event, ...]:
    """A schedule from the search's prior, for a season of ``season_days`` days after planting."""
    days: Days = {}
    n_window = np.arange(1, max(1, int(N_WINDOW * season_days)) + 1)
    n_count = min(int(rng.integers(N_EVENTS[0], N_EVENTS[1] + 1)), len(n_window))
    for d in sorted(rng.choice(n_window, n_count, replace=False)):
        days[int(d)] = [float(rng.choice(N_PRIOR_KG_HA)), 0.0]
    w_window = np.arange(1, max(1, season_days) + 1)
    w_count = min(int(rng.integers(IRRIGATIONS[0], IRRIGATIONS[1] + 1)), len(w_window))
    for d in sorted(rng.choice(w_window, w_count, replace=False)):
        days.setdefault(int(d), [0.0, 0.0])[1] = float(rng.choice(IRRIGATION_LEVELS[1:]))
    return _events(days)


def neighbour(events: tuple[Event, ...], rng: np.random.Generator, horizon: int) -> tuple[Event, ...]:
    """``events`` changed by one to three local moves, every day within 1..``horizon``."""
    days: Days = {e.dap: [e.n_kg_ha, e.irrigation_mm] for e in events}
    _move(days, rng, horizon)
    for p in EXTRA_MOVE_P:
        if rng.random() >= p:
            break
        _move(days, rng, horizon)
    return _events(days)


def _grid(which: int) -> tuple[float, float]:
    """(step, largest amount) of nitrogen (``which`` 0, kg N/ha) or irrigation (1, mm) on the action grid."""
    return (N_STEP_KG_HA, N_LEVELS[-1]) if which == 0 else (IRRIGATION_STEP_MM, IRRIGATION_LEVELS[-1])


def _move(days: Days, rng: np.random.Generator, horizon: int) -> None:
    """One local move on ``days`` (in place): shift an amount, step an amount, add or remove an event."""
    kind = rng.choice(("shift", "step", "add", "remove")) if days else "add"
    which = int(rng.integers(2))  # 0: nitrogen, 1: irrigation
    step, top = _grid(which)
    if kind == "add":  # any amount of the grid: a dry site needs hundreds of mm, 6 at a time is slow
        d = int(rng.integers(1, horizon + 1))
        amounts = days.setdefault(d, [0.0, 0.0])
        amounts[which] = min(amounts[which] + step * int(rng.integers(1, 5)), top)
        return
    d = int(rng.choice(sorted(days)))
    if kind == "remove":
        del days[d]
        return
    if days[d][which] == 0:  # the event has none of that input: move the one it has
        which = 1 - which
        step, top = _grid(which)
    if kind == "step":
        days[d][which] = float(np.clip(days[d][which] + step * rng.choice((-1, 1)), 0.0, top))
    else:  # shift: the amount moves to another day that has none of it
        to = int(np.clip(d + rng.choice((-1, 1)) * rng.integers(1, MAX_SHIFT_DAYS + 1), 1, horizon))
        if days.get(to, [0.0, 0.0])[which] == 0:
            days.setdefault(to, [0.0, 0.0])[which] = days[d][which]
            days[d][which] = 0.0
    if not any(days[d]):
        del days[d]


@contextlib.contextmanager
def _stop_on_interrupt() -> Iterator[dict]:
    """``{"stop": bool}`` set by Ctrl-C, so the search ends after the running evaluation; a second one
    interrupts at once (the handler is the caller's again)."""
    flag = {"stop": False}
    if threading.current_thread() is not threading.main_thread():  # signals reach the main thread only
        yield flag
        return
    previous = signal.getsignal(signal.SIGINT)

    def stop(signum, frame) -> None:
        flag["stop"] = True
        signal.signal(signal.SIGINT, previous)

    signal.signal(signal.SIGINT, stop)
    try:
        yield flag
    finally:
        signal.signal(signal.SIGINT, previous)


class _Search:
    """One search's state: what was evaluated, the best schedule, and the schedule the local search is at."""

    def __init__(self, evaluator: ScheduleEvaluator, rng: np.random.Generator, budget: int,
                 start: list[tuple[Event, ...]], n_random: int | None = None):
        self.evaluator, self.rng, self.budget = evaluator, rng, budget
        self.start = list(start)  # schedules to evaluate before any random one
        self.n_random = max(1, round(RANDOM_SHARE * budget)) if n_random is None else n_random
        self.horizon = evaluator.null_harvest_dap + MAX_SHIFT_DAYS  # a season with more N may last longer
        self.history: list[float] = []  # the return of each evaluation
        self.seen: dict[tuple[Event, ...], float] = {}
        self.best: tuple[tuple[Event, ...], SeasonTotals] | None = None
        self.current: tuple[tuple[Event, ...], float] | None = None  # where the local search is
        self.stalled = 0  # evaluations since the current schedule last improved
        self.kick = False  # the proposal restarts the local search from a perturbed best

    def propose(self) -> tuple[Event, ...]:
        """The start schedules, random ones, then a neighbour of the current one (of the best, perturbed,
        when stuck)."""
        self.kick = False
        if self.start:
            return self.start.pop(0)
        if len(self.history) < self.n_random or self.current is None:
            return random_schedule(self.rng, self.evaluator.null_harvest_dap)
        if self.stalled >= STALL_EVALUATIONS:
            self.kick = True
            events = self.best[0]
            for _ in range(KICK_MOVES):
                events = neighbour(events, self.rng, self.horizon)
            return events
        return neighbour(self.current[0], self.rng, self.horizon)

    def evaluate(self, candidate: tuple[Event, ...]) -> bool:
        """Run ``candidate``'s season and keep it if it is better; True if it is the new best."""
        totals = self.evaluator.evaluate(candidate)
        value = totals.returns["return"]
        self.history.append(value)
        harvest = self.evaluator.harvest_dap(totals)
        applied = tuple(e for e in candidate if e.dap <= harvest)  # the season ended before the others
        self.seen[candidate] = self.seen[applied] = value
        if self.kick or self.current is None or value > self.current[1]:
            self.current, self.stalled = (applied, value), 0
        else:
            self.stalled += 1
        if self.best is None or value > self.best[1].returns["return"]:
            self.best = (applied, totals)
            return True
        return False


def optimise(site: str = "florida-1982", reward="RF1", budget: int = 1000, seed: int = 0,
             weather: str | None = None, progress: Callable[[str], None] | None = print,
             start: Iterable[str | os.PathLike | Schedule] = (), stop: Callable[[int, float], bool] | None = None,
             n_random: int | None = None) -> SearchResult:
    """The best open-loop schedule found in ``budget`` DSSAT evaluations (random, then local search).

    ``start``: schedules (names, files or Schedules, e.g. those found for the site's other rewards) evaluated
    first, within the budget: the result is then at least as good as the best of them. Deterministic for a
    ``seed`` and ``start``; ``progress`` gets a line per new best and every ``PROGRESS_EVERY`` evaluations
    (None: silent). Ctrl-C, or ``stop(evaluations, best return)`` returning True after an evaluation, ends the
    search early with the best so far (``schedule.search.interrupted``). ``n_random``: random schedules
    before the local search (default ``RANDOM_SHARE`` of the budget; a warm start may need none).
    """
    if isinstance(budget, bool) or not isinstance(budget, int) or budget < 1:
        raise ConfigError(f"budget={budget!r} must be a positive integer (DSSAT evaluations)")
    spec = get_site(site)
    weather = check_weather(spec, weather)
    label = _reward_label(reward)
    starts = [s if isinstance(s, Schedule) else load_schedule(s) for s in start]
    start_names = tuple(s.name if isinstance(s, Schedule) else os.fspath(s) for s in start)
    say = progress or (lambda line: None)
    started = time.perf_counter()
    interrupted, said = False, 0  # said: evaluations at the last progress line
    with ScheduleEvaluator(spec.name, reward, weather, weather_seed=FIXED_WEATHER_SEED) as evaluator, \
            _stop_on_interrupt() as flag:
        search = _Search(evaluator, np.random.default_rng(seed), budget, [s.events for s in starts], n_random)
        history, proposals = search.history, 0
        try:
            while len(history) < budget and proposals < PROPOSALS_PER_EVALUATION * budget and not flag["stop"]:
                proposals += 1
                candidate = search.propose()
                if candidate in search.seen:
                    continue
                if search.evaluate(candidate) or len(history) % PROGRESS_EVERY == 0:
                    say(_progress_line(spec.name, label, len(history), budget, search.best,
                                       time.perf_counter() - started))
                    said = len(history)
                if stop is not None and stop(len(history), search.best[1].returns["return"]):
                    flag["stop"] = True
        except KeyboardInterrupt:  # a second Ctrl-C, or one outside the handler: keep what was found
            interrupted = True
        interrupted = interrupted or flag["stop"]
    if search.best is None:
        raise KeyboardInterrupt("the schedule search was interrupted before its first evaluation")
    wall_s = time.perf_counter() - started
    if said != len(history):  # the last line reports the end
        say(_progress_line(spec.name, label, len(history), budget, search.best, wall_s))
    events, totals = search.best
    record = SearchRecord(METHOD, budget, len(history), int(seed), round(wall_s, 3), full_commit(), interrupted,
                          start_names)
    weather_seed = FIXED_WEATHER_SEED if weather == "generated" else None  # the one WGEN weather searched on
    schedule = Schedule(spec.name, label, events, weather, weather_seed, Outcome.from_totals(totals), record)
    if interrupted:
        say(f"interrupted after {len(history)} of {budget} evaluations; keeping the best so far")
    return SearchResult(schedule, totals, history)


def _reward_label(reward) -> str:
    """How a schedule records its reward: a preset's name, else its weights 'w1,w2,w3,w4'."""
    as_weights(reward)  # a bad one raises, naming what is wrong
    if isinstance(reward, str):
        return reward.strip().upper() if reward.strip().upper() in PRESETS else reward
    return ",".join(f"{x:g}" for x in as_weights(reward).as_tuple())


def check_weather(site: Site, weather: str | None) -> str:
    """The weather a search of ``site`` runs on (default: the site's); ConfigError for one it cannot."""
    weather = weather or site.default_weather
    if weather not in site.weather_modes:
        raise ConfigError(f"site {site.name!r} offers weather {', '.join(site.weather_modes)}, not {weather!r}")
    if weather == "historical":  # another year each season: no one schedule is the best for all of them
        raise ConfigError("a schedule search runs on one season's weather: use weather 'fixed' (or 'generated', "
                          "one WGEN seed), not 'historical'")
    return weather


def _progress_line(site: str, reward: str, done: int, budget: int, best: tuple[tuple[Event, ...], SeasonTotals],
                   elapsed_s: float) -> str:
    events, totals = best
    return (f"optimise {site} {reward}: {done}/{budget} evaluations, best {totals.returns['return']:.1f} "
            f"(N {totals.n_kg_ha:.0f} kg/ha, W {totals.irrigation_mm:.0f} mm, yield {totals.yield_kg_ha:.0f} "
            f"kg/ha, {len(events)} events), {elapsed_s / done:.3f} s/evaluation")


def summary_row(schedule: Schedule) -> dict:
    """One row describing a found schedule: site, reward, return, inputs, yield, budget, wall time."""
    o, s = schedule.outcome, schedule.search
    return {"site": schedule.site, "reward": schedule.reward, "return": o.season_return if o else None,
            "N (kg/ha)": o.n_kg_ha if o else None, "W (mm)": o.irrigation_mm if o else None,
            "yield (kg/ha)": o.yield_kg_ha if o else None, "leaching (kg/ha)": o.leaching_kg_ha if o else None,
            "events": len(schedule.events), "evaluations": s.evaluations if s else None,
            "budget": s.budget if s else None, "seed": s.seed if s else None, "wall (s)": s.wall_s if s else None}


# -- lmag optimise ------------------------------------------------------------------------------------
def add_optimise_parser(sub) -> argparse.ArgumentParser:
    """The ``optimise`` subcommand of ``lmag`` (its handler is :func:`optimise_command`)."""
    p = sub.add_parser("optimise", help="search the best open-loop schedule on a site's fixed weather",
                       description="Black-box search (random schedules, then local search) of N and irrigation "
                                   "events by day after planting; writes the best as a schedule JSON that "
                                   "'lmag evaluate --policy FILE' plays.")
    p.add_argument("--site", default="florida-1982", help="site (default %(default)s)")
    p.add_argument("--weather", default=None, help="weather (default: the site's, fixed for the data sites)")
    p.add_argument("--reward", default="RF1", help=f"reward preset {'/'.join(PRESETS)} or 'w1,w2,w3[,w4]' "
                                                    "(default %(default)s)")
    p.add_argument("--budget", type=int, default=1000, help="DSSAT evaluations (default %(default)s)")
    p.add_argument("--seed", type=int, default=0, help="seed (default %(default)s)")
    p.add_argument("--out", default=None, help="the schedule's JSON file, or a folder to hold schedule.json "
                                               "(default runs/schedules/<site>__<reward>__<seed>.json)")
    p.add_argument("--start", action="append", default=[], metavar="SCHEDULE",
                   help="a schedule (schedule:SITE/REWARD, a .json file or folder) to evaluate first, e.g. the "
                        "site's schedules for other rewards; repeat for more")
    p.add_argument("--quiet", action="store_true", help="no progress lines")
    return p


def _out_path(out: str | None, site: str, reward: str, seed: int) -> Path:
    """Where ``--out`` puts the schedule; refused (before searching) if it exists or cannot be written."""
    if out is None:
        path = Path("runs") / "schedules" / f"{site}__{reward.replace(',', '_')}__{seed}.json"
    elif out.endswith(("/", os.sep)) or Path(out).is_dir():
        path = Path(out) / SCHEDULE_FILE
    elif Path(out).suffix == ".json":
        path = Path(out)
    else:
        raise ConfigError(f"--out {out!r}: give a .json file (e.g. {out}.json) or a folder (e.g. {out}/)")
    if path.exists():
        raise ConfigError(f"--out {path} exists; give another file, or remove it to search again")
    try:
        path.absolute().parent.mkdir(parents=True, exist_ok=True)
    except OSError as err:
        raise ConfigError(f"--out {out!r}: cannot make its folder {path.absolute().parent} ({err.strerror})") from None
    if not os.access(path.absolute().parent, os.W_OK | os.X_OK):
        raise ConfigError(f"--out {out!r}: cannot write in {path.absolute().parent}")
    return path


def optimise_command(args) -> int:
    """``lmag optimise``: search, write the schedule JSON, print its summary row (exit 130 if interrupted)."""
    import pandas as pd


    if args.site not in available_sites():
        raise ConfigError(f"unknown site {args.site!r}; available: {', '.join(available_sites())}")
    check_weather(get_site(args.site), args.weather)
    try:
        as_weights(args.reward)
    except (LmagError, ValueError) as err:
        raise ConfigError(str(err)) from None
    if args.budget < 1:
        raise ConfigError(f"--budget must be a positive number of evaluations, got {args.budget}")
    for spec in args.start:  # a bad one is refused before the search
        load_schedule(spec)
    path = _out_path(args.out, args.site, args.reward, args.seed)
    result = optimise(args.site, args.reward, args.budget, args.seed, args.weather,
                      progress=None if args.quiet else print, start=args.start)
    tmp = path.with_name(f".{path.name}.tmp")
    result.schedule.to_json(tmp)
    os.replace(tmp, path)  # a reader never sees half a file
    print(to_markdown(pd.DataFrame([summary_row(result.schedule)]), index=False))
    print(f"{result.schedule.describe()}\nwrote {path} (lmag evaluate --policy {path})")
    return 130 if result.schedule.search.interrupted else 0
