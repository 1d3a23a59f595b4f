"""Open-loop schedules: management fixed in advance by days after planting, played as a policy or run whole.

A :class:`Schedule` is data (saved as version-stamped JSON): the site, weather and reward it was made for,
its events ``(dap, n_kg_ha, irrigation_mm)`` on the paper's 25-action grid and, when a search found it, what
its season gave (:class:`Outcome`) and how it was found (:class:`SearchRecord`).

* :class:`SchedulePolicy` plays a schedule in the environment like any other
  :class:`~lmag_core.env.policy.Policy`: on the day before an event's ``dap`` it decides that event's amounts
  (a decision applies the next day), on every other day nothing.
* :class:`ScheduleEvaluator` runs a whole season of a schedule as ONE DSSAT run with all its management in
  the FileX, on one long-lived DSSAT batch process. An open-loop schedule does not depend on what the crop
  does, so the day-by-day stepping the environment needs for an agent would only repeat that run in pieces;
  ``tests/test_schedules.py`` checks that both give the same N, W, yield, leaching and returns.
* Schedules found by ``lmag optimise`` (:mod:`lmag_core.policies.schedule_search`) ship as package data in
  ``lmag_core/policies/schedules/<site>__<reward>.json``; :func:`load_schedule` and
  :func:`~lmag_core.policies.catalog.load_policy` take them by the name ``schedule:<site>/<reward>``
  (e.g. ``schedule:florida-1982/RF1``), or any schedule JSON file, or a folder holding ``schedule.json``.
"""

from __future__ import annotations

import datetime as dt
import json
import math
import os
from collections.abc import Iterable, Mapping
from dataclasses import dataclass
from importlib import resources
from pathlib import Path

import numpy as np

from lmag_core.config import JSONConfig
from lmag_core.dssat.filex import Management
from lmag_core.env.actions import IRRIGATION_LEVELS, N_LEVELS
from lmag_core.env.policy import Decision
from lmag_core.env.rewards import as_weights
from lmag_core.env.simulator import SeasonSimulator, WeatherSetting
from lmag_core.env.sites import WEATHER_MODES, available_sites, get_site
from lmag_core.env.totals import SeasonTotals
from lmag_core.errors import ConfigError, PolicyNotFoundError
from lmag_core.variables import scalar

SCHEDULE_FILE = "schedule.json"  # the file a folder given as a schedule holds
SHIPPED_PACKAGE = "lmag_core.policies.schedules"  # package data: <site>__<reward>.json
NAME_PREFIX = "schedule:"  # "schedule:<site>/<reward>" names a shipped schedule
MAX_DAP = 300  # the schema's range of dap (variables.py); no maize season here is longer
PRE_SOWING = 7.0  # CERES-Maize istage before the planting day
FIXED_WEATHER_SEED = 2150  # RSEED of the env's fixed and historical seasons (SeasonSimulator.draw_setting)


@dataclass(frozen=True)
class Event(JSONConfig):
    """The amounts applied on one day of a schedule, named by its days after planting (planting day: 0)."""

    dap: int  # days after planting of the day the amounts are applied, 1..300
    n_kg_ha: float = 0.0  # nitrogen, one of 0/40/80/120/160
    irrigation_mm: float = 0.0  # irrigation, one of 0/6/12/18/24

    def __post_init__(self):
        if not 1 <= self.dap <= MAX_DAP:
            # dap 0 is the planting day: the env decides it only from the simulation start, which a start
            # offset moves, so a dap-0 event would not fall on one day in every setting
            raise ConfigError(f"Event.dap={self.dap}: events fall on days after planting 1..{MAX_DAP}; "
                              "move it into that range")
        if self.n_kg_ha not in N_LEVELS:
            raise ConfigError(f"Event(dap={self.dap}).n_kg_ha={self.n_kg_ha:g} is not on the action grid; "
                              f"use one of {'/'.join(f'{x:g}' for x in N_LEVELS)} kg N/ha")
        if self.irrigation_mm not in IRRIGATION_LEVELS:
            raise ConfigError(f"Event(dap={self.dap}).irrigation_mm={self.irrigation_mm:g} is not on the action "
                              f"grid; use one of {'/'.join(f'{x:g}' for x in IRRIGATION_LEVELS)} mm")
        if self.n_kg_ha == 0 and self.irrigation_mm == 0:
            raise ConfigError(f"Event(dap={self.dap}) applies nothing; drop it (days without events apply nothing)")


@dataclass(frozen=True)
class Outcome(JSONConfig):
    """What a schedule's season gave on the weather it was made for, as the environment tallies it."""

    season_return: float  # the season's return under the schedule's reward
    n_kg_ha: float  # nitrogen applied up to harvest
    irrigation_mm: float  # irrigation applied up to harvest
    yield_kg_ha: float | None  # grain yield at harvest; None: the season ended without maturity
    leaching_kg_ha: float  # nitrate leached over the season (kg N/ha)

    @classmethod
    def from_totals(cls, totals: SeasonTotals) -> Outcome:
        y = totals.yield_kg_ha
        return cls(totals.returns["return"], totals.n_kg_ha, totals.irrigation_mm,
                   None if math.isnan(y) else y, totals.leaching_kg_ha)


@dataclass(frozen=True)
class SearchRecord(JSONConfig):
    """How a search found the schedule: its budget, seed, the code it ran and how long it took."""

    method: str  # e.g. "random+local" (lmag_core.policies.schedule_search)
    budget: int  # DSSAT evaluations allowed
    evaluations: int  # DSSAT evaluations made (fewer than budget if interrupted)
    seed: int
    wall_s: float  # wall-clock seconds of the search
    commit: str  # git commit of the code ("-dirty": with uncommitted changes)
    interrupted: bool = False  # stopped by Ctrl-C before the budget was spent
    start: tuple[str, ...] = ()  # the schedules evaluated first (warm start), as given


@dataclass(frozen=True)
class Schedule(JSONConfig):
    """An open-loop schedule: events by days after planting for one site, weather and reward."""

    site: str  # a registered site (lmag_core/sites)
    reward: str  # a preset RF1..RF5 or weights 'w1,w2,w3[,w4]'
    events: tuple[Event, ...]  # in increasing dap, at most one per day
    weather: str = "fixed"  # the weather the schedule was made for (and its outcome measured on)
    weather_seed: int | None = None  # WGEN's seed of that weather, if generated (None: measured weather)
    outcome: Outcome | None = None  # what its season gave, if measured
    search: SearchRecord | None = None  # how it was found, if by a search

    def __post_init__(self):
        if self.site not in available_sites():
            raise ConfigError(f"Schedule.site={self.site!r} is not a site; use one of {', '.join(available_sites())}")
        if self.weather not in WEATHER_MODES:
            raise ConfigError(f"Schedule.weather={self.weather!r}; use one of {', '.join(WEATHER_MODES)}")
        try:
            as_weights(self.reward)
        except ValueError as err:
            raise ConfigError(f"Schedule.reward: {err}") from None
        days = [e.dap for e in self.events]
        for before, after in zip(days, days[1:], strict=False):
            if after == before:
                raise ConfigError(f"Schedule.events has two events on dap {after}; merge them into one event")
            if after < before:
                raise ConfigError(f"Schedule.events are not in increasing dap ({before} before {after}); sort them")

    @property
    def name(self) -> str:
        """``schedule:<site>/<reward>``, the name a shipped schedule of this site and reward has."""
        return f"{NAME_PREFIX}{self.site}/{self.reward}"

    @property
    def n_kg_ha(self) -> float:
        return float(sum(e.n_kg_ha for e in self.events))

    @property
    def irrigation_mm(self) -> float:
        return float(sum(e.irrigation_mm for e in self.events))

    def describe(self) -> str:
        """The events in one line, e.g. ``dap 12: N 40; dap 30: N 40 W 12``."""
        parts = []
        for e in self.events:
            amounts = ([f"N {e.n_kg_ha:g}"] if e.n_kg_ha else []) + ([f"W {e.irrigation_mm:g}"] if e.irrigation_mm else [])
            parts.append(f"dap {e.dap}: {' '.join(amounts)}")
        return "; ".join(parts) or "no events"


def as_events(events: Schedule | Iterable[Event | tuple]) -> tuple[Event, ...]:
    """The events of a Schedule, of Events, or of ``(dap, n_kg_ha, irrigation_mm)`` tuples, by dap."""
    if isinstance(events, Schedule):
        return events.events
    out = tuple(e if isinstance(e, Event) else Event(int(e[0]), float(e[1]), float(e[2])) for e in events)
    return tuple(sorted(out, key=lambda e: e.dap))


# -- the schedule as a policy -------------------------------------------------------------------------
def next_dap(obs: Mapping[str, np.ndarray]) -> int:
    """The days after planting of the day after ``obs`` (the day a decision on ``obs`` applies to).

    Before planting (``istage`` 7) that is 0: the planting day itself, or a day before it when the season
    starts earlier (``start_offset_days``); as events have dap >= 1, neither carries one.
    """
    return 0 if scalar(obs, "istage") == PRE_SOWING else int(round(scalar(obs, "dap"))) + 1


class SchedulePolicy:
    """A :class:`~lmag_core.env.policy.Policy` that applies a schedule's event on the day whose dap it names."""

    def __init__(self, schedule: Schedule, name: str | None = None):
        self.schedule = schedule
        self.site = schedule.site  # the site it was made for (it plays on any: days after planting are universal)
        self.name = name or schedule.name
        self._by_dap = {e.dap: e for e in schedule.events}

    def reset(self) -> None:
        pass  # open loop: no state, the day's dap alone says what to do

    def decide(self, obs: Mapping[str, np.ndarray]) -> Decision:
        event = self._by_dap.get(next_dap(obs))
        if event is None:
            return Decision(0.0, 0.0, self.name)
        return Decision(event.n_kg_ha, event.irrigation_mm, self.name)


# -- a whole season in one DSSAT run ------------------------------------------------------------------
class ScheduleEvaluator:
    """Whole seasons of open-loop schedules on one site and weather: one DSSAT run each, one batch process.

    The season is the environment's (:class:`~lmag_core.env.simulator.SeasonSimulator`, the same FileX and
    controls): an event on dap ``d`` is applied on the planting date + ``d`` days, as
    :class:`SchedulePolicy` applies it in the environment; amounts past the environment's caps are not
    applied, and events after harvest are not either (the season has ended). The season is tallied by
    :class:`~lmag_core.env.totals.SeasonTotals` from the days the environment would step (all but the
    simulation start), so N, W, yield, leaching and every return equal those of stepping the environment.
    """

    def __init__(self, site: str = "florida-1982", reward="RF1", weather: str | None = None, *,
                 year: int | None = None, weather_seed: int = FIXED_WEATHER_SEED, start_offset_days: int = 0,
                 n_cap_kg_ha: float = 10000.0, irrigation_cap_mm: float = 1600.0, timeout_s: float = 60.0):
        spec = get_site(site)
        weather = weather or spec.default_weather
        self.site, self.weather, self.reward = spec.name, weather, reward
        self.weights = as_weights(reward)
        self.n_cap_kg_ha, self.irrigation_cap_mm = float(n_cap_kg_ha), float(irrigation_cap_mm)
        self.simulator = SeasonSimulator(spec, weather, years=[year] if year is not None else None,
                                         start_offset_days=start_offset_days, timeout_s=timeout_s)
        try:
            if weather == "historical" and year is None:
                raise ConfigError(f"historical weather needs a year; give year= one of {self.simulator.years}")
            self.simulator.reset(WeatherSetting(weather, year, weather_seed))
            null = self.simulator.season  # the no-management season of this setting
            sown = np.flatnonzero(null.values["istage"] != PRE_SOWING)
            if len(sown) == 0:
                raise ConfigError(f"site {site!r} has no planting day in its season; check its experiment file")
            self.planting_date: dt.date = null.date(int(sown[0]))
            self.null_harvest_dap = int(null.values["dap"][-1])  # the unmanaged season's length after planting
        except BaseException:
            self.simulator.close()
            raise
        self.runs = 0  # DSSAT runs made by evaluate()

    def management(self, events: Iterable[Event]) -> Management:
        """The FileX management of ``events``: each on the planting date + its dap, before the caps."""
        m = Management()
        for e in events:
            day = self.planting_date + dt.timedelta(days=e.dap)
            if e.n_kg_ha > 0:
                m.fertilizer[day] = e.n_kg_ha
            if e.irrigation_mm > 0:
                m.irrigation[day] = e.irrigation_mm
        return m

    def evaluate(self, events: Schedule | Iterable[Event | tuple]) -> SeasonTotals:
        """The season of ``events`` tallied like the environment's (``returns['return']`` under the reward)."""
        events = as_events(events)
        management = _capped(self.management(events), self.n_cap_kg_ha, self.irrigation_cap_mm)
        season = self.simulator.run(management, None)
        self.runs += 1
        totals = SeasonTotals(extra={"return": self.weights})
        last = season.n_days - 1
        grain, leached = season.values["grnwt"], season.values["tleachd"]
        for i in range(1, season.n_days):  # the env's steps: every day after the simulation start
            date = season.date(i)
            info = {"n_kg_ha": management.fertilizer.get(date, 0.0),
                    "irrigation_mm": management.irrigation.get(date, 0.0),
                    "leached_kg_ha": float(leached[i]),
                    "grain_yield_kg_ha": float(grain[i]) if i == last else 0.0,
                    "matured": season.matured and i == last, "dssat_runs": 1}
            totals.add(info, terminated=i == last)
        return totals

    def harvest_dap(self, totals: SeasonTotals) -> int:
        """The dap of the harvest day of a season ``evaluate`` tallied (its last step)."""
        start_to_planting = (self.planting_date - self.simulator.setup.controls.start).days
        return totals.steps - start_to_planting

    def close(self) -> None:
        self.simulator.close()

    def __enter__(self) -> ScheduleEvaluator:
        return self

    def __exit__(self, *exc) -> None:
        self.close()


def _capped(management: Management, n_cap_kg_ha: float, irrigation_cap_mm: float) -> Management:
    """``management`` without the amounts that would take a season's total past a cap, as the env skips them."""
    out = Management()
    for amounts, cap, kept in ((management.fertilizer, n_cap_kg_ha, out.fertilizer),
                               (management.irrigation, irrigation_cap_mm, out.irrigation)):
        total = 0.0
        for day in sorted(amounts):
            if total + amounts[day] <= cap:
                kept[day] = amounts[day]
                total += amounts[day]
    return out


def evaluate_schedule(events: Schedule | Iterable[Event | tuple], site: str | None = None, reward=None,
                      weather: str | None = None, **setting) -> SeasonTotals:
    """One season of a schedule in one DSSAT run; ``setting``: ScheduleEvaluator's year, weather_seed, ...

    Site, reward and weather (seed included) not given are a Schedule's own, else florida-1982, RF1 and the
    site's default weather.
    """
    if isinstance(events, Schedule):
        site, reward, weather = site or events.site, reward or events.reward, weather or events.weather
        if events.weather_seed is not None:
            setting.setdefault("weather_seed", events.weather_seed)
    with ScheduleEvaluator(site or "florida-1982", reward or "RF1", weather, **setting) as evaluator:
        return evaluator.evaluate(events)


# -- schedules by name, file or folder ----------------------------------------------------------------
def shipped_schedules() -> list[str]:
    """The names of the schedules shipped with lmag, ``schedule:<site>/<reward>``."""
    files = resources.files(SHIPPED_PACKAGE)
    names = (p.name[:-5].split("__") for p in files.iterdir() if p.name.endswith(".json"))
    return sorted(f"{NAME_PREFIX}{site}/{reward}" for site, reward in names)


def is_schedule_spec(spec) -> bool:
    """``spec`` names a schedule: ``schedule:<site>/<reward>``, a ``.json`` file, or a folder with schedule.json."""
    if isinstance(spec, str) and spec.startswith(NAME_PREFIX):
        return True
    if isinstance(spec, str | os.PathLike):
        path = Path(spec)
        return (path.suffix == ".json" and not path.is_dir()) or (path / SCHEDULE_FILE).is_file()
    return False


def load_schedule(spec: str | os.PathLike) -> Schedule:
    """A schedule by name (``schedule:florida-1982/RF1``), JSON file, or folder holding ``schedule.json``."""
    if isinstance(spec, str) and spec.startswith(NAME_PREFIX):
        site, _, reward = spec[len(NAME_PREFIX):].partition("/")
        data = resources.files(SHIPPED_PACKAGE).joinpath(f"{site}__{reward}.json")
        if not reward or not data.is_file():
            raise ConfigError(f"no shipped schedule {spec!r}; shipped: {', '.join(shipped_schedules())} "
                              "(or give a schedule's .json file)")
        return Schedule.from_dict(_read_json(data.read_text(), spec))
    path = Path(spec)
    if path.is_dir():
        path = path / SCHEDULE_FILE
    if not path.is_file():
        raise PolicyNotFoundError(f"schedule {os.fspath(spec)!r} not found: give a schedule's .json file, a folder "
                                f"holding {SCHEDULE_FILE}, or a name of {', '.join(shipped_schedules())}")
    return Schedule.from_json(path)


def _read_json(text: str, where: str) -> dict:
    try:
        return json.loads(text)
    except json.JSONDecodeError as err:
        raise ConfigError(f"{where}: not a readable Schedule JSON file ({err})") from None


def load_schedule_policy(spec: str | os.PathLike, name: str | None = None) -> SchedulePolicy:
    """The :class:`SchedulePolicy` of what :func:`load_schedule` accepts (named by the spec given)."""
    schedule = load_schedule(spec)
    if name is None and not (isinstance(spec, str) and spec.startswith(NAME_PREFIX)):
        name = f"schedule {Path(spec).resolve().name}"
    return SchedulePolicy(schedule, name)
