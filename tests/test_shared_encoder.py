"""Shipped LM policies on one frozen encoder share one read-only copy of it, and act as when loaded alone."""

from __future__ import annotations

import subprocess
import sys

import gymnasium as gym
import numpy as np
import pytest

import lmag_core  # noqa: F401  (registers the environment)
from lmag_core.agents.policy import Agent
from lmag_core.policies import shipped

NAMES = ("florida-1982/RF1/lm", "florida-1982/RF5/lm")
RSS_TARGET_MB = 600  # all shipped policies in one process (issue 40; each held its own MiniLM before: ~1,350)


def observations(n: int = 4) -> list[dict]:
    env = gym.make("lmag/DSSATMaize-v0", site="florida-1982", reward="RF1")
    try:
        obs, _ = env.reset(seed=0)
        out = [obs]
        for action in (7, 0, 12)[: n - 1]:
            obs, *_ = env.step(action)
            out.append(obs)
        return out
    finally:
        env.close()


def test_two_shipped_lm_policies_share_the_frozen_encoder_and_give_their_own_q_values():
    states = observations()
    alone = {}
    for name in NAMES:  # each loaded on its own copy of the encoder, the way every agent loads outside shipped
        agent = Agent.load(shipped.verify(name))
        alone[name] = np.stack([agent.q_values(obs) for obs in states])
        del agent
    a, b = (shipped.load(name) for name in NAMES)
    assert a.network.embeddings is b.network.embeddings  # one copy of the frozen encoder
    assert all(x is y for x, y in zip(a.network.lower, b.network.lower, strict=True))
    assert not any(p.requires_grad for p in a.network.embeddings.parameters())
    assert not any(p.requires_grad for p in a.network.lower.parameters())
    heads = [{id(p) for p in agent.network.head.parameters()} for agent in (a, b)]
    assert not heads[0] & heads[1]  # the trained parts stay separate
    for name, agent in zip(NAMES, (a, b), strict=True):
        together = np.stack([agent.q_values(obs) for obs in states])
        np.testing.assert_array_equal(together, alone[name])
    assert not np.allclose(alone[NAMES[0]], alone[NAMES[1]])  # two different heads: the check can fail


# VmHWM: this process's own peak. getrusage's ru_maxrss would not do: Linux keeps it across fork and exec, so
# it starts at the size of the pytest process that started this one (1.5 GB late in the suite)
RSS_SCRIPT = """
from pathlib import Path
from lmag_core.policies import shipped
agents = [shipped.load(name) for name in shipped.names()]
status = Path("/proc/self/status").read_text().splitlines()
print(int(next(line for line in status if line.startswith("VmHWM:")).split()[1]) // 1024)
"""


@pytest.mark.slow
def test_every_shipped_policy_loaded_in_one_process_fits_the_memory_target():
    out = subprocess.run([sys.executable, "-c", RSS_SCRIPT], capture_output=True, text=True, check=True, timeout=600)
    rss_mb = int(out.stdout.split()[-1])
    print(f"peak RSS with all {len(shipped.names())} shipped policies: {rss_mb} MB")
    assert rss_mb <= RSS_TARGET_MB


def test_loading_an_encoder_prints_nothing(capfd):
    from lmag_core.agents.lm_models import load_encoder

    load_encoder()
    out, err = capfd.readouterr()
    assert "Loading weights" not in out + err and not err.strip(), err  # transformers' bar would land in widgets
