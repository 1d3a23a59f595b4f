"""Parsing DSSAT's daily output files into one table of observation variables per day.

What is read, from which file and column, and how it is converted, is the schema's (``variables``):
only those columns are read. Parsing is vectorised (one numpy conversion per file), because each
environment step may parse a whole season.
"""

from __future__ import annotations

import datetime as dt
import re
from collections.abc import Callable
from dataclasses import dataclass, field
from pathlib import Path

import numpy as np

from lmag_core.errors import DSSATRunError
from lmag_core.variables import VARIABLES, Conversion, Variable

SEASON_FILE = "PlantGro.OUT"  # a row per day from planting: the season's length and its planted days
STAGES_FILE = "OVERVIEW.OUT"  # the growth-stage events (maturity, and Conversion.STAGE variables)
MATURITY = 10  # RSTG code of physiological maturity in OVERVIEW.OUT
CROP_FAILURE = re.compile(r"crop failure", re.IGNORECASE)  # DSSAT's line in the stage table when the crop dies
_MONTHS = {m: i + 1 for i, m in enumerate("JAN FEB MAR APR MAY JUN JUL AUG SEP OCT NOV DEC".split())}
_STAGE_LINE = re.compile(r"^\s*(\d{1,2}) ([A-Z]{3})\s+(-?\d+) (.{10})\s.*\s(\d+)\s*$")


def read_daily(path: Path, after_das: int = 0) -> tuple[list[str], np.ndarray]:
    """Columns and values (rows × columns) of a single-run DSSAT daily output file.

    ``after_das`` skips, without converting them, the rows of days DAS <= after_das (daily files list
    consecutive days, so the row of a day is found from the first row's DAS).
    """
    try:
        lines = path.read_text(errors="replace").splitlines()
    except FileNotFoundError:
        raise DSSATRunError(f"DSSAT did not write {path.name}") from None
    start = next((i for i, line in enumerate(lines) if line.startswith("@")), None)
    if start is None:
        raise DSSATRunError(f"{path.name} has no table header (@YEAR ...)")
    columns = lines[start][1:].split()
    body = [line for line in lines[start + 1 :] if line.strip() and not line.startswith(("*", "@", "!"))]
    if after_das > 0 and body:
        das = columns.index("DAS")
        first, last = int(body[0].split()[das]), int(body[-1].split()[das])
        if last - first == len(body) - 1:  # one row per day: skip by position
            body = body[max(0, after_das + 1 - first) :]
    flat = " ".join(body).split()
    if len(flat) != len(body) * len(columns):
        raise DSSATRunError(f"{path.name}: rows do not have {len(columns)} whitespace-separated fields")
    values = np.asarray(flat, dtype=np.float64).reshape(len(body), len(columns)) if body else np.zeros((0, len(columns)))
    return columns, values


def read_stages(path: Path, start: dt.date) -> list[tuple[dt.date, int]]:
    """(date, RSTG code) of each growth-stage event in OVERVIEW.OUT, in order (10 = maturity)."""
    return _stage_table(path, start)[0]


def _stage_table(path: Path, start: dt.date) -> tuple[list[tuple[dt.date, int]], bool]:
    """OVERVIEW.OUT's growth-stage events and whether the table says the crop failed (an undated line,
    e.g. "Crop failure growth program terminated", between the last stage reached and the harvest)."""
    events: list[tuple[dt.date, int]] = []
    failed = False
    if not path.exists():
        raise DSSATRunError(f"DSSAT did not write {path.name}")
    in_table = False
    for line in path.read_text(errors="replace").splitlines():
        if "CROP GROWTH" in line and "BIOMASS" in line:
            in_table = True
            continue
        if in_table:
            m = _STAGE_LINE.match(line)
            if m:
                day, mon, stage = int(m.group(1)), _MONTHS[m.group(2)], int(m.group(5))
                date = dt.date(start.year, mon, day)
                if date < start:
                    date = dt.date(start.year + 1, mon, day)
                events.append((date, stage))
            elif events and not line.strip():
                break
            elif CROP_FAILURE.search(line):
                failed = True
    return events, failed


@dataclass
class SimulatedSeason:
    """Daily observation variables of one DSSAT run, one row per day of simulation (DAS 1, 2, ...)."""

    start: dt.date
    values: dict[str, np.ndarray]  # name → (n_days,) or (n_days, n_layers) for sw
    matured: bool  # physiological maturity was reached (False: forced end date, or crop failure)
    forced_end: dt.date | None = None  # the run was told to stop (harvest) on this date
    raw: dict[str, np.ndarray] | None = None  # columns read, by file, and "planted", a row per DAS (reuse)
    stop_reason: str | None = None  # DSSAT's own words on a season that stopped early, once asked
    # the crop died (OVERVIEW.OUT says "Crop failure"): a run to maturity stops that day, but a run with a
    # forced harvest date keeps the dead crop in the field until then (LAI 0, weights frozen)
    crop_failed: bool = False
    explain: Callable[[], str] | None = field(default=None, repr=False, compare=False)  # the runner's, for those

    @property
    def ended_by_itself(self) -> bool:
        """The run stopped before its forced end date, or had none (maturity, crop failure, DSSAT stopping)."""
        return self.forced_end is None or self.date(self.n_days - 1) < self.forced_end

    @property
    def stopped_early(self) -> bool:
        """The season ended by itself without physiological maturity: no harvest (crop failure, DSSAT stopped)."""
        return not self.matured and self.ended_by_itself

    def why_stopped(self) -> str | None:
        """DSSAT's own words on why a season that stopped early did (None for one that did not); they are
        read when first asked (it may cost a DSSAT run, see ``DSSATRunner``)."""
        if not self.stopped_early:
            return None
        if self.stop_reason is None:
            self.stop_reason = self.explain() if self.explain is not None else "DSSAT gave no reason"
        return self.stop_reason

    @property
    def reusable_days(self) -> int:
        """Leading days another run with the same inputs may copy (all but a forced harvest day)."""
        return self.n_days - 1 if self.forced_end is not None else self.n_days

    @property
    def n_days(self) -> int:
        return len(self.values["dap"])

    def date(self, index: int) -> dt.date:
        return self.start + dt.timedelta(days=index)

    def observation(self, index: int) -> dict[str, np.ndarray]:
        """Day ``index``'s values as fresh float32 arrays: shape (1,) for scalars, (n_layers,) for sw."""
        return {k: np.array(v[index], dtype=np.float32, ndmin=1) for k, v in self.values.items()}


def _by_das(columns: list[str], values: np.ndarray, n_days: int, wanted: list[str]) -> np.ndarray:
    """Columns ``wanted`` on days DAS 1..n_days; days a file does not cover get 0."""
    out = np.full((n_days, len(wanted)), 0.0)
    das = values[:, columns.index("DAS")].astype(int)
    keep = (das >= 1) & (das <= n_days)
    idx = [columns.index(c) for c in wanted]
    out[das[keep] - 1] = values[keep][:, idx]
    return out


# Each conversion of the schema but STAGE (a table of events, read with read_stages), on a daily column.
_CONVERT = {
    Conversion.AS_IS: lambda x, planted: x,
    Conversion.ZERO_BEFORE_PLANTING: lambda x, planted: np.where(planted, x, 0.0),
    Conversion.ONE_MINUS: lambda x, planted: np.where(planted, 1.0 - x, 1.0),
    Conversion.M_TO_CM: lambda x, planted: x * 100.0,
    Conversion.DAILY: lambda x, planted: np.diff(x, prepend=0.0),
}


def _by_file(variables: tuple[Variable, ...]) -> dict[str, list[Variable]]:
    """The daily variables (all but STAGE) by the file they are read from, SEASON_FILE first (it sets the days)."""
    files: dict[str, list[Variable]] = {SEASON_FILE: []}
    for v in variables:
        if v.conversion is not Conversion.STAGE:
            files.setdefault(v.output[0], []).append(v)
    return files


_DAILY_FILES = _by_file(VARIABLES)


def parse_season(
    folder: Path, start: dt.date, forced_end: dt.date | None, reuse: tuple[SimulatedSeason, int] | None = None
) -> SimulatedSeason:
    """Read one run's outputs from ``folder``; the season lasts until the last PlantGro day.

    Every variable of ``variables.VARIABLES`` is read from its output file and column and converted as
    the schema says. ``reuse=(previous, days)``: the first ``days`` days are known to equal ``previous``
    (a run with the same inputs and the same management before them), so only the later rows are converted.
    """
    keep = 0
    if reuse is not None:
        previous, days = reuse
        keep = max(0, min(days, previous.reusable_days)) if previous.raw is not None else 0
    pg_cols, pg = read_daily(folder / SEASON_FILE, after_das=keep)
    if len(pg) == 0 and keep:  # no day after the copied ones: read them all, to know where the season ended
        keep = 0
        pg_cols, pg = read_daily(folder / SEASON_FILE)
    if len(pg) == 0:
        raise DSSATRunError(f"{SEASON_FILE} is empty: the crop was never planted")
    n_days = int(pg[-1, pg_cols.index("DAS")])
    raw: dict[str, np.ndarray] = {}  # by file: its columns the schema reads, one row per DAS
    index: dict[str, list[int]] = {}  # by variable: its columns in raw[its file]
    planted = np.zeros(n_days, dtype=bool)
    planted[pg[:, pg_cols.index("DAS")].astype(int) - 1] = True
    for name, variables in _DAILY_FILES.items():
        cols, vals = (pg_cols, pg) if name == SEASON_FILE else read_daily(folder / name, after_das=keep)
        reads = {v.name: v.columns(cols) for v in variables}
        wanted = list(dict.fromkeys(c for found in reads.values() for c in found))
        raw[name] = _by_das(cols, vals, n_days, wanted)
        index.update({v: [wanted.index(c) for c in found] for v, found in reads.items()})
    if keep:
        for table in raw:
            raw[table][:keep] = previous.raw[table][:keep]
        planted[:keep] = previous.raw["planted"][:keep]
    raw["planted"] = planted

    stage = np.full(n_days, 7.0)  # pre-sowing until the first event says otherwise
    events, crop_failed = _stage_table(folder / STAGES_FILE, start)
    for date, code in events:
        i = (date - start).days
        if 0 <= i < n_days:
            stage[i:] = 6 if code == MATURITY else code  # CERES keeps stage 6 from end of grain fill to harvest

    values = {}
    for v in VARIABLES:
        if v.conversion is Conversion.STAGE:
            values[v.name] = stage
            continue
        x = raw[v.output[0]][:, index[v.name] if v.per_layer else index[v.name][0]]
        values[v.name] = _CONVERT[v.conversion](x, planted)
    maturity = [(date - start).days for date, code in events if code == MATURITY]
    matured = bool(maturity) and maturity[0] < n_days
    if matured and maturity[0] < n_days - 1:
        # A harvest date forced after maturity keeps the crop in the field: the season ends at maturity.
        cut = maturity[0] + 1
        values = {k: v[:cut] for k, v in values.items()}
    return SimulatedSeason(start, values, matured, forced_end, raw, crop_failed=crop_failed)
