"""The environment on the real DSSAT executable: seasons, equality with single runs, API semantics."""

import datetime as dt
from pathlib import Path

import gymnasium as gym
import numpy as np
import pytest
from conftest import needs_data
from gymnasium.utils.env_checker import check_env

import lmag_core
from lmag_core import DSSATMaizeEnv, make_baseline
from lmag_core.dssat.data import find_data_file
from lmag_core.dssat.filex import Experiment, Management, parse_yyddd, write_filex
from lmag_core.dssat.runner import DSSATRunner
from lmag_core.variables import ALL_VARIABLES, flat_names, flatten

PRINTED = 1e-6  # values come from the same printed digits: equal to DSSAT's printed precision


@needs_data
@pytest.mark.parametrize("lookahead", ["adaptive", "next-day"])
def test_a_crop_that_fails_under_management_ends_the_season_that_day_as_a_run_to_maturity_does(lookahead):
    """Irrigated daily, the weather-seed-55431 crop fails as it does unmanaged (a frost, day 26).

    The irrigation makes the environment simulate ahead to forced harvest dates, and DSSAT keeps a dead crop
    in the field until such a date (LAI 0, weights frozen, stage unchanged): the season must still end on
    the day the crop failed, equal to one DSSAT run of the whole schedule to maturity, and not run on.
    """
    from lmag_core.env.simulator import WeatherSetting
    from lmag_core.errors import SeasonNotMaturedWarning

    env = DSSATMaizeEnv(site="florida-1982", weather="generated", lookahead=lookahead)
    env.reset(seed=0)
    env.simulator.reset(WeatherSetting("generated", None, 55431))  # the seed's draw, without 26 resets
    observations = [env.simulator.observation()]
    terminated = False
    with pytest.warns(SeasonNotMaturedWarning, match="Crop failure"):
        while not terminated:
            obs, _, terminated, _, info = env.step(5)  # 6 mm of water every day, no N
            observations.append(obs)
    assert info["matured"] is False and len(observations) < 40
    assert info["dssat_runs"] > 10  # the irrigation made it simulate ahead, not read the unmanaged season
    assert_same_season(observations, single_run(env, env.management))
    env.close()


def run_season(env, policy=None, actions=None, seed=0):
    """Step a whole season; returns observations per day and the applied amounts."""
    obs, info = env.reset(seed=seed)
    if policy is not None:
        policy.reset()
    observations, total, steps = [obs], 0.0, 0
    while True:
        if policy is not None:
            a = policy.decide(obs).env_action()
        else:
            a = actions(env, obs)
        obs, r, term, trunc, info = env.step(a)
        observations.append(obs)
        total += r
        steps += 1
        assert not trunc
        if term:
            return observations, total, info


def assert_same_season(observations, season):
    assert len(observations) == season.n_days, (len(observations), season.n_days)
    for name, values in season.values.items():
        got = np.stack([np.asarray(o[name], dtype=np.float64) for o in observations]).reshape(values.shape)
        np.testing.assert_allclose(got, values, atol=PRINTED * 1000, rtol=1e-5, err_msg=name)


def single_run(env, management):
    """One DSSAT run of the full schedule in a fresh process on the stock files (no trimming, no cache)."""
    setup = env.simulator.setup
    with DSSATRunner(setup.inputs) as runner:
        return runner.run(write_filex(setup.experiment, setup.treatment, management, setup.controls), setup.controls.start)


@pytest.fixture(scope="module")
def florida():
    env = DSSATMaizeEnv(site="florida-1982", weather="fixed", action_format="dict")
    yield env
    env.close()


class Schedule:
    """Applies a date-keyed schedule through the env's dict actions (amounts apply on the next day)."""

    def __init__(self, management):
        self.m = management

    def __call__(self, env, obs):
        tomorrow = env.current_date + dt.timedelta(days=1)
        n = self.m.fertilizer.get(tomorrow, 0.0)
        w = self.m.irrigation.get(tomorrow, 0.0)
        return {"anfer": np.array([n], np.float32), "amir": np.array([w], np.float32)}


def experiment_treatment_schedule(treatment):
    """UFGA8201's own fertilizer and irrigation schedule of one treatment."""
    exp = Experiment.parse(find_data_file("Maize/UFGA8201.MZX").read_text())
    levels = exp.treatment_levels(treatment)
    m = Management()
    for line in exp.section("FERTILIZERS")[1]:
        tok = line.split()
        if tok and tok[0].isdigit() and int(tok[0]) == levels["MF"]:
            m.fertilizer[parse_yyddd(tok[1])] = m.fertilizer.get(parse_yyddd(tok[1]), 0) + float(tok[5])
    level = None
    for line in exp.section("IRRIGATION")[1]:
        tok = line.split()
        if not tok or line.startswith("@"):
            continue
        if len(tok) == 4 and tok[2].startswith("IR"):
            if int(tok[0]) == levels["MI"]:
                m.irrigation[parse_yyddd(tok[1])] = float(tok[3])
        level = tok[0]
    del level
    return exp, m


@needs_data
@pytest.mark.parametrize("treatment", [1, 2, 3, 4, 5, 6])
def test_stepping_equals_the_experiments_own_treatment_run(florida, treatment, tmp_path):
    """Daily stepping with UFGA8201's own schedule = DSSAT running UFGA8201.MZX treatment N itself."""
    exp, m = experiment_treatment_schedule(treatment)
    observations, _, info = run_season(florida, actions=Schedule(m))
    assert info["cumulative_n_kg_ha"] == pytest.approx(sum(m.fertilizer.values()))
    assert info["cumulative_irrigation_mm"] == pytest.approx(sum(m.irrigation.values()))
    data = Path(find_data_file("Maize/UFGA8201.MZX")).parent.parent
    original = find_data_file("Maize/UFGA8201.MZX").read_text()
    with DSSATRunner({"UFGA8201.WTH": data / "Weather/UFGA8201.WTH", "SOIL.SOL": data / "Soil/SOIL.SOL"}) as r:
        season = r.run(original, parse_yyddd(82056), treatment=treatment)
    assert_same_season(observations, season)


@needs_data
@pytest.mark.parametrize("lookahead", ["adaptive", "next-day", "maturity"])
def test_random_actions_equal_one_full_schedule_run(lookahead):
    env = DSSATMaizeEnv(site="florida-1982", weather="fixed", lookahead=lookahead)
    rng = np.random.default_rng(7)
    observations, _, info = run_season(env, actions=lambda e, o: int(rng.integers(25)), seed=3)
    assert info["dssat_runs"] > 50  # random actions need runs; the cache cannot hide them all
    assert_same_season(observations, single_run(env, env.management))
    env.close()


@needs_data
@pytest.mark.parametrize(
    ("site", "weather"), [("zaragoza-1995", "fixed"), ("florida-1982", "historical"), ("florida", "generated")]
)
def test_random_actions_equal_a_fresh_run_on_every_site_and_weather(site, weather):
    """Stepping (batch process, trimmed files, copied days) = a fresh DSSAT process on the stock files."""
    env = DSSATMaizeEnv(site=site, weather=weather)
    rng = np.random.default_rng(11)
    for seed in (1, 2):  # two seasons: a new year or weather seed restarts the batch process
        observations, _, info = run_season(env, actions=lambda e, o: int(rng.integers(25)), seed=seed)
        assert info["dssat_runs"] > 50
        assert_same_season(observations, single_run(env, env.management))
    env.close()


@needs_data
def test_guideline_equals_one_full_schedule_run_and_is_cheap(florida):
    observations, total, info = run_season(florida, policy=make_baseline("florida-guideline"))
    assert_same_season(observations, single_run(florida, florida.management))
    assert info["cumulative_n_kg_ha"] == pytest.approx(360.0)
    assert info["grain_yield_kg_ha"] > 5000
    # sparse management: far fewer DSSAT runs than days
    assert info["dssat_runs"] < len(observations) / 2


def test_embedded_default_runs_without_data(monkeypatch, tmp_path):
    monkeypatch.delenv("LMAG_DSSAT_DATA", raising=False)
    monkeypatch.setenv("LMAG_CACHE", str(tmp_path / "empty-cache"))
    env = gym.make("lmag/DSSATMaize-v0")  # default: embedded florida, generated weather
    observations, total, info = run_season(env.unwrapped, policy=None, actions=lambda e, o: 0, seed=1)
    assert 100 < len(observations) < 250
    assert info["grain_yield_kg_ha"] > 0
    assert np.isfinite(total)
    env.close()
    with pytest.raises(lmag_core.DataFileNotFoundError, match=r"UFGA8201\.MZX.*lmag data download"):
        DSSATMaizeEnv(site="florida-1982")


@needs_data
def test_embedded_default_equals_florida_1982_generated_weather():
    """The embedded figures reproduce DSSAT's own Gainesville files: same seed, same season."""
    a = DSSATMaizeEnv(site="florida")
    b = DSSATMaizeEnv(site="florida-1982", weather="generated")
    oa, _ = a.reset(seed=11)
    ob, _ = b.reset(seed=11)
    assert a.season.n_days == b.season.n_days
    for name in a.season.values:
        np.testing.assert_allclose(a.season.values[name], b.season.values[name], err_msg=name)
    a.close()
    b.close()


@needs_data
@pytest.mark.parametrize(
    "site,weather,baseline",
    [
        ("florida-1982", "fixed", "florida-guideline"),
        ("florida-1982", "historical", "gym-dssat-expert"),
        ("florida-1982", "generated", "null"),
        ("zaragoza-1995", "fixed", "zaragoza-survey"),
        ("zaragoza-1995", "fixed", "null"),
    ],
)
def test_full_season_each_site_weather_and_baseline(site, weather, baseline):
    env = DSSATMaizeEnv(site=site, weather=weather, action_format="dict")
    observations, total, info = run_season(env, policy=make_baseline(baseline), seed=5)
    assert 90 < len(observations) < 260
    assert observations[0]["istage"] == 7 and observations[-1]["istage"] == 6
    assert set(info["rewards"]) == {"RF1", "RF2", "RF3", "RF4", "RF5"}
    assert np.isfinite(total)
    assert observations[-1]["sw"].shape == ((9,) if site.startswith("florida") else (7,))
    env.close()


@needs_data
def test_zaragoza_survey_applies_its_schedule():
    env = DSSATMaizeEnv(site="zaragoza-1995", action_format="dict")
    _, _, info = run_season(env, policy=make_baseline("zaragoza-survey"))
    assert info["cumulative_n_kg_ha"] == pytest.approx(250.0)
    assert info["cumulative_irrigation_mm"] == pytest.approx(752.0)
    env.close()


def test_check_env_and_seeding():
    env = DSSATMaizeEnv(site="florida")
    check_env(env, skip_render_check=True)
    rng = np.random.default_rng(0)
    acts = [int(rng.integers(25)) for _ in range(40)]

    def rollout(seed):
        obs, _ = env.reset(seed=seed)
        out = [obs["tmax"].item()]
        for a in acts:
            obs, r, term, _, _ = env.step(a)
            out.append((obs["tmax"].item(), obs["xlai"].item(), r))
        return out

    assert rollout(42) == rollout(42)
    assert rollout(42) != rollout(43)  # generated weather differs between seeds
    env.close()


def test_observations_are_1d_boxes_and_the_vector_option_flattens_them():
    """Scalars are shape-(1,) Boxes (SB3, CleanRL, RLlib); observation="vector" is the same values in one Box."""
    env = DSSATMaizeEnv(site="florida")
    flat = gym.make("lmag/DSSATMaize-v0", site="florida", observation="vector")
    assert all(isinstance(s, gym.spaces.Box) and len(s.shape) == 1 for s in env.observation_space.values())
    assert env.observation_space["dap"].shape == (1,) and env.observation_space["sw"].shape == (9,)
    names = flat.unwrapped.observation_names
    assert names == flat_names(9, ALL_VARIABLES) == env.observation_names and len(names) == 22 + 9
    assert flat.observation_space.shape == (len(names),) and flat.observation_space.dtype == np.float32
    check_env(flat.unwrapped, skip_render_check=True)
    obs, _ = env.reset(seed=5)
    vec, _ = flat.reset(seed=5)
    for action in (0, 7, 24, 0, 3):
        assert obs["dap"].shape == (1,) and obs["sw"].shape == (9,)
        assert vec.dtype == np.float32 and flat.observation_space.contains(vec)
        np.testing.assert_array_equal(vec, flatten(obs, ALL_VARIABLES))
        assert vec[names.index("sw3")] == obs["sw"][2] and vec[names.index("tmax")] == obs["tmax"].item()
        obs, r, *_ = env.step(action)
        vec, r_flat, *_ = flat.step(action)
        assert r == r_flat
    with pytest.raises(ValueError, match="observation must be one of"):
        DSSATMaizeEnv(site="florida", observation="flat")
    env.close()
    flat.close()


def test_reward_and_terminal_step():
    env = DSSATMaizeEnv(site="florida", reward="RF1")
    obs, info = env.reset(seed=2)
    obs, r, term, _, info = env.step(lmag_core.encode(40, 12))
    assert info["n_kg_ha"] == 40 and info["irrigation_mm"] == 12
    w = lmag_core.PRESETS["RF1"]
    assert r == pytest.approx(-w.w2 * 40 - w.w3 * 12)  # no leaching on day 2 of a dry start
    while not term:
        obs, r, term, trunc, info = env.step(0)
    assert info["grain_yield_kg_ha"] > 0
    assert obs["istage"] == 6 and obs["grnwt"] == info["grain_yield_kg_ha"]  # a real terminal observation
    assert r == pytest.approx(0.158 * info["grain_yield_kg_ha"])  # RF1 at harvest: w1·Y, nothing applied
    assert info["rewards"]["RF3"] == pytest.approx(r)
    with pytest.raises(RuntimeError, match="reset"):
        env.step(0)
    env.close()


def test_info_carries_the_days_leaching_and_the_reward_is_its_identity():
    """info['leached_kg_ha'] is the day's obs['tleachd']; r = w1·Y − w2·N − w3·W − w4·L from info alone."""
    env = DSSATMaizeEnv(site="florida", reward="RF5")
    w = lmag_core.PRESETS["RF5"]
    assert w.w4 > 0  # RF5 prices leaching: the identity checks L
    obs, info = env.reset(seed=4)
    assert info["leached_kg_ha"] == 0.0
    term, leached_days = False, 0
    while not term:  # 160 kg N + 24 mm weekly: leaching, few DSSAT runs
        obs, r, term, _, info = env.step(24 if env.day % 7 == 0 else 0)
        assert np.float32(info["leached_kg_ha"]) == obs["tleachd"]
        y, n, irr, leached = (info[k] for k in ("grain_yield_kg_ha", "n_kg_ha", "irrigation_mm", "leached_kg_ha"))
        assert r == pytest.approx(w.w1 * y - w.w2 * n - w.w3 * irr - w.w4 * leached)
        assert info["rewards"]["RF5"] == r
        leached_days += leached > 0
    assert leached_days > 0 and info["grain_yield_kg_ha"] > 0  # the season leached and was harvested
    env.close()


def test_caps_stop_applying_amounts():
    env = DSSATMaizeEnv(site="florida", n_cap_kg_ha=100, irrigation_cap_mm=30)
    env.reset(seed=0)
    applied = [env.step(24)[4] for _ in range(5)]  # 160 kg N + 24 mm each
    assert all(i["n_kg_ha"] == 0 for i in applied)  # 160 > 100: never applied
    assert [i["irrigation_mm"] for i in applied] == [24, 0, 0, 0, 0]
    env.close()


def test_modes_follow_the_baseline_for_the_other_input():
    env = DSSATMaizeEnv(site="florida", mode="fertilization")
    env.reset(seed=0)
    infos = [env.step(4)[4] for _ in range(30)]  # agent asks N=160, W=0
    assert sum(i["irrigation_mm"] for i in infos) > 0  # irrigation came from the guideline
    assert all(i["n_kg_ha"] == 160 for i in infos)
    env.close()


def test_bad_input_raises_clear_errors():
    with pytest.raises(lmag_core.UnknownSiteError, match="available: .*florida"):
        DSSATMaizeEnv(site="mars-2050")
    with pytest.raises(lmag_core.InvalidWeightsError, match="w2"):
        DSSATMaizeEnv(site="florida", reward=(0.1, float("nan"), 1.0, 0.0))
    env = DSSATMaizeEnv(site="florida")
    env.reset(seed=0)
    for bad in (25, -1, 2.5, "3", None):
        with pytest.raises(lmag_core.InvalidActionError, match="0..24"):
            env.step(bad)
    folder = env.simulator.runner.folder
    assert folder.exists()
    env.close()
    assert not folder.exists()  # close() removes the working folder


def test_dssat_failure_carries_dssats_message():
    env = DSSATMaizeEnv(site="florida")
    (env.simulator.runner.folder / "w" / "UFGA.CLI").unlink()  # break the run: no climate file for WGEN
    with pytest.raises(lmag_core.DSSATRunError, match="DSSAT says: Weather file not found") as err:
        env.simulator.run(Management(), None)
    env.close()
    # one line for the user; all DSSAT wrote (ERROR.OUT, WARNING.OUT, its stdout) in the file it names
    message = str(err.value)
    assert "\n" not in message
    kept = Path(message.rsplit(" is in ", 1)[1])
    assert "--- ERROR.OUT" in kept.read_text() and "--- DSSAT stdout" in kept.read_text()
    kept.unlink()


def test_gym_dssat_start_offset_starts_four_weeks_earlier():
    a = DSSATMaizeEnv(site="florida")
    b = DSSATMaizeEnv(site="florida", start_offset_days=28)
    a.reset(seed=0)
    b.reset(seed=0)
    assert (a.current_date - b.current_date).days == 28
    a.close()
    b.close()


def test_missing_executable_says_how_to_supply_one(monkeypatch, tmp_path):
    monkeypatch.setenv("LMAG_DSSAT_EXE", str(tmp_path / "no-such-dscsm048"))
    with pytest.raises(lmag_core.DSSATExecutableError, match="LMAG_DSSAT_EXE"):
        DSSATMaizeEnv(site="florida")


@needs_data
def test_historical_weather_draws_from_the_chosen_years():
    env = DSSATMaizeEnv(site="florida-1982", weather="historical", years=[1978, 1985])
    seen = set()
    for seed in range(6):
        obs, info = env.reset(seed=seed)
        seen.add(info["year"])
        assert env.current_date.year == info["year"]
        assert env.current_date.month == 2 and env.current_date.day == 25
    assert seen == {1978, 1985}
    with pytest.raises(ValueError, match="available"):
        DSSATMaizeEnv(site="florida-1982", weather="historical", years=[1850])
    env.close()


def test_a_crop_failure_ends_the_season_without_maturity_and_is_no_run_failure():
    """Generated weather seed 55431 on the embedded site: the crop fails 25 days after planting.

    DSSAT says "Crop failure growth program terminated" and still prints its summary: the season ends there,
    unmatured (a warning quotes DSSAT), not as a DSSAT error, and evaluation reports no harvest.
    """
    from lmag_core.env.simulator import WeatherSetting
    from lmag_core.env.totals import SeasonTotals
    from lmag_core.errors import SeasonNotMaturedWarning

    env = DSSATMaizeEnv(site="florida")
    env.reset(seed=0)
    for _ in range(26):  # the 27th draw of this seed sequence is weather seed 55431
        env.reset()
    assert env.simulator.setting == WeatherSetting("generated", None, 55431)
    totals, terminated = SeasonTotals(), False
    with pytest.warns(SeasonNotMaturedWarning, match="Crop failure"):
        while not terminated:
            _, _, terminated, truncated, info = env.step(0)
            totals.add(info, terminated)
            assert not truncated
    assert info["matured"] is False and totals.steps < 60 and np.isnan(totals.yield_kg_ha)
    env.close()
