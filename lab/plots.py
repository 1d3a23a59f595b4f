"""Plotly figures of the lab: built empty once, then updated in place from lmag_core's tables.

Every builder returns a ``go.FigureWidget`` (live in JupyterLab) unless ``widget=False`` (a plain
``go.Figure`` for static notebook output); every ``update_*`` takes the figure and the data and
changes traces in place, so a widget redraws without being recreated.
"""

from __future__ import annotations

from collections.abc import Sequence

import numpy as np
import pandas as pd
import plotly.graph_objects as go
from plotly.subplots import make_subplots

from lmag_core.env.actions import IRRIGATION_LEVELS, N_LEVELS, decode
from lmag_core.env.rewards import PRESETS

N_LABELS = [f"N {n:g}" for n in N_LEVELS]
W_LABELS = [f"W {w:g}" for w in IRRIGATION_LEVELS]
GRID_SHAPE = (len(N_LEVELS), len(IRRIGATION_LEVELS))  # rows N levels, columns irrigation levels

# (panel title, [(column of Season.frame(), trace name, secondary y)])
GROWTH_PANELS: tuple[tuple[str, list[tuple[str, str, bool]]], ...] = (
    ("Leaf area index (m²/m²)", [("xlai", "LAI", False)]),
    ("Biomass and grain (kg/ha)", [("topwt", "biomass", False), ("grnwt", "grain", False)]),
    ("Soil water (cm³/cm³) and stress (1 = none)",
     [("sw_mean", "soil water (mean of layers)", False), ("swfac", "water stress factor", True),
      ("nstres", "N stress factor", True)]),
    ("Cumulative N (kg/ha) and water (mm)",
     [("cumulative_n_kg_ha", "N applied", False), ("cumulative_irrigation_mm", "irrigation", False)]),
)


def _figure(fig: go.Figure, widget: bool) -> go.Figure:
    return go.FigureWidget(fig) if widget else fig


def growth_figure(widget: bool = True, height: int = 520) -> go.Figure:
    """Four panels of a season: LAI; biomass and grain; soil water and stresses; cumulative N and water."""
    fig = make_subplots(rows=2, cols=2, subplot_titles=[p[0] for p in GROWTH_PANELS], horizontal_spacing=0.1,
                        vertical_spacing=0.14, specs=[[{}, {}], [{"secondary_y": True}, {}]])
    for k, (_, traces) in enumerate(GROWTH_PANELS):
        row, col = divmod(k, 2)
        for column, name, secondary in traces:
            fig.add_trace(go.Scatter(x=[], y=[], mode="lines", name=name, meta=column),
                          row=row + 1, col=col + 1, **({"secondary_y": secondary} if k == 2 else {}))
    fig.update_yaxes(range=[0, 1.05], secondary_y=True, row=2, col=1)
    fig.update_xaxes(title_text="day of the season", row=2)
    fig.update_layout(height=height, margin=dict(l=50, r=20, t=40, b=40), legend=dict(orientation="h", y=-0.15))
    return _figure(fig, widget)


def update_growth(fig: go.Figure, frame: pd.DataFrame, marker_day: int | None = None) -> None:
    """Fill the growth panels from ``Season.frame()``; a dotted line marks ``marker_day``."""
    with fig.batch_update() if isinstance(fig, go.FigureWidget) else _null():
        for trace in fig.data:
            trace.x = frame["day"].to_numpy()
            trace.y = frame[trace.meta].to_numpy() if trace.meta in frame else []
        fig.layout.shapes = ()
        if marker_day is not None:
            for k in range(4):
                fig.add_vline(x=marker_day, line_dash="dot", line_color="grey", row=k // 2 + 1, col=k % 2 + 1)


class _null:
    def __enter__(self):
        return self

    def __exit__(self, *exc):
        return False


def action_cell(action: int) -> tuple[int, int]:
    """(row, column) of a discrete action in the Q grid: the indices of its N and irrigation levels."""
    n_kg_ha, irrigation_mm = decode(action)  # the action layout is lmag_core.env.actions'
    return N_LEVELS.index(n_kg_ha), IRRIGATION_LEVELS.index(irrigation_mm)


def q_grid(q_values: Sequence[float]) -> np.ndarray:
    """The 25 Q-values as a 5×5 grid: rows N levels (0..160 kg/ha), columns irrigation levels (0..24 mm)."""
    grid = np.empty(GRID_SHAPE)
    for action, q in enumerate(np.asarray(q_values, dtype=np.float64)):
        grid[action_cell(action)] = q
    return grid


Q_TITLE = "Q-values (rows: N kg/ha, columns: irrigation mm)"


def q_heatmap(widget: bool = True, height: int = 340, width: int = 520) -> go.Figure:
    """An empty 5×5 Q-value heatmap with a marker trace for the greedy (★) and the taken (○) action.

    Cell (row i, column j) sits at y = i (N level i), x = j (irrigation level j).
    """
    fig = go.Figure(
        [
            # Cells at the default indices 0..4, labelled by ticks (category labels on a heatmap are lost by
            # plotly 7's FigureWidget front end, which then fails to draw it).
            go.Heatmap(z=np.zeros(GRID_SHAPE), colorscale="Viridis", colorbar=dict(title="Q"),
                       customdata=[[f"{n:g} kg N/ha, {w:g} mm" for w in IRRIGATION_LEVELS] for n in N_LEVELS],
                       hovertemplate="%{customdata}: Q=%{z:.3f}<extra></extra>"),
            go.Scatter(x=[], y=[], mode="markers+text", name="greedy", text=[], textposition="middle center",
                       marker=dict(symbol="star", size=20, color="white", line=dict(color="black", width=1.5))),
            go.Scatter(x=[], y=[], mode="markers", name="taken",
                       marker=dict(symbol="circle-open", size=30, color="red", line=dict(width=3))),
        ]
    )
    # A fixed width: a heatmap first drawn in a not yet laid-out (zero-width) widget box never recovers.
    fig.update_layout(title=Q_TITLE, height=height, width=width,
                      margin=dict(l=60, r=20, t=40, b=40), showlegend=False)
    fig.update_xaxes(tickvals=list(range(len(W_LABELS))), ticktext=W_LABELS, title_text="irrigation (mm)")
    fig.update_yaxes(tickvals=list(range(len(N_LABELS))), ticktext=N_LABELS, title_text="nitrogen (kg N/ha)")
    return _figure(fig, widget)


def update_q_heatmap(fig: go.Figure, q_values: Sequence[float] | None, taken_action: int | None = None) -> None:
    """Show ``q_values`` (None: blank), a star on the greedy action and a ring on ``taken_action``."""
    with fig.batch_update() if isinstance(fig, go.FigureWidget) else _null():
        if q_values is None:  # zeros, not NaN (invalid JSON in widget messages) nor hidden (plotly.js then fails)
            fig.data[0].z = np.zeros(GRID_SHAPE)
            fig.data[1].x, fig.data[1].y = [], []
            fig.layout.title.text = Q_TITLE + " — this policy has none"
        else:
            grid = q_grid(q_values)
            fig.data[0].z = grid
            fig.layout.title.text = Q_TITLE
            i, j = np.unravel_index(int(np.nanargmax(grid)), grid.shape)
            fig.data[1].x, fig.data[1].y = [int(j)], [int(i)]
        if taken_action is None:
            fig.data[2].x, fig.data[2].y = [], []
        else:
            i, j = action_cell(taken_action)
            fig.data[2].x, fig.data[2].y = [j], [i]


# The fields of lmag_core.training.loop's episodes.jsonl that the training panels plot: x, then one per panel.
TRAINING_COLUMNS = ("episode", "return", "epsilon", "yield_kg_ha")


def training_figure(widget: bool = True, height: int = 480) -> go.Figure:
    """Cumulative reward per episode (the paper's Figure 2), exploration ε and yield per episode."""
    fig = make_subplots(rows=3, cols=1, shared_xaxes=True, vertical_spacing=0.07,
                        subplot_titles=["Cumulative reward per episode", "Exploration ε", "Grain yield (kg/ha)"])
    fig.add_trace(go.Scatter(x=[], y=[], mode="lines+markers", name="return"), row=1, col=1)
    fig.add_trace(go.Scatter(x=[], y=[], mode="lines", name="ε"), row=2, col=1)
    fig.add_trace(go.Scatter(x=[], y=[], mode="lines+markers", name="yield"), row=3, col=1)
    # after the three panels' traces (update_training fills those by position): greedy evaluations
    fig.add_trace(go.Scatter(x=[], y=[], mode="lines+markers", name="greedy return", marker_symbol="diamond",
                             line=dict(color="#d62728", width=3)), row=1, col=1)
    fig.update_xaxes(title_text="episode", row=3, col=1)
    fig.update_layout(height=height, margin=dict(l=60, r=20, t=40, b=40), showlegend=False)
    return _figure(fig, widget)


def update_greedy(fig: go.Figure, evaluations: pd.DataFrame, references: dict[str, float] | None = None) -> None:
    """The greedy evaluations (evaluations.jsonl rows: episodes_done, return) and reference lines
    (e.g. the site's baseline and best schedule) on a :func:`training_figure`'s return panel."""
    with fig.batch_update() if isinstance(fig, go.FigureWidget) else _null():
        greedy = fig.data[3]
        # an evaluation after n seasons sits on episode n - 1, the last season it learnt from
        greedy.x = (evaluations["episodes_done"] - 1).to_numpy() if len(evaluations) else []
        greedy.y = evaluations["return"].to_numpy() if len(evaluations) else []
        if references is not None:  # the return panel is the first subplot: axes x and y
            lines = list(zip(references.items(), ("dash", "dot", "dashdot"), strict=False))
            fig.layout.shapes = [dict(type="line", xref="x domain", x0=0, x1=1, yref="y", y0=value, y1=value,
                                      line=dict(dash=dash, color="#555")) for (_, value), dash in lines]
            fig.layout.annotations = [*fig.layout.annotations[:3], *(  # after the three panel titles
                dict(xref="x domain", x=1, yref="y", y=value, text=f"{name} {value:,.0f}", showarrow=False,
                     xanchor="right", yanchor="bottom", font=dict(size=11)) for (name, value), _ in lines)]


def update_training(fig: go.Figure, log: pd.DataFrame) -> None:
    """Fill the training panels from a table of episodes.jsonl rows (columns :data:`TRAINING_COLUMNS`)."""
    with fig.batch_update() if isinstance(fig, go.FigureWidget) else _null():
        for trace, column in zip(fig.data[:3], TRAINING_COLUMNS[1:], strict=True):
            trace.x = log["episode"].to_numpy() if "episode" in log else []
            trace.y = log[column].to_numpy() if column in log else []


def comparison_bars(table: pd.DataFrame, metric: str = "RF1", widget: bool = True, height: int = 360) -> go.Figure:
    """Bars of one column of the policy table per policy."""
    fig = go.Figure([go.Bar(x=[], y=[], text=[], textposition="outside")])
    fig.update_layout(height=height, margin=dict(l=60, r=20, t=40, b=80))
    fig = _figure(fig, widget)
    if len(table):
        update_comparison_bars(fig, table, metric)
    return fig


def update_comparison_bars(fig: go.Figure, table: pd.DataFrame, metric: str) -> None:
    values = table[metric].to_numpy(dtype=float)
    with fig.batch_update() if isinstance(fig, go.FigureWidget) else _null():
        fig.data[0].x = table["policy"].astype(str).to_numpy()
        fig.data[0].y = values
        fig.data[0].text = [f"{v:,.0f}" for v in values]
        fig.layout.title = f"{metric} by policy"


def season_figure(frame: pd.DataFrame, title: str = "") -> go.Figure:
    """A static growth figure of a whole season (for notebook output)."""
    fig = growth_figure(widget=False)
    update_growth(fig, frame)
    fig.update_layout(title=title)
    return fig


def returns_figure(table: pd.DataFrame, columns: Sequence[str] = tuple(PRESETS),
                   widget: bool = False, height: int = 380) -> go.Figure:
    """Grouped bars: each policy's return under each reward in ``columns`` (how the weights change what is best)."""
    fig = go.Figure([go.Bar(name=str(row["policy"]), x=list(columns), y=[row[c] for c in columns])
                     for _, row in table.iterrows()])
    fig.update_layout(barmode="group", height=height, title="Season return under each reward",
                      yaxis_title="cumulative reward", margin=dict(l=60, r=20, t=50, b=40))
    return _figure(fig, widget)


def returns_heatmap(table: pd.DataFrame, columns: Sequence[str] = tuple(PRESETS), widget: bool = False,
                    height: int | None = None) -> go.Figure:
    """Policy × reward: each cell's colour is its return as a share of the best under that reward (0 and
    below alike), its text the return itself, so one policy at -18,000 $/ha leaves the others readable."""
    values = table.set_index("policy")[list(columns)].astype(float)
    best = values.max().where(lambda b: b > 0, 1.0)  # a reward where nothing gains: shares of 1
    share = (values / best).clip(lower=0.0, upper=1.0)
    fig = go.Figure(go.Heatmap(z=share.to_numpy(), x=list(columns), y=[str(p) for p in values.index],
                               text=[[f"{v:,.0f}" for v in row] for row in values.to_numpy()],
                               texttemplate="%{text}", colorscale="Viridis", zmin=0.0, zmax=1.0,
                               colorbar=dict(title="share of<br>the best"),
                               hovertemplate="%{y} under %{x}: %{text} $/ha<extra></extra>"))
    fig.update_layout(height=height or 120 + 28 * len(values), title="Season return under each reward",
                      yaxis=dict(autorange="reversed"), margin=dict(l=200, r=20, t=50, b=40))
    return _figure(fig, widget)


RETURN_FLOOR = -500.0  # learning curves start thousands of $/ha below zero: drawn at the floor, as ▼


def _curve_trace(run: pd.DataFrame, name: str, group: str, **style) -> go.Scatter:
    """One run's return against minutes; points below :data:`RETURN_FLOOR` sit on it as ▼ (hover: the value)."""
    y = run["return"].to_numpy(dtype=float)
    below = y < RETURN_FLOOR
    return go.Scatter(x=run["minutes"], y=np.maximum(y, RETURN_FLOOR), mode="lines+markers", name=name,
                      legendgroup=group, meta=group, customdata=y,
                      marker=dict(symbol=np.where(below, "triangle-down", "circle")),
                      hovertemplate="%{x:.1f} min: return %{customdata:,.1f}<extra>" + name + "</extra>", **style)


CLASS_CURVE_LABELS = {"greedy": "greedy evaluations", "training": "training seasons' returns (ε-greedy)"}


def learning_curves_figure(curves: pd.DataFrame, references: pd.DataFrame, class_runs: pd.DataFrame | None = None,
                           widget: bool = False, height: int = 380) -> go.Figure:
    """Greedy return against training minutes per run (the paper's Figure 2), with each site's reference lines.

    ``curves`` are the committed full runs (``lmag_core.results.learning_curves``; traces in legend group
    ``"full run"``). ``class_runs`` (``lmag_core.results.run_curve`` frames, concatenated) are drawn on the
    same axes, dashed, in group ``"this class"``: their greedy evaluations, or, for runs too short to have any,
    their training seasons' returns, labelled as such. Each trace names its site; when the class trained on
    another site than the full runs the title says that their dollars are not comparable.
    """
    fig = go.Figure()
    for (agent, site, seed), run in curves.groupby(["agent", "site", "seed"]):
        fig.add_trace(_curve_trace(run, f"{agent} {site} seed {seed}: full run", "full run"))
    title = "Greedy return while training"
    if class_runs is not None and len(class_runs):
        for (agent, site, seed, kind), run in class_runs.groupby(["agent", "site", "seed", "curve"]):
            fig.add_trace(_curve_trace(run, f"{agent} {site} seed {seed}: this class, {CLASS_CURVE_LABELS[kind]}",
                                       "this class", line=dict(dash="dash")))
        other = sorted(set(class_runs["site"]) - set(curves["site"]))
        if other and len(curves):
            title += (f"<br><sup>class runs on {', '.join(other)}, full runs on {', '.join(sorted(set(curves['site'])))}"
                      ": other set-ups, so compare the shapes, not the dollars</sup>")
    for _, ref in references.iterrows():
        fig.add_hline(y=ref["baseline_return"], line_dash="dash", line_color="gray",
                      annotation_text=f"{ref['baseline']} ({ref['site']})")
        fig.add_hline(y=ref["best_schedule_return"], line_dash="dot", line_color="black",
                      annotation_text=f"best schedule found by search ({ref['site']})")
    fig.update_layout(height=height, title=title, xaxis_title="training minutes",
                      yaxis_title=f"return (▼: below {RETURN_FLOOR:,.0f})", yaxis_range=[RETURN_FLOOR - 100, None],
                      margin=dict(l=60, r=20, t=60, b=40))
    return _figure(fig, widget)
