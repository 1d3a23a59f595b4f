"""Running DSSAT-CSM once, in a private working folder, and reading back the daily outputs."""

from __future__ import annotations

import atexit
import bisect
import datetime as dt
import os
import re
import shutil
import subprocess
import tempfile
import warnings
from pathlib import Path

from ..errors import DSSATRunError
from .batch import BatchServer
from .executable import find_executable, find_standard_data
from .outputs import SimulatedSeason, parse_season

FILEX_NAME = "LMAG0001.MZX"
_OPEN_FOLDERS: set[Path] = set()  # removed at interpreter exit if close() was never called


@atexit.register
def _remove_open_folders() -> None:
    for folder in list(_OPEN_FOLDERS):
        shutil.rmtree(folder, ignore_errors=True)
FOLDER_PREFIX = "lmag-"
OWNER_FILE = "owner.pid"  # the process a working folder belongs to


def remove_orphan_folders(parent: Path) -> None:
    """Remove working folders whose process is gone (killed: no close(), no atexit)."""
    try:
        candidates = [p for p in parent.iterdir() if p.name.startswith(FOLDER_PREFIX)]
    except OSError:
        return
    for folder in candidates:
        try:
            pid = int((folder / OWNER_FILE).read_text())
            os.kill(pid, 0)  # raises if no such process
        except ProcessLookupError:
            shutil.rmtree(folder, ignore_errors=True)
        except (OSError, ValueError):  # not ours, not readable, or a live process of another user
            continue


CO2_FILE = "CO2048.WDA"
CUL_FILE = "MZCER048.CUL"  # CERES-Maize cultivars
FERTILIZER_FILE = "FERCH048.SDA"  # fertilizer properties, read whole at every start
DATA_CDE = "DATA.CDE"
# Codes CERES-Maize's season summary (MZ_OPHARV) looks up in DATA.CDE, in its order (read with gdb from
# dscsm048 4.8); each lookup re-reads the file from its first line, so listing them first (same lines, new
# order, the first match of each code unchanged) makes the lookups short.
SUMMARY_CODES = (
    "ADAT", "PD1T", "PDFT", "MDAT", "HWAM", "PWAM", "H#AM", "HWUM", "H#UM", "CWAM", "BWAM",
    "LAIX", "HIAM", "THAM", "GNAM", "CNAM", "SNAM", "GN%M", "CWAA", "CNAA", "L#SM", "EDAT",
    "ADAP", "PD1P", "PDFP", "MDAP", "EDAP",
)  # fmt: skip
WEATHER_MARGIN_DAYS = 2  # weather rows kept beyond a run's last day
# The FileX lines that fix a season's weather (start, RSEED, weather method): a batch server reads the
# weather once, so it is restarted when they change.
_WEATHER_KEY = re.compile(r"^ 1 (?:GE|ME) .*$", re.MULTILINE)


def trim_cultivars(path: Path, cultivars: tuple[str, ...]) -> str:
    """A cultivar file with its headers and comments but only the data rows of ``cultivars``."""
    keep = []
    for line in path.read_text(errors="replace").splitlines():
        if not line.strip() or line[0] in "*@!$" or line.split()[0] in cultivars:
            keep.append(line)
    return "\n".join(keep) + "\n"


def trim_co2(path: Path, first: int, last: int) -> str:
    """DSSAT's CO2 history with only the monthly rows of years first..last (header kept)."""
    out, in_table = [], False
    for line in path.read_text(errors="replace").splitlines():
        if line.startswith("@ YEAR"):
            in_table = True
            out.append(line)
            continue
        if in_table:
            tok = line.split()
            if tok and tok[0].isdigit() and not first <= int(tok[0]) <= last:
                continue
        out.append(line)
    return "\n".join(out) + "\n"


def trim_fertilizers(path: Path, codes: tuple[str, ...]) -> str:
    """The fertilizer table with its comments and headers but only the rows of ``codes`` (e.g. FE001)."""
    keep = [
        line
        for line in path.read_text(errors="replace").splitlines()
        if not re.match(r"FE\d{3}\b", line) or line[:5] in codes
    ]
    return "\n".join(keep) + "\n"


def summary_codes_first(path: Path, codes: tuple[str, ...] = SUMMARY_CODES) -> str:
    """DATA.CDE with the lines of ``codes`` moved to the top of its first table; nothing removed."""
    lines = path.read_bytes().decode("latin-1").splitlines()
    header = next(i for i, line in enumerate(lines) if line.startswith("@CDE"))
    first: dict[str, str] = {}
    rest = []
    for line in lines[header + 1 :]:
        code = line[:6].strip()
        if code in codes and code not in first:
            first[code] = line
        else:
            rest.append(line)
    ordered = [first[c] for c in codes if c in first]
    return "\n".join([*lines[: header + 1], *ordered, *rest]) + "\n"


def _weather_date(token: str, near: dt.date) -> dt.date | None:
    """The date of a weather row's YYDDD or YYYYDDD field (two-digit years: the century nearest ``near``)."""
    if not token.isdigit() or len(token) not in (5, 7):
        return None
    doy = int(token[-3:])
    if len(token) == 7:
        years = [int(token[:4])]
    else:
        yy = int(token[:2])
        years = [c + yy for c in (1900, 2000)]
    dates = [dt.date(y, 1, 1) + dt.timedelta(days=doy - 1) for y in years if 1 <= doy <= 366]
    return min(dates, key=lambda d: abs((d - near).days)) if dates else None


class WeatherFile:
    """A DSSAT weather file (*.WTH) split into header and dated rows, to write a window of days.

    DSSAT reads every daily record from the simulation start to the end of the file at start-up (about
    35 k instructions each); a run that ends early needs only the rows up to its last day.
    """

    def __init__(self, text: str, near: dt.date) -> None:
        self.text = text
        self.header: list[str] = []
        self.dates: list[dt.date] = []
        self.rows: list[str] = []
        for line in text.splitlines():
            if not line.strip():
                continue
            tokens = line.split(maxsplit=1)
            date = _weather_date(tokens[0], near) if tokens and not line.startswith(("@", "*", "!")) else None
            if date is None:
                if self.rows:  # text after the table: keep the whole file
                    self.dates = []
                    return
                self.header.append(line)
            else:
                self.dates.append(date)
                self.rows.append(line)
        if self.dates != sorted(self.dates):
            self.dates = []  # not in order: never trim

    def window(self, first: dt.date, last: dt.date | None) -> str:
        """The file with only the rows from ``first`` to ``last`` (None: to the end)."""
        if not self.dates:
            return self.text
        lo = bisect.bisect_left(self.dates, first)
        hi = len(self.dates) if last is None else bisect.bisect_right(self.dates, last)
        if lo >= hi:
            return self.text  # the window misses this file: leave it whole
        return "\n".join([*self.header, *self.rows[lo:hi]]) + "\n"


class DSSATRunner:
    """Owns one working folder; each :meth:`run` writes a FileX there, runs dscsm048 and parses it.

    ``inputs`` maps a file name to its text or to a path: weather files (``*.WTH``, ``*.CLI``) go to
    the folder's weather directory, soil files (``*.SOL``) beside the FileX. Parallel environments each
    own a runner, so they never share files. ``close()`` removes the folder.

    At every start DSSAT parses its whole CO2 history (800 lines), maize cultivar file (260 lines) and
    fertilizer table, every weather record from the simulation start to the end of the file, and scans
    DATA.CDE once per summary variable: most of a short run's instructions. Given ``years`` (first,
    last), ``cultivars`` (IDs) or ``fertilizers`` (codes), the runner is *trimmed*: DSSAT gets copies
    with only those rows, weather files cut to each run's days (from the start to its last day plus a
    margin) and DATA.CDE with the summary codes first. The values DSSAT uses, and so its outputs, are
    the same (tests compare against runs on the stock files). Should a trimmed run still fail, the
    runner re-runs it on the stock files, warns, and stays on them.

    ``persistent=True`` runs the seasons in one long-lived DSSAT batch process (``batch.BatchServer``)
    instead of one process each, which halves the cost of a short run. The weather file is then written
    whole from the start (the process reads it once) and the process is restarted when the season's
    start, weather seed or weather method change. Should the batch process fail where a single process
    does not, the runner warns and uses single processes from then on.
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
        # DSSAT truncates long paths (80 characters): keep the folder name short.
        parent = Path(os.environ.get("LMAG_TMP") or tempfile.gettempdir())
        remove_orphan_folders(parent)
        self.folder = Path(tempfile.mkdtemp(prefix=FOLDER_PREFIX, dir=parent))
        _OPEN_FOLDERS.add(self.folder)
        (self.folder / OWNER_FILE).write_text(str(os.getpid()))
        self.runs = 0  # DSSAT executions so far (the cost the environment minimises)
        self.persistent = persistent
        self._server: BatchServer | None = None
        self._server_key: tuple | None = None
        self.fertilizers = tuple(fertilizers)
        self.trimmed = years is not None or bool(cultivars) or bool(fertilizers)
        self._weather: dict[str, WeatherFile] = {}  # trimmed mode: weather files written per run
        self._window: tuple | None = None  # the weather window now written
        try:
            self._standard_data(self.folder / "h", years, tuple(cultivars), self.fertilizers)
            weather = self.folder / "w"
            weather.mkdir()
            for name, content in inputs.items():
                target = (weather if name.upper().endswith((".WTH", ".CLI")) else self.folder) / name
                if self.trimmed and name.upper().endswith(".WTH"):
                    # latin-1 keeps every byte (station names are not always UTF-8)
                    text = content.read_bytes().decode("latin-1") if isinstance(content, Path) else content
                    near = dt.date((years or (2000, 2000))[0], 7, 1)
                    self._weather[name] = WeatherFile(text, near)
                    target.write_bytes(text.encode("latin-1", errors="replace"))
                elif isinstance(content, Path):
                    target.symlink_to(content.resolve())
                else:
                    target.write_text(content)
            self._write_profile(self.folder / "h")
        except BaseException:
            self.close()
            raise

    def _write_profile(self, h: Path) -> None:
        """DSSATPRO.L48: where DSSAT finds weather, soil, genotype and standard data (``h``)."""
        f, weather = self.folder, self.folder / "w"
        self._home = h
        (self.folder / "DSSATPRO.L48").write_text(
            f"WED    {weather}\nCLD    {weather}\nWGD    {weather}\n"
            f"MMZ    {f} dscsm048 MZCER048\nCRD    {h}/Genotype\nPSD    {h}/Pest\n"
            f"SLD    {f}\nSTD    {h}/StandardData\n"
        )

    def _standard_data(
        self, h: Path, years: tuple[int, int] | None, cultivars: tuple[str, ...], fertilizers: tuple[str, ...]
    ) -> None:
        if not self.trimmed:
            h.symlink_to(self.home, target_is_directory=True)
            return
        home = self.home
        trimmed: dict[tuple[str, ...], str] = {}
        if years is not None:
            trimmed[("StandardData", CO2_FILE)] = trim_co2(home / "StandardData" / CO2_FILE, *years)
        if cultivars:
            trimmed[("Genotype", CUL_FILE)] = trim_cultivars(home / "Genotype" / CUL_FILE, cultivars)
        if fertilizers and (home / "StandardData" / FERTILIZER_FILE).is_file():
            trimmed[("StandardData", FERTILIZER_FILE)] = trim_fertilizers(
                home / "StandardData" / FERTILIZER_FILE, fertilizers
            )
        if (home / DATA_CDE).is_file():
            trimmed[(DATA_CDE,)] = summary_codes_first(home / DATA_CDE)
        h.mkdir()
        folders = {key[0] for key in trimmed if len(key) == 2}
        for entry in home.iterdir():
            if (entry.name,) in trimmed:
                continue
            if entry.name not in folders:
                (h / entry.name).symlink_to(entry)
                continue
            (h / entry.name).mkdir()
            for item in entry.iterdir():
                if (entry.name, item.name) not in trimmed:
                    (h / entry.name / item.name).symlink_to(item)
        for key, text in trimmed.items():
            h.joinpath(*key).write_bytes(text.encode("latin-1", errors="replace"))

    def _write_weather(self, start: dt.date, end: dt.date | None) -> None:
        """Weather files cut to the run's days (trimmed), to the season (trimmed, batch), or whole (stock)."""
        if end is not None and not self.persistent:
            end = end + dt.timedelta(WEATHER_MARGIN_DAYS)
        else:
            end = None  # a batch server reads the weather once: give it the whole season
        window = (start - dt.timedelta(days=1), end) if self.trimmed else None
        if window == self._window:
            return
        self._stop_server()  # it holds the weather file open
        for name, weather in self._weather.items():
            text = weather.text if window is None else weather.window(*window)
            (self.folder / "w" / name).write_bytes(text.encode("latin-1", errors="replace"))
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
        if self.trimmed and self.fertilizers and not self._fertilizers_known(filex):
            self._use_stock_files()  # a fertilizer the trimmed table lacks
        try:
            return self._execute(filex, start, forced_end, treatment, reuse)
        except DSSATRunError:
            if not self.trimmed:
                raise
        # never let trimming change an outcome: the stock files decide (and raise DSSAT's own error)
        self._use_stock_files()
        season = self._execute(filex, start, forced_end, treatment, reuse)
        warnings.warn(
            f"DSSAT failed on trimmed input files but not on the stock ones; this runner ({self.folder}) "
            "now uses the stock files (slower). Please report the site and schedule.",
            RuntimeWarning,
            stacklevel=2,
        )
        return season

    def _fertilizers_known(self, filex: str) -> bool:
        """Every FEnnn code in ``filex`` is in the trimmed fertilizer table (a str.find loop: fast)."""
        at = filex.find("FE")
        while at >= 0:
            code = filex[at : at + 5]
            if code[2:].isdigit() and len(code) == 5 and code not in self.fertilizers:
                return False
            at = filex.find("FE", at + 2)
        return True

    def _use_stock_files(self) -> None:
        self._stop_server()
        self.trimmed = False
        stock = self.folder / "s"  # a short path: DSSAT truncates long ones
        if not stock.exists():
            stock.symlink_to(self.home, target_is_directory=True)
        self._write_profile(stock)

    def _execute(
        self,
        filex: str,
        start: dt.date,
        forced_end: dt.date | None,
        treatment: int,
        reuse: tuple[SimulatedSeason, int] | None,
    ) -> SimulatedSeason:
        for path in self.folder.glob("*.OUT"):  # DSSAT appends to some files: start each run afresh
            path.unlink()
        self._write_weather(start, forced_end)
        (self.folder / FILEX_NAME).write_text(filex)
        env = {"PATH": os.environ.get("PATH", "/usr/bin:/bin"), "DSSAT_HOME": f"{self._home}/"}
        self.runs += 1
        if self.persistent:
            try:
                self._batch_server(filex, env).run(FILEX_NAME, treatment)
                return parse_season(self.folder, start, forced_end, reuse)
            except DSSATRunError as e:
                batch_error = str(e).splitlines()[0]
                self._stop_server()
                self.persistent = False
            season = self._execute(filex, start, forced_end, treatment, reuse)  # one process: the judge
            warnings.warn(
                f"DSSAT's batch mode failed ({batch_error}) where a single run did not; this runner "
                f"({self.folder}) now starts one DSSAT process per run (slower).",
                RuntimeWarning,
                stacklevel=3,
            )
            return season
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
            if proc.returncode != 0 or "terminated" in proc.stdout.lower():
                raise DSSATRunError("DSSAT failed")
            return parse_season(self.folder, start, forced_end, reuse)
        except DSSATRunError as e:
            raise DSSATRunError(f"{e}\n{self.diagnostics(proc.stdout)}") from None

    def _batch_server(self, filex: str, env: dict[str, str]) -> BatchServer:
        """The live batch server for this FileX's weather (restarted when start, seed or method change)."""
        key = (self._home, *_WEATHER_KEY.findall(filex))
        if self._server is not None and (key != self._server_key or not self._server.alive):
            self._stop_server()
        if self._server is None:
            self._server = BatchServer(self.exe, self.folder, env, self.timeout_s)
            self._server_key = key
        return self._server

    def _stop_server(self) -> None:
        if getattr(self, "_server", None) is not None:
            self._server.close()
            self._server = None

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
        shutil.rmtree(self.folder, ignore_errors=True)
        _OPEN_FOLDERS.discard(self.folder)

    def __enter__(self) -> DSSATRunner:
        return self

    def __exit__(self, *exc) -> None:
        self.close()

    def __del__(self) -> None:  # a forgotten close() must not leave folders behind
        try:
            self.close()
        except Exception:
            pass
