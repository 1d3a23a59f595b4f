"""Training throughput on this machine: environment steps/s (1 vs 2 workers) and DQN updates/s per agent.

1. Environment: ``--steps`` random actions per env (the ε = 1 start of training, DSSAT's worst case: each
   non-zero action re-runs the season) through ``make_vector_env`` with 1 worker (SyncVectorEnv) and 2
   workers (AsyncVectorEnv subprocesses), including the agent's action selection (greedy forward pass).
2. Learner: ``DQN.update`` on batches of real states, per agent (mlp; lm full/top-k/frozen), at each agent's
   reference batch size unless ``--batch-size`` is given, with the target syncs the recipe makes per update
   (the paper: a hard copy every 30 updates; ``lab``: a soft update after every one).

    python benchmarks/train_throughput.py                 # all agents, the paper's recipe
    python benchmarks/train_throughput.py --agents mlp --steps 40
    python benchmarks/train_throughput.py --agents mlp,lm-frozen --recipe lab   # the lab's frozen [CLS] agent
"""

from __future__ import annotations

import argparse
import time

import numpy as np

from lmag_core.agents.dqn import DQN, DQNConfig
from lmag_core.agents.policy import make_agent, split_batch
from lmag_core.agents.replay import ReplayBuffer
from lmag_core.training import make_vector_env

AGENTS = {"mlp": {"agent": "mlp"}, "lm-full": {"agent": "lm", "lm": {"mode": "full"}},
          "lm-top-k": {"agent": "lm", "lm": {"mode": "top-k"}}, "lm-frozen": {"agent": "lm", "lm": {"mode": "frozen"}}}


def env_steps_per_s(config: DQNConfig, agent, steps: int, seed: int = 0) -> tuple[float, list[dict]]:
    """Random-action steps/s over all envs (the agent's greedy pass is computed too, as in training)."""
    envs = make_vector_env(config)
    rng = np.random.default_rng(seed)
    obs, _ = envs.reset(seed=seed)
    seen = split_batch(obs)
    start = time.perf_counter()
    for _ in range(steps):
        agent.q_values_batch(agent.preprocess_batch(split_batch(obs)))
        obs, *_ = envs.step(rng.integers(0, 25, size=config.n_envs))
        seen += split_batch(obs)
    elapsed = time.perf_counter() - start
    envs.close()
    return steps * config.n_envs / elapsed, seen


def updates_per_s(config: DQNConfig, agent, observations: list[dict], seconds: float) -> float:
    dqn = DQN(agent, config)
    states = agent.preprocess_batch(observations)
    replay = ReplayBuffer(len(states), agent.state_size, agent.state_dtype, seed=0)
    rng = np.random.default_rng(0)
    for s, s2 in zip(states[:-1], states[1:], strict=True):
        replay.add(s, int(rng.integers(25)), float(rng.normal()), s2, False)
    dqn.update(replay.sample(config.batch_size))  # warm-up (fills an LM's feature cache)
    # target syncs per update, as training's learn() makes them: every target_network_frequency env steps
    syncs_per_update = config.train_frequency / (config.target_network_frequency * config.gradient_steps)
    n, synced, start = 0, 0.0, time.perf_counter()
    while time.perf_counter() - start < seconds or n < 2:
        dqn.update(replay.sample(config.batch_size))
        n += 1
        while synced < n * syncs_per_update:
            dqn.sync_target()
            synced += 1
    return n / (time.perf_counter() - start)


def main() -> None:
    p = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    p.add_argument("--agents", default=",".join(AGENTS), help=f"comma-separated, from {', '.join(AGENTS)}")
    p.add_argument("--site", default="florida-1982")
    p.add_argument("--steps", type=int, default=60, help="environment steps per env")
    p.add_argument("--update-seconds", type=float, default=10.0, help="time spent measuring updates per agent")
    p.add_argument("--batch-size", type=int, default=None, help="override every agent's batch size")
    p.add_argument("--threads", type=int, default=None, help="torch threads in the learner")
    p.add_argument("--recipe", default="paper", help="the recipe's values for each agent (paper, lab)")
    args = p.parse_args()
    if args.threads:
        import torch

        torch.set_num_threads(args.threads)
    rows = []
    for name in args.agents.split(","):
        spec = dict(AGENTS[name])
        config = DQNConfig.for_agent(spec.pop("agent"), args.recipe, site=args.site, **spec)
        if args.batch_size:
            config = config.replace(batch_size=args.batch_size)
        agent = make_agent(config, 9 if args.site.startswith("florida") else 7)
        one, seen = env_steps_per_s(config.replace(n_envs=1), agent, args.steps)
        two, more = env_steps_per_s(config.replace(n_envs=2), agent, args.steps)
        ups = updates_per_s(config, agent, seen + more, args.update_seconds)
        rows.append((name, config.batch_size, one, two, two / one, ups, ups * config.batch_size))
        print(f"{name:10s} batch {config.batch_size:5d}  env steps/s: 1 worker {one:6.1f}, 2 workers {two:6.1f} "
              f"(x{two / one:.2f})  updates/s {ups:7.2f} ({ups * config.batch_size:8.0f} samples/s)", flush=True)
    print("\n| agent | batch | env steps/s, 1 worker | env steps/s, 2 workers | 2/1 | updates/s | samples/s |")
    print("|---|---|---|---|---|---|---|")
    for name, batch, one, two, ratio, ups, sps in rows:
        print(f"| {name} | {batch} | {one:.1f} | {two:.1f} | {ratio:.2f} | {ups:.2f} | {sps:.0f} |")


if __name__ == "__main__":
    main()
