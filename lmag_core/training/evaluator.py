"""Greedy evaluation of a training run's agent in a separate process, off the learner's critical path.

Every ``eval_every`` seasons the loop hands this process a snapshot of the agent's trained weights
(:meth:`~lmag_core.agents.policy.Agent.snapshot`) and goes on training; the process plays the evaluation
seasons (its own DSSAT runs and, for an LM agent, its own copy of the frozen encoder) and sends back the row
that :func:`greedy_row` writes. The row is the one an evaluation in the learner would give: the same weights,
the same seeds and one torch thread (``agents.policy.ACTING_THREADS``), and features that do not depend on the
batch they are computed in. The learner keeps each snapshot until its row is back, so the 'best' checkpoint
holds the weights that were evaluated, and a 'latest' checkpoint saves the snapshots still out
(:data:`PENDING_FILE`), which a resume evaluates again.

The process is a fresh interpreter (no torch or OpenMP state forked from the learner) and ends when the run
ends; a failure in it is raised in the learner as an :class:`EvaluatorError`.
"""

from __future__ import annotations

import os
import subprocess
import sys
import traceback
from collections.abc import Iterator
from multiprocessing.connection import Connection
from pathlib import Path

import safetensors.torch
import torch

from lmag_core.errors import LmagError

PENDING_FILE = "pending_evaluations.safetensors"  # in a 'latest' checkpoint: snapshots not evaluated yet
_SEP = "/"  # pending-file keys: "<episodes_done>/<state-dict key>"


class EvaluatorError(LmagError):
    """The evaluation process failed; the message holds its last line and the run folder to resume."""


def greedy_row(agent, config, episodes_done: int, elapsed_s: float) -> dict:
    """evaluate: greedy return under the training reward (mean over ``eval_episodes``), as an evaluations.jsonl row."""
    from lmag_core.agents.policy import one_torch_thread
    from lmag_core.env.play import play

    with one_torch_thread():
        result = play(agent, site=config.site, weather=config.weather, episodes=config.eval_episodes,
                      seed=config.eval_seed, reward=config.reward, mode=config.env_mode,
                      max_episode_steps=config.max_episode_steps)
    means = result.summary.loc["mean"].to_dict()
    return {"episode": episodes_done - 1, "episodes_done": episodes_done, "elapsed_s": elapsed_s,
            **{k: float(v) for k, v in means.items()}}


def _serve(conn_in: Connection, conn_out: Connection) -> None:
    """The evaluation process: build the agent once, then evaluate each snapshot it is sent."""
    from lmag_core.agents.dqn import DQNConfig
    from lmag_core.agents.policy import make_agent

    torch.set_num_threads(1)
    try:
        config_dict, n_layers = conn_in.recv()
        config = DQNConfig.from_dict(config_dict)
        agent = make_agent(config, n_layers)
        while True:
            job = conn_in.recv()
            if job is None:
                return
            episodes_done, elapsed_s, weights = job
            agent.load_snapshot(safetensors.torch.load(weights))
            conn_out.send(("row", greedy_row(agent, config, episodes_done, elapsed_s)))
    except (EOFError, KeyboardInterrupt):
        return
    except BaseException as err:  # sent whole: the learner raises it with this process's traceback
        conn_out.send(("error", f"{type(err).__name__}: {err}", traceback.format_exc()))


class BackgroundEvaluator:
    """Evaluations in flight for one training session: ``submit`` a snapshot, ``done`` collects the rows.

    The process is ``python -m lmag_core.training.evaluator`` on two pipes, not a multiprocessing child: a script that
    calls ``train`` without a ``__main__`` guard would otherwise be imported again in it.
    """

    def __init__(self, config, n_layers: int) -> None:
        to_child, from_parent = os.pipe()
        to_parent, from_child = os.pipe()
        env = dict(os.environ)
        root = str(Path(__file__).resolve().parents[2])  # this lmag_core, wherever it is imported from
        env["PYTHONPATH"] = os.pathsep.join([root, *filter(None, [env.get("PYTHONPATH")])])
        self._process = subprocess.Popen([sys.executable, "-m", "lmag_core.training.evaluator", str(to_child), str(from_child)],
                                         pass_fds=(to_child, from_child), env=env, stdin=subprocess.DEVNULL)
        os.close(to_child)
        os.close(from_child)
        self._send = Connection(from_parent, readable=False)
        self._recv = Connection(to_parent, writable=False)
        self._send.send((config.to_dict(), int(n_layers)))
        self.pending: dict[int, dict[str, torch.Tensor]] = {}  # episodes_done -> snapshot, in submission order

    def submit(self, episodes_done: int, elapsed_s: float, snapshot: dict[str, torch.Tensor]) -> None:
        self.pending[episodes_done] = snapshot
        # as safetensors bytes: torch's own pickling would pass shared-memory handles this process cannot take
        self._send.send((episodes_done, elapsed_s, safetensors.torch.save(snapshot)))

    def done(self, wait: bool = False) -> Iterator[tuple[dict, dict[str, torch.Tensor]]]:
        """(row, snapshot) of each finished evaluation, oldest first; ``wait``: until none is in flight."""
        while self.pending and (wait or self._recv.poll()):
            try:
                message = self._recv.recv()
            except EOFError:
                raise EvaluatorError(f"the evaluation process ended unexpectedly (exit code "
                                     f"{self._process.poll()}); resume the run (lmag train --resume)") from None
            if message[0] == "error":
                raise EvaluatorError(f"greedy evaluation failed: {message[1]}; resume the run (lmag train --resume) "
                                     f"once the cause is fixed\n{message[2]}")
            row = message[1]
            yield row, self.pending.pop(row["episodes_done"])

    def close(self) -> None:
        try:
            self._send.send(None)
        except OSError:
            pass
        self._send.close()
        try:
            self._process.wait(timeout=10)
        except subprocess.TimeoutExpired:
            self._process.kill()
            self._process.wait()
        self._recv.close()


def save_pending(folder: Path, pending: dict[int, dict[str, torch.Tensor]]) -> None:
    """The snapshots still out, into a checkpoint folder (nothing written when there are none)."""
    from safetensors.torch import save_file

    if pending:
        save_file({f"{episodes}{_SEP}{key}": t.contiguous() for episodes, snap in pending.items()
                   for key, t in snap.items()}, folder / PENDING_FILE)


def load_pending(folder: Path) -> dict[int, dict[str, torch.Tensor]]:
    """What :func:`save_pending` wrote, by episodes done (empty when the checkpoint has no such file)."""
    from safetensors.torch import load_file

    path = folder / PENDING_FILE
    if not path.is_file():
        return {}
    out: dict[int, dict[str, torch.Tensor]] = {}
    for name, tensor in load_file(path).items():
        episodes, key = name.split(_SEP, 1)
        out.setdefault(int(episodes), {})[key] = tensor
    return dict(sorted(out.items()))


if __name__ == "__main__":
    _serve(Connection(int(sys.argv[1]), writable=False), Connection(int(sys.argv[2]), readable=False))
