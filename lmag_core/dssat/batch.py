"""One long-lived dscsm048 process that runs a season whenever it is sent a FileX: batch mode on a FIFO.

DSSAT cannot pause inside a season, but in batch mode (``dscsm048 B <list>``) it runs one season per line
of its run list and reads that list as it goes. When the list is a named pipe, DSSAT finishes a season,
then blocks until the next line arrives: a season costs its simulated days, without the process start
(exec, page faults, the start-up files), about half of a short run.

Each season is independent (batch mode re-initialises every module: tests compare with fresh processes).
What batch mode does keep between seasons is the weather file, open and read once: the caller must not
change weather inputs while a server lives (``DSSATRunner`` restarts it for a new season setting).

A season is done when DSSAT prints its summary line (``  n MZ  1 ...``); DSSAT's preconnected units are
made unbuffered so that line arrives at once. DSSAT prints the run and treatment numbers modulo 1000
(``I3``, ``MOD(RUN,1000)``): the 1000th run of a server prints ``  0 MZ   1``. A season that ends without
the summary expected is seen at once on Linux, where ``/proc`` shows DSSAT blocked reading its (empty)
run list: it waits for the next run, nothing more will come for this one. A server that dies, times out,
prints an error or waits without a summary raises ``DSSATRunError``; it is never left running: ``close``,
at interpreter exit, and on Linux the kernel kills it when our process dies any other way
(``PR_SET_PDEATHSIG``).
"""

from __future__ import annotations

import atexit
import ctypes
import ctypes.util
import fcntl
import os
import platform
import re
import select
import signal
import stat
import struct
import subprocess
import termios
import time
from pathlib import Path

from lmag_core.errors import DSSATRunError

RUN_LIST = "LMAGRUNS.v48"
# A crop failure ends a season normally (DSSAT still prints its summary): only other "terminated"s are errors.
CROP_FAILURE = b"crop failure growth program terminated"


def failed(stdout: bytes) -> bool:
    """Whether DSSAT's output says the run failed (a crop failure is a season's end, not a failure)."""
    return b"terminated" in stdout.lower().replace(CROP_FAILURE, b"")
HEADER = (
    "$BATCH(MAIZE)\n\n@FILEX                                                                                        "
    "TRTNO     RP     SQ     OP     CO\n"
)
MAX_PATH = 92  # width of the FILEX column of a DSSAT batch file
NUMBERS_MOD = 1000  # DSSAT's summary line prints MOD(RUN,1000) and MOD(TRTNUM,1000) (format I3, I4)
POLL_S = 0.05  # output silent this long: look whether DSSAT waits for input
# System call numbers of read and readv, as /proc/<pid>/syscall shows them (other machines: any call).
_READ_CALLS = {"x86_64": {0, 19}, "aarch64": {63, 65}}.get(platform.machine())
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
        done = re.compile(
            rb"^\s*%d\s+[A-Z]{2}\s+%d\s" % (self.runs % NUMBERS_MOD, treatment % NUMBERS_MOD), re.MULTILINE
        )
        deadline = time.monotonic() + self.timeout_s
        while not done.search(self._stdout):
            if failed(self._stdout):
                raise DSSATRunError(self._died("DSSAT failed"))
            left = deadline - time.monotonic()
            if left <= 0:
                raise DSSATRunError(self._died(f"DSSAT did not finish within {self.timeout_s:.0f} s"))
            if select.select([self.proc.stdout], [], [], min(POLL_S, left))[0]:
                self._read()
                continue
            waiting = self._waiting_for_input()
            if waiting is not None:  # it printed all it will for this run: read that, then decide
                while select.select([self.proc.stdout], [], [], 0)[0]:
                    self._read()
                if not done.search(self._stdout):
                    raise DSSATRunError(self._died(f"DSSAT {waiting} without this run's summary line"))
        return self._stdout.decode(errors="replace")

    def _read(self) -> None:
        chunk = os.read(self.proc.stdout.fileno(), 65536)
        if not chunk:
            raise DSSATRunError(self._died("DSSAT batch process exited"))
        self._stdout += chunk

    def _waiting_for_input(self) -> str | None:
        """What DSSAT waits for when it is blocked reading input that is not there, else None.

        Blocked reading its run list after it has taken our line, DSSAT waits for the next run; blocked
        reading another pipe, it waits forever (stdin is /dev/null: a prompt for <ENTER> ends the process).
        Linux ``/proc`` only (elsewhere, or unreadable: None).
        """
        try:
            call = Path(f"/proc/{self.proc.pid}/syscall").read_text().split()  # "running" unless blocked
            if len(call) < 2 or not call[0].isdigit() or (_READ_CALLS and int(call[0]) not in _READ_CALLS):
                return None
            source = f"/proc/{self.proc.pid}/fd/{int(call[1], 16)}"
            info = os.stat(source)
            if not os.path.samestat(info, os.fstat(self._fifo)):  # a file's read only waits for the disk
                is_pipe = stat.S_ISFIFO(info.st_mode) or stat.S_ISSOCK(info.st_mode)
                return f"waits for input from {os.readlink(source)}" if is_pipe else None
            unread = struct.unpack("i", fcntl.ioctl(self._fifo, termios.FIONREAD, b"\0" * 4))[0]
            return None if unread else "waits for its next run"  # unread: it is about to take the line
        except (OSError, ValueError):
            return None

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
