"""The one schema of observation variables: names, meaning, unit, DSSAT source and normalisation range.

Names follow Gym-DSSAT's 'all' mode (which follows CERES-Maize's Fortran names). Everything that needs
to know about a variable (the parser, the environment's observation space, the normaliser, the text
encoders, environment.md) reads it from here, so nothing indexes a state by position: a new variable is
one entry in ``VARIABLES`` (the parser reads its ``output`` column and applies its ``conversion``).
"""

from __future__ import annotations

import re
from dataclasses import dataclass
from enum import Enum

import numpy as np

LAYER = "{layer}"  # in a per-layer column name, the layer number (SW{layer}D: SW1D, SW2D, ...)


class Conversion(Enum):
    """How the parser turns a daily DSSAT column into a variable; the value is how the docs say it."""

    AS_IS = "{column}"
    ZERO_BEFORE_PLANTING = "{column} (0 before planting)"
    ONE_MINUS = "1 - {column}"  # a stress factor from DSSAT's stress column; 1 (no stress) before planting
    M_TO_CM = "{column} × 100"
    DAILY = "Δ{column}"  # the day's change of a cumulative column
    STAGE = "growth-stage table ({column}; 10 maps to 6)"  # OVERVIEW.OUT's stage events, not a daily column


@dataclass(frozen=True)
class Variable:
    """One observation variable.

    ``output`` is the DSSAT output file and column it is read from, ``conversion`` what the parser
    does with that column. ``low``/``high`` bound the normalisation range in physical units: the
    normaliser maps [low, high] affinely onto the integers 0..300 (one WordPiece token each).
    """

    name: str
    description: str
    unit: str
    output: tuple[str, str]  # (DSSAT output file, column); per-layer columns name the layer LAYER
    low: float
    high: float
    conversion: Conversion = Conversion.AS_IS
    per_layer: bool = False  # one value per soil layer (sw)
    in_state: bool = True  # part of the paper's 'all'-mode state (the 25 values for Florida)

    @property
    def display_unit(self) -> str:
        """The unit as shown after a number: empty for dimensionless values and codes."""
        return "" if self.unit in ("-", "code") else self.unit

    @property
    def resolution(self) -> float:
        """Physical size of one normalised step (``(high - low) / 300``)."""
        return (self.high - self.low) / NORMALISED_MAX

    @property
    def source(self) -> str:
        """File and column for the docs, with the conversion applied (e.g. ``PlantGro.OUT 1 - NSTD``)."""
        file, column = self.output
        if self.per_layer:
            column = f"{column.replace(LAYER, '1')}..{column.replace(LAYER, 'n')}"
        return f"{file} {self.conversion.value.format(column=column)}"

    def columns(self, header: list[str]) -> list[str]:
        """The columns this variable reads from a file whose table header is ``header`` (one per layer)."""
        column = self.output[1]
        if not self.per_layer:
            return [column]
        pattern = re.compile(re.escape(column).replace(re.escape(LAYER), r"\d+"))
        return [c for c in header if pattern.fullmatch(c)]


NORMALISED_MAX = 300

# Order is the paper's state order (Gym-DSSAT's alphabetical 'all' mode); sw expands to one value per layer.
VARIABLES: tuple[Variable, ...] = (
    Variable("cumsumfert", "cumulative nitrogen fertilizer applied", "kg N/ha", ("SoilNi.OUT", "NAPC"), 0, 12000),
    Variable(
        "dap", "days after planting", "d", ("PlantGro.OUT", "DAP"), 0, 300,
        conversion=Conversion.ZERO_BEFORE_PLANTING,
    ),
    Variable("dtt", "growing degree days of the day", "°C·d", ("PlantGro.OUT", "DTTD"), 0, 30),
    Variable("ep", "actual plant transpiration of the day", "mm/d", ("ET.OUT", "EPAA"), 0, 15),
    Variable("grnwt", "grain weight (dry)", "kg/ha", ("PlantGro.OUT", "GWAD"), 0, 15000),
    Variable(
        "istage",
        "CERES-Maize stage: 7 pre-sowing, 8 sowing-germination, 9 germination-emergence, "
        "1 emergence-end juvenile, 2 end juvenile-floral initiation, 3 floral initiation-silking, "
        "4 silking-beginning of grain fill, 5 grain fill, 6 end of grain fill-harvest",
        "code",
        ("OVERVIEW.OUT", "RSTG"),
        0,
        300,
        conversion=Conversion.STAGE,
    ),
    Variable(
        "nstres", "nitrogen stress factor (1 = no stress)", "-", ("PlantGro.OUT", "NSTD"), 0, 1,
        conversion=Conversion.ONE_MINUS,
    ),
    Variable("rtdep", "root depth", "cm", ("PlantGro.OUT", "RDPD"), 0, 300, conversion=Conversion.M_TO_CM),
    Variable("srad", "solar radiation", "MJ/m²/d", ("Weather.OUT", "SRAD"), 0, 40),
    Variable(
        "sw", "volumetric soil water content of each layer", "cm³/cm³", ("SoilWat.OUT", f"SW{LAYER}D"), 0, 0.6,
        per_layer=True,
    ),
    Variable(
        "swfac", "soil water stress factor (1 = no stress)", "-", ("PlantGro.OUT", "WSPD"), 0, 1,
        conversion=Conversion.ONE_MINUS,
    ),
    Variable("tmax", "maximum air temperature", "°C", ("Weather.OUT", "TMXD"), -20, 50),
    Variable("topwt", "above-ground biomass (dry)", "kg/ha", ("PlantGro.OUT", "CWAD"), 0, 30000),
    Variable("totir", "cumulative irrigation", "mm", ("SoilWat.OUT", "IRRC"), 0, 1800),
    Variable("vstage", "vegetative stage (leaf number)", "leaves", ("PlantGro.OUT", "L#SD"), 0, 30),
    Variable("wtdep", "water table depth", "cm", ("SoilWat.OUT", "DTWT"), 0, 300),
    Variable("xlai", "leaf area index", "m²/m²", ("PlantGro.OUT", "LAID"), 0, 10),
    # Beyond the paper's state: weather, leaching, runoff and uptake, for rewards, plots and partial encoders.
    Variable("rain", "rainfall of the day", "mm/d", ("Weather.OUT", "PRED"), 0, 200, in_state=False),
    Variable("tmin", "minimum air temperature", "°C", ("Weather.OUT", "TMND"), -30, 40, in_state=False),
    Variable("cleach", "cumulative nitrate leaching", "kg N/ha", ("SoilNi.OUT", "NLCC"), 0, 600, in_state=False),
    Variable(
        "tleachd", "nitrate leached on the day", "kg N/ha/d", ("SoilNi.OUT", "NLCC"), 0, 60,
        conversion=Conversion.DAILY, in_state=False,
    ),
    Variable(
        "runoff", "surface runoff of the day", "mm/d", ("SoilWat.OUT", "ROFC"), 0, 150,
        conversion=Conversion.DAILY, in_state=False,
    ),
    Variable("nupt", "cumulative plant nitrogen uptake", "kg N/ha", ("PlantN.OUT", "NUPC"), 0, 600, in_state=False),
)

BY_NAME: dict[str, Variable] = {v.name: v for v in VARIABLES}
STATE_VARIABLES: tuple[str, ...] = tuple(v.name for v in VARIABLES if v.in_state)
ALL_VARIABLES: tuple[str, ...] = tuple(v.name for v in VARIABLES)
SCALAR_SHAPE = (1,)  # a scalar variable's observation: a 1-D array of one value (1-D Boxes suit SB3, RLlib)


def variable(name: str) -> Variable:
    """The schema entry of ``name``; raises KeyError naming the known variables."""
    try:
        return BY_NAME[name]
    except KeyError:
        raise KeyError(f"unknown observation variable {name!r}; known: {', '.join(ALL_VARIABLES)}") from None


def value_shape(name: str, n_layers: int) -> tuple[int, ...]:
    """Shape of ``name`` in an observation: one value per soil layer, or ``SCALAR_SHAPE``."""
    return (n_layers,) if variable(name).per_layer else SCALAR_SHAPE


def scalar(obs, name: str) -> float:
    """The value of the scalar variable ``name`` in the observation dict ``obs``, as a float.

    Reads a shape-(1,) array (what the environment returns), a 0-d array or a number alike. ``float()`` of
    a 1-D array is deprecated since NumPy 1.25 and a TypeError from 2.4, so code reads one value here.
    """
    if variable(name).per_layer:
        raise ValueError(f"{name!r} has one value per soil layer, not one value")
    return float(np.asarray(obs[name]).item())


def flat_names(n_layers: int, names: tuple[str, ...] = STATE_VARIABLES) -> tuple[str, ...]:
    """Names of the flattened state, per-layer variables expanded (``sw1`` .. ``swN``).

    Florida has 9 soil layers, so the paper's state has 16 + 9 = 25 values; Zaragoza has 7 (23 values).
    """
    out: list[str] = []
    for name in names:
        if variable(name).per_layer:
            out.extend(f"{name}{i + 1}" for i in range(n_layers))
        else:
            out.append(name)
    return tuple(out)


def flatten(obs, names: tuple[str, ...] = STATE_VARIABLES, n_layers: int | None = None) -> np.ndarray:
    """Physical values of ``names`` in the observation dict ``obs`` as one float64 vector, per-layer expanded.

    The order is that of ``flat_names(n_layers, names)``. ``n_layers`` defaults to the observation's own
    layer count; when given, an observation with another count raises ValueError. Scalars may be shape-(1,)
    arrays (as observed), 0-d arrays or numbers.
    """
    parts: list[np.ndarray] = []
    for name in names:
        var = variable(name)
        if name not in obs:
            raise KeyError(f"observation has no variable {name!r}; it has: {', '.join(obs)}")
        value = np.asarray(obs[name], dtype=np.float64).reshape(-1)
        if var.per_layer:
            if n_layers is not None and value.size != n_layers:
                raise ValueError(f"{name!r} has {value.size} soil layers, expected {n_layers}")
        elif value.size != 1:
            raise ValueError(f"{name!r} is a scalar variable but has {value.size} values")
        parts.append(value)
    return np.concatenate(parts) if parts else np.empty(0)


def bounds(n_layers: int, names: tuple[str, ...] = STATE_VARIABLES) -> tuple[np.ndarray, np.ndarray]:
    """Normalisation ranges (low, high) of the flattened state, in :func:`flat_names` order."""
    lows: list[float] = []
    highs: list[float] = []
    for name in names:
        var = variable(name)
        repeat = n_layers if var.per_layer else 1
        lows += [var.low] * repeat
        highs += [var.high] * repeat
    return np.asarray(lows, dtype=np.float64), np.asarray(highs, dtype=np.float64)


def fmt_number(x: float) -> str:
    return f"{x:.4g}"


def observation_table() -> str:
    rows = [
        "| name | description | unit | DSSAT source (file, column) | normalisation range | one step |",
        "|---|---|---|---|---|---|",
    ]
    for v in VARIABLES:
        name = f"{v.name}1..{v.name}N" if v.per_layer else v.name
        state = "" if v.in_state else " *(extra)*"
        rows.append(
            f"| `{name}`{state} | {v.description} | {v.unit} | {v.source} | "
            f"[{fmt_number(v.low)}, {fmt_number(v.high)}] | {fmt_number(v.resolution)} {v.unit} |"
        )
    return "\n".join(rows)
