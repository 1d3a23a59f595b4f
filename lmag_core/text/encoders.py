"""Observation -> text encoders, selectable by name: ``make_encoder("compact" | "descriptive", ...)``.

``compact`` (the paper's representation): the normalised integers only, in schema order, space-separated;
with [CLS] and [SEP] the 25 Florida values are exactly 27 tokens, and ids come from a table lookup.

``descriptive``: one sentence per value with the variable's label, its value and (for physical numbers) its
unit, e.g. ``"Days after planting is 45 d. Leaf area index is 2.13 m²/m²."``. Numbers are either the
normalised integers (``numbers="normalised"``) or physical values rounded to the schema resolution
(``numbers="physical"``). Sentences vary in length, so ids are padded and come with an attention mask.

Both are deterministic, accept any subset of the schema's variables (partial observation) and expand
per-layer variables by name, so 7 soil layers (Zaragoza) need no change.
"""

from __future__ import annotations

import math
from abc import ABC, abstractmethod
from collections.abc import Iterable, Sequence

import numpy as np

from lmag_core.text.normaliser import Normaliser, Observation
from lmag_core.text.tokens import IntegerTokenTable, default_token_table, load_tokenizer
from lmag_core.variables import STATE_VARIABLES, variable

NUMBER_FORMATS = ("normalised", "physical")


def label(name: str) -> str:
    """Short sentence label of a variable: its description up to the first ':' or '(', capitalised.

    Per-layer variables drop "of each layer" (the sentence names the layer instead).
    """
    text = variable(name).description.split(":")[0].split("(")[0].strip().removesuffix(" of each layer")
    return text[0].upper() + text[1:]


def decimals(name: str) -> int:
    """Decimals that show one normalisation step of ``name`` (0 for steps of 1 or more)."""
    return max(0, math.ceil(-math.log10(variable(name).resolution)))


class Encoder(ABC):
    """Turns observations into text and token ids.

    ``encode_ids_batch`` returns ``(input_ids, attention_mask)``, both int64 arrays shaped (N, length).
    """

    name: str
    number_formats: tuple[str, ...] = NUMBER_FORMATS  # what ``numbers`` may be for this encoder

    def __init__(
        self,
        variables: Sequence[str] = STATE_VARIABLES,
        numbers: str = "normalised",
        n_layers: int | None = None,
        tokenizer=None,
    ) -> None:
        if numbers not in NUMBER_FORMATS:
            raise ValueError(f"numbers must be one of {NUMBER_FORMATS}, got {numbers!r}")
        if numbers not in self.number_formats:
            raise ValueError(
                f"the {self.name} encoder writes {' or '.join(self.number_formats)} numbers only; "
                "use the descriptive encoder for physical numbers"
            )
        self.normaliser = Normaliser(variables, n_layers)
        self.variables = self.normaliser.names
        self.numbers = numbers
        self._tokenizer = tokenizer

    @property
    def tokenizer(self):
        """The tokenizer of ``encode_ids`` (the bundled uncased WordPiece one unless given)."""
        if self._tokenizer is None:
            self._tokenizer = load_tokenizer()
        return self._tokenizer

    @abstractmethod
    def encode(self, obs: Observation) -> str:
        """Text of one observation."""

    def encode_batch(self, observations: Iterable[Observation]) -> list[str]:
        return [self.encode(obs) for obs in observations]

    def encode_ids_batch(self, observations: Iterable[Observation]) -> tuple[np.ndarray, np.ndarray]:
        """Token ids and attention mask of many observations (padded to the longest)."""
        batch = self.tokenizer(self.encode_batch(observations), padding=True, return_tensors="np")
        return batch["input_ids"].astype(np.int64), batch["attention_mask"].astype(np.int64)

    def encode_ids(self, obs: Observation) -> np.ndarray:
        """Token ids of one observation, [CLS] and [SEP] included, shape (length,)."""
        ids, _ = self.encode_ids_batch([obs])
        return ids[0]


class CompactEncoder(Encoder):
    """Normalised integers only, space-separated, in schema order (the paper's 27-token state)."""

    name = "compact"
    number_formats = ("normalised",)  # one token per value
    _table: IntegerTokenTable | None = None  # built on first use

    @property
    def table(self) -> IntegerTokenTable:
        if self._table is None:
            self._table = (
                default_token_table() if self._tokenizer is None else IntegerTokenTable(self._tokenizer)
            )
        return self._table

    def encode(self, obs: Observation) -> str:
        """The integers of the observed values; a value that is NaN (a missing sensor) is left out."""
        values = self.normaliser.flatten(obs)
        absent = np.isnan(values)
        integers = self.normaliser.normalise_values(np.where(absent, self.normaliser.low, values))
        return " ".join(str(i) for i, gone in zip(integers, absent, strict=True) if not gone)

    def encode_ids_batch(self, observations: Iterable[Observation]) -> tuple[np.ndarray, np.ndarray]:
        """Table lookup, no tokenizer call: equals the tokenizer's output on ``encode`` (tested). A NaN value
        (a missing sensor) becomes [PAD] with mask 0 in its place: the sentence without it, every other value at
        its own position."""
        values = self.normaliser.flatten_batch(observations)
        absent = np.isnan(values)
        ids = self.table.ids(self.normaliser.normalise_values(np.where(absent, self.normaliser.low, values)))
        mask = np.ones_like(ids)
        if absent.any():
            ids[:, 1:-1][absent] = self.table.pad_id
            mask[:, 1:-1][absent] = 0
        return ids, mask


class DescriptiveEncoder(Encoder):
    """One sentence per value: label, number and (physical numbers only) unit."""

    name = "descriptive"

    def encode(self, obs: Observation) -> str:
        if self.numbers == "normalised":
            values = self.normaliser.normalise(obs)
        else:
            values = self.normaliser.flatten(obs)  # physical values; fixes n_layers on first use
        sentences = []
        position = 0
        for name in self.variables:
            var = variable(name)
            n = self.normaliser.n_layers if var.per_layer else 1
            for layer in range(n):
                value = values[position]
                position += 1
                subject = f"{label(name)} of layer {layer + 1}" if var.per_layer else label(name)
                if self.numbers == "normalised":
                    sentences.append(f"{subject} is {int(value)}.")
                else:
                    number = f"{value:.{decimals(name)}f}"
                    unit = f" {var.display_unit}" if var.display_unit else ""
                    sentences.append(f"{subject} is {number}{unit}.")
        return " ".join(sentences)


ENCODERS: dict[str, type[Encoder]] = {"compact": CompactEncoder, "descriptive": DescriptiveEncoder}


def make_encoder(
    name: str,
    variables: Sequence[str] = STATE_VARIABLES,
    numbers: str = "normalised",
    n_layers: int | None = None,
    tokenizer=None,
) -> Encoder:
    """The encoder registered as ``name`` ('compact' or 'descriptive')."""
    try:
        cls = ENCODERS[name]
    except KeyError:
        raise ValueError(f"unknown encoder {name!r}; known: {', '.join(ENCODERS)}") from None
    return cls(variables=variables, numbers=numbers, n_layers=n_layers, tokenizer=tokenizer)
