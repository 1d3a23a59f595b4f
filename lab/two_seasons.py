"""Two seasons side by side: what did one policy do differently from another, and what did it gain?

:func:`compare_seasons` plays two policies (anything ``lmag_core.policies.catalog.load_policy`` accepts: a baseline, a
shipped policy, a run folder, a schedule) through the same season (site, weather, seed) with
``lmag_core.season.Season``, and :func:`two_seasons_figure` draws them by day after planting: N and irrigation
events, LAI, grain, soil water, and the cumulative reward under the chosen weights.
``PolicyComparison.side_by_side`` calls it for two of its policies.
"""

from __future__ import annotations

from collections.abc import Mapping
from typing import Any

import pandas as pd
import plotly.graph_objects as go
from plotly.subplots import make_subplots

from lmag_core.env.rewards import as_weights
from lmag_core.errors import ConfigError
from lmag_core.season import Season

COLOURS = ("#1f77b4", "#ff7f0e")
# (panel title, Season.frame() column, drawn as bars)
PANELS = (
    ("Nitrogen applied (kg N/ha)", "n_kg_ha", True),
    ("Irrigation (mm)", "irrigation_mm", True),
    ("Leaf area index (m²/m²)", "xlai", False),
    ("Grain (kg/ha)", "grnwt", False),
    ("Soil water (cm³/cm³, mean of layers)", "sw_mean", False),
    ("Cumulative reward", "cumulative_reward", False),
)


def season_frames(policies: Mapping[str, Any], site: str = "florida-1982", weather: str | None = None,
                  seed: int = 0, weights: Any = "RF1") -> dict[str, pd.DataFrame]:
    """{label: ``Season.frame(weights)``} of each policy's whole season on the same weather (site, seed)."""
    if len(policies) != 2:
        raise ConfigError(f"compare two policies, got {len(policies)} ({', '.join(map(str, policies)) or 'none'})")
    weights = as_weights(weights)
    frames = {}
    for label, spec in policies.items():
        season = Season(site=site, weather=weather, seed=seed, policy=spec, weights=weights)
        try:
            season.run()
            frames[str(label)] = season.frame(weights)
        finally:
            season.close()
    return frames


def two_seasons_figure(frames: Mapping[str, pd.DataFrame], title: str = "", widget: bool = False,
                       height: int = 640) -> go.Figure:
    """The panels of :data:`PANELS` for two seasons by day after planting (before planting: day of season)."""
    fig = make_subplots(rows=3, cols=2, shared_xaxes=True, vertical_spacing=0.09, horizontal_spacing=0.08,
                        subplot_titles=[p[0] for p in PANELS])
    for (label, frame), colour in zip(frames.items(), COLOURS, strict=False):
        x = _days_after_planting(frame)
        for i, (_, column, bars) in enumerate(PANELS):
            row, col = divmod(i, 2)
            common = dict(name=label, legendgroup=label, showlegend=i == 0, marker_color=colour)
            if bars:
                applied = frame[column] > 0
                trace = go.Bar(x=x[applied], y=frame.loc[applied, column], **common)
            else:
                trace = go.Scatter(x=x, y=frame[column], mode="lines", line=dict(color=colour), **common)
            fig.add_trace(trace, row=row + 1, col=col + 1)
    totals = "; ".join(f"{label}: {frame['cumulative_reward'].iloc[-1]:,.1f}" for label, frame in frames.items())
    fig.update_layout(height=height, barmode="group", title=f"{title} (return {totals})" if title else totals,
                      margin=dict(l=60, r=20, t=80, b=40), legend=dict(orientation="h", y=1.08))
    fig.update_xaxes(title_text="days after planting", row=3)
    return go.FigureWidget(fig) if widget else fig


def compare_seasons(a: Any, b: Any, site: str = "florida-1982", weather: str | None = None, seed: int = 0,
                    weights: Any = "RF1", labels: tuple[str, str] | None = None, widget: bool = False) -> go.Figure:
    """Policies ``a`` and ``b`` on the same season, side by side (:func:`two_seasons_figure`)."""
    labels = labels or (_label(a), _label(b))
    if labels[0] == labels[1]:
        labels = (f"{labels[0]} (1)", f"{labels[1]} (2)")
    frames = season_frames(dict(zip(labels, (a, b), strict=True)), site, weather, seed, weights)
    shown = ",".join(f"{x:g}" for x in as_weights(weights).as_tuple())
    return two_seasons_figure(frames, f"{site}, seed {seed}, reward {shown}", widget)


def _days_after_planting(frame: pd.DataFrame) -> pd.Series:
    """dap once sown; before planting the days count up to 0 (so both seasons share the axis)."""
    if "dap" not in frame:
        return frame["day"]
    sown = frame["istage"] != 7 if "istage" in frame else frame["dap"] > 0
    first = int(sown.to_numpy().argmax()) if sown.any() else len(frame)
    return frame["dap"].where(sown, frame["day"] - first)


def _label(spec: Any) -> str:
    return str(spec) if isinstance(spec, str) else getattr(spec, "name", type(spec).__name__)
