"""Checkpoints of a training run: what one holds, writing it atomically, and restoring a learner from it.

A checkpoint holds ``agent/`` (agent.json + safetensors), ``target.safetensors``, ``optimizer.pt`` (read with
``torch.load(weights_only=True)``), ``replay.safetensors``, ``rng.safetensors``, ``state.json`` (counters,
NumPy RNG state) and, where greedy evaluations were still out, their snapshots
(:data:`~lmag_core.training.evaluator.PENDING_FILE`): nothing is unpickled. The pointer of a checkpoint carries the
checksum of each of its files (:mod:`lmag_core.training.runs`); a resume whose latest checkpoint is damaged falls back
to the previous one, and one that cannot resume raises :class:`~lmag_core.training.runs.RunFileError` naming the file.
"""

from __future__ import annotations

import json
import math
from collections.abc import Callable
from dataclasses import asdict, dataclass, field
from pathlib import Path

import numpy as np
import torch

from lmag_core.agents.dqn import DQN
from lmag_core.agents.policy import Agent
from lmag_core.agents.replay import ReplayBuffer
from lmag_core.training import runs
from lmag_core.training.evaluator import PENDING_FILE, load_pending, save_pending
from lmag_core.training.runs import EPISODE_LOG, checkpoint_dir, read_log


@dataclass
class TrainState:
    """Counters saved in every checkpoint."""

    episodes_done: int = 0
    global_step: int = 0  # environment steps (all envs; reset steps not counted)
    updates: int = 0
    best_return: float = -math.inf
    elapsed_s: float = 0.0  # training wall time over all sessions
    sessions: int = 1
    losses: list = field(default_factory=list)  # update stats since the last logged episode (not saved)


def save_checkpoint(run_dir: Path, name: str, agent: Agent, dqn: DQN | None = None,
                    replay: ReplayBuffer | None = None, rng: np.random.Generator | None = None,
                    state: TrainState | None = None, pending: dict | None = None) -> Path:
    """Write a checkpoint folder atomically and point ``name`` ('latest' or 'best') at it, with checksums.

    'latest' keeps the checkpoint before it as the pointer's ``previous`` (what a resume falls back to), and
    the snapshots of the evaluations still in flight (``pending``), which a resume sends out again.
    """
    from safetensors.torch import save_file

    folder = f"{name}-ep{state.episodes_done:06d}" if state is not None else name
    info = {"episodes_done": state.episodes_done} if state is not None else {}
    with runs.new_checkpoint(run_dir, name, folder, keep_previous=name == "latest", **info) as tmp:
        agent.save(tmp / runs.AGENT_DIR)
        if dqn is not None:  # a full, resumable checkpoint
            save_file({k: v.detach().contiguous() for k, v in dqn.target_network.state_dict().items()},
                      tmp / "target.safetensors")
            torch.save(dqn.optimizer.state_dict(), tmp / "optimizer.pt")
            save_file(replay.state_dict(), tmp / "replay.safetensors")
            save_file({"torch": torch.get_rng_state()}, tmp / "rng.safetensors")
            counters = {k: v for k, v in asdict(state).items() if k != "losses"}
            counters["best_return"] = None if counters["best_return"] == -math.inf else counters["best_return"]
            (tmp / "state.json").write_text(json.dumps(
                {"counters": counters, "replay": replay.counters(), "exploration_rng": rng.bit_generator.state},
                indent=2))
            save_pending(tmp, pending or {})
    return checkpoint_dir(run_dir, name)


def _part(path: Path, read: Callable[[Path], object]) -> object:
    """``read(path)``, a failure of which becomes a RunFileError naming the file."""
    try:
        return read(path)
    except runs.RunFileError:
        raise
    except Exception as err:  # safetensors, torch.load, JSON and state-dict errors alike: the file is bad
        raise runs.damaged(path, err) from None


def load_checkpoint(folder: Path, dqn: DQN, replay: ReplayBuffer, rng: np.random.Generator) -> TrainState:
    """Restore networks, optimiser, replay and RNG states from a full checkpoint; returns the counters.

    A missing, damaged or misfitting file raises :class:`~lmag_core.training.runs.RunFileError` naming it.
    """
    from safetensors.torch import load_file

    saved = Agent.load(folder / runs.AGENT_DIR)  # a RunFileError of its own names the agent's file
    _part(folder / runs.AGENT_DIR, lambda _: dqn.q_network.load_state_dict(saved.network.state_dict()))
    _part(folder / "target.safetensors", lambda p: dqn.target_network.load_state_dict(load_file(p)))
    _part(folder / "optimizer.pt", lambda p: dqn.optimizer.load_state_dict(torch.load(p, weights_only=True)))
    data = _part(folder / "state.json", lambda p: _state_json(json.loads(p.read_text())))
    _part(folder / "replay.safetensors",
          lambda p: replay.load_state_dict(load_file(p), data["replay"]["pos"], data["replay"]["full"]))

    def counters_and_rng(_: Path) -> None:
        replay.load_counters(data["replay"])
        rng.bit_generator.state = data["exploration_rng"]

    _part(folder / "state.json", counters_and_rng)
    _part(folder / "rng.safetensors", lambda p: torch.set_rng_state(load_file(p)["torch"]))
    counters = data["counters"]
    if counters["best_return"] is None:
        counters["best_return"] = -math.inf
    state = TrainState(**counters)
    dqn.updates = state.updates
    return state


def _state_json(data: object) -> dict:
    keys = {"counters", "replay", "exploration_rng"}
    if not isinstance(data, dict) or not keys <= set(data) or not isinstance(data["counters"], dict):
        raise ValueError(f"expected the keys {', '.join(sorted(keys))}")
    TrainState(**data["counters"])  # unknown or missing counters raise here
    return data


def restore(run_dir: Path, learner) -> tuple[TrainState, dict | None, str | None]:
    """The latest checkpoint loaded into ``learner`` (its ``dqn``, ``replay``, ``rng`` and
    ``pending_evaluations``; nothing is written): its counters, the pointer entry it
    came from and, when it is the previous checkpoint because the latest is damaged, a warning to show.

    No checkpoint yet: fresh counters. Neither checkpoint usable: RunFileError naming the damaged file.
    """
    entries = runs.checkpoint_entries(run_dir, "latest")
    failures: list[runs.RunFileError] = []
    for entry in entries:
        try:
            folder = runs.verify_checkpoint(run_dir, "latest", entry)
            state = load_checkpoint(folder, learner.dqn, learner.replay, learner.rng)
            learner.pending_evaluations = _part(folder / PENDING_FILE, lambda p: load_pending(p.parent))
        except runs.RunFileError as err:
            failures.append(err)
            continue
        state.sessions += 1
        if not failures:
            return state, entry, None
        logged = [r["episode"] for r in read_log(run_dir) if isinstance(r.get("episode"), int)]
        last = max([state.episodes_done - 1, *logged, entries[0].get("episodes_done", 0) - 1])
        done = state.episodes_done
        span = f"episode {done}" if last == done else f"episodes {done}-{last}"
        rerun = f"{span} (as numbered in {EPISODE_LOG}) will be re-run" if last >= done else "no episode is lost"
        bad = failures[0]
        return state, entry, (f"{bad.path}: {bad.problem}; resuming from the previous checkpoint "
                              f"{entry['checkpoint']} ({done} done): {rerun}")
    if not entries:
        return TrainState(), None, None
    first = failures[0]
    others = "".join(f"; the previous checkpoint is damaged too ({e.path}: {e.problem})" for e in failures[1:])
    raise runs.RunFileError(first.path, first.problem + others,
                            "no good checkpoint to resume from: restore the file from a copy, or start the run "
                            "again (lmag train --out <new folder>)")


def _check_best(run_dir: Path, state: TrainState) -> str | None:
    """A warning when the 'best' checkpoint is damaged; the next evaluated episode then writes a new one."""
    if not runs.has_checkpoint(run_dir, "best"):
        return None
    try:
        runs.verify_checkpoint(run_dir, "best", under=runs.AGENT_DIR)
    except runs.RunFileError as err:
        state.best_return = -math.inf
        return f"{err.path}: {err.problem}; the next evaluated episode writes a new best checkpoint"
    return None
