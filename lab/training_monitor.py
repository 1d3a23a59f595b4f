"""TrainingMonitor: the cumulative reward per episode (the paper's Figure 2), ε and yield, live from a run's log.

The monitor reads a run's ``episodes.jsonl`` and ``evaluations.jsonl`` (its greedy returns) with
``lmag_core.training.runs.read_log`` (complete lines only, so a line being written is skipped) and redraws whenever they
grow; ``references`` (e.g. ``lmag_core.policies.best_schedule.training_references``: the site's baseline and best
schedule) are drawn as lines on the return panel, so a class sees the greedy curve cross them. Start runs training in a background thread, so the
kernel stays free; Stop asks the run to stop; Open shows the log of an existing run.

Training itself is a callable ``trainer(run_dir, should_stop) -> Any`` (see :func:`lmag_trainer`, which runs
the ``lmag train`` command in a child process); any callable with that signature works, e.g. in a test.
"""

from __future__ import annotations

import html
import subprocess
import sys
import tempfile
import threading
import time
from collections.abc import Callable
from pathlib import Path
from typing import Any

import ipywidgets as W
import pandas as pd

from lmag_core.errors import ConfigError
from lmag_core.training import runs

from . import plots

Trainer = Callable[[Path, Callable[[], bool]], Any]


def _log_frame(path: str | Path | None) -> pd.DataFrame:
    """The rows of a run's episode log as a table; the plotted columns are there even while it is empty."""
    frame = pd.json_normalize(runs.read_log(path)) if path is not None else pd.DataFrame()
    for column in plots.TRAINING_COLUMNS:
        if column not in frame:
            frame[column] = pd.Series(dtype=float)
    return frame


def _eval_file(path: str | Path) -> Path:
    """The evaluations.jsonl of a run given as its folder or its episodes.jsonl."""
    path = Path(path)
    return runs.log_path(path.parent if path.suffix == ".jsonl" else path, runs.EVAL_LOG)


def _eval_frame(path: str | Path | None) -> pd.DataFrame:
    """A run's greedy evaluations (evaluations.jsonl), with ``episodes_done`` and ``return`` even when empty."""
    rows = runs.read_log(_eval_file(path)) if path is not None else []
    frame = pd.DataFrame([r for r in rows if isinstance(r.get("return"), int | float)])
    for column in ("episodes_done", "elapsed_s", "return"):
        if column not in frame:
            frame[column] = pd.Series(dtype=float)
    return frame


def _train_command(config: Any, run_dir: str | Path, config_file: str | Path) -> list[str]:
    """``lmag train`` into ``run_dir``: ``--resume`` if it holds a run, else a new run of ``config`` (via ``config_file``)."""
    lmag = [sys.executable, "-m", "lmag_core.cli", "train"]
    if runs.is_run_folder(run_dir):
        return [*lmag, "--resume", str(run_dir), "--episodes", str(config.episodes), "--no-progress"]
    return [*lmag, "--config", str(config.to_json(config_file)), "--out", str(run_dir), "--no-progress"]


def _end_with_parent() -> None:
    """In the training child (Linux): SIGTERM when the thread that started it ends, e.g. with its kernel, so a
    run left training in the background does not outlive the notebook (its checkpoints stay resumable)."""
    import ctypes
    import signal

    try:
        ctypes.CDLL(None, use_errno=True).prctl(1, signal.SIGTERM)  # 1: PR_SET_PDEATHSIG
    except (OSError, AttributeError):
        pass


def lmag_trainer(config: Any = None, **overrides: Any) -> Trainer:
    """A trainer running ``lmag train`` on ``config`` (a DQNConfig; ``overrides`` replace fields).

    Training runs in a child Python process (started and watched from the monitor's thread), so the kernel
    stays responsive and Stop ends it at once: the run's checkpoints are written atomically, so a stopped run
    can be resumed (Start again on the same run folder continues it) or evaluated from its last checkpoint.
    """
    from lmag_core.agents.dqn import DQNConfig

    config = config or DQNConfig()
    if overrides:
        config = config.replace(**overrides)

    def run(run_dir: Path, should_stop: Callable[[], bool]) -> Path:
        run_dir = Path(run_dir)
        with tempfile.TemporaryDirectory() as tmp:
            command = _train_command(config, run_dir, Path(tmp) / "config.json")
            # stderr to a file, not a pipe: a pipe nobody reads until the end can fill up and block the child.
            with (Path(tmp) / "stderr.txt").open("w+") as stderr:
                proc = subprocess.Popen(command, stdout=subprocess.DEVNULL, stderr=stderr, text=True,
                                        preexec_fn=_end_with_parent if sys.platform == "linux" else None)
                while proc.poll() is None:
                    if should_stop():
                        proc.terminate()
                        proc.wait(timeout=30)
                        return run_dir
                    time.sleep(0.2)
                stderr.seek(0)
                last_lines = stderr.read().strip().splitlines()[-1:]
        if proc.returncode != 0:
            raise RuntimeError(f"training exited with status {proc.returncode}: {last_lines}")
        return run_dir

    return run


class TrainingMonitor:
    """Live training curves; see the module docstring.

    ``run``: the run folder (or its episodes.jsonl) to show and, with ``trainer``, to train into; ``trainer``: what
    Start runs (None: Start is disabled and the monitor only reads logs). ``poll_s``: seconds between redraws.
    """

    def __init__(self, run: str | Path | None = None, trainer: Trainer | None = None, poll_s: float = 1.0,
                 references: dict[str, float] | None = None):
        self.trainer = trainer
        self.poll_s = float(poll_s)
        if references is not None and not (isinstance(references, dict) and all(
                isinstance(v, int | float) and not isinstance(v, bool) for v in references.values())):
            raise ConfigError(f"references={references!r} must be a dict of label: return, e.g. "
                              "lmag_core.policies.best_schedule.training_references(site, reward), or None")
        self.references = dict(references or {})
        self.log_path: Path | None = Path(run) if run else None
        self.log = _log_frame(self.log_path)
        self.evaluations = _eval_frame(self.log_path)
        self.result: Any = None
        self.error: BaseException | None = None
        self._stop = threading.Event()
        self._thread: threading.Thread | None = None
        self._poller: threading.Thread | None = None

        self.path_text = W.Text(value=str(self.log_path or ""), placeholder="runs/<run folder> or its episodes.jsonl",
                                description="Run", layout=W.Layout(width="460px"))
        self.open_button = W.Button(description="Open", icon="folder-open")
        self.start_button = W.Button(description="Start", icon="play", button_style="success",
                                     disabled=trainer is None)
        self.stop_button = W.Button(description="Stop", icon="stop", button_style="danger", disabled=True)
        self.open_button.on_click(lambda _: self.on_open())
        self.start_button.on_click(lambda _: self.on_start())
        self.stop_button.on_click(lambda _: self.on_stop())
        self.status = W.HTML()
        self.figure = plots.training_figure()
        self.widget = W.VBox([W.HBox([self.path_text, self.open_button, self.start_button, self.stop_button]),
                              self.status, self.figure])
        plots.update_greedy(self.figure, self.evaluations, self.references)
        self.refresh()

    # -- state --------------------------------------------------------------------------------
    @property
    def running(self) -> bool:
        return self._thread is not None and self._thread.is_alive()

    @property
    def episodes(self) -> int:
        return len(self.log)

    def first_above(self, value: float) -> dict | None:
        """The first greedy evaluation whose return exceeds ``value`` (episodes_done, elapsed_s, ...), or None."""
        above = self.evaluations[self.evaluations["return"] > value]
        return above.iloc[0].to_dict() if len(above) else None

    # -- handlers -----------------------------------------------------------------------------
    def on_open(self, path: str | Path | None = None) -> pd.DataFrame:
        """Show the log at ``path`` (default: the path in the text box)."""
        if path is not None:
            self.path_text.value = str(path)
        self.log_path = Path(self.path_text.value).expanduser() if self.path_text.value.strip() else None
        if self.log_path is None or not self.log_path.exists():
            self.status.value = f"<span style='color:#b00020'>No log at {html.escape(self.path_text.value)!s}</span>"
            return self.log
        return self.refresh()

    def on_start(self) -> None:
        """Run the trainer in a background thread, writing to the log path; redraws while it runs."""
        if self.running or self.trainer is None:
            return
        if self.log_path is None:
            self.log_path = Path(self.path_text.value or "runs/monitor")
        self.path_text.value = str(self.log_path)
        self._stop.clear()
        self.result = self.error = None
        self._thread = threading.Thread(target=self._train, name="lmag-training", daemon=True)
        self._thread.start()
        self._poller = threading.Thread(target=self._poll, name="lmag-training-monitor", daemon=True)
        self._poller.start()
        self.start_button.disabled, self.stop_button.disabled = True, False
        self.status.value = "Training…"

    def on_stop(self) -> None:
        """Ask the run to stop after the current episode."""
        self._stop.set()
        self.status.value = "Stopping after this episode…"

    def wait(self, timeout: float | None = None) -> bool:
        """Block until the run ends (for notebooks and tests); True if it ended. Then redraw once more."""
        if self._thread is not None:
            self._thread.join(timeout)
        if self._poller is not None and not self.running:
            self._poller.join(timeout)
        self.refresh()
        return not self.running

    def refresh(self) -> pd.DataFrame:
        """Re-read the log and redraw."""
        self._read()
        if not self.running:
            self._show_status()
        return self.log

    # -- internals ----------------------------------------------------------------------------
    def _train(self) -> None:
        try:
            self.result = self.trainer(self.log_path, self._stop.is_set)
        except BaseException as exc:  # shown in the status line, not lost in the thread
            self.error = exc

    def _poll(self) -> None:
        seen = -1
        while True:
            alive = self.running
            files = (runs.log_path(self.log_path), _eval_file(self.log_path))
            size = tuple(f.stat().st_size if f.is_file() else 0 for f in files)
            if size != seen:
                seen = size
                self._read()
                greedy = (f"; greedy return {float(self.evaluations['return'].iloc[-1]):,.1f}"
                          if len(self.evaluations) else "")
                self.status.value = f"Training… {len(self.log)} episodes logged{greedy}"
            if not alive:
                break
            time.sleep(self.poll_s)
        self.start_button.disabled, self.stop_button.disabled = self.trainer is None, True
        self._show_status()

    def _read(self) -> None:
        if self.log_path is not None:
            self.log, self.evaluations = _log_frame(self.log_path), _eval_frame(self.log_path)
        plots.update_training(self.figure, self.log)
        plots.update_greedy(self.figure, self.evaluations)

    def _show_status(self) -> None:
        if self.error is not None:
            self.status.value = (f"<span style='color:#b00020'><b>Training failed:</b> "
                                 f"{html.escape(type(self.error).__name__)}: {html.escape(str(self.error))}</span>")
        elif len(self.log):
            last = self.log.iloc[-1]
            self.status.value = (f"{len(self.log)} episodes; last return {float(last['return']):,.1f}"
                                 + ("" if pd.isna(last["yield_kg_ha"]) else f", yield {float(last['yield_kg_ha']):,.0f} kg/ha"))
        else:
            self.status.value = "No episodes logged yet."

    def _ipython_display_(self):
        from IPython.display import display

        display(self.widget)
