"""BestScheduleAction: "what is best for these weights?" answered live, beside the reward widget.

*Best schedule for these weights* runs :func:`lmag_core.policies.best_schedule.find_best_schedule` for the reward
widget's current weights in a background thread (the kernel stays usable), with a progress bar (seconds of the
budget, evaluations, best return so far) and *Cancel* (the best found so far is kept). The schedule found is
drawn as a timeline (N doses and irrigation amounts by day after planting) and joins the comparison table as a
row beside the baselines and trained policies (its whole season scored like theirs, by
``lmag_core.evaluation.score_policies``). A repeated question is answered from lmag_core's cache at once.

``on_run()`` starts, ``on_cancel()`` cancels and ``wait()`` blocks until the answer, so a cell or a test does
what a click does.
"""

from __future__ import annotations

import contextlib
import html
import math
import threading
import time

import ipywidgets as W
import pandas as pd
import plotly.graph_objects as go
from plotly.subplots import make_subplots

from lmag_core import LmagError
from lmag_core.env.rewards import as_weights
from lmag_core.errors import ConfigError
from lmag_core.evaluation import score_policies
from lmag_core.policies.best_schedule import LiveResult, cache_key, find_best_schedule
from lmag_core.policies.schedule import Schedule, SchedulePolicy

from .reward_weights import RewardWeightsWidget

REDRAW_EVERY_S = 0.25  # progress redraws at most this often (an evaluation takes ~0.03-0.08 s)
ERROR_STYLE = "color:#b00020"


def timeline_figure(schedule: Schedule | None = None, widget: bool = True, height: int = 320) -> go.Figure:
    """N doses (kg N/ha) and irrigation amounts (mm) by day after planting, one panel each."""
    fig = make_subplots(rows=2, cols=1, shared_xaxes=True, vertical_spacing=0.12,
                        subplot_titles=("Nitrogen (kg N/ha)", "Irrigation (mm)"))
    fig.add_bar(x=[], y=[], name="N", marker_color="#2e7d32", row=1, col=1)
    fig.add_bar(x=[], y=[], name="irrigation", marker_color="#1565c0", row=2, col=1)
    fig.update_xaxes(title_text="days after planting", row=2, col=1)
    fig.update_layout(height=height, showlegend=False, margin=dict(l=50, r=20, t=50, b=40), bargap=0.2)
    fig = go.FigureWidget(fig) if widget else fig
    if schedule is not None:
        update_timeline(fig, schedule)
    return fig


def update_timeline(fig: go.Figure, schedule: Schedule) -> None:
    """Draw ``schedule``'s events in a :func:`timeline_figure`; the title says its totals and return."""
    n = [e for e in schedule.events if e.n_kg_ha]
    w = [e for e in schedule.events if e.irrigation_mm]
    last = max((e.dap for e in schedule.events), default=0)
    with fig.batch_update() if isinstance(fig, go.FigureWidget) else contextlib.nullcontext():
        fig.data[0].x, fig.data[0].y = [e.dap for e in n], [e.n_kg_ha for e in n]
        fig.data[1].x, fig.data[1].y = [e.dap for e in w], [e.irrigation_mm for e in w]
        outcome = f", return {schedule.outcome.season_return:,.1f}" if schedule.outcome else ""
        fig.layout.title = (f"Best schedule found, reward {schedule.reward}: N {schedule.n_kg_ha:g} kg/ha, "
                            f"W {schedule.irrigation_mm:g} mm{outcome}")
        fig.layout.xaxis2.range = [0, max(last + 10, 120)]


class BestScheduleAction:
    """The *Best schedule for these weights* button for a :class:`RewardWeightsWidget` on one site.

    ``table``: a comparison table (``score_policies``'s columns) the found schedule joins as a row, with its
    return under ``table_weights`` (the weights the table's ``return_column`` was scored under; default: those
    searched for) in ``return_column`` (notebook 01 names that column ``custom``).
    """

    def __init__(self, weights: RewardWeightsWidget, site: str = "florida-1982", weather: str | None = None,
                 time_budget_s: float = 60.0, table: pd.DataFrame | None = None, return_column: str = "return",
                 seed: int = 0, table_weights=None):
        if not isinstance(weights, RewardWeightsWidget):
            raise ConfigError(f"weights={weights!r} must be a RewardWeightsWidget (lab.RewardWeightsWidget())")
        if isinstance(time_budget_s, bool) or not isinstance(time_budget_s, int | float) \
                or not math.isfinite(time_budget_s) or time_budget_s <= 0:
            raise ConfigError(f"time_budget_s={time_budget_s!r} must be a positive number of seconds, e.g. 60")
        cache_key(site, weather, "RF1")  # an unknown site or a weather it cannot search is refused here, in one line
        self.weights, self.site, self.weather, self.seed = weights, site, weather, seed
        self.time_budget_s, self.return_column = float(time_budget_s), return_column
        self.table_weights = None if table_weights is None else as_weights(table_weights)
        self.table = pd.DataFrame() if table is None else table.copy()
        self.result: LiveResult | None = None
        self.error: Exception | None = None
        self._thread: threading.Thread | None = None
        self._cancel = threading.Event()
        self._rows: dict[tuple, dict] = {}  # scored rows of schedules already found
        self.run_button = W.Button(description="Best schedule for these weights", icon="search",
                                   button_style="primary", layout=W.Layout(width="260px"))
        self.cancel_button = W.Button(description="Cancel", icon="stop", disabled=True)
        self.progress = W.FloatProgress(value=0.0, min=0.0, max=1.0, layout=W.Layout(width="240px"))
        self.status = W.HTML("<small>searches N and irrigation by day for the weights above, "
                             f"up to {self.time_budget_s:g} s</small>")
        self.timeline = timeline_figure()
        self.table_html = W.HTML()
        self.run_button.on_click(lambda _: self.on_run())
        self.cancel_button.on_click(lambda _: self.on_cancel())
        self.widget = W.VBox([W.HBox([self.run_button, self.cancel_button, self.progress]), self.status,
                              self.timeline, self.table_html])
        self.widget.add_class("lmag-best-schedule")  # names for the browser test (tests/browser/)
        self.run_button.add_class("lmag-best-schedule-run")
        self.status.add_class("lmag-best-schedule-status")

    # -- handlers -----------------------------------------------------------------------------
    def on_run(self) -> threading.Thread | None:
        """Start the search for the current weights in the background; None if one is already running."""
        if self.running:
            return None
        self._cancel.clear()
        self.result, self.error = None, None
        self.run_button.disabled, self.cancel_button.disabled = True, False
        self.progress.value, self.progress.bar_style = 0.0, ""
        reward = self.weights.weights
        self.status.value = f"searching for {html.escape(_label(reward))} on {html.escape(self.site)} …"
        self._thread = threading.Thread(target=self._search, args=(reward,), daemon=True, name="best-schedule")
        self._thread.start()
        return self._thread

    def on_cancel(self) -> None:
        """Stop the running search after its current evaluation; the best so far is kept and shown."""
        self._cancel.set()

    def wait(self, timeout_s: float | None = None) -> LiveResult | None:
        """Block until the running search (if any) ends; its result (None after an error: see ``error``)."""
        if self._thread is not None:
            self._thread.join(timeout_s)
        return self.result

    @property
    def running(self) -> bool:
        return self._thread is not None and self._thread.is_alive()

    # -- the search, in its thread ----------------------------------------------------------------
    def _search(self, reward) -> None:
        started, shown = time.perf_counter(), [0.0]

        def progress(evaluations: int, best: float) -> bool:
            now = time.perf_counter() - started
            if now - shown[0] >= REDRAW_EVERY_S:
                shown[0] = now
                self.progress.value = min(1.0, now / self.time_budget_s)
                self.status.value = (f"{evaluations} evaluations, best return so far {best:,.1f} "
                                     f"({now:.0f} of {self.time_budget_s:g} s)")
            return self._cancel.is_set()

        try:
            result = find_best_schedule(self.site, reward, self.weather, self.time_budget_s, progress, self.seed)
            self.table = self._with_row(result)
            self.result = result
            self._show(result)
        except (LmagError, ValueError, OSError) as exc:
            self.error = exc
            self.progress.bar_style = "danger"
            self.status.value = (f"<span style='{ERROR_STYLE}'><b>{type(exc).__name__}:</b> "
                                 f"{html.escape(str(exc))}</span>")
        finally:
            self.run_button.disabled, self.cancel_button.disabled = False, True

    def _with_row(self, result: LiveResult) -> pd.DataFrame:
        """The table with the found schedule's row (scored once per schedule), replacing an older one."""
        schedule = result.schedule
        label = f"best schedule {schedule.reward}"
        reward = self.table_weights or schedule.reward
        key = (schedule.site, schedule.weather, schedule.events, as_weights(reward))
        if key not in self._rows:
            row = score_policies({label: SchedulePolicy(schedule, label)}, self.site, self.weather,
                                 reward=reward).rename(columns={"return": self.return_column})
            self._rows[key] = row.iloc[0].to_dict()
        table = self.table[self.table["policy"] != label] if "policy" in self.table else self.table
        return pd.concat([table, pd.DataFrame([self._rows[key]])], ignore_index=True)

    def _show(self, result: LiveResult) -> None:
        from .policy_comparison import styled

        update_timeline(self.timeline, result.schedule)
        self.table_html.value = styled(self.table.rename(columns={self.return_column: "return"}))  # "Return"
        self.progress.value = 1.0
        self.progress.bar_style = "warning" if result.cancelled else "success"
        how = ("from the cache (asked before)" if result.cached else
               f"cancelled after {result.wall_s:.0f} s, best so far" if result.cancelled else
               f"in {result.wall_s:.0f} s")
        self.status.value = (f"<b>{result.season_return:,.1f}</b> under {html.escape(result.schedule.reward)}, "
                             f"{result.evaluations} evaluations, {how}: "
                             f"{html.escape(result.schedule.describe())}")

    def _ipython_display_(self):
        from IPython.display import display

        display(self.widget)


def _label(reward) -> str:
    return ",".join(f"{x:g}" for x in as_weights(reward).as_tuple())
