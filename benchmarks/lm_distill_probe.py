"""Can a frozen-LM head hold a good policy at all? Distil a trained MLP agent's Q-values into each LM head.

The LM agent's DQN never beat the Florida guideline while the MLP's did. This separates the two causes:
the head cannot *represent* a good Q-function on the frozen features (a representation problem), or it can
but DQN does not *find* it from its own exploration (a learning problem). It takes a trained MLP run (the
teacher), the states of its replay buffer, and fits by regression, on the same states:

- ``mlp-quantised``: the teacher's own architecture on the state rounded to the text's integers 0..300
  (what the text can say at all: the cost of the one-token-per-number rounding);
- ``lm-<pooling>``: the lab LM head (frozen MiniLM, the given poolings) on the compact text of the states.

Each student is fitted to the teacher's Q-values (value and advantages weighted so the small differences
between a day's actions count), then scored on held-out states (action agreement with the teacher, the
teacher's regret of the student's choice) and by one greedy season in DSSAT on the site's fixed weather.

    python benchmarks/lm_distill_probe.py runs/learning_curves/florida-1982__mlp__0 --states 12000
"""

from __future__ import annotations

import argparse
import os
import time

import numpy as np
import torch

from lmag_core.agents.lm_qnetwork import LMQNetwork, LMQNetworkConfig
from lmag_core.agents.policy import Agent, LMAgent, MLPAgent
from lmag_core.evaluation import evaluate
from lmag_core.text.tokens import default_token_table
from lmag_core.training import runs
from lmag_core.variables import NORMALISED_MAX

ADVANTAGE_WEIGHT = 100.0  # a day's actions differ by ~0.01-0.05 (k$/ha) against a value of ~1.4


class QuantisedMLPAgent(MLPAgent):
    """The MLP agent on the state rounded to the text's integers (its inputs are integer / 300)."""

    def preprocess_batch(self, observations):
        return np.floor(super().preprocess_batch(observations) * NORMALISED_MAX + 0.5).clip(0, NORMALISED_MAX) \
            .astype(np.float32) / NORMALISED_MAX


def fit(head: torch.nn.Module, x: torch.Tensor, q: torch.Tensor, train: np.ndarray, epochs: int,
        lr: float, seed: int) -> None:
    """Regress ``head(x)`` on the teacher's ``q``: value (mean over actions) and advantages separately."""
    params = [p for p in head.parameters() if p.requires_grad]
    opt = torch.optim.Adam(params, lr=lr)
    rng = np.random.default_rng(seed)
    idx = np.flatnonzero(train)
    steps = epochs * (len(idx) // 256)
    sched = torch.optim.lr_scheduler.CosineAnnealingLR(opt, steps)
    for _ in range(epochs):
        rng.shuffle(idx)
        for start in range(0, len(idx) - 255, 256):
            b = torch.as_tensor(idx[start:start + 256])
            pred, target = head(x[b]), q[b]
            pv, tv = pred.mean(1, keepdim=True), target.mean(1, keepdim=True)
            loss = ((pv - tv) ** 2).mean() + ADVANTAGE_WEIGHT * (((pred - pv) - (target - tv)) ** 2).mean()
            opt.zero_grad()
            loss.backward()
            opt.step()
            sched.step()


def held_out_scores(pred: np.ndarray, q: np.ndarray) -> tuple[float, float]:
    """Share of states where the student picks the teacher's action; the teacher's mean regret (k$/ha)."""
    student, teacher = pred.argmax(1), q.argmax(1)
    regret = q[np.arange(len(q)), teacher] - q[np.arange(len(q)), student]
    return float((student == teacher).mean()), float(regret.mean())


def season_return(agent: Agent, site: str) -> tuple[float, float, float, float]:
    s = evaluate(agent, site=site, reward="RF1").summary.loc["mean"]
    return float(s["return"]), float(s["n_kg_ha"]), float(s["irrigation_mm"]), float(s["yield_kg_ha"])


def main() -> None:
    p = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    p.add_argument("teacher", help="a trained MLP run folder (best checkpoint: the teacher; latest: its states)")
    p.add_argument("--states", type=int, default=12000, help="distinct states sampled (default 12000)")
    p.add_argument("--poolings", nargs="+", default=["cls", "flatten"])
    p.add_argument("--epochs", type=int, default=30)
    p.add_argument("--site", default="florida-1982")
    args = p.parse_args()
    os.environ.setdefault("HF_HUB_OFFLINE", "1")
    torch.manual_seed(0)
    from safetensors.torch import load_file

    teacher = Agent.load(runs.checkpoint_dir(args.teacher, "best") / "agent")
    replay = load_file(runs.checkpoint_dir(args.teacher, "latest") / "replay.safetensors")
    distinct = np.unique(replay["observations"].numpy(), axis=0)
    rng = np.random.default_rng(0)
    states = distinct[rng.choice(len(distinct), min(args.states, len(distinct)), replace=False)]
    q = torch.as_tensor(teacher.q_values_batch(states))
    train = rng.random(len(states)) < 0.9
    integers = np.floor(states * NORMALISED_MAX + 0.5).clip(0, NORMALISED_MAX).astype(np.int64)
    ids = torch.as_tensor(default_token_table().ids(integers))
    print(f"{len(distinct)} distinct states in the teacher's replay buffer, {len(states)} sampled, 10 % held out")
    print(f"teacher (MLP, continuous state): RF1 {season_return(teacher, args.site)}")
    print(f"{'student':18s} {'agree':>6s} {'regret':>7s}  season: return, N kg/ha, W mm, yield kg/ha  [fit s]")

    t0 = time.time()
    student = QuantisedMLPAgent(teacher.n_layers, seed=1, dueling=True)
    x = torch.as_tensor(integers.astype(np.float32) / NORMALISED_MAX)
    fit(student.network, x, q, train, args.epochs, 1e-3, 0)
    with torch.no_grad():
        pred = student.network(x[~train]).numpy()
    agree, regret = held_out_scores(pred, q[~train].numpy())
    print(f"{'mlp-quantised':18s} {agree:6.3f} {regret:7.4f}  {season_return(student, args.site)}  "
          f"[{time.time() - t0:.0f}]", flush=True)

    for pooling in args.poolings:
        t0 = time.time()
        config = LMQNetworkConfig(mode="frozen", pooling=pooling, seq_len=ids.shape[1], dueling=True,
                                  cache_size=len(ids) + 1000, seed=1)
        net = LMQNetwork(config)
        with torch.no_grad():
            x = torch.cat([net.head_input(ids[i:i + 512], use_cache=False) for i in range(0, len(ids), 512)])
        fit(net.head, x, q, train, args.epochs, 1e-3, 0)
        with torch.no_grad():
            pred = net.head(x[~train]).numpy()
        agree, regret = held_out_scores(pred, q[~train].numpy())
        agent = LMAgent(teacher.n_layers, network=net)
        print(f"{'lm-' + pooling:18s} {agree:6.3f} {regret:7.4f}  {season_return(agent, args.site)}  "
              f"[{time.time() - t0:.0f}]", flush=True)
        del x, net, agent


if __name__ == "__main__":
    main()
