"""The DSSAT runner: trimmed input files and the batch process give the outputs of fresh stock runs."""

import dataclasses
import datetime as dt
import os
import warnings

import numpy as np
import pytest
from conftest import needs_data

from lmag_core import DSSATMaizeEnv
from lmag_core.dssat.batch import BatchServer
from lmag_core.dssat.data import find_data_file
from lmag_core.dssat.executable import find_standard_data
from lmag_core.dssat.filex import Management, write_filex
from lmag_core.dssat.outputs import read_daily
from lmag_core.dssat.runner import BATCH_FAILURES_TOLERATED, DSSATRunner, RunMode
from lmag_core.dssat.trimming import WeatherFile, summary_codes_first, trim_fertilizers
from lmag_core.errors import DSSATRunError
from lmag_core.variables import VARIABLES, Conversion


def assert_same(a, b):
    assert a.n_days == b.n_days and a.matured == b.matured
    for name in a.values:
        np.testing.assert_array_equal(a.values[name], b.values[name], err_msg=name)


@pytest.fixture(scope="module")
def season():
    """The florida-1982 setup and a schedule with N and irrigation events."""
    env = DSSATMaizeEnv(site="florida-1982", weather="fixed")
    env.reset(seed=0)
    setup = env.simulator.setup
    env.close()
    start = setup.controls.start
    m = Management()
    for day, n in ((1, 40), (30, 80), (55, 120)):
        m.fertilizer[start + dt.timedelta(days=day)] = n
    for day in range(10, 110, 9):
        m.irrigation[start + dt.timedelta(days=day)] = 12
    return setup, m


def run(runner, setup, m, end=None, **controls):
    c = dataclasses.replace(setup.controls, end=end, **controls)
    return runner.run(write_filex(setup.experiment, setup.treatment, m, c), c.start, end)


def trimmed_runner(setup):
    y = setup.controls.start.year
    return DSSATRunner(
        setup.inputs,
        years=(y - 1, y + 2),
        cultivars=setup.experiment.cultivars(),
        fertilizers=(setup.controls.fertilizer_code,),
    )


def test_weather_window_keeps_header_and_the_days_asked_for():
    text = find_data_file("Weather/UFGA8201.WTH").read_bytes().decode("latin-1")
    weather = WeatherFile(text + "\n\n", dt.date(1982, 7, 1))  # trailing blank lines are allowed
    assert len(weather.rows) == 365 and weather.dates[0] == dt.date(1982, 1, 1)
    cut = weather.window(dt.date(1982, 2, 24), dt.date(1982, 3, 5)).splitlines()
    assert cut[: len(weather.header)] == weather.header
    assert [line.split()[0] for line in cut[len(weather.header) :]] == [str(82055 + i) for i in range(10)]
    assert weather.window(dt.date(1982, 12, 30), None).splitlines()[-1].startswith("82365")
    assert weather.window(dt.date(1990, 1, 1), None) == weather.text  # no overlap: the whole file
    four_digit = WeatherFile("@DATE SRAD\n2021001 1.0\n2021002 2.0\n", dt.date(2021, 1, 1))
    assert four_digit.dates == [dt.date(2021, 1, 1), dt.date(2021, 1, 2)]
    unsorted = WeatherFile("@DATE SRAD\n21002 1.0\n21001 2.0\n", dt.date(2021, 1, 1))
    assert unsorted.window(dt.date(2021, 1, 2), None) == unsorted.text


def test_trimmed_tables_keep_what_dssat_reads():
    data = find_standard_data()
    cde = summary_codes_first(data / "DATA.CDE")
    original = (data / "DATA.CDE").read_bytes().decode("latin-1")
    assert sorted(cde.splitlines()) == sorted(original.splitlines())  # reordered, nothing lost
    table = cde[cde.index("@CDE") :].splitlines()
    assert [line[:4] for line in table[1:4]] == ["ADAT", "PD1T", "PDFT"]
    fert = trim_fertilizers(data / "StandardData" / "FERCH048.SDA", ("FE001",))
    rows = [line for line in fert.splitlines() if line[:2] == "FE" and line[2:5].isdigit()]
    assert [r[:5] for r in rows] == ["FE001"] and "@CDE" in fert


@needs_data
@pytest.mark.parametrize("end_day", [2, 40, None])
def test_trimmed_runs_equal_stock_runs(season, end_day):
    setup, m = season
    end = None if end_day is None else setup.controls.start + dt.timedelta(days=end_day)
    with trimmed_runner(setup) as trimmed, DSSATRunner(setup.inputs) as stock:
        assert trimmed.trimmed and not stock.trimmed
        assert_same(run(trimmed, setup, m, end), run(stock, setup, m, end))
        assert trimmed.trimmed  # no fallback was needed


def test_a_failed_run_is_retried_in_a_single_process_then_on_the_stock_files():
    modes = [RunMode(batch=True, trimmed=True)]
    while (fallback := modes[-1].fallback()) is not None:
        modes.append(fallback)
    assert modes == [RunMode(True, True), RunMode(False, True), RunMode(False, False)]
    assert RunMode(batch=True, trimmed=False).fallback() == RunMode(batch=False, trimmed=False)


@needs_data
def test_a_failing_trimmed_run_falls_back_to_the_stock_files(season):
    setup, m = season
    with trimmed_runner(setup) as trimmed, DSSATRunner(setup.inputs) as stock:
        (trimmed.folder / "h" / "DATA.CDE").unlink()  # DSSAT stops without DATA.CDE
        with pytest.warns(RuntimeWarning, match="stock files"):
            season_trimmed = run(trimmed, setup, m)
        assert not trimmed.trimmed
        assert_same(season_trimmed, run(stock, setup, m))


@needs_data
def test_a_fertilizer_outside_the_trimmed_table_uses_the_stock_files(season):
    setup, m = season
    with trimmed_runner(setup) as trimmed, DSSATRunner(setup.inputs) as stock:
        urea = run(trimmed, setup, m, fertilizer_code="FE005")
        assert not trimmed.trimmed
        assert_same(urea, run(stock, setup, m, fertilizer_code="FE005"))
        assert not np.array_equal(urea.values["nupt"], run(stock, setup, m).values["nupt"])  # FE005 applied


@needs_data
def test_each_variable_is_the_dssat_column_its_schema_entry_names(season):
    """On the last day of a run, every variable is the column variables.py names for it, converted."""
    setup, m = season
    with DSSATRunner(setup.inputs) as runner:
        parsed = run(runner, setup, m, setup.controls.start + dt.timedelta(days=60))
        das = parsed.n_days  # the last day's DAS
        for v in VARIABLES:
            if v.conversion is Conversion.STAGE:  # OVERVIEW.OUT's event table: see the environment tests
                continue
            cols, rows = read_daily(runner.folder / v.output[0])
            assert v.columns(cols), v.name
            column = rows[:, [cols.index(c) for c in v.columns(cols)]]
            today, yesterday = (column[rows[:, cols.index("DAS")] == d][0] for d in (das, das - 1))
            expected = {
                Conversion.ONE_MINUS: 1.0 - today,
                Conversion.M_TO_CM: today * 100.0,
                Conversion.DAILY: today - yesterday,
            }.get(v.conversion, today)  # AS_IS, and ZERO_BEFORE_PLANTING on a day after planting
            got = parsed.values[v.name][das - 1]
            np.testing.assert_array_equal(got, expected if v.per_layer else expected[0], err_msg=v.name)


def schedules(setup, n=6, seed=0):
    """``n`` (management, end) pairs: growing random schedules, some runs to a date, some to maturity."""
    rng = np.random.default_rng(seed)
    start, m, out = setup.controls.start, Management(), []
    for i in range(n):
        day = start + dt.timedelta(days=int(rng.integers(1, 120)))
        m.fertilizer[day] = float(rng.choice([40, 80]))
        m.irrigation[day + dt.timedelta(days=3)] = 12.0
        end = None if i % 3 == 2 else start + dt.timedelta(days=int(rng.integers(2, 130)))
        out.append((Management(dict(m.fertilizer), dict(m.irrigation)), end))
    return out


@needs_data
def test_one_batch_process_runs_seasons_as_fresh_processes_do(season):
    setup, _ = season
    y = setup.controls.start.year
    kw = dict(years=(y, y + 1), cultivars=setup.experiment.cultivars(), fertilizers=("FE001",))
    with DSSATRunner(setup.inputs, persistent=True, **kw) as batch, DSSATRunner(setup.inputs) as stock:
        for m, end in schedules(setup):
            assert_same(run(batch, setup, m, end), run(stock, setup, m, end))
        server = batch._server
        assert server is not None and server.alive and server.runs == 6  # one process for all six
        server.proc.kill()  # a server that died is replaced at the next run
        server.proc.wait()
        m, end = schedules(setup, n=1, seed=1)[0]
        assert_same(run(batch, setup, m, end), run(stock, setup, m, end))
        assert batch._server is not server and batch._server.alive
    assert batch._server is None and server.proc.poll() is not None  # close() leaves nothing running


@needs_data
def test_batch_process_restarts_when_the_weather_seed_changes():
    env = DSSATMaizeEnv(site="florida-1982", weather="generated")
    env.reset(seed=0)
    setup = env.simulator.setup
    env.close()
    m, end = schedules(setup, n=1)[0]
    y = setup.controls.start.year
    with DSSATRunner(setup.inputs, years=(y, y + 1), persistent=True) as batch, DSSATRunner(setup.inputs) as stock:
        seasons = [(run(batch, setup, m, end, seed=s), run(stock, setup, m, end, seed=s)) for s in (11, 12, 11)]
    for ours, fresh in seasons:
        assert_same(ours, fresh)
    assert not np.array_equal(seasons[0][0].values["srad"], seasons[1][0].values["srad"])  # new weather


@needs_data
def test_a_broken_batch_process_repeats_the_run_in_a_single_process_and_restarts(season):
    setup, m = season
    with DSSATRunner(setup.inputs, persistent=True) as batch, DSSATRunner(setup.inputs) as stock:
        run(batch, setup, m)
        server = batch._server
        os.close(server._fifo)  # the pipe to DSSAT breaks
        server._fifo = -1
        with pytest.warns(RuntimeWarning, match="batch mode failed.*repeated in a single process"):
            fallback = run(batch, setup, m)
        assert batch.persistent and batch.batch_failures == 1 and server.proc.poll() is not None
        assert_same(fallback, run(stock, setup, m))
        assert_same(run(batch, setup, m), fallback)  # in a new batch process
        assert batch._server is not server and batch._server.alive and batch.batch_failures == 0


@needs_data
def test_a_batch_process_that_keeps_failing_is_given_up(season, monkeypatch):
    setup, m = season

    def fails(self, filex_name, treatment=1):
        raise DSSATRunError(self._died("DSSAT batch process exited"))

    monkeypatch.setattr(BatchServer, "run", fails)
    with DSSATRunner(setup.inputs, persistent=True) as batch, DSSATRunner(setup.inputs) as stock:
        expected = run(stock, setup, m)
        for failures in range(1, BATCH_FAILURES_TOLERATED + 1):
            with pytest.warns(RuntimeWarning, match="batch mode failed") as said:
                assert_same(run(batch, setup, m), expected)
            assert batch.batch_failures == failures
        assert "now starts one DSSAT process per run" in str(said[0].message)
        assert batch.mode == RunMode(batch=False, trimmed=False)
        with warnings.catch_warnings():
            warnings.simplefilter("error")
            assert_same(run(batch, setup, m), expected)  # single processes, no batch attempt


def test_a_killed_python_leaves_no_dssat_process_and_its_folder_is_swept(monkeypatch):
    """SIGKILL skips every clean-up in Python: the kernel takes the batch process down, the next runner
    removes the orphaned working folder."""
    import shutil
    import signal
    import subprocess
    import sys
    import tempfile
    import time

    short = tempfile.mkdtemp(prefix="lt-", dir="/tmp")  # DSSAT cuts paths beyond 80 characters
    monkeypatch.setenv("LMAG_TMP", short)
    script = (
        "from lmag_core import DSSATMaizeEnv\n"
        "env = DSSATMaizeEnv(site='florida'); env.reset(seed=0); env.step(7)\n"
        "print(env.simulator.runner._server.proc.pid, env.simulator.runner.folder, flush=True)\n"
        "import time; time.sleep(60)\n"
    )
    python = subprocess.Popen([sys.executable, "-c", script], stdout=subprocess.PIPE, text=True)
    try:
        pid, folder = python.stdout.readline().split()
        assert os.path.exists(f"/proc/{pid}") and os.path.isdir(folder)
        python.send_signal(signal.SIGKILL)
        python.wait()
        deadline = time.monotonic() + 5
        while os.path.exists(f"/proc/{pid}") and open(f"/proc/{pid}/stat").read().split()[2] != "Z":
            assert time.monotonic() < deadline, "dscsm048 kept running after its Python process was killed"
            time.sleep(0.05)
        assert os.path.isdir(folder)  # nothing could remove it at the kill ...
        with DSSATRunner({}) as runner:  # ... the next runner does
            assert not os.path.exists(folder) and str(runner.folder.parent) == short
    finally:
        python.kill()
        python.wait()
        python.stdout.close()
        shutil.rmtree(short, ignore_errors=True)
