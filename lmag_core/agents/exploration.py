"""Exploration: the random actions of ε-greedy, and the greedy applications an agent leaves out while it learns.

``select_actions`` is step 1 of the training loop (collect): one batched Q-network forward for all
environments, then ε-greedy with the config's random-action distribution and omissions.
"""

from __future__ import annotations

import numpy as np

from lmag_core.env.actions import N_ACTIONS, NOTHING, from_levels, levels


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


def select_actions(agent, states: np.ndarray, epsilon: float, rng: np.random.Generator,
                   config, skipping: np.ndarray | None = None,
                   omitting: np.ndarray | None = None) -> np.ndarray:
    """collect: ε-greedy actions for all environments, from one batched Q-network forward.

    ``skipping`` (with ``config.explore_skip_days``): days each environment still holds an exploring
    'nothing'; updated in place. Such a day does nothing, and a new exploring 'nothing' holds for n days.
    ``omitting`` (with ``config.explore_omit``): days each environment still leaves out the greedy N; updated
    in place.
    """
    n = len(states)
    explore = rng.random(n) < epsilon
    randoms = random_actions(rng, n, config)
    if skipping is not None and config.explore_skip_days is not None:
        held = skipping > 0
        skipping[held] -= 1
        starts = explore & ~held & (randoms == NOTHING)
        skipping[starts] = np.minimum(rng.zipf(2.0, size=int(starts.sum())), config.explore_skip_days) - 1
        explore, randoms = explore | held, np.where(held, NOTHING, randoms)
    greedy = agent.q_values_batch(states).argmax(axis=1) if not explore.all() else randoms
    if config.explore_omit is not None:
        greedy = omit_applications(greedy, rng, config.explore_omit, config.explore_omit_n_days, omitting, explore)
    return np.where(explore, randoms, greedy).astype(np.int64)


def omit_applications(actions: np.ndarray, rng: np.random.Generator, p: float, n_days: int = 1,
                      omitting: np.ndarray | None = None, exploring: np.ndarray | None = None) -> np.ndarray:
    """``actions`` with each non-zero N dose and each non-zero irrigation left out with probability ``p``.

    With ``omitting`` (days left, per environment, updated in place) an N omission on a day that is not
    ``exploring`` goes on for ``n_days`` days: every greedy N dose in them is left out.
    """
    n_level, w_level = levels(actions)
    drop_n, drop_w = rng.random(len(actions)) < p, rng.random(len(actions)) < p
    if omitting is not None and n_days > 1:
        held = omitting > 0
        omitting[held] -= 1
        starts = drop_n & ~held & (n_level > 0)
        if exploring is not None:
            starts &= ~exploring
        omitting[starts] = n_days - 1
        drop_n |= held
    return from_levels(np.where(drop_n, 0, n_level), np.where(drop_w, 0, w_level))
