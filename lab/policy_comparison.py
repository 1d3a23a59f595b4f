"""PolicyComparison: the paper's table (N, irrigation, yield, RF1–RF5) for chosen policies, with a bar chart.

Scores come from ``lmag_core.evaluation.score_policies`` (whole greedy seasons run by ``lmag_core.evaluation``,
mean over the episodes); the columns and their headers are ``lmag_core.env.play.METRICS`` and
``METRIC_LABELS``. ``on_run()`` computes; ``table`` holds the result.
"""

from __future__ import annotations

import html
from collections.abc import Mapping
from typing import Any

import ipywidgets as W
import pandas as pd

from lmag_core import LmagError, available_baselines, available_sites, get_site
from lmag_core.arguments import choice, integer, shown
from lmag_core.env.play import LOWER_IS_BETTER, METRIC_LABELS, METRICS
from lmag_core.env.rewards import PRESETS
from lmag_core.errors import ConfigError
from lmag_core.evaluation import score_policies

from . import plots


def styled(table: pd.DataFrame) -> str:
    """HTML of the table with the paper's headers, the best value of each column in bold."""
    columns = [c for c in table.columns if c in METRICS or c in METRIC_LABELS]
    shown = table.set_index("policy")[columns].rename(columns=METRIC_LABELS)
    lower = [METRIC_LABELS[c] for c in LOWER_IS_BETTER]
    amounts = {METRIC_LABELS[c] for c in METRICS if c in METRIC_LABELS}  # kg/ha and mm: whole numbers
    best = {c: (shown[c].min() if c in lower else shown[c].max())
            for c in shown.columns if pd.api.types.is_numeric_dtype(shown[c])}

    def cell(column, value):
        text = f"{value:,.0f}" if abs(value) >= 100 or column in amounts else f"{value:,.1f}"
        return f"<b>{text}</b>" if column in best and value == best[column] else text

    head = "".join(f"<th>{html.escape(c)}</th>" for c in ["policy", *shown.columns])
    rows = "".join(
        "<tr><td>" + html.escape(str(name)) + "</td>"
        + "".join(f"<td style='text-align:right'>{cell(c, row[c])}</td>" for c in shown.columns) + "</tr>"
        for name, row in shown.iterrows()
    )
    return f"<table class='lmag-table'><tr>{head}</tr>{rows}</table>"


class PolicyComparison:
    """Choose policies, a site and seeds; Run scores them; a dropdown picks the charted column.

    ``agents`` adds trained agents (label → anything ``lmag_core.policies.catalog.load_policy`` accepts) to the baselines.
    """

    def __init__(self, site: str = "florida", agents: Mapping[str, Any] | None = None,
                 policies: list[str] | None = None, episodes: int = 1, seed: int = 0, weather: str | None = None):
        # Arguments are checked here, one line each: the widgets would raise a TraitError or clamp a number
        if agents is not None and not isinstance(agents, Mapping):
            raise ConfigError(f"agents={shown(agents)} is not a dict of label: policy; give one, or None")
        self.agents = dict(agents or {})
        options = [*self.agents, *available_baselines()]
        choice("site", site, available_sites())
        choice(f"weather (site {site})", weather, get_site(site).weather_modes, allow_none=True)
        if policies is not None and (isinstance(policies, str) or not isinstance(policies, list | tuple)):
            raise ConfigError(f"policies={shown(policies)} is not a list of policy labels; give e.g. ['null']")
        for label in policies or ():
            choice("policies[...]", label, options)
        episodes, seed = integer("episodes", episodes, 1, 400), integer("seed", seed, 0, 2**31 - 1)
        chosen = policies or [p for p in options if p in ("florida-guideline", "null")] or options[:2]
        self.site = W.Dropdown(options=available_sites(), value=site, description="Site")
        self.weather = weather
        self.policies = W.SelectMultiple(options=options, value=tuple(chosen), description="Policies", rows=6)
        self.episodes = W.BoundedIntText(value=episodes, min=1, max=400, description="Seasons")
        self.seed = W.BoundedIntText(value=seed, min=0, max=2**31 - 1, description="First seed")
        # The presets first, as the chart opens on RF1.
        self.metric = W.Dropdown(options=[*PRESETS, *(m for m in METRICS if m not in PRESETS)], value="RF1",
                                 description="Chart")
        self.run_button = W.Button(description="Run", icon="play", button_style="primary")
        self.run_button.on_click(lambda _: self.on_run())
        self.metric.observe(lambda change: self.on_metric(change["new"]), names="value")
        self.status = W.HTML()
        self.table_html = W.HTML()
        self.table = pd.DataFrame()
        self.chart = plots.comparison_bars(self.table)
        self.widget = W.VBox([W.HBox([W.VBox([self.site, self.episodes, self.seed, self.metric, self.run_button]), self.policies]),
                              self.status, self.table_html, self.chart])

    def on_run(self) -> pd.DataFrame:
        """Score the selected policies and show the table and chart."""
        try:
            if not self.policies.value:
                raise ValueError("select at least one policy")
            specs = {label: self.agents.get(label, label) for label in self.policies.value}
            self.status.value = "Running…"
            self.table = score_policies(specs, self.site.value, self.weather, self.episodes.value, self.seed.value)
        except (LmagError, ValueError, KeyError, OSError) as exc:
            self.status.value = f"<span style='color:#b00020'><b>{type(exc).__name__}:</b> {html.escape(str(exc))}</span>"
            return self.table
        self.show(self.table)
        self.status.value = (f"{len(self.table)} policies on {self.site.value}, mean of {self.episodes.value} "
                             f"season(s) from seed {self.seed.value}")
        return self.table

    def show(self, table: pd.DataFrame) -> None:
        """Show an already computed table (e.g. from ``score_policies``) in the table and the chart."""
        self.table = table
        self.table_html.value = styled(table)
        plots.update_comparison_bars(self.chart, table, self.metric.value)
        self.status.value = f"{len(table)} policies"

    def on_metric(self, metric: str) -> None:
        choice("metric", metric, self.metric.options)
        if len(self.table):
            plots.update_comparison_bars(self.chart, self.table, metric)

    def side_by_side(self, a: str, b: str, weights: Any = "RF1"):
        """Two of the policies on this site's season (the first seed) by day: ``lab.two_seasons.compare_seasons``."""
        from .two_seasons import compare_seasons

        return compare_seasons(self.agents.get(a, a), self.agents.get(b, b), self.site.value, self.weather,
                               self.seed.value, weights, labels=(a, b))

    def _ipython_display_(self):
        from IPython.display import display

        display(self.widget)
