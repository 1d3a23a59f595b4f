"""Affine normalisation of observations onto the integers 0..300 (one WordPiece token each).

Every variable's schema range [low, high] (``lmag_core.variables``) maps affinely onto [0, 300]; values are
rounded half up and clipped to the range. Clips are counted per flattened value (``sw3``, ``dap``, ...) so a
caller can see which ranges are too narrow; ``clip_report`` checks whole seasons of observations against the
acceptance rule (at most 1% clipped, at least 10 distinct integers per variable).

Observations are dicts ``{name: np.ndarray}``: scalars are shape-(1,) arrays as the environment returns them
(0-d arrays and numbers are read alike) and per-layer variables (``sw``) are 1-d arrays with one value per
soil layer. Nothing is indexed by position: ``flatten`` (the schema's, ``lmag_core.variables.flatten``)
expands variables by name in schema order, so Zaragoza's 7 layers and Florida's 9 layers need no index
arithmetic.
"""

from __future__ import annotations

from collections.abc import Iterable, Mapping, Sequence
from dataclasses import dataclass

import numpy as np

from lmag_core.variables import NORMALISED_MAX, STATE_VARIABLES, bounds, flat_names, flatten, variable

Observation = Mapping[str, np.ndarray]

MIN_DISTINCT_INTEGERS = 10  # acceptance: each variable should take at least this many normalised values
MAX_CLIP_FRACTION = 0.01  # acceptance: at most this share of all values may be clipped


def n_layers_of(obs: Observation, names: Sequence[str] = STATE_VARIABLES) -> int:
    """Number of soil layers in ``obs`` (length of its per-layer variables; 0 if ``names`` has none)."""
    lengths = {np.asarray(obs[n]).size for n in names if variable(n).per_layer and n in obs}
    if len(lengths) > 1:
        raise ValueError(f"per-layer variables disagree on the number of soil layers: {sorted(lengths)}")
    return lengths.pop() if lengths else 0


class Normaliser:
    """Maps observations of the variables ``names`` onto integers 0..300, counting clips.

    ``n_layers`` fixes the number of soil layers (9 Florida, 7 Zaragoza); None takes it from the first
    observation and then holds every later one to it.
    """

    def __init__(self, names: Sequence[str] = STATE_VARIABLES, n_layers: int | None = None) -> None:
        self.names: tuple[str, ...] = tuple(names)
        for name in self.names:
            variable(name)  # raises KeyError for unknown names
        if len(set(self.names)) != len(self.names):
            raise ValueError(f"variable names repeat: {self.names}")
        self.n_layers = n_layers
        self._set_bounds()
        self.reset_clip_counts()

    def _set_bounds(self) -> None:
        if self.n_layers is None:
            self.flat_names: tuple[str, ...] = ()
            return
        self.flat_names = flat_names(self.n_layers, self.names)
        self._low, self._high = bounds(self.n_layers, self.names)

    @property
    def size(self) -> int:
        """Number of values in a flattened observation (25 for Florida's paper state)."""
        if self.n_layers is None:
            raise ValueError("the number of soil layers is not known yet: pass n_layers or normalise once")
        return len(self.flat_names)

    # clip counting -------------------------------------------------------------------------------------
    def reset_clip_counts(self) -> None:
        """Forget all clips and values seen."""
        self.n_observations = 0
        self._clipped_low = np.zeros(len(self.flat_names), dtype=np.int64)
        self._clipped_high = np.zeros(len(self.flat_names), dtype=np.int64)

    @property
    def clip_counts(self) -> dict[str, int]:
        """Clipped values (below low plus above high) per flattened value name since the last reset."""
        return {
            n: int(lo + hi)
            for n, lo, hi in zip(self.flat_names, self._clipped_low, self._clipped_high, strict=True)
        }

    @property
    def clip_counts_by_variable(self) -> dict[str, int]:
        """Clipped values per schema variable (``sw`` sums its layers)."""
        out = dict.fromkeys(self.names, 0)
        for flat, count in self.clip_counts.items():
            out[self._variable_of(flat)] += count
        return out

    def _variable_of(self, flat: str) -> str:
        if flat in self.names:
            return flat
        return next(n for n in self.names if variable(n).per_layer and flat.startswith(n))

    # normalisation --------------------------------------------------------------------------------------
    @property
    def low(self) -> np.ndarray:
        """Each flat value's lower normalisation bound, in its physical unit (known once ``n_layers`` is)."""
        return self._low

    def flatten(self, obs: Observation) -> np.ndarray:
        """Physical values in schema order (float64, length ``size``)."""
        values = flatten(obs, self.names, self.n_layers)
        if self.n_layers is None:
            self.n_layers = n_layers_of(obs, self.names)
            self._set_bounds()
            self.reset_clip_counts()
        return values

    def flatten_batch(self, observations: Iterable[Observation]) -> np.ndarray:
        """Physical values of many observations, shape (N, size)."""
        rows = [self.flatten(obs) for obs in observations]
        return np.stack(rows) if rows else np.empty((0, len(self.flat_names)))

    def normalise_values(self, values: np.ndarray) -> np.ndarray:
        """Integers 0..300 (int64) of physical values shaped (..., size); clips are counted."""
        values = np.asarray(values, dtype=np.float64)
        if values.shape[-1:] != (self.size,):
            raise ValueError(f"expected values of shape (..., {self.size}), got {values.shape}")
        if np.isnan(values).any():
            bad = sorted({self.flat_names[i] for i in np.argwhere(np.isnan(values))[:, -1]})
            raise ValueError(f"NaN in observation values: {', '.join(bad)}")
        scaled = (values - self._low) / (self._high - self._low) * NORMALISED_MAX
        rounded = np.floor(scaled + 0.5)  # round half up: deterministic, unlike banker's rounding
        flat = rounded.reshape(-1, self.size)
        self._clipped_low += (flat < 0).sum(axis=0)
        self._clipped_high += (flat > NORMALISED_MAX).sum(axis=0)
        self.n_observations += flat.shape[0]
        return np.clip(rounded, 0, NORMALISED_MAX).astype(np.int64)

    def normalise(self, obs: Observation) -> np.ndarray:
        """Integers 0..300 of one observation, shape (size,)."""
        return self.normalise_values(self.flatten(obs))

    def normalise_batch(self, observations: Iterable[Observation]) -> np.ndarray:
        """Integers 0..300 of many observations, shape (N, size)."""
        return self.normalise_values(self.flatten_batch(observations))

    def denormalise(self, integers: np.ndarray) -> np.ndarray:
        """Physical value at the centre of each integer's bin (inverse up to one resolution step)."""
        integers = np.asarray(integers, dtype=np.float64)
        return self._low + integers / NORMALISED_MAX * (self._high - self._low)


@dataclass(frozen=True)
class VariableClipRow:
    """Clip statistics of one schema variable over a set of observations."""

    name: str
    n_values: int
    clipped_low: int
    clipped_high: int
    distinct_integers: int
    distinct_physical: int

    @property
    def clip_fraction(self) -> float:
        return (self.clipped_low + self.clipped_high) / max(self.n_values, 1)

    @property
    def exempt(self) -> bool:
        """Physically (nearly) constant at the site, so it cannot take 10 distinct integers."""
        return self.distinct_physical < MIN_DISTINCT_INTEGERS

    @property
    def ok(self) -> bool:
        return self.exempt or self.distinct_integers >= MIN_DISTINCT_INTEGERS


@dataclass(frozen=True)
class ClipReport:
    """Result of ``clip_report``: one row per variable plus the overall clip fraction."""

    rows: tuple[VariableClipRow, ...]

    @property
    def clip_fraction(self) -> float:
        n = sum(r.n_values for r in self.rows)
        return sum(r.clipped_low + r.clipped_high for r in self.rows) / max(n, 1)

    @property
    def passed(self) -> bool:
        """At most 1% of all values clipped and every non-exempt variable on >= 10 distinct integers."""
        return self.clip_fraction <= MAX_CLIP_FRACTION and all(r.ok for r in self.rows)

    def failures(self) -> list[str]:
        """Human-readable reasons the report did not pass (empty when it passed)."""
        out = [f"{r.name}: only {r.distinct_integers} distinct integers" for r in self.rows if not r.ok]
        if self.clip_fraction > MAX_CLIP_FRACTION:
            worst = sorted(self.rows, key=lambda r: -r.clip_fraction)[:3]
            out.append(
                f"{self.clip_fraction:.2%} of values clipped (worst: "
                + ", ".join(f"{r.name} {r.clip_fraction:.1%}" for r in worst)
                + ")"
            )
        return out

    def to_dict(self) -> dict[str, dict[str, float | int | bool]]:
        """``{variable: {statistic: value}}``; ``pandas.DataFrame(report.to_dict()).T`` gives a table."""
        return {
            r.name: {
                "n_values": r.n_values,
                "clipped_low": r.clipped_low,
                "clipped_high": r.clipped_high,
                "clip_fraction": r.clip_fraction,
                "distinct_integers": r.distinct_integers,
                "distinct_physical": r.distinct_physical,
                "exempt": r.exempt,
                "ok": r.ok,
            }
            for r in self.rows
        }


def clip_report(observations: Iterable[Observation], names: Sequence[str] = STATE_VARIABLES) -> ClipReport:
    """Clip and resolution statistics of ``observations`` (e.g. whole seasons) per schema variable.

    A per-layer variable pools all its layers. Variables whose physical values take fewer than 10 distinct
    values (e.g. ``wtdep`` without a water table) are marked exempt from the distinct-integer rule.
    """
    normaliser = Normaliser(names)
    physical = normaliser.flatten_batch(observations)
    if physical.shape[0] == 0:
        raise ValueError("clip_report needs at least one observation")
    integers = normaliser.normalise_values(physical)
    scaled = (physical - normaliser._low) / (normaliser._high - normaliser._low) * NORMALISED_MAX
    rounded = np.floor(scaled + 0.5)
    rows = []
    for name in normaliser.names:
        cols = [i for i, flat in enumerate(normaliser.flat_names) if normaliser._variable_of(flat) == name]
        rows.append(
            VariableClipRow(
                name=name,
                n_values=physical[:, cols].size,
                clipped_low=int((rounded[:, cols] < 0).sum()),
                clipped_high=int((rounded[:, cols] > NORMALISED_MAX).sum()),
                distinct_integers=len(np.unique(integers[:, cols])),
                distinct_physical=len(np.unique(physical[:, cols])),
            )
        )
    return ClipReport(tuple(rows))
