"""The cluster path for real: a Ray head started as a separate process on 127.0.0.1 (`ray start --head`), the
tiny grid run on it with `lmag experiment run tiny --address`, the worker training a cell killed until Ray gives
up on it, the grid run again (the cell resumes from its checkpoint), a second run of a running grid refused, and
the head stopped by the pids this test started, none of them left behind."""

import contextlib
import json
import os
import secrets
import shutil
import signal
import socket
import subprocess
import sys
import tempfile
import time
from pathlib import Path

import pytest

from lmag_core.grid.runner import TASK_RETRIES, cell_dir
from lmag_core.grid.spec import load_grid
from lmag_core.training import runs

BIN = Path(sys.executable).parent  # .venv/bin: ray and lmag
EPISODES = 6  # experiments/tiny.toml


def free_port() -> int:
    with socket.socket() as s:
        s.bind(("127.0.0.1", 0))
        return s.getsockname()[1]


def ours() -> dict[int, str]:
    """pid -> command line of every process this test started: they, and only they, carry its Ray token in
    their environment (ray start, the head's servers, the workers they spawn, the lmag clients)."""
    mark = f"RAY_AUTH_TOKEN={RAY_ENV['RAY_AUTH_TOKEN']}".encode()
    found = {}
    for entry in Path("/proc").iterdir():
        if entry.name.isdigit():
            try:
                if mark in (entry / "environ").read_bytes().split(b"\0"):
                    found[int(entry.name)] = (entry / "cmdline").read_bytes().replace(b"\0", b" ").decode(errors="replace")
            except OSError:
                continue
    return found


def alive(pid: int) -> bool:
    try:
        state = Path(f"/proc/{pid}/stat").read_text().rsplit(")", 1)[1].split()[0]
    except OSError:
        return False
    return state != "Z"


def holder_pid(folder: Path) -> int | None:
    try:
        return json.loads((folder / runs.LOCK_FILE).read_text()).get("pid")
    except (OSError, ValueError):
        return None


def latest_episodes(folder: Path) -> int:
    try:
        return json.loads((folder / runs.POINTERS["latest"]).read_text()).get("episodes_done", 0)
    except (OSError, ValueError):
        return 0


def sessions(folder: Path) -> int:
    return json.loads((runs.checkpoint_dir(folder, "latest") / "state.json").read_text())["counters"]["sessions"]


# Ray (>= 2.61) authenticates by token: this test's own, in the environment of the head and of each client, so
# that no token file of the user's (~/.ray/auth_token) is read or written
RAY_ENV = {**os.environ, "RAY_AUTH_MODE": "token", "RAY_AUTH_TOKEN": secrets.token_hex(32)}


def lmag(*args: str, log=subprocess.PIPE) -> subprocess.Popen:
    return subprocess.Popen([str(BIN / "lmag"), *args], stdout=log, stderr=subprocess.STDOUT, text=True,
                            start_new_session=True, env=RAY_ENV)


@pytest.fixture
def ray_head():
    """A Ray head of this test's own (2 CPUs, its own token, temp dir and ports), stopped by the pids it started."""
    temp_dir = tempfile.mkdtemp(prefix="lmag-ray-", dir="/tmp")  # short: Ray's socket paths are limited
    port = free_port()
    head = subprocess.Popen(
        [str(BIN / "ray"), "start", "--head", "--block", "--port", str(port), "--num-cpus", "2",
         "--node-ip-address", "127.0.0.1", "--temp-dir", temp_dir, "--include-dashboard", "false",
         "--disable-usage-stats", "--object-store-memory", str(200 * 2**20)],
        stdout=subprocess.DEVNULL, stderr=subprocess.DEVNULL, start_new_session=True, env=RAY_ENV)
    try:
        deadline = time.time() + 90
        while True:
            assert head.poll() is None and time.time() < deadline, "the Ray head did not start"
            try:
                socket.create_connection(("127.0.0.1", port), timeout=1).close()
                break
            except OSError:
                time.sleep(0.5)
        started = ours()
        assert any("gcs_server" in cmd for cmd in started.values()), started  # the head's processes are found
        yield {"address": f"127.0.0.1:{port}", "pid": head.pid}
    finally:
        started = set(ours()) | {head.pid}
        for pid in started:  # the head's own pids, never `ray stop` (it would stop every Ray of this user)
            with contextlib.suppress(ProcessLookupError):
                os.kill(pid, signal.SIGTERM)
        # as `ray stop` does: SIGTERM, then SIGKILL what is left after a grace period (gcs_server takes its time)
        deadline = time.time() + 15
        while time.time() < deadline and any(alive(p) for p in started | set(ours())):
            time.sleep(0.5)
        for pid in started | set(ours()):
            with contextlib.suppress(ProcessLookupError):
                os.kill(pid, signal.SIGKILL)
        deadline = time.time() + 10
        while time.time() < deadline and any(alive(p) for p in started | set(ours())):
            time.sleep(0.2)
        left = {p: cmd[:80] for p, cmd in ours().items() if alive(p)}
        head.wait(timeout=10)
        shutil.rmtree(temp_dir, ignore_errors=True)
        assert not left, f"processes of this test's Ray head still running after it was stopped: {left}"


@pytest.mark.slow
def test_tiny_grid_on_a_ray_head_resumes_a_killed_cell_and_refuses_a_second_run(ray_head, tmp_path):
    grid = load_grid("tiny")
    runs_dir, results_dir = tmp_path / "runs", tmp_path / "results"
    args = ["experiment", "run", "tiny", "--address", ray_head["address"], "--runs-dir", str(runs_dir),
            "--results-dir", str(results_dir)]
    watched = cell_dir(runs_dir, grid.cells[0])
    log = open(tmp_path / "first.log", "w")  # noqa: SIM115  (a file, not a pipe nobody reads while it runs)
    first = lmag(*args, log=log)
    killed = []  # (pid, episodes done) of each worker killed: every attempt Ray makes, so that it gives up
    second = None
    deadline = time.time() + 240
    while first.poll() is None and time.time() < deadline:
        if second is None and runs.is_locked(runs_dir / "tiny"):
            second = lmag(*args)
            refused, _ = second.communicate(timeout=60)  # refused at once, before Ray is asked for anything
            assert second.returncode == 1, refused
            assert f"in use by process {first.pid} (lmag experiment run tiny" in refused, refused
        pid, done = holder_pid(watched), latest_episodes(watched)
        fresh = not killed or done > killed[-1][1]
        if len(killed) <= TASK_RETRIES and pid and fresh and 1 <= done < EPISODES and runs.is_locked(watched):
            os.kill(pid, signal.SIGKILL)  # the Ray worker training the cell (it holds the run folder's lock)
            killed.append((pid, done))
        time.sleep(0.05)
    first.wait(timeout=60)
    log.close()
    output = (tmp_path / "first.log").read_text()
    assert second is not None, output
    assert len(killed) == TASK_RETRIES + 1, f"the cell finished before it was killed enough: {killed}\n{output}"
    assert first.returncode == 1 and "died" in output, output  # Ray gave up on the cell; the run says so
    assert all(not alive(pid) for pid, _ in killed)
    before = runs.read_log(watched)[: killed[-1][1]]

    again = lmag(*args)
    output, _ = again.communicate(timeout=300)
    assert again.returncode == 0, output
    assert all((cell_dir(runs_dir, c) / "result.json").is_file() for c in grid.cells), output
    after = runs.read_log(watched)
    assert [r["episode"] for r in after] == list(range(EPISODES))  # each season once: resumed, not restarted
    assert after[: len(before)] == before
    assert sessions(watched) == len(killed) + 1  # one session per attempt, all of one run folder
    assert (results_dir / "tiny.csv").is_file()
