"""Baseline management policies, written as data and run by one interpreter (:class:`RulePolicy`).

Each policy sees the observation of day t and returns the amounts applied on day t+1, like an agent.
Rules:
- ``fertilizer``: a list of events ``{"n_kg_ha", "when": [var, op, value], "delay_days"}``, each applied once,
  ``delay_days`` after the day the condition first holds (``dap`` in ``when`` means the day after).
- ``irrigation``: bands ``{"mm", "every_days", "while": [var, op, value]}``, the first band whose condition
  holds sets the interval; irrigation starts once ``start`` holds and stops after ``max_events``.
"""

from __future__ import annotations

import operator
from dataclasses import dataclass, field

from lmag_core.env.policy import Decision
from lmag_core.variables import scalar

_OPS = {"<": operator.lt, "<=": operator.le, ">=": operator.ge, ">": operator.gt, "==": operator.eq, "!=": operator.ne}

BASELINES: dict[str, dict] = {
    # UF/IFAS field corn guide as used by Tao et al. 2022: 360 kg N/ha; irrigation by vegetative stage.
    "florida-guideline": {
        "description": "UF/IFAS field corn guide: N 40 at planting, 40 at V5, 150 at V7, 130 at V7+28 d; "
        "12.7 mm every 10 d before V6, every 7 d V6-V20, every 3 d from V20",
        "fertilizer": [
            {"n_kg_ha": 40, "when": ["istage", "!=", 7]},
            {"n_kg_ha": 40, "when": ["vstage", ">=", 5]},
            {"n_kg_ha": 150, "when": ["vstage", ">=", 7]},
            {"n_kg_ha": 130, "when": ["vstage", ">=", 7], "delay_days": 28},
        ],
        "irrigation": {
            "start": ["istage", "!=", 7],
            "bands": [
                {"mm": 12.7, "every_days": 10, "while": ["vstage", "<", 6]},
                {"mm": 12.7, "every_days": 7, "while": ["vstage", "<", 20]},
                {"mm": 12.7, "every_days": 3, "while": ["vstage", ">=", 20]},
            ],
        },
    },
    # Farmers' survey practice near Zaragoza: 250 kg N/ha, 47 irrigations of 16 mm (752 mm).
    "zaragoza-survey": {
        "description": "Zaragoza survey practice: N 50 on day 1, 100 on day 30, 100 on day 55; 16 mm every 3rd day, 47 events",
        "fertilizer": [
            {"n_kg_ha": 50, "when": ["dap", ">=", 1]},
            {"n_kg_ha": 100, "when": ["dap", ">=", 30]},
            {"n_kg_ha": 100, "when": ["dap", ">=", 55]},
        ],
        "irrigation": {
            "start": ["dap", ">=", 1],
            "bands": [{"mm": 16, "every_days": 3, "while": ["dap", ">=", 1]}],
            "max_events": 47,
        },
    },
    # Gym-DSSAT's expert policy (UFGA8201's irrigated high-N treatment dates), by days after planting.
    "gym-dssat-expert": {
        "description": "Gym-DSSAT's expert: N {40: 27, 45: 35, 80: 54} kg/ha and 16 irrigations by days after planting",
        "fertilizer": [{"n_kg_ha": n, "when": ["dap", ">=", d]} for d, n in {40: 27, 45: 35, 80: 54}.items()],
        "irrigation_by_dap": {6: 13, 20: 10, 37: 10, 50: 13, 54: 18, 65: 25, 69: 25, 72: 13, 75: 15, 77: 19,
                              80: 20, 84: 20, 91: 15, 101: 19, 104: 4, 105: 25},
    },
    # Lean practice on the action grid, timed by crop stage (so for any site): a reduced N rate (200 kg/ha in the
    # guideline's splits) and irrigation on demand, when the crop shows water stress, not by the calendar. A
    # demonstrator for demo_policy (docs/training.md, "A lean demonstrator").
    "lean": {
        "description": "lean practice: N 40 at V5, 80 at V7, 80 at V7+28 d (200); "
        "24 mm when the crop shows water stress (swfac < 0.95), at most every 5 d",
        "fertilizer": [
            {"n_kg_ha": 40, "when": ["vstage", ">=", 5]},
            {"n_kg_ha": 80, "when": ["vstage", ">=", 7]},
            {"n_kg_ha": 80, "when": ["vstage", ">=", 7], "delay_days": 28},
        ],
        "irrigation": {
            "start": ["istage", "!=", 7],
            "bands": [{"mm": 24, "every_days": 5, "while": ["swfac", "<", 0.95]}],
        },
    },
    "null": {"description": "nothing applied", "fertilizer": []},
}


def _value(var: str, obs: dict, next_day: bool) -> float:
    x = scalar(obs, var)
    if var == "dap" and next_day:  # amounts apply on the next day: dap + 1 once the crop is sown
        x = x + 1.0 if scalar(obs, "istage") != 7.0 else 0.0
    return x


def _holds(cond: list, obs: dict, next_day: bool) -> bool:
    var, op, value = cond
    return _OPS[op](_value(var, obs, next_day), value)


@dataclass
class RulePolicy:
    """A baseline policy interpreted from its spec; a :class:`~lmag_core.env.policy.Policy`."""

    name: str
    spec: dict
    _fired: dict = field(default_factory=dict, init=False)
    _day: int = field(default=0, init=False)
    _last_irrigation: int | None = field(default=None, init=False)
    _irrigations: int = field(default=0, init=False)

    def reset(self) -> None:
        self._fired, self._day, self._last_irrigation, self._irrigations = {}, 0, None, 0

    def decide(self, obs: dict) -> Decision:
        """The amounts for the next day (kg N/ha, mm); call once per day, in order."""
        self._day += 1
        n = 0.0
        for i, event in enumerate(self.spec.get("fertilizer", [])):
            if i not in self._fired and _holds(event["when"], obs, next_day=True):
                self._fired[i] = self._day + event.get("delay_days", 0)
            if self._fired.get(i) == self._day:
                n += event["n_kg_ha"]
        w = 0.0
        by_dap = self.spec.get("irrigation_by_dap")
        if by_dap:
            dap_next = int(_value("dap", obs, next_day=True))
            w = float(by_dap.get(dap_next, 0.0)) if dap_next >= 1 else 0.0
        irr = self.spec.get("irrigation")
        if irr and _holds(irr["start"], obs, next_day=True):
            limit = irr.get("max_events")
            band = next((b for b in irr["bands"] if _holds(b["while"], obs, next_day=False)), None)
            due = self._last_irrigation is None or self._day - self._last_irrigation >= (band or {}).get("every_days", 0)
            if band and due and (limit is None or self._irrigations < limit):
                w = float(band["mm"])
                self._last_irrigation = self._day
                self._irrigations += 1
        return Decision(float(n), float(w), self.name)


def available_baselines() -> list[str]:
    return list(BASELINES)


def make_baseline(name: str) -> RulePolicy:
    """A fresh baseline policy by name (``florida-guideline``, ``zaragoza-survey``, ``gym-dssat-expert``, ``null``)."""
    if name not in BASELINES:
        raise KeyError(f"unknown baseline {name!r}; available: {', '.join(BASELINES)}")
    return RulePolicy(name, BASELINES[name])
