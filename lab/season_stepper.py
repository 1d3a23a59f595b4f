"""SeasonStepper: walk through one maize season day by day and see what the agent sees and decides.

Controls: site, weather, seed and policy (any agent passed in ``agents``, or a name from
``lmag_core.policies.catalog.policy_names()``: the baselines and manual); buttons
Step, Step 7 days, Run to harvest and Reset; a day slider to look back over the season so far; N and
irrigation dropdowns to override the policy for the day.

Panels for the viewed day: the state in physical units; the descriptive sentence and the compact token ids
(when ``lmag_core.text`` is available); the 25 Q-values as a 5×5 heatmap with the greedy action (★) and the
action taken (○) when the policy has Q-values; the action; growth plots; the reward so far under the weights
chosen in the embedded RewardWeightsWidget.

All stepping is done by :class:`lmag_core.season.Season`, which loads each policy with
``lmag_core.policies.catalog.load_policy``; handlers are plain methods (``on_step``,
``on_step_week``, ``on_run``, ``on_reset``, ``on_view_day``) so tests and notebooks can drive the widget.
"""

from __future__ import annotations

import html
from collections.abc import Mapping
from typing import Any

import ipywidgets as W
import numpy as np

from lmag_core import LmagError, available_sites, get_site, variable
from lmag_core.arguments import choice, integer, shown
from lmag_core.env.actions import IRRIGATION_LEVELS, N_LEVELS
from lmag_core.env.policy import MANUAL, Decision
from lmag_core.env.rewards import PRESET_DESCRIPTIONS, PRESETS
from lmag_core.errors import ConfigError
from lmag_core.policies.catalog import load_policy, policy_names
from lmag_core.season import Season
from lmag_core.variables import STATE_VARIABLES, scalar

from . import plots
from .reward_weights import RewardWeightsWidget

WEEK_DAYS = 7


def _text_module():
    """lmag_core.text, or None while it is not available (the text panels then say so)."""
    try:
        from lmag_core import text
    except ImportError:
        return None
    return text


class SeasonStepper:
    """A day-by-day season viewer; see the module docstring.

    ``agents`` maps a label to a policy (anything ``lmag_core.policies.catalog.load_policy`` accepts: a policy object,
    an agent or run folder); ``policy`` picks the initial one by label or policy name.
    """

    def __init__(self, site: str = "florida", weather: str | None = None, seed: int = 0,
                 policy: str | None = None, agents: Mapping[str, Any] | None = None, reward: str = "RF1"):
        # Arguments are checked here, one line each, rather than by the widgets' traits (a TraitError) or
        # their bounds (a seed of -1 would silently become 0)
        if agents is not None and not isinstance(agents, Mapping):
            raise ConfigError(f"agents={shown(agents)} is not a dict of label: policy; give one, or None")
        self.agents = dict(agents or {})
        site_info = get_site(choice("site", site, available_sites()))
        choice(f"weather (site {site})", weather, site_info.weather_modes, allow_none=True)
        seed = integer("seed", seed, 0, 2**31 - 1)
        policy = policy or (next(iter(self.agents)) if self.agents else site_info.baseline)
        choice("policy", policy, [*self.agents, *policy_names()])
        self.site = W.Dropdown(options=available_sites(), value=site, description="Site")
        self.weather = W.Dropdown(options=list(site_info.weather_modes), value=weather or site_info.default_weather,
                                  description="Weather")
        self.seed = W.BoundedIntText(value=seed, min=0, max=2**31 - 1, description="Seed", layout=W.Layout(width="180px"))
        self.policy = W.Dropdown(options=[*self.agents, *policy_names()], value=policy,
                                 description="Policy")
        self.site.observe(lambda change: self._on_site(change["new"]), names="value")
        self.policy.observe(lambda change: self.on_policy(), names="value")

        self.step_button = W.Button(description="Step", icon="step-forward", tooltip="one day")
        self.week_button = W.Button(description="Step 7 days", icon="fast-forward")
        self.run_button = W.Button(description="Run to harvest", icon="forward")
        self.reset_button = W.Button(description="Reset", icon="undo", tooltip="apply site, weather, seed, policy")
        for button, handler in ((self.step_button, self.on_step), (self.week_button, self.on_step_week),
                                (self.run_button, self.on_run), (self.reset_button, self.on_reset)):
            button.add_class(f"lmag-{button.description.lower().replace(' ', '-')}")
            button.on_click(lambda _, h=handler: h())

        self.override = W.Checkbox(value=False, description="Override the policy today", indent=False)
        self.n_choice = W.Dropdown(options=[(f"{n:g} kg N/ha", n) for n in N_LEVELS], value=0.0, description="N")
        self.w_choice = W.Dropdown(options=[(f"{w:g} mm", w) for w in IRRIGATION_LEVELS], value=0.0,
                                   description="Irrigation")

        self.day_slider = W.IntSlider(value=0, min=0, max=0, description="View day", continuous_update=False,
                                      layout=W.Layout(width="520px"))
        self.day_slider.observe(lambda change: self.on_view_day(change["new"]), names="value")

        self.day_label = W.HTML().add_class("lmag-day")
        self.status = W.HTML().add_class("lmag-status")
        self.state_table = W.HTML()
        self.sentence = W.HTML(layout=W.Layout(max_height="160px", overflow="auto"))
        self.tokens = W.HTML(layout=W.Layout(overflow="auto"))
        self.action = W.HTML()
        self.reward = W.HTML()
        self.q_heatmap = plots.q_heatmap()
        self.growth = plots.growth_figure()
        self.reward_weights = RewardWeightsWidget(reward, on_change=lambda _: self._refresh_reward())

        self.season: Season | None = None
        self._encoders: tuple[Any, Any] | None = None
        self.widget = self._layout()
        self.on_reset()

    # -- state --------------------------------------------------------------------------------
    @property
    def day(self) -> int:
        """Today's day of the season (0 at reset)."""
        return self.season.day

    @property
    def viewed_day(self) -> int:
        return self.day_slider.value

    @property
    def terminated(self) -> bool:
        return self.season.terminated

    def add_agent(self, label: str, agent: Any, select: bool = True) -> None:
        """Offer ``agent`` in the policy dropdown (and use it from today on when ``select``)."""
        if not isinstance(label, str) or not label.strip():
            raise ConfigError(f"label={shown(label)} is not a name for the dropdown; give a non-empty string")
        self.agents[label] = load_policy(agent, name=label)  # refused now, not when it is selected
        if label not in self.policy.options:
            self.policy.options = [label, *self.policy.options]
        if select:
            if self.policy.value == label:
                self.on_policy()
            else:
                self.policy.value = label  # triggers on_policy

    # -- handlers -----------------------------------------------------------------------------
    def on_reset(self) -> None:
        """Start a season with the chosen site, weather, seed and policy."""
        try:
            if self.season is not None and self.season.site == self.site.value and self.season.weather == self.weather.value:
                self.season.set_policy(self._policy_spec())
                self.season.reset(seed=self.seed.value)
            else:
                if self.season is not None:
                    self.season.close()
                self.season = Season(site=self.site.value, weather=self.weather.value, seed=self.seed.value,
                                     policy=self._policy_spec(), weights=self.reward_weights.weights)
                self._encoders = None
        except (LmagError, ValueError, KeyError, OSError) as exc:
            self._error(exc)
            return
        self.status.value = ""
        self._after_move()

    def on_policy(self) -> None:
        """Switch the policy from today on (the season so far is kept)."""
        if self.season is not None:
            self.season.set_policy(self._policy_spec())
            self._after_move()

    def on_step(self) -> None:
        self._advance(1)

    def on_step_week(self) -> None:
        self._advance(WEEK_DAYS)

    def on_run(self) -> None:
        self._advance(None)

    def on_view_day(self, day: int) -> None:
        """Show the panels of ``day`` (0..today)."""
        self._show(integer("day", day, 0, self.season.day))

    # -- internals ----------------------------------------------------------------------------
    def _policy_spec(self) -> Any:
        label = self.policy.value
        return self.agents.get(label, label)

    def _override(self) -> tuple[float, float] | None:
        if self.override.value or self.policy.value == MANUAL:
            return (float(self.n_choice.value), float(self.w_choice.value))
        return None

    def _advance(self, days: int | None) -> None:
        if self.season.terminated:
            self.status.value = "<b>The season is over (harvest).</b> Reset to start again."
            return
        try:
            # The override applies to the first day stepped; later days follow the policy (manual: the same amounts).
            first = self._override()
            self.season.step(first)
            rest = None if days is None else days - 1
            if rest is None or rest > 0:
                manual = self.policy.value == MANUAL
                self.season.run(rest, override=(lambda _: first) if manual else None)
        except (LmagError, ValueError, RuntimeError) as exc:
            self._error(exc)
        self.override.value = False
        self._after_move()

    def _after_move(self) -> None:
        today = self.season.day
        self.day_slider.max = today
        if self.day_slider.value != today:
            self.day_slider.value = today  # triggers on_view_day
        else:
            self._show(today)
        frame = self.season.frame(self.reward_weights.weights)
        plots.update_growth(self.growth, frame)
        self._refresh_reward()

    def _decision(self, day: int) -> Decision | None:
        if day == self.season.day:
            return None if self.season.terminated else self.season.proposal()
        return self.season.history[day].decision

    def _show(self, day: int) -> None:
        record = self.season.history[day]
        harvest = " — harvest" if self.season.terminated and day == self.season.day else ""
        self.day_label.value = (f"<b>Day <span class='lmag-day-number'>{day}</span></b> of the season "
                                f"({record.date}){harvest}; today is day {self.season.day}")
        self.state_table.value = _state_table(record.obs)
        self._show_text(record.obs)
        decision = self._decision(day)
        taken = decision.action if decision is not None else None
        plots.update_q_heatmap(self.q_heatmap, None if decision is None else decision.q_values, taken)
        self.action.value = _action_html(day, decision, self.season.day, self.season.policy.name)

    def _show_text(self, obs) -> None:
        text = _text_module()
        if text is None:
            self.sentence.value = "<i>Sentences appear once lmag_core.text is installed.</i>"
            self.tokens.value = ""
            return
        if self._encoders is None:
            self._encoders = (text.make_encoder("descriptive", numbers="physical"), text.make_encoder("compact"))
        descriptive, compact = self._encoders
        self.sentence.value = f"<div style='font-family:serif'>{html.escape(descriptive.encode(obs))}</div>"
        ids = compact.encode_ids(obs)
        integers = compact.encode(obs).split()
        tokens = compact.tokenizer.convert_ids_to_tokens([int(i) for i in ids])
        names = ["[CLS]", *compact.normaliser.flat_names, "[SEP]"]  # the encoder's values, in its order
        cells = "".join(
            f"<td title='{html.escape(n)}'><b>{html.escape(t)}</b><br><small>{i}</small><br><small>{html.escape(n)}</small></td>"
            for n, t, i in zip(names, tokens, ids, strict=True)
        )
        self.tokens.value = (f"<small>compact text: {' '.join(integers)}</small>"
                             f"<table class='lmag-tokens' style='font-size:11px;text-align:center'><tr>{cells}</tr></table>")

    def _refresh_reward(self) -> None:
        if self.season is None:
            return
        weights = self.reward_weights.weights
        total = self.season.cumulative_reward(weights)
        summary = self.season.summary()
        presets = " · ".join(f"<span title='{html.escape(PRESET_DESCRIPTIONS.get(k, ''))}'>{k} {summary[k]:,.1f}</span>"
                             for k in PRESETS)
        yield_text = "" if np.isnan(summary["yield_kg_ha"]) else f", yield <b>{summary['yield_kg_ha']:,.0f}</b> kg/ha"
        self.reward.value = (
            f"Reward so far under the chosen weights: <b class='lmag-reward'>{total:,.2f}</b><br>"
            f"N {summary['n_kg_ha']:,.0f} kg/ha, irrigation {summary['irrigation_mm']:,.0f} mm{yield_text}<br>"
            f"<small>presets: {presets}</small>"
        )

    def _on_site(self, site: str) -> None:
        info = get_site(site)
        self.weather.options = list(info.weather_modes)
        self.weather.value = info.default_weather

    def _error(self, exc: Exception) -> None:
        self.status.value = f"<span style='color:#b00020'><b>{type(exc).__name__}:</b> {html.escape(str(exc))}</span>"

    def _layout(self) -> W.Widget:
        controls = W.VBox([
            W.HBox([self.site, self.weather, self.seed]),
            W.HBox([self.policy, self.reset_button]),
            W.HBox([self.step_button, self.week_button, self.run_button]),
            W.HBox([self.override, self.n_choice, self.w_choice]),
            self.day_slider, self.day_label, self.status,
        ])
        left = W.VBox([W.HTML("<b>State</b>"), self.state_table], layout=W.Layout(width="40%"))
        right = W.VBox([self.q_heatmap, self.action, self.reward], layout=W.Layout(width="60%"))
        text = W.Accordion(children=[W.VBox([self.sentence, self.tokens])], titles=("What the agent reads",))
        text.selected_index = 0
        weights = W.Accordion(children=[self.reward_weights.widget], titles=("Reward weights",))
        return W.VBox([controls, W.HBox([left, right]), text, self.growth, weights])

    def _ipython_display_(self):
        from IPython.display import display

        display(self.widget)


def _state_table(obs) -> str:
    rows = []
    for name in STATE_VARIABLES + ("rain", "tleachd"):
        var = variable(name)
        if var.per_layer:
            shown = ", ".join(f"{x:.3f}" for x in np.asarray(obs[name]))
        else:
            shown = f"{scalar(obs, name):,.3f}".rstrip("0").rstrip(".")
        unit = var.display_unit
        rows.append(f"<tr><td title='{html.escape(var.description)}'><code>{name}</code></td>"
                    f"<td style='text-align:right'>{shown}</td><td>{html.escape(unit)}</td></tr>")
    return f"<table style='font-size:12px'><tr><th>variable</th><th>value</th><th>unit</th></tr>{''.join(rows)}</table>"


def _action_html(day: int, decision: Decision | None, today: int, policy: str) -> str:
    if decision is None:
        return "<b>Action:</b> none (the season is over)" if day == today else "<b>Action:</b> —"
    when = "proposed for tomorrow" if day == today else f"applied on day {day + 1}"
    q = ""
    if decision.q_values is not None:
        g = decision.greedy_action
        q = f"; greedy action {g} (Q = {decision.q_values[g]:.3f})"
    source = "manual override" if decision.source == MANUAL else decision.source
    return (f"<b>Action</b> {when}: <b>{decision.n_kg_ha:g} kg N/ha</b> and <b>{decision.irrigation_mm:g} mm</b> "
            f"({html.escape(source)}{'' if day != today else ', policy ' + html.escape(policy)}{q})")
