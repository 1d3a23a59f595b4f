"""Checks of a site's experiment (FileX) and climate file before DSSAT reads them (the weather and soil
checks, the messages and the per-file cache: :mod:`lmag_core.dssat.checks`)."""

from __future__ import annotations

from pathlib import Path

from lmag_core.dssat.checks import (
    _blank,
    _error,
    _is_number,
    _lines,
    _once,
    _passed,
    _scan,
    parse_date,
)

# A treatment's factor levels whose sections DSSAT reads from the experiment as it is (write_filex
# replaces MI, MF and SM), and the levels the project needs set: a cultivar, a field, a planting.
_LEVEL_SECTIONS = {
    "CU": "CULTIVARS", "FL": "FIELDS", "SA": "SOIL ANALYSIS", "IC": "INITIAL CONDITIONS",
    "MP": "PLANTING DETAILS", "MR": "RESIDUES", "MC": "CHEMICALS", "MT": "TILLAGE",
    "ME": "ENVIRONMENT MODIFICATIONS", "MH": "HARVEST DETAILS",
}
_NEEDED_LEVELS = ("CU", "FL", "MP")
_CONTROL_ROWS = ("GE", "OP", "ME", "MA")  # SIMULATION CONTROLS rows whose options the project keeps
_DATE_COLUMNS = ("PDATE", "EDATE", "ICDAT", "SDATE")
_MONTHLY_TABLES = ("MONTHLY AVERAGES", "WGEN PARAMETERS")  # a climate file's tables of 12 months


# -- experiment (FileX) -----------------------------------------------------------------------------
def _sections(lines: list[str]) -> dict[str, tuple[int, list[tuple[int, str]]]]:
    """Section name -> (its line, [(line, text)] of the section's lines)."""
    sections: dict[str, tuple[int, list[tuple[int, str]]]] = {}
    current = None
    for n, line in enumerate(lines, 1):
        if line.startswith("*"):
            current = sections.setdefault(line[1:].strip(), (n, []))[1]
        elif current is not None and not _blank(line):
            current.append((n, line))
    return sections


def _section(sections: dict, name: str):
    return next(((k, v) for k, v in sections.items() if k.startswith(name)), None)


def _groups(rows: list[tuple[int, str]]) -> list[tuple[int, list[str], list[tuple[int, list[str]]]]]:
    """A section's header groups: (header line, its columns, its data rows as tokens)."""
    groups = []
    for n, line in rows:
        if line.startswith("@"):
            groups.append((n, line[1:].split(), []))
        elif groups:
            groups[-1][2].append((n, line.split()))
    return groups


def _level_problem(name: str, groups: list, level: int) -> tuple[int | None, str] | None:
    """(line, problem) of the first fault in level ``level``'s rows of a section's groups, or None.

    The level needs a row under the section's first kind of header (its main line; for *INITIAL
    CONDITIONS under its layer header too). Each of its rows has the header's values, dates readable.
    """
    if not groups:
        return None, f"*{name} has no header line and rows (the file is cut short or damaged)"
    kinds = list(dict.fromkeys(tuple(columns) for _, columns, _ in groups))
    needed = kinds if name.startswith("INITIAL CONDITIONS") else kinds[:1]
    for kind in needed:
        if not any(tuple(c) == kind and any(t[0] == str(level) for _, t in rows) for _, c, rows in groups):
            hn = next(n for n, c, _ in groups if tuple(c) == kind)
            return hn, f"*{name} has no row for level {level} under its header"
    for hn, columns, rows in groups:
        named = columns[-1].rstrip(".").endswith("NAME")  # a trailing name may be left out
        for n, tokens in rows:
            if tokens[0] != str(level):
                continue
            if len(tokens) < len(columns) - named:
                return n, (f"the *{name} row has {len(tokens)} values but its header (line {hn}) names "
                           f"{len(columns)} columns (the line is cut short or garbled)")
            for col, tok in zip(columns, tokens, strict=False):
                if col in _DATE_COLUMNS and tok != "-99" and parse_date(tok) is None:
                    return n, f"the *{name} row has {tok!r} where {col} should be a date (YYDDD)"
    return None


def _read_experiment(path: Path) -> dict:
    lines = _lines(path)
    sections = _sections(lines)
    treatments = _section(sections, "TREATMENTS")
    if treatments is None:
        raise _error(path, None, "no *TREATMENTS section (the experiment is cut short or damaged)")
    controls = _section(sections, "SIMULATION CONTROLS")
    if controls is None:
        raise _error(path, len(lines), "no *SIMULATION CONTROLS section (the experiment is cut short or damaged)")
    rows, names, header = {}, {}, []
    for n, line in controls[1][1]:
        if line.startswith("@N"):
            header = line.split()[2:]
        elif not line.startswith("@"):
            rows[line[3:5]], names[line[3:5]] = (n, line), header
    lacking = [r for r in _CONTROL_ROWS if r not in rows]
    if lacking:
        raise _error(path, controls[1][0], f"*SIMULATION CONTROLS has no {', '.join(lacking)} row")
    n, line = rows["GE"]
    sdate = dict(zip(names["GE"], line[5:].split(), strict=False)).get("SDATE", "-99")
    if sdate != "-99" and parse_date(sdate) is None:
        raise _error(path, n, f"the simulation start SDATE {sdate!r} is not a date (YYDDD)")
    return {"sections": sections, "treatments": treatments[1]}


def check_experiment(path: Path, treatment: int) -> None:
    """Raise DataFileError unless the experiment has the treatment and every section it uses, complete."""
    if _once("experiment", path, treatment):
        return
    scan = _scan("experiment", path, _read_experiment)
    sections, (tn, trows) = scan["sections"], scan["treatments"]
    header = next((line for _, line in trows if line.startswith("@")), "")
    row = next(((n, line) for n, line in trows if not line.startswith("@") and line[:3].strip().isdigit()
                and int(line[:3]) == treatment), None)
    if row is None:
        raise _error(path, tn, f"*TREATMENTS has no treatment {treatment}")
    n, line = row
    tokens = header.split()
    names = next((tokens[i + 1 :] for i, t in enumerate(tokens) if t.startswith("TNAME")), [])
    levels = line[36:].split()  # the levels start after the name, at column 37 (as Experiment reads them)
    if not names or len(levels) < len(names) or not all(x.isdigit() for x in levels[: len(names)]):
        raise _error(path, n, f"treatment {treatment}'s factor levels ({line[36:].strip()!r}) are not "
                     f"{len(names) or 13} numbers under the header's {' '.join(names) or 'CU FL ... SM'}")
    chosen = dict(zip(names, (int(x) for x in levels), strict=False))
    for code in _NEEDED_LEVELS:
        if chosen.get(code, 0) == 0:
            raise _error(path, n, f"treatment {treatment} has no {_LEVEL_SECTIONS[code]} level ({code} is 0)")
    for code, name in _LEVEL_SECTIONS.items():
        level = chosen.get(code, 0)
        if level == 0:
            continue
        found = _section(sections, name)
        if found is None:
            raise _error(path, n, f"treatment {treatment} uses *{name} level {level}, which the file lacks")
        problem = _level_problem(found[0], _groups(found[1][1]), level)
        if problem is not None:
            raise _error(path, problem[0] or found[1][0], problem[1])
    _passed("experiment", path, treatment)


# -- climate (the weather generator's statistics) ---------------------------------------------------
def _read_climate(path: Path) -> bool:
    sections = _sections(_lines(path))
    for table in _MONTHLY_TABLES:
        found = _section(sections, table)
        if found is None:
            raise _error(path, None, f"no *{table} section, which DSSAT's weather generator needs")
        groups = _groups(found[1][1])
        if not groups:
            raise _error(path, found[1][0], f"*{table} has no header line")
        hn, columns, rows = groups[0]
        for n, tokens in rows:
            if len(tokens) != len(columns) or not all(_is_number(t) for t in tokens):
                raise _error(path, n, f"the *{table} row is not {len(columns)} numbers (the line is cut short or garbled)")
        months = [int(float(t[0])) for _, t in rows]
        if months != list(range(1, 13)):
            if months == list(range(1, len(months) + 1)):  # cut short
                raise _error(path, (rows[-1][0] if rows else hn) + 1,
                             f"*{table} stops after month {len(months)}: it needs a row for each month 1 to 12")
            raise _error(path, hn, f"*{table} does not list the months 1 to 12, one row each")
    return True


def check_climate(path: Path) -> None:
    """Raise DataFileError unless the climate file has its monthly tables, 12 numeric rows each."""
    if _once("climate", path):
        return
    _scan("climate", path, _read_climate)
    _passed("climate", path)
