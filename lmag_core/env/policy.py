"""The one policy interface: ``reset()`` at the start of a season, ``decide(obs) -> Decision`` each day.

Baselines (:class:`~lmag_core.env.baselines.RulePolicy`), trained agents (:mod:`lmag_core.agents`), run folders
(loaded by :func:`lmag_core.policies.catalog.load_policy`) and the stepper's manual mode all satisfy :class:`Policy`; training,
evaluation, the ``lmag`` command and the lab use nothing else. A :class:`Decision` carries the amounts
applied on the next day and, for Q-network policies, the 25 Q-values they came from.

This module imports nothing of the project but the action grid, so every policy can import it.
"""

from __future__ import annotations

from collections.abc import Mapping
from dataclasses import dataclass
from typing import Protocol, runtime_checkable

import numpy as np

from lmag_core.env.actions import decode, encode

MANUAL = "manual"


@dataclass(frozen=True)
class Decision:
    """Amounts chosen on a day (applied on the next day) and where they came from."""

    n_kg_ha: float
    irrigation_mm: float
    source: str  # the policy's name, or "manual" for an override
    q_values: np.ndarray | None = None  # the policy's 25 Q-values on that day's observation, if it has them

    @property
    def action(self) -> int | None:
        """The discrete action (0..24) when the amounts lie on the paper's grid, else None."""
        a = encode(self.n_kg_ha, self.irrigation_mm)
        n, w = decode(a)
        return a if np.isclose(n, self.n_kg_ha) and np.isclose(w, self.irrigation_mm) else None

    @property
    def greedy_action(self) -> int | None:
        return None if self.q_values is None else int(np.argmax(self.q_values))

    def env_action(self) -> dict[str, np.ndarray]:
        """The amounts as the environment's dict action ``{'anfer': kg N/ha, 'amir': mm}``."""
        return {"anfer": np.array([self.n_kg_ha], np.float32), "amir": np.array([self.irrigation_mm], np.float32)}


@runtime_checkable
class Policy(Protocol):
    """What every consumer of a policy needs: a name, ``reset()`` per season, ``decide(obs)`` per day."""

    name: str

    def reset(self) -> None: ...

    def decide(self, obs: Mapping[str, np.ndarray]) -> Decision: ...


class ManualPolicy:
    """Applies nothing unless a caller overrides the day (the stepper's 'manual' mode)."""

    name = MANUAL

    def reset(self) -> None:
        pass

    def decide(self, obs) -> Decision:
        return Decision(0.0, 0.0, self.name)
