"""The run folder's lock: one process at a time writes a run (no torch here, and nothing of ``runs``).

:func:`lock` is an ``fcntl.flock`` on ``<run>/lock``, a file that also records the holder's pid, command and
start; the kernel releases the flock when the holder dies, so a killed run's lock is stale, not stuck.
:func:`is_locked` asks without taking it. Training holds the lock for a whole session
(:mod:`lmag_core.training.sessions`), a grid for a whole grid; :mod:`lmag_core.training.runs` re-exports both.
"""

from __future__ import annotations

import fcntl
import json
import os
import shlex
import sys
import time
from collections.abc import Iterator
from contextlib import contextmanager
from pathlib import Path

from lmag_core.errors import LmagError

LOCK_FILE = "lock"
STALE_LOCK_WAIT_S = 5.0  # how long a lock whose recorded holder has died may stay held (by its child processes)


class RunLockedError(LmagError):
    """The run folder is held by another process (a training session)."""


_HELD: set[int] = set()  # lock descriptors this process holds; a forked child closes its copies


def _close_held_in_child() -> None:
    for fd in _HELD:
        try:
            os.close(fd)
        except OSError:
            pass
    _HELD.clear()


os.register_at_fork(after_in_child=_close_held_in_child)  # environment workers must not keep a run locked


def _alive(pid: int) -> bool:
    try:
        os.kill(pid, 0)
    except ProcessLookupError:
        return False
    except PermissionError:
        return True
    return True


def _holder(path: Path) -> dict:
    try:
        data = json.loads(path.read_text())
    except (OSError, ValueError):
        return {}
    return data if isinstance(data, dict) and isinstance(data.get("pid"), int) else {}


@contextmanager
def lock(run_dir: str | Path) -> Iterator[Path]:
    """Hold the run folder for this process (training holds it for the whole session).

    Another process holding it raises :class:`RunLockedError`, naming that process. The lock is an ``flock``
    on ``<run>/lock``, which also records the holder's pid and command; the kernel drops it when the holder
    dies, so the lock of a killed process is taken over (after a short wait for its child processes).
    """
    run_dir = Path(run_dir)
    path = run_dir / LOCK_FILE
    deadline = time.monotonic() + STALE_LOCK_WAIT_S
    while True:
        fd = os.open(path, os.O_RDWR | os.O_CREAT | os.O_CLOEXEC, 0o644)
        try:
            fcntl.flock(fd, fcntl.LOCK_EX | fcntl.LOCK_NB)
        except BlockingIOError:
            os.close(fd)
            holder = _holder(path)
            pid = holder.get("pid")
            if pid is not None and not _alive(pid) and time.monotonic() < deadline:
                time.sleep(0.1)  # its holder has died; the workers it forked are exiting
                continue
            raise RunLockedError(_locked_message(run_dir, holder)) from None
        try:
            same = os.fstat(fd).st_ino == os.stat(path).st_ino
        except FileNotFoundError:
            same = False
        if same:
            break
        os.close(fd)  # the holder removed the file between our open and our flock: take the new one
    _HELD.add(fd)
    try:
        os.ftruncate(fd, 0)
        program = Path(sys.argv[0]).name if sys.argv and sys.argv[0] else "python"
        cli = (os.path.join("lmag_core", "cli", "__main__.py"), os.path.join("lmag_core", "cli", "__init__.py"))
        program = "lmag" if sys.argv and sys.argv[0].endswith(cli) else program  # python -m lmag_core.cli
        command = shlex.join([program, *sys.argv[1:]])
        os.write(fd, (json.dumps({"pid": os.getpid(), "command": command,
                                  "since": time.strftime("%Y-%m-%d %H:%M:%S")}) + "\n").encode())
        yield path
    finally:
        _HELD.discard(fd)
        try:
            os.unlink(path)  # while still holding it: a waiting process then finds the file gone and retries
        except FileNotFoundError:
            pass
        os.close(fd)


def is_locked(run_dir: str | Path) -> bool:
    """Whether a process holds the run folder's lock now (it is training), asked without taking it over.

    A holder always has the lock file (it unlinks it before letting go), so no file means free; otherwise a
    shared flock is tried for an instant. The flock, unlike the recorded pid, also answers for a holder on
    another machine of a cluster sharing the folder.
    """
    try:
        fd = os.open(Path(run_dir) / LOCK_FILE, os.O_RDONLY | os.O_CLOEXEC)
    except FileNotFoundError:
        return False
    try:
        fcntl.flock(fd, fcntl.LOCK_SH | fcntl.LOCK_NB)
    except BlockingIOError:
        return True
    finally:
        os.close(fd)  # also lets go of the shared lock when it was taken
    return False


def _locked_message(run_dir: Path, holder: dict) -> str:
    pid = holder.get("pid")
    if pid is None:
        return f"{run_dir} is in use by another process (its lock file {run_dir / LOCK_FILE} is held)"
    who = f"process {pid} ({holder.get('command', '?')}, since {holder.get('since', '?')})"
    if not _alive(pid):
        return (f"{run_dir} is still locked by the child processes of {who}, which has ended; "
                "try again when they have exited")
    return f"{run_dir} is in use by {who}; wait for it to finish or stop it (kill {pid}), then try again"
