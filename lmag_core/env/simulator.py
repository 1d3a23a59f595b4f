"""One maize season advanced a day at a time on the stock DSSAT executable, which cannot pause.

:class:`SeasonSimulator` owns the DSSAT runs behind :class:`~lmag_core.env.maize.DSSATMaizeEnv`: the runner's
lifecycle, when a day needs a new run, how far that run looks ahead, the season's caps on the amounts,
and the current season's state. It knows nothing of Gymnasium, actions or rewards.
"""

from __future__ import annotations

import dataclasses
import datetime as dt
from dataclasses import dataclass

import numpy as np

from lmag_core.dssat.filex import Management, write_filex
from lmag_core.dssat.outputs import SimulatedSeason
from lmag_core.dssat.runner import DSSATRunner
from lmag_core.env.sites import WEATHER_MODES, SeasonSetup, Site, season_setup
from lmag_core.errors import ConfigError, SeasonStateError

LOOKAHEADS = ("adaptive", "maturity", "next-day")


@dataclass(frozen=True)
class WeatherSetting:
    """What one season's weather is drawn from: the mode, the historical year and WGEN's seed."""

    weather: str  # "fixed", "historical" or "generated"
    year: int | None  # the historical year (None: the experiment's own)
    seed: int  # RSEED of DSSAT's weather generator (used by "generated" only)

    @property
    def weather_seed(self) -> int | None:
        """The seed where it shapes the weather, else None."""
        return self.seed if self.weather == "generated" else None


class SeasonSimulator:
    """A season on DSSAT CERES-Maize that applies amounts a day at a time, re-running DSSAT when needed.

    DSSAT cannot pause mid-season, so the day after a decision is read from a run of the whole season
    with the management applied so far. :meth:`advance` avoids runs where they cannot change anything: a
    zero amount on a day the last run already simulated with the same management reads that day from the
    last run. How far a run looks ahead is ``lookahead``: ``"adaptive"`` runs to maturity, except after an
    event that follows an earlier one: then twice the gap between them (one day when acting daily, as
    tomorrow needs a run anyway). Sparse schedules so pay one run per decision, daily ones a short run per
    day. ``"maturity"`` always runs to maturity, ``"next-day"`` one day ahead. A run that stopped short of
    maturity is re-run when the season passes its last day. The days before a new event are copied from
    the last run (its management is the same up to them) instead of parsed again.

    Each simulator keeps one DSSAT batch process; a season whose year or input files differ restarts it.
    :meth:`reset` starts a season from the no-management run of its setting, which is run once per setting
    (and not counted in :attr:`episode_runs`). Amounts that would take the season's total past
    ``n_cap_kg_ha`` / ``irrigation_cap_mm`` are not applied, as in the paper's code.
    """

    def __init__(
        self,
        site: Site,
        weather: str,
        *,
        years: list[int] | None = None,
        start_offset_days: int = 0,
        lookahead: str = "adaptive",
        n_cap_kg_ha: float = 10000.0,
        irrigation_cap_mm: float = 1600.0,
        timeout_s: float = 60.0,
    ):
        if weather not in WEATHER_MODES or weather not in site.weather_modes:
            raise ConfigError(f"site {site.name!r} offers weather {list(site.weather_modes)}, not {weather!r}")
        if lookahead not in LOOKAHEADS:
            raise ConfigError(f"lookahead must be one of {LOOKAHEADS}, not {lookahead!r}")
        self.site, self.weather, self.lookahead = site, weather, lookahead
        self.start_offset_days = int(start_offset_days)
        self.n_cap_kg_ha, self.irrigation_cap_mm = float(n_cap_kg_ha), float(irrigation_cap_mm)
        self.timeout_s = timeout_s
        if weather == "historical":
            available = site.historical_years()
            self.years = sorted(years) if years else available
            missing = sorted(set(self.years) - set(available))
            if missing or not self.years:
                raise ConfigError(
                    f"no weather files for years {missing or self.years} at site {site.name!r}; available: {available}"
                )
        else:
            self.years = []
        self.runner: DSSATRunner | None = None  # None before the first season and once closed
        self._inputs_key: tuple | None = None
        self.setup: SeasonSetup | None = None
        self.setting: WeatherSetting | None = None
        # Probe the soil layer count with one season under the default setting (reused by reset).
        self._prepare(self.draw_setting(np.random.default_rng(0)))
        self._null_season = self.run(Management(), None)
        self.n_layers: int = self._null_season.values["sw"].shape[1]
        self.season: SimulatedSeason | None = None  # the run the current day was read from; None before reset
        self.management = Management()  # applied so far (date → amounts)
        self.day = 0  # index of the current day in the season (0: the simulation start)
        self.cumulative_n_kg_ha = self.cumulative_irrigation_mm = 0.0
        self._runs_at_reset = 0
        self._season_events = 0  # management events the current run was made with
        self._last_event_day: int | None = None

    # -- DSSAT runs ------------------------------------------------------------------------------
    def draw_setting(self, rng: np.random.Generator) -> WeatherSetting:
        """A season's weather setting drawn from ``rng`` (a year if historical, a seed if generated)."""
        year = int(rng.choice(self.years)) if self.weather == "historical" else None
        seed = int(rng.integers(1, 99999)) if self.weather == "generated" else 2150
        return WeatherSetting(self.weather, year, seed)

    def _prepare(self, setting: WeatherSetting) -> None:
        setup = season_setup(self.site, setting.weather, self.start_offset_days, setting.year, setting.seed)
        key = (setup.controls.start.year, *sorted((k, str(v)) for k, v in setup.inputs.items()))
        if self.runner is None or key != self._inputs_key:
            # batch mode keeps the weather file open: new inputs need a new process
            if self.runner is not None:
                self.runner.close()
            y = setup.controls.start.year
            self.runner = DSSATRunner(
                setup.inputs,
                timeout_s=self.timeout_s,
                years=(y, y + 1),  # a season and the year after (no maturity: harvest a year on)
                cultivars=setup.experiment.cultivars(),
                fertilizers=(setup.controls.fertilizer_code,),
                persistent=True,  # one DSSAT batch process per simulator: no process start per run
            )
            self._inputs_key = key
        self.setup = setup
        self.setting = setting
        self._null_season = None

    def run(
        self, management: Management, end: dt.date | None, reuse: tuple[SimulatedSeason, int] | None = None
    ) -> SimulatedSeason:
        """One DSSAT run of the current setup with ``management``, to ``end`` (None: to maturity).

        ``reuse=(season, days)``: the first ``days`` days equal ``season``'s and are copied from it.
        """
        controls = self.setup.controls
        if end is not None:
            controls = dataclasses.replace(controls, end=end)
        filex = write_filex(self.setup.experiment, self.setup.treatment, management, controls)
        season = self.runner.run(filex, controls.start, end, reuse=reuse)
        if end is not None and season.crop_failed:
            # DSSAT keeps a dead crop in the field until a forced harvest date; the season (as a run to
            # maturity has it) ended the day the crop failed: only that run says which day
            return self.run(management, None, reuse)
        return season

    @property
    def runs(self) -> int:
        """DSSAT executions by this simulator so far (0 once closed)."""
        return self.runner.runs if self.runner else 0

    @property
    def episode_runs(self) -> int:
        """DSSAT executions since the last :meth:`reset` (its no-management run not counted)."""
        return self.runs - self._runs_at_reset

    # -- the season ------------------------------------------------------------------------------
    def reset(self, setting: WeatherSetting) -> None:
        """Start a season under ``setting``: day 0, no management."""
        if setting != self.setting or self._null_season is None or self.runner is None:
            self._prepare(setting)  # a closed simulator (no runner) starts a new DSSAT process
            self._null_season = self.run(Management(), None)
        self._runs_at_reset = self.runs
        self.management = Management()
        self.season = self._null_season  # zero management so far: the no-management season is exact
        self._season_events = 0
        self._last_event_day = None
        self.day = 0
        self.cumulative_n_kg_ha = 0.0
        self.cumulative_irrigation_mm = 0.0

    def check_open(self) -> None:
        """Raise SeasonStateError (a RuntimeError) unless a season is under way (reset, not yet terminated)."""
        if self.runner is None and self.season is not None:
            raise SeasonStateError("the environment is closed; call reset() to start a new season, or make a new one")
        if self.season is None:
            raise SeasonStateError("step() before reset(): call reset() first")
        if self.terminated:
            raise SeasonStateError("the season is over (terminated); call reset() to start a new one")

    def advance(self, n_kg_ha: float, irrigation_mm: float) -> tuple[float, float]:
        """Apply the amounts on the next day and move to it; returns the amounts applied (0 past a cap)."""
        self.check_open()
        n, w = n_kg_ha, irrigation_mm
        if self.cumulative_n_kg_ha + n > self.n_cap_kg_ha:
            n = 0.0
        if self.cumulative_irrigation_mm + w > self.irrigation_cap_mm:
            w = 0.0
        day = self.day + 1
        date = self.season.date(day)
        if n > 0:
            self.management.fertilizer[date] = n
        if w > 0:
            self.management.irrigation[date] = w
        events = len(self.management.fertilizer) + len(self.management.irrigation)
        if events != self._season_events or day >= self.season.n_days:
            # days before `day` are as the last run had them (management changes only from `day` on)
            reuse = (self.season, day)
            self.season = self.run(self.management, self._lookahead_end(day, n > 0 or w > 0), reuse)
            self._season_events = events
        if n > 0 or w > 0:
            self._last_event_day = day
        self.day = day
        self.cumulative_n_kg_ha += n
        self.cumulative_irrigation_mm += w
        return n, w

    def _lookahead_end(self, day: int, acted: bool) -> dt.date | None:
        """Last day the next run simulates (None: to maturity)."""
        if self.lookahead == "maturity":
            return None
        if self.lookahead == "next-day":
            horizon = 1
        else:
            gap = day - self._last_event_day if (acted and self._last_event_day is not None) else None
            # acting daily: the next run will be needed tomorrow anyway; otherwise cover twice the gap
            horizon = (1 if gap == 1 else 2 * gap) if gap is not None else None
            if horizon is None:
                return None
        # a run that ends before the crop emerges has no crop output at all (start_offset_days > 0): run past it
        return self.season.date(max(day + horizon, self._first_crop_day))

    @property
    def _first_crop_day(self) -> int:
        """The first day of the season with days after planting > 0 (0 when the season starts planted)."""
        dap = np.asarray(self._null_season.values["dap"]).reshape(-1)
        return int(np.argmax(dap > 0)) if (dap > 0).any() else 0

    @property
    def terminated(self) -> bool:
        """The current day is the harvest: physiological maturity, or a season that ended by itself."""
        s = self.season
        return s is not None and self.day == s.n_days - 1 and (s.matured or self._ended_naturally)

    @property
    def _ended_naturally(self) -> bool:
        # A run that stopped before its forced end date ended by itself (crop failure or harvest limit).
        return self.season.ended_by_itself

    @property
    def matured(self) -> bool:
        """The current day is a harvest at physiological maturity (False before the season's last day, and
        on the last day of a season that stopped without maturity: crop failure, or DSSAT stopped early)."""
        return self.terminated and self.season.matured

    @property
    def stop_reason(self) -> str | None:
        """On the last day of a season that stopped without maturity, DSSAT's words on why; else None."""
        return self.season.why_stopped() if self.terminated else None

    @property
    def date(self) -> dt.date:
        """The current day's date."""
        return self.season.date(self.day)

    def observation(self) -> dict[str, np.ndarray]:
        """The current day's DSSAT state (float32 arrays)."""
        return self.season.observation(self.day)

    @property
    def grain_yield_kg_ha(self) -> float:
        """The grain yield (kg/ha dry) on the harvest day, 0 on every other day."""
        return float(self.season.values["grnwt"][self.day]) if self.terminated else 0.0

    @property
    def leached_kg_ha(self) -> float:
        """The nitrate leached on the current day (kg N/ha)."""
        return float(self.season.values["tleachd"][self.day])

    def close(self) -> None:
        """Stop the DSSAT process and remove its working folder."""
        if self.runner is not None:
            self.runner.close()
            self.runner = None
