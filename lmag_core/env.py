"""Daily nitrogen and irrigation decisions on DSSAT-CSM 4.8 CERES-Maize, as a Gymnasium environment.

DSSAT cannot pause mid-season, so each step re-runs the season with the management applied so far
and reads the next day. Runs are avoided where they cannot change anything: a zero action on a day
that the last run already simulated with the same management reads that day from the last run. A run
after a non-zero action looks ahead (to maturity by default at reset, then twice the gap since the
previous non-zero action), so sparse policies pay one run per decision, daily ones a short run per day.
"""

from __future__ import annotations

import datetime as dt
from typing import Any

import gymnasium as gym
import numpy as np
from gymnasium import spaces

from . import actions as act
from .baselines import make_baseline
from .dssat.filex import Management, write_filex
from .dssat.outputs import SimulatedSeason
from .dssat.runner import DSSATRunner
from .dssat.sites import WEATHER_MODES, SeasonSetup, get_site, season_setup
from .rewards import PRESETS, RewardWeights, as_weights
from .variables import VARIABLES, observation_table

MODES = ("all", "fertilization", "irrigation")
LOOKAHEADS = ("adaptive", "maturity", "next-day")
GYM_DSSAT_START_OFFSET_DAYS = 28  # Gym-DSSAT starts the simulation four weeks before the experiment does


class DSSATMaizeEnv(gym.Env):
    """One maize season on DSSAT CERES-Maize, one step per day.

    ## Description
    Each day the agent chooses the nitrogen (kg N/ha) and irrigation (mm) applied the next day; the
    season runs from the experiment's simulation start until harvest at physiological maturity.

    ## Action Space
    ``Discrete(25)``: N = 40·(a mod 5) kg N/ha, W = 6·(a div 5) mm (the paper's mapping), or with
    ``action_format="dict"`` Gym-DSSAT's ``{'anfer': kg N/ha, 'amir': mm}`` of continuous amounts.
    In mode ``fertilization`` irrigation follows ``baseline``; in mode ``irrigation`` nitrogen does.
    Amounts that would take the season's total past ``n_cap_kg_ha`` / ``irrigation_cap_mm`` are not applied.

    ## Observation Space
    A dict of float32 arrays (scalars 0-d, ``sw`` one value per soil layer):

    {observations}

    ## Rewards
    r_t = w1·Y·[harvest at t] − w2·N_t − w3·W_t − w4·L_t with Y grain yield (kg/ha dry) and L_t the
    nitrate leached on the day (kg N/ha). ``reward`` is a preset (RF1–RF5) or weights; ``info['rewards']``
    holds the step's reward under every preset.

    ## Starting State
    The simulation start of the site's experiment (florida-1982: 1982-02-25, the day before planting);
    ``start_offset_days=28`` starts four weeks earlier as Gym-DSSAT does. Weather per ``weather``:
    ``fixed`` (the measured file), ``historical`` (a year drawn from ``years``) or ``generated``
    (DSSAT's WGEN, new weather per seed).

    ## Episode End
    terminated at harvest (physiological maturity, or the crop's failure); the terminal step returns
    that day's real observation. truncated is never set (DSSAT's own harvest limit ends a season).

    ## Arguments
    site, weather, mode, reward, action_format, baseline, n_cap_kg_ha, irrigation_cap_mm,
    start_offset_days, years, lookahead, timeout_s.

    ## Version History
    v0: first version, on DSSAT-CSM 4.8.2 (dssattools).
    """

    metadata = {"render_modes": ["ansi"]}

    def __init__(
        self,
        site: str = "florida",
        weather: str | None = None,
        mode: str = "all",
        reward: str | RewardWeights | tuple = "RF1",
        action_format: str = "discrete",
        baseline: str | None = None,
        n_cap_kg_ha: float = 10000.0,
        irrigation_cap_mm: float = 1600.0,
        start_offset_days: int = 0,
        years: list[int] | None = None,
        lookahead: str = "adaptive",
        timeout_s: float = 60.0,
        render_mode: str | None = None,
    ):
        self.site = get_site(site)
        self.weather = weather or self.site.default_weather
        if self.weather not in WEATHER_MODES or self.weather not in self.site.weather_modes:
            raise ValueError(f"site {self.site.name!r} offers weather {list(self.site.weather_modes)}, not {self.weather!r}")
        if mode not in MODES:
            raise ValueError(f"mode must be one of {MODES}, not {mode!r}")
        if action_format not in ("discrete", "dict"):
            raise ValueError(f"action_format must be 'discrete' or 'dict', not {action_format!r}")
        if lookahead not in LOOKAHEADS:
            raise ValueError(f"lookahead must be one of {LOOKAHEADS}, not {lookahead!r}")
        self.mode, self.action_format, self.lookahead = mode, action_format, lookahead
        self.weights = as_weights(reward)
        self.baseline_name = baseline or self.site.baseline
        self.n_cap_kg_ha, self.irrigation_cap_mm = float(n_cap_kg_ha), float(irrigation_cap_mm)
        self.start_offset_days = int(start_offset_days)
        self.render_mode = render_mode
        if self.weather == "historical":
            available = self.site.historical_years()
            self.years = sorted(years) if years else available
            missing = sorted(set(self.years) - set(available))
            if missing or not self.years:
                raise ValueError(
                    f"no weather files for years {missing or self.years} at site {self.site.name!r}; available: {available}"
                )
        else:
            self.years = []
        self.timeout_s = timeout_s
        self._runner: DSSATRunner | None = None
        self._inputs_key: tuple | None = None
        self._setup: SeasonSetup | None = None
        # Probe the soil layer count with one season under the default setting (reused by reset).
        self._prepare(self._draw_setting(np.random.default_rng(0)))
        season = self._null_season = self._run(Management(), None)
        self.n_layers = season.values["sw"].shape[1]
        self.observation_space = spaces.Dict({v.name: self._box(v) for v in VARIABLES})
        if action_format == "discrete":
            self.action_space = spaces.Discrete(act.N_ACTIONS)
        else:
            self.action_space = spaces.Dict(
                {
                    "anfer": spaces.Box(0.0, 200.0, shape=(1,), dtype=np.float32),
                    "amir": spaces.Box(0.0, 200.0, shape=(1,), dtype=np.float32),
                }
            )
        self._season: SimulatedSeason | None = None
        self._management = Management()
        self.day = 0
        self.cumulative_n_kg_ha = self.cumulative_irrigation_mm = 0.0
        self._runs_at_reset = 0

    def _box(self, v) -> spaces.Box:
        # Physical bounds, wider than the normalisation range (which clips, and counts clips).
        low = 0.0 if v.low >= 0 else v.low - (v.high - v.low)
        high = 10.0 * v.high
        return spaces.Box(low, high, shape=(self.n_layers,) if v.per_layer else (), dtype=np.float32)

    # -- DSSAT runs ------------------------------------------------------------------------------
    def _draw_setting(self, rng: np.random.Generator) -> tuple[str, int | None, int]:
        year = int(rng.choice(self.years)) if self.weather == "historical" else None
        seed = int(rng.integers(1, 99999)) if self.weather == "generated" else 2150
        return (self.weather, year, seed)

    def _prepare(self, setting: tuple[str, int | None, int]) -> None:
        weather, year, seed = setting
        setup = season_setup(self.site, weather, self.start_offset_days, year, seed)
        key = (setup.controls.start.year, *sorted((k, str(v)) for k, v in setup.inputs.items()))
        if self._runner is None or key != self._inputs_key:
            if self._runner is not None:
                self._runner.close()
            y = setup.controls.start.year
            self._runner = DSSATRunner(
                setup.inputs,
                timeout_s=self.timeout_s,
                years=(y, y + 1),  # a season and the year after (no maturity: harvest a year on)
                cultivars=setup.experiment.cultivars(),
                fertilizers=(setup.controls.fertilizer_code,),
                persistent=True,  # one DSSAT batch process per environment: no process start per run
            )
            self._inputs_key = key
        self._setup = setup
        self._setting = setting
        self._null_season = None

    def _run(
        self, management: Management, end: dt.date | None, reuse: tuple[SimulatedSeason, int] | None = None
    ) -> SimulatedSeason:
        setup = self._setup
        controls = setup.controls
        if end is not None:
            controls = type(controls)(**{**controls.__dict__, "end": end})
        filex = write_filex(setup.experiment, setup.treatment, management, controls)
        return self._runner.run(filex, controls.start, end, reuse=reuse)

    @property
    def dssat_runs(self) -> int:
        """DSSAT executions by this environment so far."""
        return self._runner.runs if self._runner else 0

    # -- Gymnasium API ---------------------------------------------------------------------------
    def reset(self, *, seed: int | None = None, options: dict | None = None):
        super().reset(seed=seed)
        setting = self._draw_setting(self.np_random)
        if setting != self._setting or self._null_season is None:
            self._prepare(setting)
            self._null_season = self._run(Management(), None)
        self._runs_at_reset = self.dssat_runs  # the no-management run of reset is not counted
        self._management = Management()
        self._season = self._null_season  # zero management so far: the no-management season is exact
        self._season_events = 0  # management events the cached season was run with
        self._last_event_day: int | None = None
        self._baseline = make_baseline(self.baseline_name) if self.mode != "all" else None
        self.day = 0
        self.cumulative_n_kg_ha = 0.0
        self.cumulative_irrigation_mm = 0.0
        obs = self._season.observation(0)
        return obs, self._info(0.0, 0.0, {k: 0.0 for k in PRESETS}, False)

    def _amounts(self, action, obs: dict) -> tuple[float, float]:
        if self.action_format == "discrete":
            n, w = act.decode(action)
        else:
            n, w = act.decode_amounts(action)
        if self._baseline is not None:
            bn, bw = self._baseline.amounts(obs)
            n, w = (n, bw) if self.mode == "fertilization" else (bn, w)
        return n, w

    def step(self, action):
        if self._season is None:
            raise RuntimeError("call reset() before step()")
        if self._terminated:
            raise RuntimeError("the season is over (terminated); call reset()")
        obs_today = self._season.observation(self.day)
        n, w = self._amounts(action, obs_today)
        # Beyond the season's caps an amount is not applied (as in the paper's code).
        if self.cumulative_n_kg_ha + n > self.n_cap_kg_ha:
            n = 0.0
        if self.cumulative_irrigation_mm + w > self.irrigation_cap_mm:
            w = 0.0
        day = self.day + 1
        date = self._season.date(day)
        if n > 0:
            self._management.fertilizer[date] = n
        if w > 0:
            self._management.irrigation[date] = w
        events = len(self._management.fertilizer) + len(self._management.irrigation)
        if events != self._season_events or day >= self._season.n_days:
            # days before `day` are as the last run had them (management changes only from `day` on)
            reuse = (self._season, day)
            self._season = self._run(self._management, self._lookahead_end(day, n > 0 or w > 0), reuse)
            self._season_events = events
        if n > 0 or w > 0:
            self._last_event_day = day
        self.day = day
        self.cumulative_n_kg_ha += n
        self.cumulative_irrigation_mm += w
        s = self._season
        terminated = day == s.n_days - 1 and (s.matured or self._ended_naturally)
        obs = s.observation(day)
        grain = float(s.values["grnwt"][day]) if terminated else 0.0
        leached = float(s.values["tleachd"][day])
        rewards = {k: p.reward(grain, n, w, leached) for k, p in PRESETS.items()}
        reward = self.weights.reward(grain, n, w, leached)
        return obs, float(reward), bool(terminated), False, self._info(n, w, rewards, terminated)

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
        return self._season.date(day + horizon)

    @property
    def _terminated(self) -> bool:
        s = self._season
        return s is not None and self.day == s.n_days - 1 and (s.matured or self._ended_naturally)

    @property
    def _ended_naturally(self) -> bool:
        # A run that stopped before its forced end date ended by itself (crop failure or harvest limit).
        s = self._season
        return s.forced_end is None or s.date(s.n_days - 1) < s.forced_end

    def _info(self, n: float, w: float, rewards: dict, terminated: bool) -> dict[str, Any]:
        s = self._season
        return {
            "date": s.date(self.day).isoformat(),
            "das": self.day + 1,
            "n_kg_ha": n,
            "irrigation_mm": w,
            "cumulative_n_kg_ha": self.cumulative_n_kg_ha,
            "cumulative_irrigation_mm": self.cumulative_irrigation_mm,
            "rewards": rewards,
            # Y·[harvest at t] of the reward: the grain yield on the harvest step, 0 on every other day
            "grain_yield_kg_ha": float(s.values["grnwt"][self.day]) if terminated else 0.0,
            "dssat_runs": self.dssat_runs - self._runs_at_reset,  # this episode's DSSAT executions
            "weather": self._setting[0],
            "year": self._setup.year,
            "weather_seed": self._setting[2] if self._setting[0] == "generated" else None,
        }

    def render(self):
        if self.render_mode != "ansi" or self._season is None:
            return None
        obs = self._season.observation(self.day)
        return f"{self._season.date(self.day)} " + " ".join(
            f"{k}={np.round(v, 3).tolist()}" for k, v in obs.items()
        )

    def close(self):
        if self._runner is not None:
            self._runner.close()
            self._runner = None

    @property
    def current_date(self) -> dt.date:
        """The date of the current observation."""
        return self._season.date(self.day)

    @property
    def season(self) -> SimulatedSeason:
        """The DSSAT season the current observation was read from (days up to now are final)."""
        return self._season

    @property
    def management(self) -> Management:
        """The management applied so far (date → amounts)."""
        return self._management


DSSATMaizeEnv.__doc__ = DSSATMaizeEnv.__doc__.replace("{observations}", observation_table())
