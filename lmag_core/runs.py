"""The run folder: its layout, its logs, atomic writes and checkpoint pointers (one place; no torch here).

A training run is a folder::

    runs/<site>__<reward>__<agent>__<seed>__<time>/
        config.json              the DQNConfig that made the run (loading rejects unknown keys)
        episodes.jsonl           one line per finished training season
        evaluations.jsonl        greedy evaluations (when the config's eval_every > 0)
        latest.json, best.json   pointers {"checkpoint": "<folder>"}, each replaced atomically
        checkpoints/<folder>/    agent/ (agent.json + safetensors) and, for 'latest', the learner's state

A checkpoint folder is written under a temporary name and renamed; a pointer is written to a temporary file
and ``os.replace``d, so a kill at any moment leaves the previous checkpoint usable. An *agent folder* is the
``agent/`` part alone (``agent.json`` plus weights): what ``save`` writes and ``load_policy`` reads.

Training (:mod:`lmag_core.training`), the ``lmag`` command, :func:`lmag_core.catalog.load_policy` and the
lab's training monitor all go through this module.
"""

from __future__ import annotations

import json
import os
import shutil
import time
from collections.abc import Iterator
from contextlib import contextmanager
from pathlib import Path

CONFIG_FILE = "config.json"
EPISODE_LOG = "episodes.jsonl"
EVAL_LOG = "evaluations.jsonl"
CHECKPOINTS = "checkpoints"
POINTERS = {"latest": "latest.json", "best": "best.json"}
AGENT_DIR = "agent"  # inside a checkpoint folder
AGENT_FILE = "agent.json"  # marks an agent folder
TMP_PREFIX = ".tmp-"


def run_name(config) -> str:
    """``{site}__{reward}__{agent}__{seed}__{time}`` (CleanRL's convention) of a training config."""
    reward = config.reward.replace(",", "_")
    return f"{config.site}__{reward}__{config.agent_label}__{config.seed}__{time.strftime('%Y%m%d-%H%M%S')}"


def write_atomic(path: str | Path, text: str) -> None:
    """Replace ``path`` with ``text`` so that a reader sees the old or the new file, never a torn one."""
    path = Path(path)
    tmp = path.with_name(f".{path.name}.tmp-{os.getpid()}")
    tmp.write_text(text)
    os.replace(tmp, path)


# -- what a folder is ------------------------------------------------------------------------------------
def is_run_folder(path: str | Path) -> bool:
    return (Path(path) / CONFIG_FILE).is_file()


def is_agent_folder(path: str | Path) -> bool:
    return (Path(path) / AGENT_FILE).is_file()


# -- logs ------------------------------------------------------------------------------------------------
def log_path(run_dir: str | Path, log: str = EPISODE_LOG) -> Path:
    """A run's log file; ``run_dir`` may also be the log file itself."""
    path = Path(run_dir)
    return path if path.suffix == ".jsonl" else path / log


def read_log(path: str | Path, log: str = EPISODE_LOG) -> list[dict]:
    """The complete lines of a JSONL log (a run folder reads its ``log``); a torn last line is skipped."""
    path = log_path(path, log)
    if not path.is_file():
        return []
    rows = []
    for line in path.read_text().splitlines():
        try:
            rows.append(json.loads(line))
        except json.JSONDecodeError:  # the line a killed process was writing
            continue
    return rows


def append_log(run_dir: str | Path, log: str, row: dict) -> None:
    with log_path(run_dir, log).open("a") as f:
        f.write(json.dumps(row) + "\n")


def cut_logs(run_dir: str | Path, episodes_done: int) -> None:
    """Drop log rows of episodes after a checkpoint, so that a resumed run logs every episode exactly once."""
    for log in (EPISODE_LOG, EVAL_LOG):
        path = log_path(run_dir, log)
        rows = [r for r in read_log(path) if r["episode"] < episodes_done]
        write_atomic(path, "".join(json.dumps(r) + "\n" for r in rows))


# -- checkpoints -----------------------------------------------------------------------------------------
def checkpoint_dir(run_dir: str | Path, which: str = "latest") -> Path:
    """The checkpoint folder that ``latest.json`` or ``best.json`` points to (best falls back to latest)."""
    run_dir = Path(run_dir)
    if which not in POINTERS:
        raise ValueError(f"checkpoint must be one of {', '.join(POINTERS)}, not {which!r}")
    for name in ((which, "latest") if which == "best" else (which,)):
        pointer = run_dir / POINTERS[name]
        if pointer.is_file():
            return run_dir / CHECKPOINTS / json.loads(pointer.read_text())["checkpoint"]
    raise FileNotFoundError(f"{run_dir} has no {which} checkpoint (no {POINTERS[which]}); is it a training run?")


def has_checkpoint(run_dir: str | Path, which: str = "latest") -> bool:
    return (Path(run_dir) / POINTERS[which]).is_file()


def agent_folder(run_dir: str | Path, which: str = "best") -> Path:
    """The agent folder of a run's ``best`` or ``latest`` checkpoint."""
    return checkpoint_dir(run_dir, which) / AGENT_DIR


@contextmanager
def new_checkpoint(run_dir: str | Path, which: str, folder: str) -> Iterator[Path]:
    """Yield a temporary folder to fill; on success rename it to ``checkpoints/<folder>`` and point ``which`` at it.

    Checkpoint folders no pointer names any more are then removed. A failure leaves the previous checkpoint.
    """
    run_dir = Path(run_dir)
    root = run_dir / CHECKPOINTS
    tmp = root / f"{TMP_PREFIX}{folder}-{os.getpid()}"
    final = root / folder
    shutil.rmtree(tmp, ignore_errors=True)
    tmp.mkdir(parents=True)
    try:
        yield tmp
    except BaseException:
        shutil.rmtree(tmp, ignore_errors=True)
        raise
    if final.exists():
        shutil.rmtree(final)
    os.rename(tmp, final)
    write_atomic(run_dir / POINTERS[which], json.dumps({"checkpoint": folder}) + "\n")
    _remove_unreferenced(run_dir)


def _remove_unreferenced(run_dir: Path) -> None:
    keep = {json.loads((run_dir / p).read_text())["checkpoint"] for p in POINTERS.values() if (run_dir / p).is_file()}
    for child in (run_dir / CHECKPOINTS).iterdir():
        if child.name not in keep and not child.name.startswith(TMP_PREFIX):
            shutil.rmtree(child, ignore_errors=True)
