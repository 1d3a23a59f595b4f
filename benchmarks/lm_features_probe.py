"""Do frozen MiniLM features still hold the state? A linear read-out of each value from each head input.

Takes the states an LM run stored in its replay buffer (token ids of the compact text), computes the frozen
encoder's head inputs for a sample of them ([CLS], masked mean, flatten, and flatten of the embedding layer
alone), fits a ridge regression from each to every normalised state value (0..300) on 80 % of the states and
prints the held-out R² and RMSE (in normalised steps) per variable. R² near 1 means the information is there;
then a head that learns slowly is slow for another reason than missing information.

    python benchmarks/lm_features_probe.py runs/learning_curves/florida-1982__lm__0 --states 1500
"""

from __future__ import annotations

import argparse
import os

import numpy as np
import torch

from lmag_core.agents.lm_qnetwork import LMQNetwork, LMQNetworkConfig
from lmag_core.text.tokens import default_token_table
from lmag_core.training import runs
from lmag_core.variables import flat_names


def ridge_r2(x: np.ndarray, y: np.ndarray, train: np.ndarray, lam: float) -> tuple[np.ndarray, np.ndarray]:
    """Held-out R² and RMSE per column of ``y`` of a ridge fit on standardised ``x`` (dual form if wide)."""
    x = (x - x[train].mean(0)) / (x[train].std(0) + 1e-6)
    xtr, xte, mean = x[train], x[~train], y[train].mean(0)
    if xtr.shape[1] > xtr.shape[0]:
        alpha = np.linalg.solve(xtr @ xtr.T + lam * np.eye(len(xtr)), y[train] - mean)
        pred = xte @ (xtr.T @ alpha) + mean
    else:
        pred = xte @ np.linalg.solve(xtr.T @ xtr + lam * np.eye(xtr.shape[1]), xtr.T @ (y[train] - mean)) + mean
    err = y[~train] - pred
    return 1 - (err ** 2).sum(0) / (((y[~train] - y[~train].mean(0)) ** 2).sum(0) + 1e-9), np.sqrt((err ** 2).mean(0))


def main() -> None:
    p = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    p.add_argument("run", help="an LM run folder (its latest checkpoint's replay buffer holds the states)")
    p.add_argument("--states", type=int, default=1500, help="distinct states sampled (default 1500)")
    args = p.parse_args()
    os.environ.setdefault("HF_HUB_OFFLINE", "1")
    torch.set_num_threads(1)
    from safetensors.torch import load_file

    ids = load_file(runs.checkpoint_dir(args.run, "latest") / "replay.safetensors")["observations"].numpy()
    distinct = np.unique(ids, axis=0)
    states = distinct[np.random.default_rng(0).choice(len(distinct), min(args.states, len(distinct)), replace=False)]
    value_of = {int(t): i for i, t in enumerate(default_token_table().table)}
    values = np.vectorize(value_of.__getitem__)(states[:, 1:-1]).astype(float)
    names = flat_names(values.shape[1] - 16)
    net = LMQNetwork(LMQNetworkConfig(mode="frozen", pooling="flatten", seq_len=states.shape[1]))
    with torch.no_grad():
        t = torch.as_tensor(states)
        hidden = torch.cat([net._lower_forward(t[i:i + 256], torch.ones_like(t[i:i + 256]))
                            for i in range(0, len(t), 256)])
        embedded = torch.cat([net.embeddings(t[i:i + 256]) for i in range(0, len(t), 256)])
    heads = {"cls": hidden[:, 0], "mean": hidden.mean(1), "flatten": hidden.flatten(1),
             "embeddings flatten": embedded.flatten(1)}
    train = np.arange(len(states)) < int(0.8 * len(states))
    print(f"{len(distinct)} distinct states in the replay buffer, {len(states)} sampled; ridge, held-out 20 %")
    for head, x in heads.items():
        fits = [ridge_r2(x.numpy().astype(np.float64), values, train, lam) for lam in (0.1, 1, 10, 100, 1000)]
        r2, rmse = max(fits, key=lambda f: np.median(f[0]))
        print(f"{head:20s} median R² {np.median(r2):.3f} (min {r2.min():.3f}: {names[int(r2.argmin())]})")
        print("    " + " ".join(f"{n} {a:.2f}/{b:.1f}" for n, a, b in zip(names, r2, rmse, strict=True)))


if __name__ == "__main__":
    main()
