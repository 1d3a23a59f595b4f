"""A uniform replay buffer over preprocessed states (MLP: scaled floats; LM: token ids).

Samples are :class:`ReplaySamples` NamedTuples of tensors. ``state_dict`` holds only tensors (for
safetensors) and ``rng_state`` only JSON-able data, so a checkpoint never needs a pickle.
"""

from __future__ import annotations

from collections import deque
from typing import NamedTuple

import numpy as np
import torch


class ReplaySamples(NamedTuple):
    observations: torch.Tensor  # (B, state_size): float32 (MLP) or int64 token ids (LM)
    actions: torch.Tensor  # (B,) int64
    next_observations: torch.Tensor  # (B, state_size)
    rewards: torch.Tensor  # (B,) float32
    dones: torch.Tensor  # (B,) float32: 1 where next_observations is terminal (no bootstrap)
    horizons: torch.Tensor | None = None  # (B,) float32: env steps from observations to next_observations; None: 1
    # (B,) float32: the return observed from observations to the season's end ($/ha, discounted by γ); NaN
    # where the season did not end at harvest (truncated, or cut by a kill) or has not ended yet; None: unknown
    returns: torch.Tensor | None = None


class ReplayBuffer:
    """Ring buffer of ``capacity`` transitions; ``sample`` draws uniformly with its own seeded RNG."""

    def __init__(self, capacity: int, state_size: int, dtype: np.dtype = np.float32, seed: int = 0) -> None:
        self.capacity, self.state_size = int(capacity), int(state_size)
        self.observations = np.zeros((self.capacity, self.state_size), dtype=dtype)
        self.next_observations = np.zeros((self.capacity, self.state_size), dtype=dtype)
        self.actions = np.zeros(self.capacity, dtype=np.int64)
        self.rewards = np.zeros(self.capacity, dtype=np.float32)
        self.dones = np.zeros(self.capacity, dtype=np.float32)
        self.horizons = np.ones(self.capacity, dtype=np.float32)
        self.returns = np.full(self.capacity, np.nan, dtype=np.float32)
        self.writes = 0  # transitions ever added: a row's write index names it until it is overwritten
        self.pos = 0
        self.full = False
        self.rng = np.random.default_rng(seed)

    def __len__(self) -> int:
        return self.capacity if self.full else self.pos

    def add(self, obs: np.ndarray, action: int, reward: float, next_obs: np.ndarray, done: bool,
            horizon: int = 1) -> int:
        """Store a transition; ``reward`` is the (discounted) sum over ``horizon`` steps for n-step returns.

        Returns its write index, with which :meth:`set_return` gives it its return once the season is over."""
        self.horizons[self.pos] = horizon
        self.returns[self.pos] = np.nan
        self.observations[self.pos] = obs
        self.next_observations[self.pos] = next_obs
        self.actions[self.pos] = action
        self.rewards[self.pos] = reward
        self.dones[self.pos] = float(done)
        self.pos = (self.pos + 1) % self.capacity
        self.full = self.full or self.pos == 0
        self.writes += 1
        return self.writes - 1

    def set_return(self, write: int, value: float) -> None:
        """The observed return to the season's end of the transition added as ``write``, if it is still held."""
        if self.writes - write <= self.capacity:
            self.returns[write % self.capacity] = value

    def sample(self, batch_size: int) -> ReplaySamples:
        idx = self.rng.integers(0, len(self), size=batch_size)
        return ReplaySamples(
            observations=torch.from_numpy(self.observations[idx]),
            actions=torch.from_numpy(self.actions[idx]),
            next_observations=torch.from_numpy(self.next_observations[idx]),
            rewards=torch.from_numpy(self.rewards[idx]),
            dones=torch.from_numpy(self.dones[idx]),
            horizons=torch.from_numpy(self.horizons[idx]),
            returns=torch.from_numpy(self.returns[idx]),
        )

    # checkpoints ------------------------------------------------------------------------------------
    def state_dict(self) -> dict[str, torch.Tensor]:
        """The stored transitions (only the filled part) as tensors."""
        n = len(self)
        return {
            "observations": torch.from_numpy(self.observations[:n].copy()),
            "next_observations": torch.from_numpy(self.next_observations[:n].copy()),
            "actions": torch.from_numpy(self.actions[:n].copy()),
            "rewards": torch.from_numpy(self.rewards[:n].copy()),
            "dones": torch.from_numpy(self.dones[:n].copy()),
            "horizons": torch.from_numpy(self.horizons[:n].copy()),
            "returns": torch.from_numpy(self.returns[:n].copy()),
        }

    def load_state_dict(self, tensors: dict[str, torch.Tensor], pos: int, full: bool) -> None:
        n = tensors["actions"].shape[0]
        if n > self.capacity:
            raise ValueError(
                f"checkpoint holds {n} transitions, more than the buffer capacity {self.capacity}"
            )
        for name in ("observations", "next_observations", "actions", "rewards", "dones", "horizons", "returns"):
            getattr(self, name)[:n] = tensors[name].numpy()
        self.pos, self.full = int(pos), bool(full)

    def counters(self) -> dict:
        return {"pos": self.pos, "full": self.full, "writes": self.writes, "rng": self.rng.bit_generator.state}

    def load_counters(self, data: dict) -> None:
        self.pos, self.full = int(data["pos"]), bool(data["full"])
        self.writes = int(data["writes"])
        self.rng.bit_generator.state = data["rng"]


class NStepWindow:
    """One environment's last ``n`` steps, folded into n-step transitions (n = 1: plain one-step transitions).

    ``push`` returns the transitions ready for the replay buffer as tuples ``(obs, action, return, next_obs,
    done, horizon)``: the oldest step once ``n`` are held, and every held step when the season ends, each with
    the discounted reward sum up to the newest observation and the number of steps it spans.
    """

    def __init__(self, n: int, gamma: float) -> None:
        self.n, self.gamma = int(n), float(gamma)
        self.steps: deque = deque()

    def push(self, obs, action, reward: float, next_obs, done: bool, ended: bool) -> list[tuple]:
        self.steps.append((obs, action, float(reward)))
        ready = [self._fold(next_obs, done)] if len(self.steps) == self.n else []
        while ended and self.steps:  # the season is over: nothing further to add to what is held
            ready.append(self._fold(next_obs, done))
        return ready

    def _fold(self, next_obs, done: bool) -> tuple:
        horizon = len(self.steps)
        ret = sum(self.gamma**k * r for k, (_, _, r) in enumerate(self.steps))
        obs, action, _ = self.steps.popleft()
        return obs, action, ret, next_obs, done, horizon


class SeasonReturns:
    """One environment's season so far: its rewards, and the replay rows of the transitions it stored.

    When the season ends at harvest, :meth:`finish` gives each row the return observed from its first step to
    the end (discounted by γ, in $/ha): the value of one continuation after (s, a), so on a deterministic
    season (fixed weather) a lower bound of Q*(s, a) (the lower bound of optimality tightening, He et al. 2017).
    A truncated season gives none: its return to the end is unknown.
    """

    def __init__(self, gamma: float) -> None:
        self.gamma = float(gamma)
        self.rewards: list[float] = []
        self.rows: list[tuple[int, int]] = []  # (write index, step of the season the transition starts at)
        self.started = 0  # transitions this season has stored (each is the next step's)

    def step(self, reward: float) -> None:
        self.rewards.append(float(reward))

    def stored(self, writes: list[int]) -> None:
        """The write indexes of one transition (several where a terminal transition is repeated)."""
        self.rows.extend((w, self.started) for w in writes)
        self.started += 1

    def finish(self, replay: ReplayBuffer, harvested: bool) -> None:
        if harvested:
            to_go, g = [0.0] * len(self.rewards), 0.0
            for t in reversed(range(len(self.rewards))):
                g = self.rewards[t] + self.gamma * g
                to_go[t] = g
            for write, start in self.rows:
                replay.set_return(write, to_go[start])
        self.rewards, self.rows, self.started = [], [], 0
