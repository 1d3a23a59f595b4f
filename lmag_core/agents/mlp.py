"""The paper's traditional agent: an MLP Q-network on normalised state values.

Inputs are the flattened state (``lmag_core.variables.flat_names``: 25 values for Florida's 9 soil layers,
23 for Zaragoza's 7) mapped affinely with each variable's schema range: ``(x - low) / (high - low)``, so a
value inside its range lies in [0, 1]. That scaling clips nothing (a value beyond its range stays informative).
The ranges hold every value a season can reach (cumsumfert up to 12,000 kg N/ha), so the values a managed
season takes fill a small part of them: 40 kg N is 0.003 of cumsumfert's.

``mlp_layers`` builds the seeded ReLU stack of this network and also the head of ``LMQNetwork``.
"""

from __future__ import annotations

from collections.abc import Sequence

import numpy as np
import torch
from torch import nn

from lmag_core.variables import STATE_VARIABLES, bounds, flatten


class StateScaler:
    """Maps observation dicts onto float32 vectors in schema order, scaled by the schema ranges."""

    def __init__(self, n_layers: int, names: Sequence[str] = STATE_VARIABLES) -> None:
        self.names, self.n_layers = tuple(names), int(n_layers)
        self.low, high = bounds(self.n_layers, self.names)
        self.span = high - self.low

    @property
    def size(self) -> int:
        return len(self.low)

    def __call__(self, obs) -> np.ndarray:
        return ((flatten(obs, self.names, self.n_layers) - self.low) / self.span).astype(np.float32)


class DuelingOutput(nn.Module):
    """Q = V + A − mean(A) (Wang et al. 2016): one value and ``n_actions`` advantages from the last hidden layer.

    On a season the actions of a day differ by a few dollars against a return of about 1,500: a value stream
    learns the season's worth, the advantage stream only the small differences between the actions.
    """

    def __init__(self, width: int, n_actions: int) -> None:
        super().__init__()
        self.value = nn.Linear(width, 1)
        self.advantage = nn.Linear(width, n_actions)

    def forward(self, x: torch.Tensor) -> torch.Tensor:
        advantage = self.advantage(x)
        return self.value(x) + advantage - advantage.mean(dim=-1, keepdim=True)


def mlp_layers(n_inputs: int, hidden_sizes: Sequence[int], n_outputs: int, seed: int,
               dueling: bool = False) -> nn.Sequential:
    """``n_inputs -> hidden_sizes (ReLU) -> n_outputs`` Linear layers initialised from ``seed``.

    ``dueling`` ends in a :class:`DuelingOutput` instead of one Linear layer. The global RNG is left as it
    was (``fork_rng``), so building a network does not shift other draws.
    """
    with torch.random.fork_rng(devices=[]):
        torch.manual_seed(seed)
        layers: list[nn.Module] = []
        width = int(n_inputs)
        for size in hidden_sizes:
            layers += [nn.Linear(width, int(size)), nn.ReLU()]
            width = int(size)
        layers.append(DuelingOutput(width, int(n_outputs)) if dueling else nn.Linear(width, int(n_outputs)))
    return nn.Sequential(*layers)


class MLPQNetwork(nn.Module):
    """Q(s, ·): ``n_inputs -> hidden_sizes (ReLU) -> n_actions``; the paper uses three layers of 256."""

    def __init__(
        self, n_inputs: int, hidden_sizes: Sequence[int] = (256, 256, 256), n_actions: int = 25, seed: int = 0,
        dueling: bool = False,
    ) -> None:
        super().__init__()
        self.net = mlp_layers(n_inputs, hidden_sizes, n_actions, seed, dueling)  # "net.*" keys in checkpoints

    def forward(self, x: torch.Tensor) -> torch.Tensor:
        return self.net(x)
