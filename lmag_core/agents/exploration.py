"""Exploration: the random actions of ε-greedy, and the greedy applications an agent leaves out while it learns.

``select_actions`` is step 1 of the training loop (collect): one batched Q-network forward for all
environments, then ε-greedy with the config's random-action distribution and omissions.
"""

from __future__ import annotations

import numpy as np

from lmag_core.env.actions import N_ACTIONS, from_levels, levels


def random_actions(rng: np.random.Generator, n: int, config) -> np.ndarray:
    """Exploration's actions: uniform over the 25 (the paper), or N and water each applied with a probability."""
    if config.explore_n_prob is None and config.explore_w_prob is None:
        return rng.integers(0, N_ACTIONS, size=n)

    def level(p: float | None) -> np.ndarray:  # 0..4 on the 5-level grid; p: the chance of a non-zero level
        if p is None:
            return rng.integers(0, 5, size=n)
        return np.where(rng.random(n) < p, rng.integers(1, 5, size=n), 0)

    n_level = level(config.explore_n_prob)  # drawn first: the order of the draws seeds a run
    return from_levels(n_level, level(config.explore_w_prob))


def select_actions(agent, states: np.ndarray, epsilon: float, rng: np.random.Generator, config) -> np.ndarray:
    """collect: ε-greedy actions for all environments, from one batched Q-network forward; with
    ``config.explore_omit``, the greedy actions' applications are left out with that probability."""
    n = len(states)
    explore = rng.random(n) < epsilon
    randoms = random_actions(rng, n, config)
    greedy = agent.q_values_batch(states).argmax(axis=1) if not explore.all() else randoms
    if config.explore_omit is not None:
        greedy = omit_applications(greedy, rng, config.explore_omit)
    return np.where(explore, randoms, greedy).astype(np.int64)


def omit_applications(actions: np.ndarray, rng: np.random.Generator, p: float) -> np.ndarray:
    """``actions`` with each non-zero N dose and each non-zero irrigation left out with probability ``p``."""
    n_level, w_level = levels(actions)
    drop_n, drop_w = rng.random(len(actions)) < p, rng.random(len(actions)) < p
    return from_levels(np.where(drop_n, 0, n_level), np.where(drop_w, 0, w_level))
