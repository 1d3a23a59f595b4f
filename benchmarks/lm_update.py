"""Milliseconds per DQN update of the LM Q-network, per training mode and batch size, on this CPU.

One update = target forward under no_grad on the next states + online forward/backward on the states +
Adam step, loss = MSE between the taken action's Q and the TD target (as in CleanRL's DQN). Modes:
``full`` (end-to-end), ``top-k`` (k=1: only the top layer and head train, lower-layer output cached) and
``frozen`` (head only, final hidden states cached). Cached modes are timed warm: the states of the
replay sample are already in the feature cache, as they are after their first visit in training (the
first visit costs one forward of the frozen layers, paid when acting). ``full`` is measured in the same run
so the ratios compare like with like. ``frozen+cls`` is the frozen mode with [CLS] pooling (head input 384
instead of 27 * 384), shown because the paper's flatten head dominates the frozen update. Acting latency
is one state -> 25 Q-values (median of repeats).

Run (lmag installed, or PYTHONPATH=.):  HF_HUB_OFFLINE=1 TRANSFORMERS_OFFLINE=1 python benchmarks/lm_update.py
      python benchmarks/lm_update.py --batches 32 --models all-MiniLM-L6-v2 --repeats 1   (quick)

Floors: ``frozen`` with the paper's flatten head is bound by its first layer (27 * 384 -> 512 for MiniLM):
target forward + online forward + weight gradient are ~16 GFLOP per update at batch 512, ~65 ms at this
CPU's ~250 GFLOP/s, so full/frozen stays near 100-250x; only a smaller head input (``frozen+cls``) goes
past 500x. ``top-k`` k=1 runs 1 of 6 layers forward twice and backward once (~4 of full's ~24 layer-passes).

Tried and rejected on this CPU (2 cores, fp32): bf16 autocast was ~9x slower, torch.compile gave no
speed-up, and LoRA on the full encoder only 1-2x (the forward through all layers remains).
"""

from __future__ import annotations

import argparse
import statistics
import time

import numpy as np
import torch

from lmag_core.agents import MINILM, RANDOM_DISTILBERT, LMQNetworkConfig, load_encoder, make_online_and_target
from lmag_core.text.tokens import default_token_table

GAMMA = 0.99  # discount factor (paper)
LEARNING_RATE = 1e-5  # Adam learning rate (paper)
N_VALUES = 25  # Florida state: 16 scalars + 9 soil layers


def random_states(rng: np.random.Generator, n: int) -> np.ndarray:
    """Token ids (n, 27) of random compact states."""
    return default_token_table().ids(rng.integers(0, 301, size=(n, N_VALUES)))


def time_updates(model, mode: str, batch: int, repeats: int, rng: np.random.Generator) -> float:
    """Median ms of one DQN update; ``mode`` is a training mode, '+cls' selects [CLS] pooling."""
    mode, _, pooling = mode.partition("+")
    config = LMQNetworkConfig(mode=mode, top_k=1, pooling=pooling or "flatten", cache_size=4 * batch)
    online, target = make_online_and_target(config, encoder_model=model)
    # fused Adam: a 3x faster step than the default on this CPU
    optimiser = torch.optim.Adam(online.trainable_parameters(), lr=LEARNING_RATE, fused=True)
    states, next_states = random_states(rng, batch), random_states(rng, batch)
    actions = torch.as_tensor(rng.integers(0, 25, size=batch))
    rewards = torch.as_tensor(rng.normal(size=batch), dtype=torch.float32)
    dones = torch.zeros(batch)
    if online.cache is not None:  # warm cache: the sampled states were seen before
        with torch.no_grad():
            online.features(states)
            online.features(next_states)

    def update() -> None:
        with torch.no_grad():
            td_target = rewards + GAMMA * target.q_values(next_states).max(dim=1).values * (1 - dones)
        q = online.q_values(states).gather(1, actions[:, None]).squeeze(1)
        loss = torch.nn.functional.mse_loss(q, td_target)
        optimiser.zero_grad()
        loss.backward()
        optimiser.step()

    update()  # warm-up (allocations, Adam state)
    times = []
    for _ in range(repeats):
        start = time.perf_counter()
        update()
        times.append((time.perf_counter() - start) * 1000)
    return statistics.median(times)


def acting_ms(model, repeats: int, rng: np.random.Generator) -> float:
    """Median ms from one state's token ids to its 25 Q-values (full forward, no cache)."""
    online, _ = make_online_and_target(LMQNetworkConfig(mode="full"), encoder_model=model)
    online.eval()
    times = []
    with torch.no_grad():
        for _ in range(repeats + 1):
            ids = random_states(rng, 1)
            start = time.perf_counter()
            q = online.q_values(ids)
            times.append((time.perf_counter() - start) * 1000)
    assert q.shape == (1, 25)
    return statistics.median(times[1:])


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--batches", type=int, nargs="+", default=[32, 128, 512], help="batch sizes")
    parser.add_argument("--models", nargs="+", default=[MINILM, RANDOM_DISTILBERT], help="encoders")
    parser.add_argument(
        "--modes",
        nargs="+",
        default=["full", "top-k", "frozen", "frozen+cls"],
        help="training modes; '+cls' pools the [CLS] vector instead of flattening all tokens",
    )
    parser.add_argument("--repeats", type=int, default=5, help="timed updates per cell (cached modes)")
    parser.add_argument("--full-repeats", type=int, default=1, help="timed updates per cell in full mode")
    parser.add_argument("--act-repeats", type=int, default=50, help="acting latency repeats")
    parser.add_argument("--threads", type=int, default=None, help="torch threads (default: torch's choice)")
    args = parser.parse_args()
    if args.threads:
        torch.set_num_threads(args.threads)
    rng = np.random.default_rng(0)
    print(f"torch {torch.__version__}, {torch.get_num_threads()} threads; ms per DQN update (median)")
    header = f"{'model':<20} {'mode':<10}" + "".join(f"{'b=' + str(b):>12}" for b in args.batches)
    print(header)
    print("-" * len(header))
    results: dict[tuple[str, str, int], float] = {}
    for name in args.models:
        model = load_encoder(name)
        for mode in args.modes:
            repeats = args.full_repeats if mode.startswith("full") else args.repeats
            row = f"{name:<20} {mode:<10}"
            for batch in args.batches:
                results[name, mode, batch] = ms = time_updates(model, mode, batch, repeats, rng)
                row += f"{ms:>12.1f}"
            print(row, flush=True)
    big = max(args.batches)
    for name in args.models:
        full = results.get((name, "full", big))
        for mode in ("top-k", "frozen", "frozen+cls"):
            if full and (name, mode, big) in results:
                print(f"{name}: full/{mode} at batch {big} = {full / results[name, mode, big]:.1f}x")
    if MINILM in args.models:
        latency = acting_ms(load_encoder(MINILM), args.act_repeats, rng)
        print(f"{MINILM}: acting latency (1 state -> 25 Q-values, full forward) = {latency:.1f} ms")


if __name__ == "__main__":
    main()
