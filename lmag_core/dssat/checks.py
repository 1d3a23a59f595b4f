"""Checks of the DSSAT input files a site hands DSSAT, made before DSSAT reads them.

DSSAT reads what it finds: a weather file that ends early ends the season on its last day ("Weather
record not found ... Simulation will end"), a field it cannot read becomes -99 (and a season that
meets it ends), a soil layer or an experiment section that is not there is simply not simulated.
Each check here raises :class:`~lmag_core.errors.DataFileError` naming the file, the line and the
fix, so that an environment fails at construction or reset instead of scoring a wrong season.

What is checked is what DSSAT reads, the way it reads it: weather fields by the columns of the
``@DATE`` header (``IPWTH``: each field ends where its column name ends), only on the season's days
(DSSAT checks a record when it uses it), the dates of every record (DSSAT stops on an unreadable or
out-of-order date anywhere). A file that passes but differs from the copy lmag pins
(``data_manifest.json``) gets a :class:`~lmag_core.errors.DataFileWarning`: edits the checks cannot
see (a soil layer taken out of the middle of a profile) are then still said.

Checks are cached by the file's path, modification time and size: a file is read once per process. This module
checks weather and soil files; :mod:`lmag_core.dssat.input_checks` the experiment (FileX) and the climate file.
"""

from __future__ import annotations

import bisect
import datetime as dt
import functools
import hashlib
import json
import os
import re
import warnings
from dataclasses import dataclass
from importlib import resources
from pathlib import Path

from lmag_core.errors import DataFileError, DataFileWarning

SEASON_WEATHER_DAYS = 250  # weather a season needs from its start (and at most to the end of that year)
REQUIRED_WEATHER = ("SRAD", "TMAX", "TMIN", "RAIN")  # DSSAT stops without these (Check_Weather_Headers)
_NUMBER = re.compile(r"[+-]?(?:\d+\.?\d*|\.\d+)(?:[eEdD][+-]?\d+)?")
_SOIL_NEEDED = ("SLB", "SLLL", "SDUL", "SSAT", "SRGF", "SBDM", "SLOC")  # a layer's values DSSAT needs


# -- messages ---------------------------------------------------------------------------------------
@functools.cache
def _manifest() -> dict[str, str]:
    text = resources.files("lmag_core").joinpath("data_manifest.json").read_text()
    return json.loads(text)["files"]


def _public_name(path: Path) -> str | None:
    """The file's name in DSSAT's public data as lmag pins it (``Weather/UFGA8201.WTH``), if it is one."""
    posix = path.as_posix()
    return next((name for name in _manifest() if posix.endswith("/" + name)), None)


def fix(path: Path) -> str:
    """What to do about a damaged file: restore DSSAT's public copy (or mend one's own file)."""
    if _public_name(path) is None:
        return "mend the file (DSSAT's format) or replace it with an intact copy"
    root = os.environ.get("LMAG_DSSAT_DATA", "").strip()
    if root and Path(path).resolve().is_relative_to(Path(root).expanduser().resolve()):
        return ("restore the file from DSSAT's public data (`lmag data download` fetches verified copies; "
                "then unset LMAG_DSSAT_DATA, or copy the file from the download into it)")
    return "restore the file from DSSAT's public data (`lmag data download` replaces damaged files)"


def _error(path: Path, line: int | None, problem: str) -> DataFileError:
    where = f"{path} line {line}" if line else f"{path}"
    return DataFileError(f"{where}: {problem}; {fix(path)}")


# -- caching by file --------------------------------------------------------------------------------
def _stat_key(path: Path) -> tuple:
    st = os.stat(path)
    return (str(Path(path).resolve()), st.st_mtime_ns, st.st_size)


_SCANS: dict[tuple, object] = {}  # (kind, path, mtime, size) -> scan (or the DataFileError it raised)
_PASSED: set[tuple] = set()  # (kind, path, mtime, size, *what was asked) of checks that passed
_HASHED: set[tuple] = set()  # files compared with the manifest


def _scan(kind: str, path: Path, reader):
    key = (kind, *_stat_key(path))
    if key not in _SCANS:
        try:
            _SCANS[key] = reader(path)
        except DataFileError as e:
            _SCANS[key] = e
    found = _SCANS[key]
    if isinstance(found, DataFileError):
        raise DataFileError(str(found))
    return found


def _once(kind: str, path: Path, *asked) -> bool:
    """Whether this check already passed on this version of the file (then it is not repeated)."""
    return (kind, *_stat_key(path), *asked) in _PASSED


def _passed(kind: str, path: Path, *asked) -> None:
    _PASSED.add((kind, *_stat_key(path), *asked))
    _compare_with_public(path)


def differs_from_public(path: Path) -> bool:
    """Whether a file of DSSAT's public data differs from the copy lmag pins (False for other files)."""
    name = _public_name(path)
    return name is not None and _digest(_stat_key(path)) != _manifest()[name]


@functools.lru_cache(maxsize=1024)
def _digest(key: tuple) -> str:
    return hashlib.sha256(Path(key[0]).read_bytes()).hexdigest()


def _compare_with_public(path: Path) -> None:
    key = _stat_key(path)
    if key in _HASHED:
        return
    _HASHED.add(key)
    if differs_from_public(path):
        warnings.warn(
            f"{path} passes lmag's checks but differs from DSSAT's public copy that lmag pins "
            f"({_public_name(path)}); if you did not edit it on purpose, {fix(path)}",
            DataFileWarning,
            stacklevel=4,
        )


def _lines(path: Path) -> list[str]:
    """The file's lines, one character per byte (DSSAT's columns count bytes)."""
    return [line.rstrip("\r") for line in Path(path).read_bytes().decode("latin-1").split("\n")]


def _blank(line: str) -> bool:
    return not line.strip(" \t\x1a") or line.lstrip().startswith("!")


def _is_number(token: str) -> bool:
    return bool(_NUMBER.fullmatch(token))


def parse_date(code: str) -> dt.date | None:
    """A weather or experiment date, YYDDD (DSSAT's century rule) or YYYYDDD; None if not a date."""
    if not re.fullmatch(r"\d{5}|\d{7}", code):
        return None
    if len(code) == 5:
        yy = int(code[:2])
        year = 2000 + yy if yy < 35 else 1900 + yy
    else:
        year = int(code[:4])
    doy = int(code[-3:])
    if not 1 <= doy <= (366 if year % 4 == 0 and (year % 100 or year % 400 == 0) else 365):
        return None
    return dt.date(year, 1, 1) + dt.timedelta(days=doy - 1)


# -- weather ----------------------------------------------------------------------------------------
@dataclass(frozen=True)
class WeatherScan:
    """A weather file's records in order: dates, line numbers, and what is wrong in each record's fields."""

    dates: list[dt.date]
    lines: list[int]
    problems: list[str | None]

    @functools.cached_property
    def days_of_year(self) -> frozenset[int]:
        return frozenset(d.timetuple().tm_yday for d in self.dates)

    def covers(self, first_doy: int, last_doy: int) -> bool:
        """Whether there is a record for every day of the year ``first_doy``..``last_doy`` (of any year)."""
        return self.days_of_year.issuperset(range(first_doy, last_doy + 1))


def _columns(header: str) -> list[tuple[str, int, int]]:
    """(name, first, end) of each column of a DSSAT table: a field ends where its column name ends."""
    spans = [(m.group(), m.end()) for m in re.finditer(r"\S+", " " + header[1:])]
    return [(name, spans[i - 1][1] if i else 0, end) for i, (name, end) in enumerate(spans)]


def _field_problem(line: str, columns, needed=REQUIRED_WEATHER, text=(), no_missing=()) -> str | None:
    """What is wrong with a table line's fields: a ``needed`` one blank (or -99 where ``no_missing``),
    a number column (all but ``text``) not one number."""
    for name, a, b in columns:
        tokens = line[a:b].split()
        if not tokens:
            if name in needed:
                return f"has no {name} value (the line is cut short or garbled)"
            continue
        if len(tokens) > 1 or (name not in text and not _is_number(tokens[0])):
            return f"has {line[a:b].strip()!r} where {name} (columns {a + 1}-{b}) should be one number"
        if name in no_missing and float(tokens[0].replace("d", "e").replace("D", "e")) <= -99:
            return f"has {name} missing (-99), which ends DSSAT's season"
    return None


def _read_weather(path: Path) -> WeatherScan:
    dates, numbers, problems = [], [], []
    columns, station = None, None
    for n, line in enumerate(_lines(path), 1):
        if _blank(line) or line.startswith("*"):
            continue
        if line.startswith("@"):
            names = line[1:].split()
            if "DATE" in names[:1]:
                lacking = [c for c in REQUIRED_WEATHER if c not in names]
                if lacking:
                    raise _error(path, n, f"the @DATE header has no {', '.join(lacking)} column")
                columns = _columns(line)[1:]  # the date is read from columns 1-5 (or 1-7)
            station = names if names[:1] == ["INSI"] else None
            continue
        if station is not None:  # the station line: LAT, LONG, ELEV, TAV, AMP, ... are numbers
            bad = [name for name, tok in zip(station[1:], line.split()[1:], strict=False) if not _is_number(tok)]
            if bad or len(line.split()) < min(len(station), 3):
                raise _error(path, n, f"the station line's {', '.join(bad) or 'LAT and LONG'} are not numbers")
            station = None
            continue
        if columns is None:
            continue
        code = re.match(r"\d+", line)
        date = parse_date(code.group()) if code else None
        if date is None:
            raise _error(path, n, f"{line[:24].strip()!r} is not a weather record (a record starts with its "
                         "date, YYDDD, then the @DATE header's columns)")
        if dates and date <= dates[-1]:
            raise _error(path, n, f"the record of {date} comes after that of {dates[-1]} (line {numbers[-1]}): "
                         "records must be in order, one per day")
        dates.append(date)
        numbers.append(n)
        problems.append(_field_problem(line, columns, no_missing=REQUIRED_WEATHER))
    if columns is None:
        raise _error(path, None, "no @DATE header line, so no weather records")
    if not dates:
        raise _error(path, None, "no weather records after the @DATE header")
    return WeatherScan(dates, numbers, problems)


def weather_scan(path: Path) -> WeatherScan:
    """The records of a weather file (cached); raises DataFileError for damage DSSAT stops on anywhere."""
    return _scan("weather", path, _read_weather)


def weather_window(start: dt.date) -> tuple[dt.date, dt.date]:
    """The days a season from ``start`` needs weather for: a generous harvest window, within its year."""
    return start, min(start + dt.timedelta(days=SEASON_WEATHER_DAYS), dt.date(start.year, 12, 31))


def check_weather(path: Path, first: dt.date, last: dt.date) -> None:
    """Raise DataFileError unless the file has a sound record for every day ``first``..``last``."""
    if _once("weather", path, first, last):
        return
    scan = weather_scan(path)
    dates = scan.dates
    need = f"the season needs every day from {first} to {last}"
    if dates[0] > first:
        raise _error(path, scan.lines[0], f"weather starts on {dates[0]} but {need}")
    i, day = bisect.bisect_left(dates, first), first
    while day <= last:
        if i == len(dates):
            raise _error(path, scan.lines[-1] + 1, f"weather ends on {dates[-1]} but the season needs days to {last}")
        if dates[i] != day:
            gap = f"{day}" if dates[i] - day == dt.timedelta(days=1) else f"{day} to {dates[i] - dt.timedelta(days=1)}"
            raise _error(path, scan.lines[i], f"no weather record for {gap} (this line's {dates[i]} follows "
                         f"{dates[i - 1]} on line {scan.lines[i - 1]}), but {need}")
        if scan.problems[i]:
            raise _error(path, scan.lines[i], f"the record of {day} {scan.problems[i]}")
        i, day = i + 1, day + dt.timedelta(days=1)
    _passed("weather", path, first, last)


# -- soil -------------------------------------------------------------------------------------------
@dataclass(frozen=True)
class _Fault:
    line: int
    problem: str
    certain: bool = True  # False: DSSAT's public data has such lines too (said as a warning elsewhere)


def _soil_profile_fault(lines: list[tuple[int, str]]) -> _Fault | None:
    """The first fault of one profile (its header line first), or None."""
    n0, head = lines[0]
    depth_text = head[31:36].strip()  # DSSAT reads the header as (1X,A10,2X,A11,1X,A5,1X,F5.0,1X,A50)
    depth = float(depth_text) if _is_number(depth_text) else None
    tables: list[tuple[int, str, list[tuple[int, str]]]] = []
    for n, line in lines[1:]:
        if line.startswith("@"):
            tables.append((n, line, []))
        elif tables and not _blank(line):
            tables[-1][2].append((n, line.split("!")[0]))
    layers = [t for t in tables if t[1][1:].split()[:1] == ["SLB"]]
    if not layers or not layers[0][2]:
        return _Fault(n0, "the profile has no soil layers (no @  SLB table with rows)")
    first_depths = None
    for hn, header, rows in layers:
        depths, columns = [], _columns(header)
        for n, line in rows:
            problem = _field_problem(line, columns, needed=_SOIL_NEEDED, text=("SLMH",))
            if problem:
                return _Fault(n, f"the layer line {problem}")
            top = float(line[: columns[0][2]])
            if depths and top <= depths[-1]:
                return _Fault(n, f"layer depth {top:g} cm is not below the layer above ({depths[-1]:g} cm)")
            depths.append(top)
        if first_depths is None:
            first_depths = depths
        elif depths != first_depths:
            return _Fault(hn, f"this layer table lists {len(depths)} layers to {depths[-1]:g} cm, the first "
                          f"(line {layers[0][0]}) {len(first_depths)} to {first_depths[-1]:g} cm: a layer line may be "
                          "missing", certain=False)
    if depth is not None and depth > first_depths[-1]:
        return _Fault(layers[0][2][-1][0], f"the deepest layer ends at {first_depths[-1]:g} cm but the profile "
                      f"header (line {n0}) says {depth:g} cm: a layer line may be missing", certain=False)
    return None


def _read_soil(path: Path) -> dict[str, list[tuple[int, str]]]:
    profiles: dict[str, list[tuple[int, str]]] = {}
    current = None
    for n, line in enumerate(_lines(path), 1):
        if line.startswith("*"):
            pid = line[1:].split(maxsplit=1)[0] if line[1:].strip() else ""
            # the file's title line is no profile; of a profile ID given twice DSSAT reads the first
            current = None if pid.upper().startswith("SOILS") or pid in profiles else profiles.setdefault(pid, [])
            if current is not None:
                current.append((n, line))
        elif current is not None:
            current.append((n, line))
    return profiles  # each profile's lines, checked when a site asks for it


def check_soil(path: Path, profiles: tuple[str, ...]) -> None:
    """Raise DataFileError unless each profile is in the soil file with complete, numeric layers.

    A profile whose layers end above the depth its header gives is an error in a file lmag pins (its
    public copy has no such profile), a DataFileWarning elsewhere (DSSAT's public data has some).
    """
    if _once("soil", path, profiles):
        return
    found = _scan("soil", path, _read_soil)
    for pid in profiles:
        if pid not in found:
            raise _error(path, None, f"no soil profile *{pid}, which the experiment's *FIELDS names")
        fault = _soil_profile_fault(found[pid])
        if fault is None:
            continue
        if fault.certain or _public_name(path) is not None:
            raise _error(path, fault.line, f"soil profile {pid}: {fault.problem}")
        warnings.warn(f"{path} line {fault.line}: soil profile {pid}: {fault.problem}; {fix(path)}",
                      DataFileWarning, stacklevel=3)
    _passed("soil", path, profiles)
