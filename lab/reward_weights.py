"""RewardWeightsWidget: choose the reward r_t = w1·Y·[harvest] − w2·N_t − w3·W_t − w4·L_t.

A preset dropdown (RF1–RF5, or custom), four sliders and a text box for typed weights. The equation is
shown with the current numbers. Typed weights (3 or 4 numbers separated by commas, semicolons or spaces, or a
preset name) are read by ``lmag_core.env.rewards.as_weights``; what it refuses (not numbers, not finite, negative,
too few) is shown with its message and leaves the weights unchanged.
"""

from __future__ import annotations

import html
import re
from collections.abc import Callable

import ipywidgets as W

from lmag_core import PRESETS, InvalidWeightsError, RewardWeights, as_weights
from lmag_core.env.rewards import PRESET_DESCRIPTIONS

CUSTOM = "custom"
# name, meaning, slider max, step
SLIDERS = (
    ("w1", "per kg/ha of grain at harvest", 0.5, 0.001),
    ("w2", "per kg N/ha applied", 5.0, 0.01),
    ("w3", "per mm irrigated", 5.0, 0.01),
    ("w4", "per kg N/ha leached", 10.0, 0.1),
)


class RewardWeightsWidget:
    """Reward weights chosen by preset, sliders or text; ``weights`` is the current RewardWeights.

    Handlers (``on_preset``, ``on_apply_text``) are plain methods so tests can call them.
    """

    def __init__(self, preset: str = "RF1", on_change: Callable[[RewardWeights], None] | None = None):
        self._callbacks: list[Callable[[RewardWeights], None]] = [on_change] if on_change else []
        self._syncing = False
        # a preset name (any case) or weights as as_weights reads them; anything else is refused, not RF1
        weights = as_weights(preset)
        match = next((k for k, p in PRESETS.items() if p == weights), None)
        self.preset = W.Dropdown(options=[*PRESETS, CUSTOM], value=match or CUSTOM,
                                 description="Reward", layout=W.Layout(width="180px"))
        self.sliders = {
            name: W.FloatSlider(value=0.0, min=0.0, max=top, step=step, readout_format=".3f",
                                description=name, tooltip=meaning, continuous_update=False)
            for name, meaning, top, step in SLIDERS
        }
        self.text = W.Text(placeholder="w1, w2, w3, w4  e.g. 0.2, 1, 0.5, 2", description="Custom",
                           layout=W.Layout(width="340px"))
        self.apply_button = W.Button(description="Apply", tooltip="use the typed weights")
        self.message = W.HTML()
        self.equation = W.HTMLMath()
        self._weights = weights
        self.preset.observe(lambda change: self.on_preset(change["new"]), names="value")
        for slider in self.sliders.values():
            slider.observe(lambda change: self.on_slider(), names="value")
        self.apply_button.on_click(lambda _: self.on_apply_text())
        self._show(self._weights)
        self.widget = W.VBox([
            W.HBox([self.preset, W.HTML(layout=W.Layout(width="20px")), self.text, self.apply_button]),
            W.HBox([W.VBox(list(self.sliders.values())[:2]), W.VBox(list(self.sliders.values())[2:])]),
            self.equation, self.message,
        ])

    # -- state --------------------------------------------------------------------------------
    @property
    def weights(self) -> RewardWeights:
        return self._weights

    def observe(self, callback: Callable[[RewardWeights], None]) -> None:
        """Call ``callback(weights)`` whenever the weights change."""
        self._callbacks.append(callback)

    def set_weights(self, weights: RewardWeights | str) -> None:
        """Set the weights (a preset name selects that preset)."""
        if isinstance(weights, str) and weights.strip().upper() in PRESETS:
            self.preset.value = weights.strip().upper()  # on_preset does the rest
            return
        self._set(as_weights(weights))

    # -- handlers -----------------------------------------------------------------------------
    def on_preset(self, name: str) -> None:
        if name != CUSTOM and (not isinstance(name, str) or name not in PRESETS):
            raise InvalidWeightsError(f"unknown reward preset {name!r}; presets: {', '.join(PRESETS)} or {CUSTOM!r}")
        if name in PRESETS and not self._syncing:
            self._set(PRESETS[name])

    def on_slider(self) -> None:
        if self._syncing:
            return
        weights = RewardWeights(*(self.sliders[n].value for n, *_ in SLIDERS))
        self._set(weights, from_slider=True)

    def on_apply_text(self, text: str | None = None) -> bool:
        """Use the typed weights; on bad input show why and keep the current weights. True if applied."""
        if text is not None and not isinstance(text, str):  # the box holds text; show why, as for bad text
            self.message.value = (f"<span style='color:#b00020'><b>Not applied:</b> typed weights must be text, "
                                  f"got {html.escape(repr(text))}</span>")
            return False
        if text is not None:
            self.text.value = text
        try:
            # as_weights reads 'w1,w2,w3[,w4]'; the box also takes semicolons or spaces between the numbers.
            weights = as_weights(",".join(p for p in re.split(r"[,;\s]+", self.text.value) if p))
        except InvalidWeightsError as exc:
            self.message.value = f"<span style='color:#b00020'><b>Not applied:</b> {html.escape(str(exc))}</span>"
            return False
        self._set(weights)
        return True

    # -- internals ----------------------------------------------------------------------------
    def _set(self, weights: RewardWeights, from_slider: bool = False) -> None:
        self._weights = weights
        match = next((k for k, p in PRESETS.items() if p == weights), None)
        self._syncing = True
        try:
            if not from_slider:
                for (name, *_), value in zip(SLIDERS, weights.as_tuple(), strict=True):
                    slider = self.sliders[name]
                    slider.max = max(slider.max, value)
                    slider.value = value
            self.preset.value = match or CUSTOM
        finally:
            self._syncing = False
        self._show(weights)
        for callback in self._callbacks:
            callback(weights)

    def _show(self, w: RewardWeights) -> None:
        self.message.value = ""
        name = self.preset.value
        note = f" ({name}: {PRESET_DESCRIPTIONS[name]})" if name in PRESET_DESCRIPTIONS else " (custom)"
        self.equation.value = (
            rf"$$r_t = {w.w1:g}\,Y\,[\text{{harvest at }} t] - {w.w2:g}\,N_t - {w.w3:g}\,W_t - {w.w4:g}\,L_t$$"
            f"<small>Y grain yield (kg/ha), N<sub>t</sub> nitrogen (kg N/ha), W<sub>t</sub> irrigation (mm), "
            f"L<sub>t</sub> nitrate leached (kg N/ha){html.escape(note)}</small>"
        )

    def _ipython_display_(self):
        from IPython.display import display

        display(self.widget)
