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

    python benchmarks/lm_offline_probe.py runs/learning_curves/florida-1982__mlp__0 \\
        runs/learning_curves/florida-1982__lm__0 --updates 30000
"""

from __future__ import annotations

import argparse
import copy
import itertools
import os
import time
from collections.abc import Callable

import numpy as np
import torch
import torch.nn.functional as F
from lm_distill_probe import QuantisedMLPAgent, season_return

from lmag_core import runs
from lmag_core.agents.lm_qnetwork import LMQNetwork, LMQNetworkConfig
from lmag_core.agents.policy import LMAgent
from lmag_core.text.tokens import default_token_table
from lmag_core.variables import NORMALISED_MAX

REWARD_SCALE, TAU, BATCH = 1e-3, 0.005, 128  # the lab recipe's values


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


def offline_dqn(head: torch.nn.Module, x: torch.Tensor, obs: np.ndarray, nxt: np.ndarray, data: dict,
                updates: int, lr: float, lr_final: float, seed: int, every: int = 0,
                score: Callable[[], float] | None = None) -> list[float]:
    """The lab recipe's TD update of ``head`` on inputs ``x`` (rows indexed by ``obs`` / ``nxt``), written out.

    A copy of :meth:`lmag_core.agents.dqn.DQN.update` on precomputed features, with two differences: no
    gradient clamp, and the step size falls from ``lr`` to ``lr_final`` over these ``updates``. TODO: drive
    ``DQN`` itself (its LM feature cache serves the same purpose), so the probe cannot drift from the recipe.

    Returns ``score()`` after every ``every`` updates (a greedy season's return), or [] without them.
    """
    target = copy.deepcopy(head)
    opt = torch.optim.Adam(head.parameters(), lr=lr)
    rng = np.random.default_rng(seed)
    actions = torch.as_tensor(data["actions"])
    rewards = torch.as_tensor(data["rewards"]) * REWARD_SCALE
    dones = torch.as_tensor(data["dones"])
    scores = []
    for step in range(updates):
        for group in opt.param_groups:
            group["lr"] = lr + min(1.0, step / updates) * (lr_final - lr)
        b = torch.as_tensor(rng.integers(0, len(actions), BATCH))
        with torch.no_grad():
            xn = x[nxt[b]]
            best = head(xn).argmax(1, keepdim=True)
            y = rewards[b] + target(xn).gather(1, best).squeeze(1) * (1.0 - dones[b])  # γ = 1: no γ^n
        q = head(x[obs[b]]).gather(1, actions[b, None]).squeeze(1)
        loss = F.smooth_l1_loss(q, y)
        opt.zero_grad()
        loss.backward()
        opt.step()
        with torch.no_grad():
            for t, o in zip(target.parameters(), head.parameters(), strict=True):
                t.lerp_(o, TAU)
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
            scores = offline_dqn(student.network, x, obs, nxt, data, args.updates, 5e-4, 5e-5, seed, args.every,
                                 lambda agent=student: season_return(agent, args.site)[0])
            report(f"mlp-quantised lr 5e-4 -> 5e-5 seed {seed}", scores, t0)

        ids = torch.as_tensor(table.ids(states))
        for pooling in args.poolings:
            features = None
            for lr, seed in itertools.product(args.lm_lr, args.seeds):
                t0 = time.time()
                config = LMQNetworkConfig(mode="frozen", pooling=pooling, seq_len=ids.shape[1], dueling=True,
                                          cache_size=len(ids) + 1000, seed=seed + 1)
                net = LMQNetwork(config)
                if features is None:  # the frozen features of every state, once per pooling
                    with torch.no_grad():
                        features = torch.cat([net.head_input(ids[i:i + 512], use_cache=False)
                                              for i in range(0, len(ids), 512)])
                agent = LMAgent(n_layers, network=net)
                scores = offline_dqn(net.head, features, obs, nxt, data, args.updates, lr, lr, seed, args.every,
                                     lambda agent=agent: season_return(agent, args.site)[0])
                report(f"lm-{pooling} lr {lr:.0e} seed {seed}", scores, t0)
                del net, agent
            del features


if __name__ == "__main__":
    main()
