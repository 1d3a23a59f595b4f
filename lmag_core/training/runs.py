"""The run folder: its layout, its logs, atomic writes and checkpoint pointers (one place; no torch here).

A training run is a folder::

    runs/<site>__<reward>__<agent>__<seed>__<time>/
        config.json              the DQNConfig that made the run (loading rejects unknown keys)
        run.json                 {"run_id": <random hex>}: the run's identity, named by its pointers
        episodes.jsonl           one line per finished training season
        evaluations.jsonl        greedy evaluations (when the config's eval_every > 0)
        latest.json, best.json   pointers to checkpoint folders, each replaced atomically
        checkpoints/<folder>/    agent/ (agent.json + safetensors) and, for 'latest', the learner's state
        lock                     while a process trains the run: its pid (lmag_core.training.lock)

A pointer is ``{"checkpoint": <folder>, "run_id": ..., "episodes_done": n, "files": {<path>: <sha256>}}``:
the folder's name (only a folder directly inside this run's ``checkpoints/``) and the checksum of every
file in it. ``latest.json`` also keeps the checkpoint before it as ``"previous"``, so that a resume whose
latest checkpoint is damaged falls back to it. :func:`verify_checkpoint` checks a pointer against its
folder; a pointer without this run's id or checksums, a path out of ``checkpoints/`` or a file whose
checksum differs is refused with a :class:`RunFileError` that names the file and what to do.

A checkpoint folder is written under a temporary name and renamed; a pointer is written to a temporary file
and ``os.replace``d, so a kill at any moment leaves the previous checkpoint usable. An *agent folder* is the
``agent/`` part alone (``agent.json`` plus weights): what ``save`` writes and ``load_policy`` reads.

:func:`lock` and :func:`is_locked` (one writer at a time) are :mod:`lmag_core.training.lock`'s, re-exported.

Training (:mod:`lmag_core.training.loop`), the ``lmag`` command, :func:`lmag_core.policies.catalog.load_policy` and the
lab's training monitor all go through this module.
"""

from __future__ import annotations

import hashlib
import json
import os
import secrets
import shutil
import time
from collections.abc import Iterator
from contextlib import contextmanager
from pathlib import Path

from lmag_core.config import AGENT_FILE
from lmag_core.errors import ConfigError, NoCheckpointError, RunFileError, damaged
from lmag_core.training.lock import LOCK_FILE as LOCK_FILE
from lmag_core.training.lock import STALE_LOCK_WAIT_S as STALE_LOCK_WAIT_S
from lmag_core.training.lock import RunLockedError as RunLockedError
from lmag_core.training.lock import is_locked as is_locked
from lmag_core.training.lock import lock as lock

CONFIG_FILE = "config.json"
RUN_FILE = "run.json"
EPISODE_LOG = "episodes.jsonl"
EVAL_LOG = "evaluations.jsonl"
CHECKPOINTS = "checkpoints"
POINTERS = {"latest": "latest.json", "best": "best.json"}
AGENT_DIR = "agent"  # inside a checkpoint folder
TMP_PREFIX = ".tmp-"


class RunWarning(UserWarning):
    """Something a run recovered from, e.g. a damaged checkpoint that a resume fell back from."""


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


def _read_json(path: Path, todo: str) -> object:
    try:
        return json.loads(path.read_text())
    except (OSError, UnicodeDecodeError, json.JSONDecodeError) as err:
        raise damaged(path, err, todo) from None


# -- what a folder is ------------------------------------------------------------------------------------
def is_run_folder(path: str | Path) -> bool:
    return (Path(path) / CONFIG_FILE).is_file()


def is_agent_folder(path: str | Path) -> bool:
    return (Path(path) / AGENT_FILE).is_file()


def is_started(run_dir: str | Path) -> bool:
    """Whether a run folder holds progress: a pointer, a logged episode or a checkpoint folder.

    A folder with only ``config.json`` (a start that failed before its first season) is not started, so a
    new run may take it over.
    """
    run_dir = Path(run_dir)
    if any((run_dir / p).exists() for p in POINTERS.values()) or read_log(run_dir) or read_log(run_dir, EVAL_LOG):
        return True
    root = run_dir / CHECKPOINTS
    return root.is_dir() and any(not c.name.startswith(TMP_PREFIX) for c in root.iterdir())


def holds_run(path: str | Path) -> bool:
    """A run folder with progress (a new run must not overwrite it; ``--resume`` continues it)."""
    return is_run_folder(path) and is_started(path)


# -- identity --------------------------------------------------------------------------------------------
def run_id(run_dir: str | Path) -> str:
    """The run's id from ``run.json`` (written when the run started); RunFileError naming it if missing or bad."""
    path = Path(run_dir) / RUN_FILE
    data = _read_json(path, "the run's checkpoints cannot be checked without it: restore it from a copy")
    if not isinstance(data, dict) or not isinstance(data.get("run_id"), str):
        raise RunFileError(path, "has no run_id", "restore it from a copy")
    return data["run_id"]


def start_run(run_dir: str | Path) -> str:
    """Give a new run folder its identity (``run.json``) and ``checkpoints/``; clears a failed start's leftovers."""
    run_dir = Path(run_dir)
    if is_started(run_dir):
        raise FileExistsError(f"{run_dir} already holds a run; resume it or choose another folder")
    root = run_dir / CHECKPOINTS
    _remove(root)
    root.mkdir(parents=True)
    return _write_run_file(run_dir, secrets.token_hex(8), "created")


def _write_run_file(run_dir: Path, new_id: str, event: str) -> str:
    write_atomic(run_dir / RUN_FILE, json.dumps({"run_id": new_id, event: time.strftime("%Y-%m-%dT%H:%M:%S")}) + "\n")
    return new_id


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
    for line in path.read_text(errors="replace").splitlines():
        try:
            row = json.loads(line)
        except json.JSONDecodeError:  # the line a killed process was writing
            continue
        if isinstance(row, dict):
            rows.append(row)
    return rows


def append_log(run_dir: str | Path, log: str, row: dict) -> None:
    with log_path(run_dir, log).open("a") as f:
        f.write(json.dumps(row) + "\n")


def cut_logs(run_dir: str | Path, episodes_done: int) -> None:
    """Drop log rows of episodes after a checkpoint, so that a resumed run logs every episode exactly once."""
    for log in (EPISODE_LOG, EVAL_LOG):
        path = log_path(run_dir, log)
        if not path.is_file():
            continue
        rows = [r for r in read_log(path) if isinstance(r.get("episode"), int) and r["episode"] < episodes_done]
        text = "".join(json.dumps(r) + "\n" for r in rows)
        if text != path.read_text(errors="replace"):
            write_atomic(path, text)


# -- checkpoints -----------------------------------------------------------------------------------------
def checksums(folder: str | Path) -> dict[str, str]:
    """The sha256 of every file below ``folder``, by path relative to it (``agent/model.safetensors``)."""
    folder = Path(folder)
    out = {}
    for path in [folder, *sorted(folder.rglob("*"))]:
        if path.is_symlink():
            raise RunFileError(path, "is a symbolic link; a checkpoint holds only its own files",
                               "remove the link or restore the folder from a copy")
        if path.is_file():
            digest = hashlib.sha256()
            with path.open("rb") as f:
                for block in iter(lambda: f.read(1 << 20), b""):
                    digest.update(block)
            out[path.relative_to(folder).as_posix()] = digest.hexdigest()
    return out


def _pointer_todo(run_dir: Path) -> str:
    return (f"restore it from a copy, or start a new run (lmag train --out <new folder>); "
            f"the checkpoints it may name are in {run_dir / CHECKPOINTS}")


def _check_entry(entry: object, path: Path, run_dir: Path) -> dict:
    if not isinstance(entry, dict) or not isinstance(entry.get("checkpoint"), str):
        raise RunFileError(path, "is not a checkpoint pointer (no \"checkpoint\" folder name)", _pointer_todo(run_dir))
    name = entry["checkpoint"]
    if (not name or name in (".", "..") or "/" in name or "\\" in name or "\0" in name
            or name.startswith(TMP_PREFIX) or Path(name).is_absolute()):
        raise RunFileError(path, f"names {name!r}, which is not a checkpoint folder of this run",
                           _pointer_todo(run_dir))
    files = entry.get("files")
    if files is not None and not (isinstance(files, dict) and all(isinstance(v, str) for v in files.values())):
        raise RunFileError(path, "has a malformed \"files\" table", _pointer_todo(run_dir))
    return entry


def _checksums(entry: dict, path: Path, run_dir: Path) -> dict[str, str]:
    """The checksums an entry records; every pointer training writes has them."""
    if entry.get("files") is None:
        raise RunFileError(path, "has no checksums: it was not written by this run's training", _pointer_todo(run_dir))
    return entry["files"]


def read_pointer(run_dir: str | Path, which: str, check_id: bool = True) -> dict | None:
    """The pointer ``which`` ('latest' or 'best') as a dict, checked; None when the run has none.

    ``check_id``: the pointer must carry this run's id.
    """
    run_dir = Path(run_dir)
    if not isinstance(which, str) or which not in POINTERS:
        raise ConfigError(f"checkpoint must be one of {', '.join(POINTERS)}, not {which!r}")
    path = run_dir / POINTERS[which]
    if not path.exists():
        return None
    data = _check_entry(_read_json(path, _pointer_todo(run_dir)), path, run_dir)
    if data.get("previous") is not None:
        _check_entry(data["previous"], path, run_dir)
    if check_id and data.get("run_id") != (expected := run_id(run_dir)):
        found = data.get("run_id")
        problem = (f"belongs to another run (run_id {found}, this run is {expected})" if found
                   else "has no run_id: it was not written by this run's training")
        raise RunFileError(path, problem, _pointer_todo(run_dir))
    for entry in filter(None, (data, data.get("previous"))):
        _checksums(entry, path, run_dir)
    return data


def checkpoint_entries(run_dir: str | Path, which: str = "latest", check_id: bool = True) -> list[dict]:
    """The checkpoints a pointer names, newest first: its own and (for 'latest') the previous one."""
    data = read_pointer(run_dir, which, check_id)
    if data is None:
        return []
    previous = data.pop("previous", None)
    data.pop("run_id", None)
    return [data, *([previous] if previous else [])]


def _folder(run_dir: Path, entry: dict, pointer: Path) -> Path:
    """The folder an entry names, which must lie directly inside this run's ``checkpoints/`` (no links)."""
    root = run_dir / CHECKPOINTS
    folder = root / entry["checkpoint"]
    if root.is_symlink() or folder.is_symlink():
        raise RunFileError(pointer, f"names {folder}, a symbolic link; a run loads only its own checkpoints",
                           _pointer_todo(run_dir))
    if folder.resolve().parent != root.resolve():
        raise RunFileError(pointer, f"names {folder}, which lies outside {root}", _pointer_todo(run_dir))
    if not folder.is_dir():
        raise RunFileError(folder, f"missing (named by {pointer.name})",
                           "restore it from a copy, or start a new run (lmag train --out <new folder>)")
    return folder


def _resolve(run_dir: Path, which: str) -> tuple[str, list[dict]]:
    """The pointer that serves ``which`` (best falls back to latest) and its entries."""
    if not isinstance(which, str) or which not in POINTERS:
        raise ConfigError(f"checkpoint must be one of {', '.join(POINTERS)}, not {which!r}")
    for name in ((which, "latest") if which == "best" else (which,)):
        entries = checkpoint_entries(run_dir, name)
        if entries:
            return name, entries
    raise NoCheckpointError(f"{run_dir} has no {which} checkpoint (no {POINTERS[which]}); is it a training run that "
                            "finished a season? (resume it with lmag train --resume, or give an agent folder)")


def checkpoint_dir(run_dir: str | Path, which: str = "latest") -> Path:
    """The checkpoint folder that ``latest.json`` or ``best.json`` points to (best falls back to latest).

    The pointer is checked (a folder of this run, this run's id) but the files are not: see verify_checkpoint.
    """
    run_dir = Path(run_dir)
    name, entries = _resolve(run_dir, which)
    return _folder(run_dir, entries[0], run_dir / POINTERS[name])


def verify_checkpoint(run_dir: str | Path, which: str = "latest", entry: dict | None = None,
                      under: str = "") -> Path:
    """The checkpoint folder of ``which`` (or of one of its ``entry``s), its files checked against the pointer.

    ``under`` limits the check to a subfolder (``agent``: what evaluation loads). A missing or changed file
    raises :class:`RunFileError` naming it.
    """
    run_dir = Path(run_dir)
    name, entries = _resolve(run_dir, which) if entry is None else (which, [entry])
    pointer = run_dir / POINTERS[name]
    entry = entries[0]
    folder = _folder(run_dir, entry, pointer)
    expected = _checksums(entry, pointer, run_dir)
    prefix = f"{under.strip('/')}/" if under else ""
    expected = {k: v for k, v in expected.items() if k.startswith(prefix)}
    actual = checksums(folder / under) if under else checksums(folder)
    actual = {f"{prefix}{k}": v for k, v in actual.items()} if under else actual
    todo = ("lmag train --resume falls back to the previous checkpoint; to evaluate, try the other checkpoint "
            "(--checkpoint latest or best)")
    for rel, digest in expected.items():
        if rel not in actual:
            raise RunFileError(folder / rel, f"missing from the checkpoint {pointer.name} names", todo)
        if actual[rel] != digest:
            raise RunFileError(folder / rel, f"damaged: its checksum differs from the one {pointer.name} recorded",
                               todo)
    if not expected:
        raise RunFileError(folder / under, f"{pointer.name} records no files here", todo)
    return folder


def has_checkpoint(run_dir: str | Path, which: str = "latest") -> bool:
    return (Path(run_dir) / POINTERS[which]).is_file()


def agent_folder(run_dir: str | Path, which: str = "best") -> Path:
    """The agent folder of a run's ``best`` or ``latest`` checkpoint, its files checked against the pointer."""
    return verify_checkpoint(run_dir, which, under=AGENT_DIR) / AGENT_DIR


def _write_pointer(run_dir: Path, which: str, rid: str, entry: dict, previous: dict | None) -> None:
    data = {"checkpoint": entry["checkpoint"], "run_id": rid,
            **{k: v for k, v in entry.items() if k not in ("checkpoint", "previous", "run_id")}}
    if previous:
        data["previous"] = {k: v for k, v in previous.items() if k not in ("previous", "run_id")}
    write_atomic(run_dir / POINTERS[which], json.dumps(data, indent=1) + "\n")


def point(run_dir: str | Path, which: str, entry: dict) -> None:
    """Point ``which`` at ``entry`` alone (e.g. the good previous checkpoint a resume fell back to)."""
    run_dir = Path(run_dir)
    _write_pointer(run_dir, which, run_id(run_dir), entry, None)


@contextmanager
def new_checkpoint(run_dir: str | Path, which: str, folder: str, *, keep_previous: bool = False,
                   **info) -> Iterator[Path]:
    """Yield a temporary folder to fill; on success rename it to ``checkpoints/<folder>`` and point ``which`` at it.

    The pointer records the checksum of every file and ``info`` (e.g. ``episodes_done``); with
    ``keep_previous`` it also keeps the checkpoint it pointed at before as ``previous``. Checkpoint folders no
    pointer names any more are then removed. A failure leaves the previous checkpoint.
    """
    run_dir = Path(run_dir)
    root = run_dir / CHECKPOINTS
    tmp = root / f"{TMP_PREFIX}{folder}-{os.getpid()}"
    final = root / folder
    shutil.rmtree(tmp, ignore_errors=True)
    tmp.mkdir(parents=True)
    try:
        yield tmp
        files = checksums(tmp)
    except BaseException:
        shutil.rmtree(tmp, ignore_errors=True)
        raise
    previous = None
    if keep_previous:
        try:
            old = checkpoint_entries(run_dir, which)
        except RunFileError:
            old = []  # a damaged pointer keeps nothing
        old = [e for e in old if e["checkpoint"] != folder]  # the folder about to be replaced
        previous = old[0] if old else None
    _remove(final)
    os.rename(tmp, final)
    _write_pointer(run_dir, which, run_id(run_dir), {"checkpoint": folder, **info, "files": files}, previous)
    _remove_unreferenced(run_dir)


def _remove_unreferenced(run_dir: Path) -> None:
    keep = set()
    for which in POINTERS:
        try:
            keep |= {e["checkpoint"] for e in checkpoint_entries(run_dir, which, check_id=False)}
        except RunFileError:
            return  # a pointer that cannot be read: remove nothing
    for child in (run_dir / CHECKPOINTS).iterdir():
        if child.name not in keep and not child.name.startswith(TMP_PREFIX):
            _remove(child)


def _remove(path: Path) -> None:
    """Remove a checkpoint folder; a link is removed itself, never what it points to."""
    if path.is_symlink() or path.is_file():
        path.unlink()
    elif path.exists():
        shutil.rmtree(path, ignore_errors=True)
