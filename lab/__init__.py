"""lmag's JupyterLab widgets (ipywidgets + plotly): the UI layer over lmag_core's public API.

- :class:`RewardWeightsWidget` — choose RF1–RF5 or custom weights; the reward equation with numbers.
- :class:`SeasonStepper` — step a season day by day: state, sentence, tokens, Q-values, action, growth.
- :class:`TrainingMonitor` — live training curves from a run's log; start/stop training in a thread.
- :class:`PolicyComparison` — the paper's table (N, irrigation, yield, RF1–RF5) with a bar chart.
- :class:`BestScheduleAction` — the best schedule for the reward widget's weights, searched live (timeline, table row).
- ``two_seasons.compare_seasons`` — two policies on the same season, side by side by day.

Domain logic lives in lmag_core; nothing in lmag_core imports this package.
"""

from .best_schedule import BestScheduleAction
from .policy_comparison import PolicyComparison
from .reward_weights import RewardWeightsWidget
from .season_stepper import SeasonStepper
from .training_monitor import TrainingMonitor

__all__ = ["BestScheduleAction", "PolicyComparison", "RewardWeightsWidget", "SeasonStepper", "TrainingMonitor"]
