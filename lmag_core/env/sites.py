"""Sites are data: a small JSON spec per site (``lmag_core/sites/*.json``) naming DSSAT's files.

A site spec names the experiment (FileX) and treatment whose cultivar, field, soil, initial
conditions and planting are used, the weather of each weather mode and how nitrogen and water are
applied. The experiment's own fertilizer and irrigation schedules are replaced by the agent's.
"""

from __future__ import annotations

import datetime as dt
import json
import re
import warnings
from dataclasses import dataclass, field
from importlib import resources
from pathlib import Path

from lmag_core.dssat import checks, embedded, input_checks
from lmag_core.dssat.data import data_roots, find_data_file
from lmag_core.dssat.filex import Experiment, RunControls, parse_yyddd, yyddd
from lmag_core.env.baselines import BASELINES
from lmag_core.errors import DataFileError, DataFileWarning, UnknownSiteError

WEATHER_MODES = ("fixed", "historical", "generated")


@dataclass(frozen=True)
class Site:
    """One site spec; see ``lmag_core/sites/*.json``."""

    name: str
    description: str
    treatment: int
    weather_station: str
    weather_modes: tuple[str, ...]
    default_weather: str
    fertilizer: dict
    irrigation: dict
    baseline: str
    # The policy that plays the demonstration seasons (see agents/demonstrations.py); None in a spec: the baseline.
    demonstrator: str | None = None
    experiment: str | None = None
    soil: str | None = None
    weather_file: str | None = None
    climate_file: str | None = None
    embedded: bool = False
    figures: dict = field(default_factory=dict, repr=False)

    def __post_init__(self) -> None:
        object.__setattr__(self, "demonstrator", self.demonstrator or self.baseline)  # resolved once, here

    @classmethod
    def from_dict(cls, d: dict) -> Site:
        known = set(cls.__dataclass_fields__)
        unknown = set(d) - known
        if unknown:
            raise ValueError(f"site spec {d.get('name')!r} has unknown keys {sorted(unknown)}")
        for key in ("baseline", "demonstrator"):
            if d.get(key) is not None and d[key] not in BASELINES:
                raise ValueError(f"site spec {d.get('name')!r} names an unknown {key} {d[key]!r}; "
                                 f"baselines: {', '.join(BASELINES)}")
        d = dict(d)
        d["weather_modes"] = tuple(d["weather_modes"])
        return cls(**d)

    # -- inputs (each file is checked as it is loaded: see ``checks``) ---------------------------
    def load_experiment(self) -> Experiment:
        if self.embedded:
            return Experiment.parse(embedded.experiment_text(self.figures))
        path = find_data_file(self.experiment)
        input_checks.check_experiment(path, self.treatment)
        return Experiment.parse(path.read_text(errors="replace"))

    def soil_input(self, profiles: tuple[str, ...] = ()) -> dict[str, str | Path]:
        """The soil file; with ``profiles`` only those profiles (DSSAT scans the file up to the profile)."""
        if self.embedded:
            return {"SOIL.SOL": embedded.soil_text(self.figures["soil"])}
        path = find_data_file(self.soil)
        checks.check_soil(path, profiles)
        text = extract_profiles(path.read_text(errors="replace"), profiles) if profiles else None
        return {path.name: text or path}

    def climate_input(self) -> dict[str, str | Path]:
        if self.embedded:
            return {f"{self.weather_station}.CLI": embedded.climate_text(self.figures["climate"])}
        if not self.climate_file:
            raise ValueError(f"site {self.name!r} has no climate file, so no generated weather")
        path = find_data_file(self.climate_file)
        input_checks.check_climate(path)
        return {path.name: path}

    def historical_years(self, first_doy: int = 1, last_doy: int = 300) -> list[int]:
        """Years whose weather file ``{station}{yy}01.WTH`` has a record for each day ``first_doy``..``last_doy``.

        A file that does not is left out: silently if it is a partial year as DSSAT's public data has
        them, with a DataFileWarning if it is damaged or differs from DSSAT's public copy. The days a
        drawn season needs are checked in full when it is set up (``season_setup``).
        """
        years = set()
        pattern = re.compile(rf"^{self.weather_station}(\d\d)01\.WTH$", re.IGNORECASE)
        for root in data_roots():
            folder = root / "Weather"
            if folder.is_dir():
                for p in folder.iterdir():
                    m = pattern.match(p.name)
                    if m and _covers(p, first_doy, last_doy):
                        years.add(parse_yyddd(m.group(1) + "001").year)
        return sorted(years)

    def weather_path(self, year: int) -> Path:
        return find_data_file(f"Weather/{self.weather_station}{year % 100:02d}01.WTH")


def extract_profiles(text: str, profiles: tuple[str, ...]) -> str | None:
    """The soil file's header and only the named profiles; None if one is not in the file."""
    lines = text.splitlines()
    out = [lines[0]] if lines and lines[0].startswith("*SOILS") else []
    keep, found = False, set()
    for line in lines:
        if line.startswith("*"):
            pid = line[1:].split(maxsplit=1)[0] if line[1:].strip() else ""
            keep = pid in profiles
            if keep:
                found.add(pid)
                out.append("")
        if keep:
            out.append(line)
    return "\n".join(out) + "\n" if found == set(profiles) else None


def _covers(path: Path, first_doy: int, last_doy: int) -> bool:
    """Whether a one-year weather file has a record for every day in first_doy..last_doy (warns why not
    when the file is damaged or is not DSSAT's public copy)."""
    try:
        scan = checks.weather_scan(path)
        if scan.covers(first_doy, last_doy):
            return True
        day = next(d for d in range(first_doy, last_doy + 1) if d not in scan.days_of_year)
        why = f"{path} has no record for day {day} of the year (its records run {scan.dates[0]} to {scan.dates[-1]})"
        if not checks.differs_from_public(path):
            return False  # a partial year of DSSAT's public data
        why += f" and differs from DSSAT's public copy; {checks.fix(path)}"
    except DataFileError as e:
        why = str(e)
    warnings.warn(f"historical weather leaves this year out: {why}", DataFileWarning, stacklevel=3)
    return False


SITES_PACKAGE = "lmag_core.sites"


def available_sites() -> list[str]:
    return sorted(p.name[:-5] for p in resources.files(SITES_PACKAGE).iterdir() if p.name.endswith(".json"))


def get_site(site: str | Site | dict) -> Site:
    """A registered site by name (``florida``, ``florida-1982``, ``zaragoza-1995``), a spec dict, or a Site."""
    if isinstance(site, Site):
        return site
    if isinstance(site, dict):
        return Site.from_dict(site)
    names = available_sites()
    if site not in names:
        raise UnknownSiteError(f"unknown site {site!r}; available: {', '.join(names)}")
    text = resources.files(SITES_PACKAGE).joinpath(f"{site}.json").read_text()
    return Site.from_dict(json.loads(text))


def shift_year(exp: Experiment, years: int) -> Experiment:
    """The experiment with its initial-condition and planting dates moved by ``years`` years."""

    def move(code: str) -> str:
        d = parse_yyddd(code)
        return yyddd(d.replace(year=d.year + years))

    def retoken(line: str, which: list[int]) -> str:
        spans = [m.span() for m in re.finditer(r"\S+", line)]
        chars = list(line)
        for i in which:
            if i < len(spans):
                a, b = spans[i]
                tok = line[a:b]
                if re.fullmatch(r"\d{5}", tok):
                    chars[a:b] = list(move(tok))
        return "".join(chars)

    sections = {}
    for name, lines in exp.sections.items():
        if name.startswith("INITIAL CONDITIONS"):
            # the level line is "N  PCR ICDAT ...": a crop code, then the date
            lines = [retoken(ln, [2]) if re.match(r"^\s*\d+\s+[A-Z]{2}\s+\d{5}", ln) else ln for ln in lines]
        elif name.startswith("PLANTING"):
            lines = [retoken(ln, [1, 2]) if re.match(r"^\s*\d+\s+\d{5}", ln) else ln for ln in lines]
        sections[name] = lines
    return Experiment(exp.header, sections)


@dataclass
class SeasonSetup:
    """Everything one season's runs need: the experiment, input files and run controls."""

    experiment: Experiment
    treatment: int
    inputs: dict[str, str | Path]
    controls: RunControls
    weather: str
    year: int


def season_setup(site: Site, weather: str, start_offset_days: int, year: int | None, seed: int) -> SeasonSetup:
    """The inputs of one season of ``site`` under a weather mode (``fixed``, ``historical``, ``generated``)."""
    if weather not in site.weather_modes:
        raise ValueError(
            f"site {site.name!r} offers weather modes {list(site.weather_modes)}, not {weather!r}"
        )
    exp = site.load_experiment()
    inputs = site.soil_input(exp.soil_ids())
    sdate = exp.simulation_option("GE", "SDATE")
    ic = exp.section("INITIAL CONDITIONS")
    ic_date = next(
        parse_yyddd(ln.split()[2]) for ln in ic[1] if re.match(r"^\s*\d+\s+[A-Z]{2}\s+\d{5}", ln)
    ) if ic else None
    start = parse_yyddd(sdate) if sdate else ic_date
    base_year = start.year
    kind = "M"
    if weather == "fixed":
        path = find_data_file(site.weather_file)
        year = base_year
    elif weather == "historical":
        if year is None:
            raise ValueError("historical weather needs a year")
        exp = shift_year(exp, year - base_year)
        start = start.replace(year=year)
        path = site.weather_path(year)
    else:  # generated by DSSAT's WGEN from the climate file; RSEED makes it reproducible
        inputs.update(site.climate_input())
        kind = "W"
        year = base_year
    start = start - dt.timedelta(days=start_offset_days)
    if kind == "M":
        checks.check_weather(path, *checks.weather_window(start))
        inputs[path.name] = path
    controls = RunControls(
        start=start,
        weather=kind,
        seed=seed,
        fertilizer_code=site.fertilizer["code"],
        fertilizer_method=site.fertilizer["method"],
        fertilizer_depth_cm=site.fertilizer["depth_cm"],
        irrigation_code=site.irrigation["code"],
    )
    return SeasonSetup(exp, site.treatment, inputs, controls, weather, year)
