"""Demonstration seasons: a baseline plays the first training seasons, the agent learns from them (DQfD's prefill).

Hester et al. (2018, "Deep Q-learning from Demonstrations") start the replay buffer with an expert's play. Here
the expert is ``demo_policy``, else the site's ``demonstrator`` (florida-1982: ``lean``), else its baseline
(``zaragoza-survey``): rules agronomists could apply. The first ``demo_seasons`` seasons are played by it, its
amounts snapped to the 25-action grid, and each day is replaced with probability ``demo_epsilon`` by an
exploring random action (mostly: nothing), so the buffer holds seasons near the demonstrator (applications
skipped or moved), not one season many times.
Their transitions enter the replay buffer like any other; they count as training seasons, and their time counts.
"""

from __future__ import annotations

from collections.abc import Callable, Sequence

import numpy as np

from lmag_core.env.actions import encode
from lmag_core.env.baselines import RulePolicy, make_baseline
from lmag_core.env.sites import get_site


class Demonstrations:
    """Which environment plays a demonstration season, and that day's action for each one that does."""

    def __init__(self, config, n_envs: int, seasons_started: int) -> None:
        self.seasons, self.epsilon = int(config.demo_seasons), float(config.demo_epsilon)
        site = get_site(config.site)
        self.name = config.demo_policy or site.demonstrator
        self.started = int(seasons_started)  # seasons begun so far: on resume, the seasons done
        self.policies: list[RulePolicy | None] = [None] * n_envs

    def start_season(self, env: int) -> None:
        """Env ``env`` begins a season: a demonstration while fewer than ``demo_seasons`` have begun."""
        policy = make_baseline(self.name) if self.started < self.seasons else None
        self.policies[env] = policy
        self.started += 1

    def playing(self, env: int) -> str | None:
        """The demonstrator's name when env ``env``'s season is a demonstration, else None."""
        return self.name if self.policies[env] is not None else None

    def actions(self, observations: Sequence[dict], actions: np.ndarray, active: np.ndarray,
                rng: np.random.Generator, explore: Callable[[int], np.ndarray]) -> np.ndarray:
        """``actions`` with the demonstrator's (noised) action in each ``active`` env playing a demonstration."""
        out = actions.copy()
        for i, policy in enumerate(self.policies):
            if policy is None or not active[i]:
                continue
            decision = policy.decide(observations[i])  # every day, so the policy's own clock stays right
            out[i] = explore(1)[0] if rng.random() < self.epsilon else encode(decision.n_kg_ha,
                                                                             decision.irrigation_mm)
        return out
