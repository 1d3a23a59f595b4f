"""The batch process past its 999th run, and a run whose summary line never comes.

DSSAT prints the run number of its summary line modulo 1000 (``MOD(RUN,1000)``): the 1000th run of a
batch process prints ``  0 MZ   1 ...``. Waiting for ``1000 MZ`` made every batch process hang on its
1000th run until the timeout (60 s), after which the runner left batch mode for good: one schedule per
search over whole-season schedules, and both workers of a random-exploration training run on
florida-1982 between seasons 10 and 20.
"""

import dataclasses
import datetime as dt
import warnings

import pytest
from conftest import needs_data
from test_runner import assert_same, run

from lmag_core import DSSATMaizeEnv
from lmag_core.dssat.filex import Management, write_filex
from lmag_core.dssat.runner import FILEX_NAME, DSSATRunner, RunMode
from lmag_core.env.actions import decode
from lmag_core.errors import DSSATRunError

# The run that hung: season 8 (seed 8, uniformly random actions from np.random.default_rng(8)) of a
# DSSATMaizeEnv(site="florida-1982") that had run seasons 0-7 first. Its first twelve daily actions, each
# applied the next day (N = 40*(a%5) kg/ha, W = 6*(a//5) mm, days 1-12), run to day 13 (82069): the 1000th
# run of that environment's batch process. Nothing in the schedule matters but its place in the count.
FOUND_ACTIONS = (17, 8, 5, 24, 4, 7, 16, 19, 15, 21, 1, 9)
FOUND_END_DAY = 13


@pytest.fixture(scope="module")
def setup():
    env = DSSATMaizeEnv(site="florida-1982")
    env.reset(seed=8)
    setup = env.simulator.setup
    env.close()
    return setup


def found_schedule(start: dt.date) -> Management:
    m = Management()
    for day, action in enumerate(FOUND_ACTIONS, start=1):
        n, w = decode(action)
        if n:
            m.fertilizer[start + dt.timedelta(days=day)] = n
        if w:
            m.irrigation[start + dt.timedelta(days=day)] = w
    return m


def simulator_runner(setup, **kw) -> DSSATRunner:
    """A runner as the environment's simulator makes it: trimmed files, one batch process."""
    y = setup.controls.start.year
    return DSSATRunner(
        setup.inputs,
        years=(y, y + 1),
        cultivars=setup.experiment.cultivars(),
        fertilizers=(setup.controls.fertilizer_code,),
        persistent=True,
        **kw,
    )


@needs_data
@pytest.mark.slow
def test_the_1000th_run_of_a_batch_process_is_seen_when_dssat_prints_it(setup):
    start = setup.controls.start
    m, end = found_schedule(start), start + dt.timedelta(days=FOUND_END_DAY)
    short = dataclasses.replace(setup.controls, end=start + dt.timedelta(days=2))
    filler = write_filex(setup.experiment, setup.treatment, Management(), short)
    with simulator_runner(setup) as batch, DSSATRunner(setup.inputs) as stock:
        with warnings.catch_warnings():
            warnings.simplefilter("error")  # a batch failure would warn
            for _ in range(999):
                batch.run(filler, start, short.end)
            server = batch._server
            assert server.runs == 999
            ours = run(batch, setup, m, end)  # the 1000th run
            assert b"\n  0 MZ   1 " in b"\n" + server._stdout  # as DSSAT numbers it
            assert_same(ours, run(stock, setup, m, end))  # a fresh single process on the stock files
            assert_same(run(batch, setup, m), run(stock, setup, m))  # the 1001st, to maturity
        assert batch._server is server and server.alive and server.runs == 1001  # the same process
        assert batch.mode == RunMode(batch=True, trimmed=True) and batch.batch_failures == 0


@needs_data
def test_a_run_that_ends_without_its_summary_line_is_seen_at_once_and_repeated_in_a_single_process(setup):
    start = setup.controls.start
    m, end = found_schedule(start), start + dt.timedelta(days=FOUND_END_DAY)
    with simulator_runner(setup, timeout_s=60) as batch, DSSATRunner(setup.inputs) as stock:
        run(batch, setup, m, end)
        server = batch._server
        server.runs += 5  # it now waits for a summary line numbered 7: DSSAT prints 2, then waits
        with pytest.raises(DSSATRunError, match="waits for its next run without this run's summary line"):
            server.run(FILEX_NAME)  # not "did not finish within 60 s"
        assert not server.alive  # closed: the runner starts another at its next run
        ours = run(batch, setup, m, end)
        assert batch._server is not server
        server = batch._server
        server.runs += 5
        with pytest.warns(RuntimeWarning, match="batch mode failed .*waits for its next run"):
            repeated = run(batch, setup, m, end)
        assert_same(repeated, run(stock, setup, m, end))
        assert_same(ours, repeated)
        assert batch.mode == RunMode(batch=True, trimmed=True) and batch.batch_failures == 1
        assert not server.alive and batch._server is None  # the next run starts a new batch process
        run(batch, setup, m, end)
        assert batch._server.alive and batch._server.runs == 1 and batch.batch_failures == 0
