"""Is it the data or the learner? Offline DQN on a fixed replay buffer, MLP and frozen-LM students alike.

The distillation probe showed the frozen-LM heads can *hold* a policy better than the guideline; DQN on
the LM agent's own experience does not find it. Two causes remain: the LM agent's experience (its greedy
policy fertilises, so its buffer holds little of the low-N regime), or TD learning on the LM features
(bootstrapped targets generalise differently over token vectors than over scaled numbers). This crosses
them: each student learns by the lab recipe's TD update (Double DQN, the buffer's n-step transitions,
Huber, γ 1, rewards in k$/ha, soft targets), with no new experience, from each run's replay buffer, then
plays one greedy season in DSSAT:

- ``mlp-quantised``: the MLP on the state rounded to the text's integers (what the text can say);
- ``lm-cls`` (and the other poolings given): the lab LM head on frozen MiniLM features of the same states.

    python benchmarks/lm_offline_probe.py runs/learning_curves_v1/florida-1982__mlp__0 \\
        runs/learning_curves_v1/florida-1982__lm__0 --updates 30000
"""

from __future__ import annotations

import argparse
import itertools
import os
import time
from collections.abc import Callable

import numpy as np
import torch
from lm_distill_probe import QuantisedMLPAgent, season_return

from lmag_core.agents.dqn import DQN, DQNConfig
from lmag_core.agents.lm_qnetwork import LMQNetwork, LMQNetworkConfig
from lmag_core.agents.policy import LMAgent
from lmag_core.agents.replay import ReplaySamples
from lmag_core.text.tokens import default_token_table
from lmag_core.training import runs
from lmag_core.variables import NORMALISED_MAX

BATCH = 128  # the lab recipe's batch


def load_transitions(run_dir: str) -> dict[str, np.ndarray]:
    """A run's latest replay buffer with both states as the text's integers (MLP: rounded; LM: decoded)."""
    from safetensors.torch import load_file

    data = {k: v.numpy() for k, v in load_file(runs.checkpoint_dir(run_dir, "latest") / "replay.safetensors").items()}
    inverse = {int(t): i for i, t in enumerate(default_token_table().table)}  # token id -> integer
    for key in ("observations", "next_observations"):
        x = data[key]
        if x.dtype == np.int64:  # token ids [CLS] ... [SEP] -> integers
            data[key] = np.vectorize(inverse.__getitem__)(x[:, 1:-1])
        else:
            data[key] = np.floor(x * NORMALISED_MAX + 0.5).clip(0, NORMALISED_MAX).astype(np.int64)
    return data


def offline_dqn(agent, states: torch.Tensor, obs: np.ndarray, nxt: np.ndarray, data: dict, updates: int,
                lr: float, lr_final: float, seed: int, every: int = 0,
                score: Callable[[], float] | None = None) -> list[float]:
    """The lab recipe's DQN (:class:`lmag_core.agents.dqn.DQN`, its update and target sync) on a fixed buffer.

    ``states`` are the agent's inputs of every distinct state, rows indexed by ``obs`` / ``nxt``; the only
    departure from the recipe is the step size, from ``lr`` to ``lr_final`` over these ``updates``. The LM
    agent's feature cache computes each state's frozen features once. Returns ``score()`` after every
    ``every`` updates (a greedy season's return), or [] without them.
    """
    config = DQNConfig.for_agent(agent.kind, "lab", learning_rate=lr, learning_rate_final=lr_final,
                                 lr_decay_updates=updates, batch_size=BATCH)
    dqn = DQN(agent, config)
    rng = np.random.default_rng(seed)
    columns = {k: torch.as_tensor(data[k]) for k in ("actions", "rewards", "dones", "horizons") if k in data}
    scores = []
    for step in range(updates):
        b = rng.integers(0, len(obs), BATCH)
        dqn.update(ReplaySamples(observations=states[obs[b]], next_observations=states[nxt[b]],
                                 **{k: v[b] for k, v in columns.items()}))
        dqn.sync_target()
        if every and step % every == every - 1:
            scores.append(score())
    return scores


def report(label: str, scores: list[float], t0: float) -> None:
    print(f"  {label:34s} max {max(scores):7.1f}  mean of the last 5 {np.mean(scores[-5:]):7.1f}  "
          f"[{time.time() - t0:.0f} s]  curve {[round(r) for r in scores]}", flush=True)


def main() -> None:
    p = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    p.add_argument("buffers", nargs="+", help="run folders whose latest replay buffer is the data")
    p.add_argument("--updates", type=int, default=30000)
    p.add_argument("--every", type=int, default=3000, help="updates between greedy seasons")
    p.add_argument("--poolings", nargs="+", default=["cls"])
    p.add_argument("--lm-lr", nargs="+", type=float, default=[1e-4], help="constant Adam step sizes of the LM head")
    p.add_argument("--seeds", nargs="+", type=int, default=[0], help="head initialisation and batch seeds")
    p.add_argument("--site", default="florida-1982")
    args = p.parse_args()
    os.environ.setdefault("HF_HUB_OFFLINE", "1")
    table = default_token_table()
    print(f"offline DQN, {args.updates} updates of batch {BATCH}; a greedy season's RF1 every {args.every}")
    for run_dir in args.buffers:
        data = load_transitions(run_dir)
        states, index = np.unique(np.concatenate([data["observations"], data["next_observations"]]),
                                  axis=0, return_inverse=True)
        index = index.reshape(-1)
        obs, nxt = index[:len(data["actions"])], index[len(data["actions"]):]
        print(f"\n{run_dir}: {len(obs)} transitions, {len(states)} distinct states", flush=True)
        n_layers = (states.shape[1] - 7) // 2  # 7 crop values + 2 per soil layer (Florida: 25 values, 9 layers)
        x = torch.as_tensor(states.astype(np.float32) / NORMALISED_MAX)
        for seed in args.seeds:
            t0 = time.time()
            student = QuantisedMLPAgent(n_layers, seed=seed + 1, dueling=True)
            scores = offline_dqn(student, x, obs, nxt, data, args.updates, 5e-4, 5e-5, seed, args.every,
                                 lambda agent=student: season_return(agent, args.site)[0])
            report(f"mlp-quantised lr 5e-4 -> 5e-5 seed {seed}", scores, t0)

        ids = torch.as_tensor(table.ids(states))
        for pooling in args.poolings:
            for lr, seed in itertools.product(args.lm_lr, args.seeds):
                t0 = time.time()
                config = LMQNetworkConfig(mode="frozen", pooling=pooling, seq_len=ids.shape[1], dueling=True,
                                          cache_size=len(ids) + 1000, seed=seed + 1)
                net = LMQNetwork(config)
                agent = LMAgent(n_layers, network=net)
                scores = offline_dqn(agent, ids, obs, nxt, data, args.updates, lr, lr, seed, args.every,
                                     lambda agent=agent: season_return(agent, args.site)[0])
                report(f"lm-{pooling} lr {lr:.0e} seed {seed}", scores, t0)
                del net, agent


if __name__ == "__main__":
    main()
