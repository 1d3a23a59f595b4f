"""Daily nitrogen and irrigation decisions on DSSAT-CSM 4.8 CERES-Maize, as a Gymnasium environment.

:class:`DSSATMaizeEnv` is the Gymnasium face: spaces, seeding, actions (and the baseline that sets the
input a mode leaves to it), rewards and info. The DSSAT runs behind it, and the season's state, are
:class:`~lmag_core.env.simulator.SeasonSimulator`'s.
"""

from __future__ import annotations

import warnings
from typing import Any

import gymnasium as gym
import numpy as np
from gymnasium import spaces

from lmag_core.arguments import choice, integer, number, shown
from lmag_core.env import actions as act
from lmag_core.env.baselines import BASELINES, make_baseline
from lmag_core.env.rewards import PRESETS, RewardWeights, as_weights
from lmag_core.env.simulator import LOOKAHEADS, SeasonSimulator
from lmag_core.env.sites import get_site
from lmag_core.errors import ConfigError, DataFileError, LmagError, SeasonNotMaturedWarning
from lmag_core.variables import (
    ALL_VARIABLES,
    VARIABLES,
    Variable,
    flat_names,
    flatten,
    observation_table,
    value_shape,
    variable,
)

MODES = ("all", "fertilization", "irrigation")
OBSERVATIONS = ("dict", "vector")  # the observation formats: a Dict of 1-D Boxes, or one flat Box
MAX_START_OFFSET_DAYS = 365  # a season starts at most a year before its experiment (the soil's initial state)


def _from_simulator(name: str, doc: str) -> property:
    """A read-only attribute of the environment that lives on its simulator."""
    return property(lambda self: getattr(self.simulator, name), doc=doc)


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
    ``observation="dict"`` (default): a ``Dict`` of float32 1-D ``Box``es, one per variable below: shape
    ``(1,)`` for a scalar (read one with ``obs["dap"].item()`` or ``lmag_core.variables.scalar(obs, "dap")``),
    ``(n_layers,)`` for ``sw`` (one value per soil layer), as Stable-Baselines3's ``MultiInputPolicy``, CleanRL
    and RLlib expect. ``observation="vector"``: one float32 ``Box`` of shape
    ``(len(env.observation_names),)``, every variable in the order below with ``sw`` expanded per layer;
    ``env.observation_names`` (``lmag_core.variables.flat_names(n_layers, ALL_VARIABLES)``) names its
    entries (``cumsumfert, dap, ..., sw1..swN, swfac, ...``), e.g. for an ``MlpPolicy``. The bounds are
    physical limits, wider than the normalisation ranges below; baselines and modes other than ``all``
    read the dict whatever the format.

    {observations}

    ``info`` (after reset and each step): ``date`` and ``das`` of the observation; ``n_kg_ha`` and
    ``irrigation_mm`` applied on that day (after the caps); ``cumulative_n_kg_ha`` and
    ``cumulative_irrigation_mm``; ``rewards`` (the step's reward under every preset);
    ``grain_yield_kg_ha`` (Y on the harvest step, 0 otherwise); ``leached_kg_ha`` (the nitrate leached
    on that day, kg N/ha, = ``obs['tleachd']``; 0.0 at reset); ``dssat_runs`` (this episode's DSSAT
    executions); ``weather``, ``year`` and ``weather_seed`` (None unless generated) of the season;
    ``matured`` (True only on the harvest step of a season that reached physiological maturity).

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
    A season that ends without maturity (crop failure, or DSSAT stopping early) is no harvest: its
    terminal step has ``info["matured"] = False`` (``grain_yield_kg_ha`` is what DSSAT reports on that
    day) and warns (``SeasonNotMaturedWarning``) with DSSAT's own words.

    ## Arguments
    site, weather, mode, reward, action_format, baseline, n_cap_kg_ha, irrigation_cap_mm,
    start_offset_days, years, lookahead, timeout_s, observation (``"dict"``, the default, or ``"vector"``:
    see Observation Space), render_mode (``"ansi"`` or None).

    ## Version History
    v0: first version, on DSSAT-CSM 4.8.2 (dssattools). Within v0 (lmag 0.1.0): scalar observations are
    shape-(1,) Boxes, no longer 0-d ones (Stable-Baselines3's ``check_env`` warned of their shape and its
    ``MultiInputPolicy`` failed on them); ``observation="vector"`` added. The values are unchanged.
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
        observation: str = "dict",
        render_mode: str | None = None,
        **unknown: Any,
    ):
        if unknown:  # a misspelt keyword is refused by name, not as Python's TypeError
            raise ConfigError(f"DSSATMaizeEnv has no keyword {', '.join(map(repr, unknown))}; its keywords: site, "
                              "weather, mode, reward, action_format, baseline, n_cap_kg_ha, irrigation_cap_mm, "
                              "start_offset_days, years, lookahead, timeout_s, observation, render_mode")
        # Every argument is checked here, before DSSAT runs: a refusal is one line naming the value.
        try:
            site_spec = get_site(site)
        except LmagError:
            raise
        except (KeyError, TypeError, ValueError) as err:  # a spec dict that is not one
            raise ConfigError(f"site={shown(site)} is not a site spec ({err}); give a site name") from None
        self.mode = choice("mode", mode, MODES)
        self.action_format = choice("action_format", action_format, ("discrete", "dict"))
        self.observation_format = choice("observation", observation, OBSERVATIONS)
        self.render_mode = choice("render_mode", render_mode, self.metadata["render_modes"], allow_none=True)
        if weather is not None and (not isinstance(weather, str) or weather not in site_spec.weather_modes):
            raise ConfigError(f"site {site_spec.name!r} offers weather {', '.join(site_spec.weather_modes)} (or None: "
                              f"{site_spec.default_weather}), not {shown(weather)}")
        self.weights = as_weights(reward)
        self.baseline_name = choice("baseline", baseline, BASELINES, allow_none=True) or site_spec.baseline
        n_cap_kg_ha = number("n_cap_kg_ha", n_cap_kg_ha, 0.0)
        irrigation_cap_mm = number("irrigation_cap_mm", irrigation_cap_mm, 0.0)
        # DSSAT refuses a start after planting (a negative offset); earlier than a year is no longer the site's soil
        start_offset_days = integer("start_offset_days", start_offset_days, 0, MAX_START_OFFSET_DAYS)
        lookahead = choice("lookahead", lookahead, LOOKAHEADS)
        timeout_s = number("timeout_s", timeout_s, 1.0)  # one DSSAT season takes ~0.1 s; below 1 s runs fail at random
        years = _years(years, weather or site_spec.default_weather)
        try:
            self.simulator = SeasonSimulator(
                site_spec,
                weather or site_spec.default_weather,
                years=years,
                start_offset_days=start_offset_days,
                lookahead=lookahead,
                n_cap_kg_ha=n_cap_kg_ha,
                irrigation_cap_mm=irrigation_cap_mm,
                timeout_s=timeout_s,
            )
        except DataFileError as err:
            if not start_offset_days:
                raise
            # the earlier start needs weather the file may not have: say which argument asked for it
            raise DataFileError(f"start_offset_days={start_offset_days}: {err}; give a smaller offset") from None
        # Names of the flat observation's entries, schema order, sw expanded (the order of "vector").
        self.observation_names: tuple[str, ...] = flat_names(self.n_layers, ALL_VARIABLES)
        boxes = {v.name: self._box(v) for v in VARIABLES}
        if observation == "dict":
            self.observation_space = spaces.Dict(boxes)
        else:
            low = np.concatenate([boxes[name].low for name in ALL_VARIABLES])
            high = np.concatenate([boxes[name].high for name in ALL_VARIABLES])
            self.observation_space = spaces.Box(low, high, dtype=np.float32)
        if action_format == "discrete":
            self.action_space = spaces.Discrete(act.N_ACTIONS)
        else:
            self.action_space = spaces.Dict(
                {
                    "anfer": spaces.Box(0.0, act.MAX_AMOUNT, shape=(1,), dtype=np.float32),
                    "amir": spaces.Box(0.0, act.MAX_AMOUNT, shape=(1,), dtype=np.float32),
                }
            )
        self._baseline = None  # sets the input the agent does not control (modes other than "all")

    def _box(self, v: Variable) -> spaces.Box:
        # Physical bounds, wider than the normalisation range (which clips, and counts clips).
        low = 0.0 if v.low >= 0 else v.low - (v.high - v.low)
        high = 10.0 * v.high
        return spaces.Box(low, high, shape=value_shape(v.name, self.n_layers), dtype=np.float32)

    def _observation(self) -> dict[str, np.ndarray] | np.ndarray:
        """The current day's observation in this environment's format."""
        obs = self.simulator.observation()
        if self.observation_format == "vector":
            return flatten(obs, ALL_VARIABLES, self.n_layers).astype(np.float32)
        return obs

    # -- Gymnasium API ---------------------------------------------------------------------------
    def reset(self, *, seed: int | None = None, options: dict | None = None):
        super().reset(seed=seed)
        self.simulator.reset(self.simulator.draw_setting(self.np_random))
        self._baseline = make_baseline(self.baseline_name) if self.mode != "all" else None
        rewards = {k: 0.0 for k in PRESETS}
        return self._observation(), self._info(n=0.0, w=0.0, grain=0.0, leached=0.0, rewards=rewards)

    def _amounts(self, action, obs: dict) -> tuple[float, float]:
        """The amounts of ``action``, the input the mode leaves to the baseline decided on ``obs`` (a dict)."""
        if self.action_format == "discrete":
            n, w = act.decode(action)
        else:
            n, w = act.decode_amounts(action)
        if self._baseline is not None:
            decision = self._baseline.decide(obs)
            n, w = (n, decision.irrigation_mm) if self.mode == "fertilization" else (decision.n_kg_ha, w)
        return n, w

    def step(self, action):
        sim = self.simulator
        sim.check_open()  # before decoding: a finished season raises RuntimeError, even for a bad action
        n, w = sim.advance(*self._amounts(action, sim.observation()))
        grain, leached = sim.grain_yield_kg_ha, sim.leached_kg_ha
        rewards = {k: p.reward(grain, n, w, leached) for k, p in PRESETS.items()}
        reward = self.weights.reward(grain, n, w, leached)
        info = self._info(n=n, w=w, grain=grain, leached=leached, rewards=rewards)
        if sim.terminated and not sim.matured:
            warnings.warn(
                f"the season ({self.site.name}, {sim.setting.weather} weather, {sim.setup.year}) ended on "
                f"{sim.date} without physiological maturity, so its grain yield ({grain:.0f} kg/ha) is no "
                f"harvest (info['matured'] is False); DSSAT says: {sim.stop_reason}",
                SeasonNotMaturedWarning,
                stacklevel=2,
            )
        return self._observation(), float(reward), bool(sim.terminated), False, info

    def _info(self, *, n: float, w: float, grain: float, leached: float, rewards: dict) -> dict[str, Any]:
        sim = self.simulator
        return {
            "date": sim.date.isoformat(),
            "das": sim.day + 1,
            "n_kg_ha": n,
            "irrigation_mm": w,
            "cumulative_n_kg_ha": sim.cumulative_n_kg_ha,
            "cumulative_irrigation_mm": sim.cumulative_irrigation_mm,
            "rewards": rewards,
            # Y·[harvest at t] of the reward: the grain yield on the harvest step, 0 on every other day
            "grain_yield_kg_ha": grain,
            "leached_kg_ha": leached,  # L_t of the reward
            "dssat_runs": sim.episode_runs,
            "weather": sim.setting.weather,
            "year": sim.setup.year,
            "weather_seed": sim.setting.weather_seed,
            "matured": sim.matured,  # a harvest at physiological maturity (False before the end, and at a failure)
        }

    def render(self):
        if self.render_mode != "ansi" or self.season is None:
            return None
        shown = {k: np.round(v, 3).tolist() for k, v in self.simulator.observation().items()}
        return f"{self.current_date} " + " ".join(
            f"{k}={x if variable(k).per_layer else x[0]}" for k, x in shown.items()
        )

    def close(self):
        self.simulator.close()

    # -- the season, read from the simulator -----------------------------------------------------
    site = _from_simulator("site", "The site spec.")
    weather = _from_simulator("weather", "The weather mode: fixed, historical or generated.")
    years = _from_simulator("years", "The historical years drawn from ([] unless weather is historical).")
    lookahead = _from_simulator("lookahead", "How far a DSSAT run after an action looks ahead.")
    start_offset_days = _from_simulator("start_offset_days", "Days the season starts before the experiment.")
    n_cap_kg_ha = _from_simulator("n_cap_kg_ha", "The season's cap on nitrogen (kg N/ha).")
    irrigation_cap_mm = _from_simulator("irrigation_cap_mm", "The season's cap on irrigation (mm).")
    timeout_s = _from_simulator("timeout_s", "The limit on one DSSAT run (s).")
    n_layers = _from_simulator("n_layers", "Soil layers of the site's profile (the length of ``sw``).")
    day = _from_simulator("day", "The current day's index in the season (0 at reset).")
    cumulative_n_kg_ha = _from_simulator("cumulative_n_kg_ha", "Nitrogen applied so far (kg N/ha).")
    cumulative_irrigation_mm = _from_simulator("cumulative_irrigation_mm", "Irrigation applied so far (mm).")
    dssat_runs = _from_simulator("runs", "DSSAT executions by this environment so far.")
    current_date = _from_simulator("date", "The date of the current observation.")
    season = _from_simulator("season", "The DSSAT run the observation came from (days up to now are final).")
    management = _from_simulator("management", "The management applied so far (date → amounts).")


def make_env(**kwargs: Any) -> DSSATMaizeEnv:
    """What ``gym.make("lmag/DSSATMaize-v0", ...)`` calls: a function, not the class, so that gym.make leaves
    ``render_mode`` to the environment's own check (it calls string methods on a value it does not know)."""
    return DSSATMaizeEnv(**kwargs)


def _years(years, weather: str) -> list[int] | None:
    """``years`` checked: None, or a non-empty list of integers, for historical weather only."""
    if years is None:
        return None
    if weather != "historical":
        raise ConfigError(f"years={shown(years)} is for historical weather only, not {weather!r}; "
                          "pass weather='historical' or leave years out")
    if isinstance(years, str | bytes | dict) or not isinstance(years, list | tuple | set | frozenset) or not years:
        raise ConfigError(f"years={shown(years)} is not a non-empty list of years; give e.g. years=[1982, 1983]")
    return [integer("years[...]", y) for y in years]


DSSATMaizeEnv.__doc__ = DSSATMaizeEnv.__doc__.replace("{observations}", observation_table())
