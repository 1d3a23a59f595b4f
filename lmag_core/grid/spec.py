"""An experiment grid as data: a TOML file read into typed cells (no Ray, no training here).

A grid is named by a path to its ``.toml``, or by a name: ``experiments/<name>.toml`` in the current folder (a
user's own grids), else the grids lmag ships (``lmag_core/grid/grids/``: the paper's tables, the ablations and
the tiny test grid).

A grid file names a description, the seeds, the settings every cell shares (``[training]``), the axes whose
product makes the cells (``[axes]``) and how each cell's agent is evaluated (``[evaluation]``)::

    description = "MLP and LM under RF1 on Florida 1982"
    seeds = [0, 1]

    [training]              # every cell: DQNConfig.for_agent(agent, recipe, **the other keys)
    recipe = "lab"
    episodes = 500          # the cell's budget in training seasons
    minutes = 60.0          # optional: a time cap too (training wall clock, over all sessions)
    num_cpus = 1            # Ray CPUs the cell's task asks for (give n_envs)
    torch_threads = 1

    [axes]
    site = ["florida-1982"]             # shorthand: a DQNConfig field and its values (named by the values)
    reward = ["RF1"]

    [axes.agent]                        # named values: each a dict of the same keys as [training]
    mlp = { agent = "mlp" }
    lm-random = { agent = "lm", lm = { encoder = "random-distilbert" } }

    [evaluation]            # greedy, the best checkpoint, on the site's default weather
    episodes = 1

A cell's keys are ``[training]``, then each axis value's in axis order (nested tables such as ``lm`` are
merged), then its seed; they are DQNConfig fields plus ``minutes`` and ``num_cpus``. ``agent`` and
``recipe`` pick the recipe's values (:mod:`lmag_core.agents.recipes`) before the other keys apply. A cell's id
joins its value names and seed: ``florida-1982__RF1__mlp__seed0``. Every cell's DQNConfig is built when the
file is read, so a bad key or value is refused before anything runs, naming the file, the place and the fix.
"""

from __future__ import annotations

import dataclasses
import itertools
import re
import tomllib
from dataclasses import dataclass, field
from pathlib import Path

from lmag_core.agents.dqn import DQNConfig
from lmag_core.config import JSONConfig
from lmag_core.errors import ConfigError
from lmag_core.training.runs import POINTERS

SHIPPED_GRIDS = Path(__file__).resolve().parent / "grids"  # package data
USER_GRIDS = "experiments"  # a folder of grids, relative to the current folder
CELL_KEYS = {"minutes": float, "num_cpus": float}  # a cell's keys that are not DQNConfig fields
CONFIG_KEYS = frozenset(f.name for f in dataclasses.fields(DQNConfig)) - {"seed", "format_version"}
NAME = re.compile(r"[A-Za-z0-9][A-Za-z0-9.+-]*")  # a value's name: part of a cell id and a folder name


@dataclass
class Evaluation(JSONConfig):
    """How a cell's trained agent is scored (lmag_core.evaluation.evaluate, greedy)."""

    episodes: int = 1  # seasons, seeds seed, seed + 1, ...
    seed: int = 0  # seed of the first season
    weather: str | None = None  # None: the site's default weather
    max_episode_steps: int | None = None  # truncate seasons (quick tests); None: to harvest
    checkpoint: str = "best"  # the run's 'best' (greedy score) or 'latest' checkpoint

    def __post_init__(self) -> None:
        if self.episodes < 1:
            raise ConfigError(f"evaluation.episodes must be a positive integer, got {self.episodes}")
        if self.checkpoint not in POINTERS:
            raise ConfigError(f"evaluation.checkpoint must be one of {', '.join(POINTERS)}, not {self.checkpoint!r}")


@dataclass
class GridFile(JSONConfig):
    """The TOML file as written: its four parts, type-checked, unknown keys refused."""

    description: str
    seeds: tuple[int, ...] = (0,)
    training: dict = field(default_factory=dict)
    axes: dict = field(default_factory=dict)
    evaluation: Evaluation = field(default_factory=Evaluation)


@dataclass(frozen=True)
class Cell:
    """One training run of a grid: its id, its axis values, its DQNConfig, its budget and its evaluation."""

    grid: str
    id: str
    values: dict  # axis -> value name, in axis order
    seed: int
    config: DQNConfig  # its episodes: the budget in training seasons
    minutes: float | None  # a time cap as well (training wall clock), or None
    num_cpus: float
    evaluation: Evaluation


@dataclass(frozen=True)
class Grid:
    """A grid file and its cells (the product of its axes and seeds)."""

    name: str  # the file's stem: runs/experiments/<name>/, results/experiments/<name>.csv
    path: Path
    description: str
    seeds: tuple[int, ...]
    axes: tuple[str, ...]
    cells: tuple[Cell, ...]

    def cell(self, cell_id: str) -> Cell:
        for cell in self.cells:
            if cell.id == cell_id:
                return cell
        raise ConfigError(f"grid {self.name} has no cell {cell_id!r}; its cells: {', '.join(self.cell_ids)}")

    @property
    def cell_ids(self) -> tuple[str, ...]:
        return tuple(c.id for c in self.cells)

    @property
    def command(self) -> str:
        """The command that runs this grid (by name when its name finds it)."""
        by_name = _find(self.name)
        return f"lmag experiment run {self.name if by_name and by_name.resolve() == self.path.resolve() else self.path}"


def grid_folders() -> list[Path]:
    """Where a grid's name is looked up, in order: ``./experiments/``, then the grids lmag ships."""
    return [Path.cwd() / USER_GRIDS, SHIPPED_GRIDS]


def grid_names() -> list[str]:
    """Every grid a name finds (``./experiments/`` and the shipped ones)."""
    return sorted({p.stem for folder in grid_folders() for p in folder.glob("*.toml")})


def _find(name: str) -> Path | None:
    return next((f / f"{name}.toml" for f in grid_folders() if (f / f"{name}.toml").is_file()), None)


def grid_path(name_or_path: str | Path) -> Path:
    """A grid's file: a path to a .toml file, or a name (``./experiments/<name>.toml``, else a shipped grid)."""
    text = str(name_or_path)
    known = f"grids: {', '.join(grid_names()) or 'none'}"
    if text.endswith(".toml") or "/" in text or Path(text).is_file():
        path = Path(text)
        if not path.is_file():
            raise ConfigError(f"no grid file {path}; {known}")
        return path
    path = _find(text)
    if path is None:
        raise ConfigError(f"unknown grid {text!r}: {known} (./{USER_GRIDS}/ and the shipped grids; or give the "
                          "path to a .toml file)")
    return path


def load_grid(name_or_path: str | Path) -> Grid:
    """Read a grid file and build every cell's DQNConfig; ConfigError naming the file and the place if bad."""
    path = grid_path(name_or_path)
    try:
        data = tomllib.loads(path.read_text())
    except (OSError, UnicodeDecodeError, tomllib.TOMLDecodeError) as err:
        raise ConfigError(f"{path}: not a readable TOML grid file ({err})") from None
    try:
        spec = GridFile.from_dict(data)
        return _expand(path, spec)
    except ConfigError as err:
        raise ConfigError(f"{path}: {err}") from None


def _expand(path: Path, spec: GridFile) -> Grid:
    if not spec.seeds or len(set(spec.seeds)) != len(spec.seeds):
        raise ConfigError(f"seeds must be a non-empty list of distinct integers, got {list(spec.seeds)}")
    base = _check_keys("[training]", spec.training)
    axes = {name: _axis_values(name, values) for name, values in spec.axes.items()}
    cells = []
    for combination in itertools.product(*(values.items() for values in axes.values())):
        for seed in spec.seeds:
            names = [value_name for value_name, _ in combination]
            cell_id = "__".join([*names, f"seed{seed}"])
            keys = base
            for _, overrides in combination:
                keys = _merge(keys, overrides)
            cells.append(_cell(path.stem, cell_id, dict(zip(axes, names, strict=True)), seed, keys, spec.evaluation))
    return Grid(path.stem, path, spec.description, tuple(spec.seeds), tuple(axes), tuple(cells))


def _axis_values(axis: str, values: object) -> dict[str, dict]:
    """An axis as {value name: keys}: a table of named dicts, or a list of values of the field ``axis``."""
    where = f"[axes.{axis}]"
    if isinstance(values, list):
        if axis not in CONFIG_KEYS | set(CELL_KEYS):
            raise ConfigError(f"{where}: a list of values needs a DQNConfig field as the axis name, not {axis!r}; "
                              f"name each value instead: [axes.{axis}] name = {{ field = value }}")
        values = {str(v): {axis: v} for v in values}
    if not isinstance(values, dict) or not values:
        raise ConfigError(f"{where} must be a non-empty table of named values or a list, got {values!r}")
    out = {}
    for name, keys in values.items():
        if not NAME.fullmatch(name) or "__" in name:
            raise ConfigError(f"{where}: the value name {name!r} cannot be part of a cell id (letters, digits, "
                              "'.', '+', '-'; no '__'): name it, e.g. [axes.reward] custom = { reward = '...' }")
        if not isinstance(keys, dict):
            raise ConfigError(f"{where} {name} must be a table of DQNConfig fields, got {keys!r}")
        out[name] = _check_keys(f"{where} {name}", keys)
    return out


def _check_keys(where: str, keys: dict) -> dict:
    for key in keys:
        if key == "seed":
            raise ConfigError(f"{where}: 'seed' is set per cell by the grid's seeds list, not here")
        if key not in CONFIG_KEYS and key not in CELL_KEYS:
            raise ConfigError(f"{where}: unknown key {key!r}; a cell takes {', '.join(CELL_KEYS)} and DQNConfig "
                              f"fields: {', '.join(sorted(CONFIG_KEYS))}")
    return keys


def _merge(base: dict, overrides: dict) -> dict:
    """``base`` with ``overrides``; nested tables (``lm``) merged key by key."""
    out = dict(base)
    for key, value in overrides.items():
        out[key] = _merge(out[key], value) if isinstance(value, dict) and isinstance(out.get(key), dict) else value
    return out


def _cell(grid: str, cell_id: str, values: dict, seed: int, keys: dict, evaluation: Evaluation) -> Cell:
    keys = dict(keys)
    try:
        minutes, num_cpus = (keys.pop(k, default) for k, default in (("minutes", None), ("num_cpus", 1)))
        if minutes is not None and (isinstance(minutes, bool) or not isinstance(minutes, int | float)
                                    or not 0 < minutes < float("inf")):
            raise ConfigError(f"minutes (the cell's time cap) must be a positive number or left out, got {minutes!r}")
        if isinstance(num_cpus, bool) or not isinstance(num_cpus, int | float) or num_cpus <= 0:
            raise ConfigError(f"num_cpus must be a positive number, got {num_cpus!r}")
        agent, recipe = keys.pop("agent", DQNConfig.agent), keys.pop("recipe", DQNConfig.recipe)
        extra = {**keys.pop("extra", {}), "experiment": grid, "cell": cell_id}  # the run folder says what made it
        config = DQNConfig.for_agent(agent, recipe, **keys, seed=seed, extra=extra)
    except ConfigError as err:
        raise ConfigError(f"cell {cell_id}: {err}") from None
    return Cell(grid, cell_id, values, seed, config, None if minutes is None else float(minutes), float(num_cpus),
                evaluation)
