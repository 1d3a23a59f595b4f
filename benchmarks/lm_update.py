"""Milliseconds per DQN update of the LM Q-network, per training mode and batch size, on this CPU.

One update = target forward under no_grad on the next states + online forward/backward on the states +
Adam step, loss = MSE between the taken action's Q and the TD target (as in CleanRL's DQN). Modes:
``full`` (end-to-end), ``top-k`` (k=1: only the top layer and head train, lower-layer output cached) and
``frozen`` (head only, pooled final hidden states cached), each with the paper's ``flatten`` head (all 27
token vectors, head input 27 * 384 for MiniLM) and with ``+cls`` pooling (the [CLS] vector, head input 384;
the last layer then computes the [CLS] position only). Ratios compare like with like: ``top-k`` and
``frozen`` against ``full``, the ``+cls`` modes against ``full+cls``.

Cached modes are timed warm: the states of the replay sample are already in the cache, as they are after
their first visit in training (the first visit costs one forward of the frozen layers, paid when acting).
These machines are noisy (the same full update varies by +-30% between minutes), so every mode is timed
in each of ``--rounds`` interleaved rounds, and each ratio is the median of the per-round ratios, with
their range. Acting latency is one state -> 25 Q-values (median of repeats).

Run (lmag installed, or PYTHONPATH=.):  HF_HUB_OFFLINE=1 TRANSFORMERS_OFFLINE=1 python benchmarks/lm_update.py
      python benchmarks/lm_update.py --batches 32 --models all-MiniLM-L6-v2 --rounds 1   (quick)

Floors, in FLOPs at batch 512 (MiniLM layer: ~49 GFLOP forward over 512 x 27 tokens). ``full`` runs 6
layers forward for the target, 6 forward and ~6 x 2 backward for the online network: ~1170 GFLOP.
``top-k`` (k=1) runs one layer: ~190 GFLOP with the flatten head, so full/top-k cannot pass ~6x with the
paper's head, whatever the implementation, when both run at the same FLOP rate. ``frozen`` with the flatten
head is bound by its first layer (27 * 384 -> 512): ~8 GFLOP per update, >= 28 ms at this CPU's measured
~290 GFLOP/s fp32 peak, so full/frozen stays near 100x. With [CLS] pooling top-k's layer does ~1/5 of the
work and the frozen head ~1/30 (about 1.4 GFLOP per update), which is how ``+cls`` passes 8x and 500x.

Tried and rejected on this CPU (2 cores, fp32): torch.compile gave no speed-up and LoRA on the full
encoder only 1-2x (the forward through all layers remains). bf16 autocast would speed up every mode alike
(this CPU has AMX) and changes the numbers the cache-equivalence tests pin to 1e-5, so it is not used.
"""

from __future__ import annotations

import argparse
import copy
import statistics
import time

import numpy as np
import torch

from lmag_core.agents import MINILM, RANDOM_DISTILBERT, LMQNetwork, LMQNetworkConfig, load_encoder
from lmag_core.text.tokens import default_token_table

GAMMA = 0.99  # discount factor (paper)
LEARNING_RATE = 1e-5  # Adam learning rate (paper)
N_VALUES = 25  # Florida state: 16 scalars + 9 soil layers
N_ACTIONS = 25


def random_states(rng: np.random.Generator, n: int) -> np.ndarray:
    """Token ids (n, 27) of random compact states."""
    return default_token_table().ids(rng.integers(0, 301, size=(n, N_VALUES)))


class UpdateTimer:
    """Online and target networks of one mode ('full', 'top-k', 'frozen', optionally '+cls'), and Adam."""

    def __init__(self, model, mode: str, cache_size: int) -> None:
        training_mode, _, pooling = mode.partition("+")
        config = LMQNetworkConfig(
            mode=training_mode, top_k=1, pooling=pooling or "flatten", cache_size=cache_size
        )
        self.online = LMQNetwork(config, encoder_model=copy.deepcopy(model))
        self.target = self.online.make_target()
        # fused Adam: a 3x faster step than the default on this CPU
        self.optimiser = torch.optim.Adam(self.online.trainable_parameters(), lr=LEARNING_RATE, fused=True)
        self.warm: set[int] = set()

    def update(self, batch: dict) -> None:
        with torch.no_grad():
            next_q = self.target.q_values(batch["next_states"]).max(dim=1).values
            td_target = batch["rewards"] + GAMMA * next_q * (1 - batch["dones"])
        q = self.online.q_values(batch["states"]).gather(1, batch["actions"][:, None]).squeeze(1)
        loss = torch.nn.functional.mse_loss(q, td_target)
        self.optimiser.zero_grad()
        loss.backward()
        self.optimiser.step()

    def time(self, batch: dict, repeats: int) -> list[float]:
        """ms of each of ``repeats`` updates; the first call per batch warms the cache and allocations."""
        if id(batch) not in self.warm:
            self.update(batch)
            self.warm.add(id(batch))
        times = []
        for _ in range(repeats):
            start = time.perf_counter()
            self.update(batch)
            times.append((time.perf_counter() - start) * 1000)
        return times


def make_batch(rng: np.random.Generator, size: int) -> dict:
    return {
        "states": random_states(rng, size),
        "next_states": random_states(rng, size),
        "actions": torch.as_tensor(rng.integers(0, N_ACTIONS, size=size)),
        "rewards": torch.as_tensor(rng.normal(size=size), dtype=torch.float32),
        "dones": torch.zeros(size),
    }


def acting_ms(model, repeats: int, rng: np.random.Generator) -> float:
    """Median ms from one state's token ids to its 25 Q-values (full forward, no cache)."""
    online = LMQNetwork(LMQNetworkConfig(mode="full"), encoder_model=copy.deepcopy(model))
    online.eval()
    times = []
    with torch.no_grad():
        for _ in range(repeats + 1):
            ids = random_states(rng, 1)
            start = time.perf_counter()
            q = online.q_values(ids)
            times.append((time.perf_counter() - start) * 1000)
    assert q.shape == (1, N_ACTIONS)
    return statistics.median(times[1:])


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--batches", type=int, nargs="+", default=[32, 128, 512], help="batch sizes")
    parser.add_argument("--models", nargs="+", default=[MINILM, RANDOM_DISTILBERT], help="encoders")
    parser.add_argument(
        "--modes",
        nargs="+",
        default=["full", "top-k", "frozen", "full+cls", "top-k+cls", "frozen+cls"],
        help="training modes; '+cls' pools the [CLS] vector instead of flattening all tokens",
    )
    parser.add_argument("--rounds", type=int, default=3, help="interleaved rounds over all modes")
    parser.add_argument(
        "--repeats", type=int, default=5, help="timed updates per cell and round (cached modes)"
    )
    parser.add_argument("--full-repeats", type=int, default=1, help="timed updates per cell and round, full")
    parser.add_argument("--act-repeats", type=int, default=50, help="acting latency repeats")
    parser.add_argument("--threads", type=int, default=None, help="torch threads (default: torch's choice)")
    args = parser.parse_args()
    if args.threads:
        torch.set_num_threads(args.threads)
    rng = np.random.default_rng(0)
    batches = {size: make_batch(rng, size) for size in args.batches}
    cache_size = 2 * sum(args.batches) + 16  # every sampled state stays cached
    print(
        f"torch {torch.__version__}, {torch.get_num_threads()} threads; ms per DQN update "
        f"(median over {args.rounds} interleaved rounds)"
    )
    header = f"{'model':<20} {'mode':<11}" + "".join(f"{'b=' + str(b):>12}" for b in args.batches)
    ratio_lines = []
    for name in args.models:
        model = load_encoder(name)
        timers = {mode: UpdateTimer(model, mode, cache_size) for mode in args.modes}
        per_round: dict[tuple[str, int], list[float]] = {(m, b): [] for m in args.modes for b in args.batches}
        for _ in range(args.rounds):
            for size, batch in batches.items():
                for mode, timer in timers.items():
                    repeats = args.full_repeats if mode.startswith("full") else args.repeats
                    per_round[mode, size].append(statistics.median(timer.time(batch, repeats)))
        print(header)
        print("-" * len(header))
        for mode in args.modes:
            cells = "".join(f"{statistics.median(per_round[mode, b]):>12.1f}" for b in args.batches)
            print(f"{name:<20} {mode:<11}{cells}", flush=True)
        big = max(args.batches)
        for mode in ("top-k", "frozen", "top-k+cls", "frozen+cls"):
            base = "full+cls" if mode.endswith("+cls") else "full"
            if base in timers and mode in timers:
                ratios = [f / m for f, m in zip(per_round[base, big], per_round[mode, big], strict=True)]
                ratio_lines.append(
                    f"{name}: {base}/{mode} at batch {big} = {statistics.median(ratios):.1f}x "
                    f"(rounds: {min(ratios):.1f}-{max(ratios):.1f}x)"
                )
        del timers, model
    print()
    print("\n".join(ratio_lines))
    if MINILM in args.models:
        latency = acting_ms(load_encoder(MINILM), args.act_repeats, rng)
        print(f"{MINILM}: acting latency (1 state -> 25 Q-values, full forward) = {latency:.1f} ms")


if __name__ == "__main__":
    main()
