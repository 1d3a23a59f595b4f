"""One long-lived dscsm048 process that runs a season whenever it is sent a FileX: batch mode on a FIFO.

DSSAT cannot pause inside a season, but in batch mode (``dscsm048 B <list>``) it runs one season per line
of its run list and reads that list as it goes. When the list is a named pipe, DSSAT finishes a season,
then blocks until the next line arrives: a season costs its simulated days, without the process start
(exec, page faults, the start-up files), about half of a short run.

Each season is independent (batch mode re-initialises every module: tests compare with fresh processes).
What batch mode does keep between seasons is the weather file, open and read once: the caller must not
change weather inputs while a server lives (``DSSATRunner`` restarts it for a new season setting).

A season is done when DSSAT prints its summary line (``  n MZ  1 ...``); DSSAT's preconnected units are
made unbuffered so that line arrives at once. A server that dies, times out or prints an error raises
``DSSATRunError``; it is never left running: ``close``, at interpreter exit, and on Linux the kernel kills
it when our process dies any other way (``PR_SET_PDEATHSIG``).
"""

from __future__ import annotations

import atexit
import ctypes
import ctypes.util
import os
import re
import select
import signal
import subprocess
import time
from pathlib import Path

from ..errors import DSSATRunError

RUN_LIST = "LMAGRUNS.v48"
HEADER = (
    "$BATCH(MAIZE)\n\n@FILEX                                                                                        "
    "TRTNO     RP     SQ     OP     CO\n"
)
MAX_PATH = 92  # width of the FILEX column of a DSSAT batch file
_LIVE: set[subprocess.Popen] = set()
_OWNER = {}  # Popen -> pid of the process that started it (a forked child must not kill its parent's)


try:  # Linux prctl, resolved here: a child between fork and exec must not load libraries
    _prctl = ctypes.CDLL(ctypes.util.find_library("c") or "libc.so.6", use_errno=True).prctl
except (OSError, AttributeError):
    _prctl = None
PR_SET_PDEATHSIG = 1


def _die_with_parent(parent: int) -> None:
    """In the child: be killed when our Python process dies, even by SIGKILL (no atexit then)."""
    if _prctl is not None:
        _prctl(PR_SET_PDEATHSIG, signal.SIGKILL)
    if os.getppid() != parent:  # the parent died before prctl took effect
        os._exit(1)


@atexit.register
def _kill_live() -> None:
    for proc in list(_LIVE):
        if _OWNER.get(proc) == os.getpid():
            proc.kill()


class BatchServer:
    """A dscsm048 batch process in ``folder`` fed through a FIFO; ``run`` simulates one FileX there."""

    def __init__(self, exe: Path, folder: Path, env: dict[str, str], timeout_s: float) -> None:
        self.folder, self.timeout_s, self.runs = folder, timeout_s, 0
        fifo = folder / RUN_LIST
        fifo.unlink(missing_ok=True)
        os.mkfifo(fifo)
        self._stdout = b""
        env = {**env, "GFORTRAN_UNBUFFERED_PRECONNECTED": "y"}  # the summary line must not wait in a buffer
        parent = os.getpid()
        self.proc = subprocess.Popen(
            [str(exe), "B", RUN_LIST],
            cwd=folder,
            env=env,
            preexec_fn=lambda: _die_with_parent(parent),  # noqa: PLW1509 (no threads start DSSAT)
            stdin=subprocess.DEVNULL,  # on an error DSSAT waits for <ENTER>: end of input makes it exit
            stdout=subprocess.PIPE,
            stderr=subprocess.STDOUT,
        )
        _LIVE.add(self.proc)
        _OWNER[self.proc] = os.getpid()
        self._fifo = -1
        try:
            deadline = time.monotonic() + timeout_s
            while self._fifo < 0:  # opening for writing succeeds once DSSAT has opened the list
                try:
                    self._fifo = os.open(fifo, os.O_WRONLY | os.O_NONBLOCK)
                except OSError:
                    if self.proc.poll() is not None or time.monotonic() > deadline:
                        raise DSSATRunError(self._died("DSSAT batch mode did not start")) from None
                    time.sleep(0.001)
            os.set_blocking(self._fifo, True)
            os.write(self._fifo, HEADER.encode())
        except BaseException:
            self.close()
            raise

    def run(self, filex_name: str, treatment: int = 1) -> str:
        """Simulate ``folder/filex_name``; returns what DSSAT printed for it. Outputs are in ``folder``."""
        path = str(self.folder / filex_name)
        if len(path) > MAX_PATH:
            raise DSSATRunError(f"the FileX path {path} is longer than a DSSAT batch file allows")
        self.runs += 1
        self._stdout = b""
        try:
            os.write(self._fifo, f"{path:<{MAX_PATH}}{treatment:>7}{1:>7}{0:>7}{1:>7}{0:>7}\n".encode())
        except OSError:
            raise DSSATRunError(self._died("DSSAT batch process is gone")) from None
        done = re.compile(rb"^\s*%d\s+[A-Z]{2}\s+%d\s" % (self.runs, treatment), re.MULTILINE)
        deadline = time.monotonic() + self.timeout_s
        while not done.search(self._stdout):
            if b"terminated" in self._stdout.lower():
                raise DSSATRunError(self._died("DSSAT failed"))
            ready, _, _ = select.select([self.proc.stdout], [], [], max(0.0, deadline - time.monotonic()))
            if not ready:
                raise DSSATRunError(self._died(f"DSSAT did not finish within {self.timeout_s:.0f} s"))
            chunk = os.read(self.proc.stdout.fileno(), 65536)
            if not chunk:
                raise DSSATRunError(self._died("DSSAT batch process exited"))
            self._stdout += chunk
        return self._stdout.decode(errors="replace")

    def _died(self, what: str) -> str:
        self.close()
        return f"{what}; its output ends:\n{self._stdout.decode(errors='replace')[-1500:]}"

    @property
    def alive(self) -> bool:
        return self.proc.poll() is None

    def close(self) -> None:
        if self._fifo >= 0:
            os.close(self._fifo)
            self._fifo = -1
        if _OWNER.get(self.proc) == os.getpid():  # a forked copy of this object leaves it to its owner
            if self.proc.poll() is None:
                self.proc.kill()  # at the end of its list DSSAT waits, it does not exit
            self.proc.wait()
        if self.proc.stdout is not None:
            self.proc.stdout.close()
        _LIVE.discard(self.proc)
        _OWNER.pop(self.proc, None)
        (self.folder / RUN_LIST).unlink(missing_ok=True)
