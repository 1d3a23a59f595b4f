"""Running DSSAT-CSM in a private working folder and reading back the daily outputs.

``DSSATRunner`` owns the execution: a batch process or one process per run, on trimmed or stock input
files (``RunMode``), and the fallback between them when a run fails. What the trimmed files hold is in
``trimming``, the working folders' lifecycle in ``workdirs``, the batch process in ``batch``.
"""

from __future__ import annotations

import datetime as dt
import functools
import os
import re
import subprocess
import tempfile
import warnings
from dataclasses import dataclass
from pathlib import Path

from lmag_core.dssat.batch import BatchServer, failed
from lmag_core.dssat.executable import find_executable, find_standard_data
from lmag_core.dssat.outputs import SimulatedSeason, parse_season
from lmag_core.dssat.trimming import WeatherFile, fertilizers_known, write_trimmed_data
from lmag_core.dssat.workdirs import WEATHER_DIR, new_folder, remove_folder, write_profile
from lmag_core.errors import DSSATRunError

FILEX_NAME = "LMAG0001.MZX"
WEATHER_MARGIN_DAYS = 2  # weather rows kept beyond a run's last day
BATCH_FAILURES_TOLERATED = 3  # runs in a row that fail in the batch process alone before it is given up
# The FileX lines that fix a season's weather (start, RSEED, weather method): a batch server reads the
# weather once, so it is restarted when they change.
_WEATHER_KEY = re.compile(r"^ 1 (?:GE|ME) .*$", re.MULTILINE)


@dataclass(frozen=True)
class RunMode:
    """How a runner runs DSSAT: ``batch`` in its long-lived batch process (else one process per run),
    ``trimmed`` on trimmed copies of the input files (else DSSAT's stock files).

    Both speed-ups give the outputs of a single process on the stock files, which therefore decides
    whenever a run fails: the run is repeated in :meth:`fallback` until it succeeds or no mode is left.
    Trimmed files that failed once are not tried again. A run that failed in the batch process alone is
    repeated in a single process and the next run goes to a new batch process, unless that was the
    ``BATCH_FAILURES_TOLERATED``-th such run in a row (then one process per run from then on).
    """

    batch: bool
    trimmed: bool

    def fallback(self) -> RunMode | None:
        """The mode that retries a failed run: without the batch process first, then without trimming;
        None: a single process on the stock files failed, the failure is DSSAT's own."""
        if self.batch:
            return RunMode(batch=False, trimmed=self.trimmed)
        if self.trimmed:
            return RunMode(batch=False, trimmed=False)
        return None


class DSSATRunner:
    """Owns one working folder; each :meth:`run` writes a FileX there, runs dscsm048 and parses it.

    ``inputs`` maps a file name to its text or to a path: weather files (``*.WTH``, ``*.CLI``) go to
    the folder's weather directory, soil files (``*.SOL``) beside the FileX. Parallel environments each
    own a runner, so they never share files. ``close()`` removes the folder.

    Given ``years`` (first, last), ``cultivars`` (IDs) or ``fertilizers`` (codes), the runner is
    *trimmed*: DSSAT gets copies of its start-up files with only those rows (``trimming``), weather files
    cut to each run's days (from the start to its last day plus a margin) and DATA.CDE with the summary
    codes first. The values DSSAT uses, and so its outputs, are the same (tests compare against runs on
    the stock files). A FileX with a fertilizer the trimmed table lacks switches to the stock files.

    ``persistent=True`` runs the seasons in one long-lived DSSAT batch process (``batch.BatchServer``)
    instead of one process each, which halves the cost of a short run. The weather file is then written
    whole from the start (the process reads it once) and the process is restarted when the season's
    start, weather seed or weather method change.

    Should a run fail, it is repeated in the next :class:`RunMode` (single process, then stock files)
    and the runner warns when that succeeds. It stays on the stock files; it goes back to the batch
    process (a new one) for the next run, unless the batch process failed alone on
    ``BATCH_FAILURES_TOLERATED`` runs in a row.
    """

    def __init__(
        self,
        inputs: dict[str, str | Path],
        timeout_s: float = 60.0,
        years: tuple[int, int] | None = None,
        cultivars: tuple[str, ...] = (),
        fertilizers: tuple[str, ...] = (),
        persistent: bool = False,
    ):
        self.exe = find_executable()
        self.home = find_standard_data()
        self.timeout_s = timeout_s
        self.folder = new_folder()
        self.runs = 0  # DSSAT executions so far (the cost the environment minimises)
        self.mode = RunMode(batch=persistent, trimmed=years is not None or bool(cultivars) or bool(fertilizers))
        self._server: BatchServer | None = None
        self._server_key: tuple | None = None
        self.batch_failures = 0  # runs in a row that failed in the batch process and not in a single one
        self.fertilizers = tuple(fertilizers)
        self._weather: dict[str, WeatherFile] = {}  # trimmed mode: weather files written per run
        self._window: tuple | None = None  # the weather window now written
        try:
            data = self.folder / "h"
            if self.mode.trimmed:
                write_trimmed_data(self.home, data, years, tuple(cultivars), self.fertilizers)
            else:
                data.symlink_to(self.home, target_is_directory=True)
            weather = self.folder / WEATHER_DIR
            weather.mkdir()
            for name, content in inputs.items():
                target = (weather if name.upper().endswith((".WTH", ".CLI")) else self.folder) / name
                if self.mode.trimmed and name.upper().endswith(".WTH"):
                    # latin-1 keeps every byte (station names are not always UTF-8)
                    text = content.read_bytes().decode("latin-1") if isinstance(content, Path) else content
                    near = dt.date((years or (2000, 2000))[0], 7, 1)
                    self._weather[name] = WeatherFile(text, near)
                    target.write_bytes(text.encode("latin-1", errors="replace"))
                elif isinstance(content, Path):
                    target.symlink_to(content.resolve())
                else:
                    target.write_text(content)
            self._use_data(data)
        except BaseException:
            self.close()
            raise

    # The present mode's halves, by the names of the constructor's choices (they change only by fallback).
    trimmed = property(lambda self: self.mode.trimmed, doc="DSSAT reads trimmed input files.")
    persistent = property(lambda self: self.mode.batch, doc="Runs go to the batch process.")

    def _use_data(self, data: Path) -> None:
        """Point DSSAT at the standard data folder ``data`` (trimmed copy or the stock one)."""
        self._data = data
        write_profile(self.folder, data)

    def _set_mode(self, mode: RunMode) -> None:
        self._stop_server()
        if self.mode.trimmed and not mode.trimmed:
            stock = self.folder / "s"  # a short path: DSSAT truncates long ones
            if not stock.exists():
                stock.symlink_to(self.home, target_is_directory=True)
            self._use_data(stock)
        self.mode = mode

    def _write_weather(self, start: dt.date, end: dt.date | None, batch: bool) -> None:
        """Weather files cut to the run's days (trimmed), to the season (trimmed, batch), or whole (stock)."""
        if end is not None and not batch:
            end = end + dt.timedelta(WEATHER_MARGIN_DAYS)
        else:
            end = None  # a batch server reads the weather once: give it the whole season
        window = (start - dt.timedelta(days=1), end) if self.mode.trimmed else None
        if window == self._window:
            return
        self._stop_server()  # it holds the weather file open
        for name, weather in self._weather.items():
            text = weather.text if window is None else weather.window(*window)
            (self.folder / WEATHER_DIR / name).write_bytes(text.encode("latin-1", errors="replace"))
        self._window = window

    def run(
        self,
        filex: str,
        start: dt.date,
        forced_end: dt.date | None = None,
        treatment: int = 1,
        reuse: tuple[SimulatedSeason, int] | None = None,
    ) -> SimulatedSeason:
        """Simulate one season from a FileX text; raises DSSATRunError with DSSAT's own message.

        ``reuse=(previous, days)`` promises that the first ``days`` days equal ``previous`` (same inputs,
        same management before them); their rows are copied instead of parsed (see ``parse_season``).
        """
        if not self.folder.exists():
            raise DSSATRunError("this DSSAT runner was closed; create a new environment")
        if self.mode.trimmed and self.fertilizers and not fertilizers_known(filex, self.fertilizers):
            self._set_mode(RunMode(batch=self.mode.batch, trimmed=False))  # the trimmed table lacks one
        warning = None  # about the last mode that failed, said once the run succeeds
        attempt, batch_error = self.mode, None
        while True:
            try:
                season = self._execute(filex, start, forced_end, treatment, reuse, batch=attempt.batch)
                break
            except DSSATRunError as e:
                fallback = attempt.fallback()
                if fallback is None:
                    raise
                if attempt.batch:  # this run in a single process; the next run in a new batch process
                    self._stop_server()
                    batch_error = e
                else:  # the trimmed files failed: the stock files from now on, and batch mode is not to blame
                    warning, batch_error = self._trimmed_warning(), None
                    self._set_mode(RunMode(batch=self.mode.batch, trimmed=False))
                attempt = fallback
        if attempt.batch:
            self.batch_failures = 0
        elif self.mode.batch and batch_error is not None:  # the batch process failed alone
            self.batch_failures += 1
            warning = self._batch_warning(batch_error)
            if self.batch_failures >= BATCH_FAILURES_TOLERATED:
                self._set_mode(RunMode(batch=False, trimmed=self.mode.trimmed))
        if warning is not None:
            warnings.warn(warning, RuntimeWarning, stacklevel=2)
        if season.stopped_early:  # DSSAT's words on why are read only if asked (SimulatedSeason.why_stopped)
            season.explain = functools.partial(self._stop_words, filex, start, forced_end, treatment)
        return season

    def _stop_words(self, filex: str, start: dt.date, forced_end: dt.date | None, treatment: int) -> str:
        """DSSAT's own words, in one line, on why this run ended before maturity.

        The run is repeated in a single process first (a batch process holds WARNING.OUT in its buffers,
        and later runs replace the files): one more DSSAT execution, only for a season that stopped early.
        """
        if not self.folder.exists():
            return "DSSAT's words went with its closed runner"
        self._stop_server()  # its open files are in this folder (the next run starts a new one)
        try:
            self._execute(filex, start, forced_end, treatment, None, batch=False)
        except DSSATRunError as e:
            return f"DSSAT's words are not to be had ({str(e).splitlines()[0]})"
        return self._dssat_words()

    def _dssat_words(self) -> str:
        """ERROR.OUT and the WARNING.OUT entries that end a simulation (else its last), in one line."""
        said = []
        error = self.folder / "ERROR.OUT"
        if error.exists():
            said.append(" ".join(error.read_text(errors="replace").split())[-600:])
        warning = self.folder / "WARNING.OUT"
        if warning.exists():
            # entries are blank-line separated, each headed "MODULE  YEAR DOY = yyyy ddd"
            entries = [" ".join(e.split()) for e in re.split(r"\n\s*\n", warning.read_text(errors="replace"))]
            entries = [e for e in entries if re.match(r"[A-Z0-9_]+ +YEAR DOY =", e)]
            ending = [e for e in entries if re.search(r"will end|stop|terminat|error|fail", e, re.IGNORECASE)]
            said += ending or entries[-1:]
        text = "; ".join(said) or "DSSAT wrote no warning or error for this run"
        return re.sub(r"(?<!\S)/\S*/(?=\S)", "", text)  # the runner's folders: file names are enough

    def _batch_warning(self, error: DSSATRunError) -> str:
        """What the runner says when a run that failed in the batch process succeeds in a single one."""
        said = (
            f"DSSAT's batch mode failed ({str(error).splitlines()[0]}) where a single run did not "
            f"(runner {self.folder}; {self.batch_failures} in a row of {BATCH_FAILURES_TOLERATED} tolerated)"
        )
        if self.batch_failures >= BATCH_FAILURES_TOLERATED:
            return f"{said}; this runner now starts one DSSAT process per run (slower)."
        return f"{said}; that run was repeated in a single process, the next goes to a new batch process."

    def _trimmed_warning(self) -> str:
        """What the runner says when a run that failed on the trimmed files succeeds on the stock ones."""
        return (
            f"DSSAT failed on trimmed input files but not on the stock ones; this runner ({self.folder}) "
            "now uses the stock files (slower). Please report the site and schedule."
        )

    def _execute(
        self,
        filex: str,
        start: dt.date,
        forced_end: dt.date | None,
        treatment: int,
        reuse: tuple[SimulatedSeason, int] | None,
        batch: bool,
    ) -> SimulatedSeason:
        """One DSSAT execution on the present files, in the batch process or a single one; no fallback."""
        for path in self.folder.glob("*.OUT"):  # DSSAT appends to some files: start each run afresh
            path.unlink()
        self._write_weather(start, forced_end, batch)
        (self.folder / FILEX_NAME).write_text(filex)
        env = {"PATH": os.environ.get("PATH", "/usr/bin:/bin"), "DSSAT_HOME": f"{self._data}/"}
        self.runs += 1
        if batch:
            self._batch_server(filex, env).run(FILEX_NAME, treatment)
            return parse_season(self.folder, start, forced_end, reuse)
        try:
            proc = subprocess.run(
                [str(self.exe), "C", FILEX_NAME, str(treatment)],
                cwd=self.folder,
                env=env,
                stdin=subprocess.DEVNULL,  # on an error DSSAT waits for <ENTER>; never let it hang
                capture_output=True,
                text=True,
                errors="replace",
                timeout=self.timeout_s,
            )
        except subprocess.TimeoutExpired:
            raise DSSATRunError(
                f"DSSAT did not finish within {self.timeout_s:.0f} s (working folder {self.folder}); "
                "raise timeout_s if the machine is slow"
            ) from None
        try:
            if proc.returncode != 0 or failed(proc.stdout.encode()):
                raise DSSATRunError("DSSAT failed")
            return parse_season(self.folder, start, forced_end, reuse)
        except DSSATRunError as e:
            raise DSSATRunError(self._failure(str(e).splitlines()[0], proc.stdout)) from None

    def _batch_server(self, filex: str, env: dict[str, str]) -> BatchServer:
        """The live batch server for this FileX's weather (restarted when start, seed or method change)."""
        key = (self._data, *_WEATHER_KEY.findall(filex))
        if self._server is not None and (key != self._server_key or not self._server.alive):
            self._stop_server()
        if self._server is None:
            self._server = BatchServer(self.exe, self.folder, env, self.timeout_s)
            self._server_key = key
        return self._server

    def _stop_server(self) -> None:
        if getattr(self, "_server", None) is not None:  # None too when __init__ failed before it
            self._server.close()
            self._server = None

    def _failure(self, what: str, stdout: str) -> str:
        """One line: what failed, DSSAT's error in its words, and a kept file with all it wrote (the working
        folder goes with the runner)."""
        error = self.folder / "ERROR.OUT"
        lines = error.read_text(errors="replace").splitlines() if error.exists() else []
        # ERROR.OUT is a header (lines with '*', 'KEY   :', the FileX and treatment) and then the error itself
        said = [ln.strip() for ln in lines if ln.strip() and not ln.startswith("*") and not re.match(r"^\s*[A-Z][A-Z0-9 ]*\s:(\s|$)", ln)
                and ", Trt" not in ln and not ln.startswith("Additional information")]
        fd, kept = tempfile.mkstemp(prefix="dssat-failure-", suffix=".txt")
        with os.fdopen(fd, "w") as f:
            f.write(self.diagnostics(stdout) + "\n")
        words = " ".join(" ".join(said).split())[:300] or "no ERROR.OUT"
        return f"{what}: DSSAT says: {words}; all DSSAT wrote is in {kept}"

    def diagnostics(self, stdout: str) -> str:
        """DSSAT's own words: ERROR.OUT/MODEL.ERR, the end of WARNING.OUT and of stdout."""
        parts = []
        for name in ("ERROR.OUT", "MODEL.ERR"):
            p = self.folder / name
            if p.exists():
                parts.append(f"--- {name}\n" + p.read_text(errors="replace").strip()[-2000:])
        p = self.folder / "WARNING.OUT"
        if p.exists():
            lines = [ln.rstrip() for ln in p.read_text(errors="replace").splitlines() if ln.strip()]
            parts.append("--- WARNING.OUT (end)\n" + "\n".join(lines[-15:]))
        tail = "\n".join(ln for ln in stdout.splitlines() if ln.strip())[-1500:]
        parts.append("--- DSSAT stdout (end)\n" + tail)
        return "\n".join(parts)

    def close(self) -> None:
        self._stop_server()
        remove_folder(self.folder)

    def __enter__(self) -> DSSATRunner:
        return self

    def __exit__(self, *exc) -> None:
        self.close()

    def __del__(self) -> None:  # a forgotten close() must not leave folders behind
        try:
            self.close()
        except Exception:
            pass
