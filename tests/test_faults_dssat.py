"""Damaged DSSAT inputs fail loudly, before DSSAT runs; a season that does not mature is no harvest.

Each test damages a copy of DSSAT's public data (``LMAG_DSSAT_DATA`` pointed at it) the way the
reliability issue found it damaged, and checks the environment and ``lmag evaluate`` stop with a
one-line message naming the file, the line and the fix.
"""

import os
import re
import shutil
import subprocess
import sys
import warnings
from pathlib import Path

import pytest
from conftest import DATA, needs_data

from lmag_core.dssat import checks
from lmag_core.env.baselines import make_baseline
from lmag_core.env.maize import DSSATMaizeEnv
from lmag_core.errors import DataFileError, DataFileWarning, SeasonNotMaturedWarning

pytestmark = needs_data
WEATHER, SOIL, FILEX = "Weather/UFGA8201.WTH", "Soil/SOIL.SOL", "Maize/UFGA8201.MZX"
GUIDELINE_YIELD_KG_HA = 11020.0  # florida-guideline on florida-1982 (RF1), DSSAT on the intact data


@pytest.fixture
def data(tmp_path, monkeypatch) -> Path:
    """A private copy of DSSAT's public data, which LMAG_DSSAT_DATA points at."""
    copy = tmp_path / "dssat"
    shutil.copytree(DATA, copy)
    monkeypatch.setenv("LMAG_DSSAT_DATA", str(copy))
    return copy


def lines(path: Path) -> list[str]:
    return path.read_bytes().decode("latin-1").splitlines(keepends=True)


def write(path: Path, kept: list[str]) -> None:
    path.write_bytes("".join(kept).encode("latin-1"))


def line_of(kept: list[str], start: str, after: str = "") -> int:
    """The index of the first line that starts with ``start`` (after the first that starts with ``after``)."""
    first = next(i for i, line in enumerate(kept) if line.startswith(after))
    return next(i for i, line in enumerate(kept) if i >= first and line.startswith(start))


def cut_to_120_lines(d):
    write(d / WEATHER, lines(d / WEATHER)[:120])
    return WEATHER, r"line 121: weather ends on 1982-04-25 but the season needs days to 1982-11-02"


def cut_mid_line(d):
    kept = lines(d / WEATHER)
    write(d / WEATHER, kept[:150] + [kept[150][:15]])  # the record of 1982-05-26 stops inside TMAX
    return WEATHER, r"line 151: the record of 1982-05-26 has no TMIN value"


def cut_to_a_third(d):
    kept = lines(d / WEATHER)
    write(d / WEATHER, kept[: len(kept) // 3])
    return WEATHER, r"line 124: weather ends on 1982-04-28 but the season needs days to 1982-11-02"


def not_a_number(d):
    kept = lines(d / WEATHER)
    i = line_of(kept, "82152 ")
    kept[i] = kept[i][:13] + "3O.6" + kept[i][17:]  # a letter O for a zero in TMAX
    write(d / WEATHER, kept)
    return WEATHER, r"line 157: the record of 1982-06-01 has '3O.6' where TMAX \(columns 12-17\) should be one number"


def missing_day(d):
    kept = lines(d / WEATHER)
    del kept[line_of(kept, "82130 ")]
    write(d / WEATHER, kept)
    return WEATHER, r"line 135: no weather record for 1982-05-10 \(this line's 1982-05-11 follows 1982-05-09"


def soil_layer_removed(d):
    kept = lines(d / SOIL)
    del kept[line_of(kept, "   180   -99 0.070", after="*IBMZ910014")]  # IBMZ910014's deepest layer
    write(d / SOIL, kept)
    return SOIL, r"line 511: soil profile IBMZ910014: the deepest layer ends at 150 cm but the profile header"


def soil_layer_garbled(d):
    kept = lines(d / SOIL)
    i = line_of(kept, "    15   -99 0.025 0.086", after="*IBMZ910014")
    kept[i] = kept[i].replace("0.086", "0.O86", 1)
    write(d / SOIL, kept)
    return SOIL, r"line 506: soil profile IBMZ910014: the layer line has '0.O86' where SDUL"


def soil_layer_cut(d):
    kept = lines(d / SOIL)
    i = line_of(kept, "    30   -99 0.025 0.086", after="*IBMZ910014")
    kept[i] = kept[i][:30] + "\n"
    write(d / SOIL, kept)
    return SOIL, r"line 507: soil profile IBMZ910014: the layer line has no SRGF value"


def filex_without_planting(d):
    kept = lines(d / FILEX)
    i = line_of(kept, "*PLANTING DETAILS")
    del kept[i : line_of(kept, "*IRRIGATION")]
    write(d / FILEX, kept)
    return FILEX, r"line 15: treatment 1 uses \*PLANTING DETAILS level 1, which the file lacks"


def filex_cut_short(d):
    kept = lines(d / FILEX)
    write(d / FILEX, kept[: line_of(kept, "*SIMULATION CONTROLS")])
    return FILEX, r"no \*SIMULATION CONTROLS section"


DAMAGES = [
    cut_to_120_lines, cut_mid_line, cut_to_a_third, not_a_number, missing_day,
    soil_layer_removed, soil_layer_garbled, soil_layer_cut, filex_without_planting, filex_cut_short,
]


@pytest.mark.parametrize("how", DAMAGES, ids=lambda f: f.__name__)
def test_damaged_input_stops_the_environment_naming_file_line_and_fix(data, how):
    relative, said = how(data)
    with pytest.raises(DataFileError, match=said) as caught:
        DSSATMaizeEnv(site="florida-1982", weather="fixed")
    message = str(caught.value)
    assert message.startswith(str(data / relative)) and "\n" not in message
    assert "restore the file from DSSAT's public data (`lmag data download`" in message


@pytest.mark.parametrize("how", DAMAGES, ids=lambda f: f.__name__)
def test_damaged_input_makes_lmag_evaluate_fail_in_one_line(data, how):
    relative, said = how(data)
    done = evaluate_cli()
    assert done.returncode == 1, done.stdout
    assert "Traceback" not in done.stderr and done.stdout == ""
    assert len(done.stderr.strip().splitlines()) == 1
    assert done.stderr.startswith(f"lmag evaluate: error: {data / relative} line ")
    assert re.search(said, done.stderr)


def evaluate_cli() -> subprocess.CompletedProcess:
    env = {**os.environ, "HF_HUB_OFFLINE": "1", "TRANSFORMERS_OFFLINE": "1"}
    cmd = [sys.executable, "-m", "lmag_core.cli", "evaluate", "--policy", "florida-guideline", "--site", "florida-1982"]
    return subprocess.run(cmd, capture_output=True, text=True, env=env, timeout=300)


def test_a_cut_climate_file_stops_generated_weather(data):
    climate = data / "Weather/Climate/UFGA.CLI"
    write(climate, lines(climate)[:20])  # the monthly averages end in September, no WGEN parameters
    with pytest.raises(DataFileError, match=r"UFGA.CLI line 21: \*MONTHLY AVERAGES stops after month 9"):
        DSSATMaizeEnv(site="florida-1982", weather="generated")


def test_an_intact_copy_gives_the_real_yield_without_warnings(data):
    done = evaluate_cli()
    assert done.returncode == 0, done.stderr
    assert f"| {GUIDELINE_YIELD_KG_HA:.1f} ± 0.0 |" in done.stdout
    with warnings.catch_warnings():
        warnings.simplefilter("error", DataFileWarning)
        warnings.simplefilter("error", SeasonNotMaturedWarning)
        env = DSSATMaizeEnv(site="florida-1982", weather="fixed", action_format="dict")
        policy, matured = make_baseline("florida-guideline"), []
        obs, info = env.reset(seed=0)
        matured.append(info["matured"])
        terminated = False
        while not terminated:
            obs, _, terminated, _, info = env.step(policy.decide(obs).env_action())
            matured.append(info["matured"])
        env.close()
    assert info["grain_yield_kg_ha"] == pytest.approx(GUIDELINE_YIELD_KG_HA, abs=0.5)
    assert matured[-1] is True and not any(matured[:-1])


def test_an_edit_the_checks_cannot_see_is_still_said(data):
    """A soil layer taken from the middle of a profile leaves a sound file: a warning, not an error."""
    kept = lines(data / SOIL)
    del kept[line_of(kept, "    60   -99 0.025 0.086", after="*IBMZ910014")]
    write(data / SOIL, kept)
    with pytest.warns(DataFileWarning, match=r"SOIL.SOL passes lmag's checks but differs from DSSAT's public copy"):
        env = DSSATMaizeEnv(site="florida-1982", weather="fixed")
    assert env.n_layers > 0  # DSSAT runs on what it is given
    env.close()


def test_a_season_that_stops_without_maturity_is_no_harvest(data, monkeypatch):
    """Should damage pass the checks, DSSAT's early stop is said, and the terminal step is not a harvest."""
    cut_to_120_lines(data)
    monkeypatch.setattr(checks, "check_weather", lambda *args: None)
    env = DSSATMaizeEnv(site="florida-1982", weather="fixed", action_format="dict")
    policy = make_baseline("florida-guideline")
    obs, info = env.reset(seed=0)
    infos, terminated = [info], False
    with pytest.warns(SeasonNotMaturedWarning, match=r"ended on 1982-04-26 without physiological maturity.*"
                      r"DSSAT says: IPWTH YEAR DOY = 1982 116 Weather record not found .* UFGA8201.WTH"):
        while not terminated:
            obs, _, terminated, _, info = env.step(policy.decide(obs).env_action())
            infos.append(info)
    env.close()
    assert [i["matured"] for i in infos] == [False] * len(infos)
    assert infos[-1]["date"] == "1982-04-26"
    assert env.simulator.stop_reason.endswith("Simulation will end.")


def test_a_damaged_historical_year_is_left_out_or_stops_the_reset(data):
    weather = data / "Weather/UFGA8501.WTH"
    original = weather.read_bytes()
    write(weather, lines(weather)[:120])
    with pytest.warns(DataFileWarning, match=r"historical weather leaves this year out: .*UFGA8501.WTH"):
        with pytest.raises(ValueError, match=r"no weather files for years \[1985\]"):
            DSSATMaizeEnv(site="florida-1982", weather="historical", years=[1978, 1985])
    weather.write_bytes(original)
    env = DSSATMaizeEnv(site="florida-1982", weather="historical", years=[1978, 1985])
    kept = lines(weather)
    kept[200] = kept[200][:20] + "\n"  # damaged after the environment was made: its reset says so
    write(weather, kept)
    with pytest.raises(DataFileError, match=r"UFGA8501.WTH line 201: the record of 1985-07-15 has no RAIN value"):
        for seed in range(20):  # until a reset draws 1985 after another year (then its files are set up again)
            env.reset(seed=seed)
    env.close()


def test_checks_are_cached_per_file_version(data, monkeypatch):
    path = data / WEATHER
    first, last = checks.weather_window(checks.parse_date("82056"))
    checks.check_weather(path, first, last)
    reads, real = [], checks._lines
    monkeypatch.setattr(checks, "_lines", lambda p: reads.append(p) or real(p))
    checks.check_weather(path, first, last)
    assert reads == []  # the same file, unchanged: nothing read again
    write(path, lines(path)[:200])
    with pytest.raises(DataFileError, match="weather ends on 1982-07-14"):
        checks.check_weather(path, first, last)
    assert reads == [path]
