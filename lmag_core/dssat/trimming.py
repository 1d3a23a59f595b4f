"""Trimmed copies of the files DSSAT reads at every start, with only the rows a run can use.

At every start DSSAT parses its whole CO2 history (800 lines), maize cultivar file (260 lines) and
fertilizer table, every weather record from the simulation start to the end of the file, and scans
DATA.CDE once per summary variable: most of a short run's instructions. The trimmers here keep the
headers and the rows a run reads, so the values DSSAT uses, and so its outputs, are the same.
"""

from __future__ import annotations

import bisect
import datetime as dt
import re
from pathlib import Path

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


def fertilizers_known(filex: str, codes: tuple[str, ...]) -> bool:
    """Every FEnnn code in ``filex`` is one of ``codes`` (a str.find loop: fast)."""
    at = filex.find("FE")
    while at >= 0:
        code = filex[at : at + 5]
        if code[2:].isdigit() and len(code) == 5 and code not in codes:
            return False
        at = filex.find("FE", at + 2)
    return True


def write_trimmed_data(
    home: Path, target: Path, years: tuple[int, int] | None, cultivars: tuple[str, ...], fertilizers: tuple[str, ...]
) -> None:
    """Make ``target`` a copy of DSSAT's standard data folder ``home``: links, but trimmed copies of the
    CO2 history (``years``), cultivar file (``cultivars``), fertilizer table (``fertilizers``) and DATA.CDE."""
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
    target.mkdir()
    folders = {key[0] for key in trimmed if len(key) == 2}
    for entry in home.iterdir():
        if (entry.name,) in trimmed:
            continue
        if entry.name not in folders:
            (target / entry.name).symlink_to(entry)
            continue
        (target / entry.name).mkdir()
        for item in entry.iterdir():
            if (entry.name, item.name) not in trimmed:
                (target / entry.name / item.name).symlink_to(item)
    for key, text in trimmed.items():
        target.joinpath(*key).write_bytes(text.encode("latin-1", errors="replace"))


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
