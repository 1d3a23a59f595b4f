"""lmag: language models learn crop management on DSSAT CERES-Maize.

The public API: the environment, sites, rewards, baselines and (from the text and agents modules)
the state-to-text encoders and Q-networks.
"""

from gymnasium.envs.registration import register

from lmag_core.env.actions import N_ACTIONS, decode, encode
from lmag_core.env.baselines import BASELINES, available_baselines, make_baseline
from lmag_core.env.maize import DSSATMaizeEnv
from lmag_core.env.rewards import PRESETS, RewardWeights, as_weights
from lmag_core.env.sites import available_sites, get_site
from lmag_core.errors import (
    ConfigError,
    DataFileError,
    DataFileNotFoundError,
    DataFileWarning,
    DSSATExecutableError,
    DSSATRunError,
    InvalidActionError,
    InvalidWeightsError,
    LmagError,
    ModelNotAvailableError,
    SeasonNotMaturedWarning,
    UnknownSiteError,
)
from lmag_core.variables import STATE_VARIABLES, VARIABLES, flat_names, variable

__version__ = "0.1.0"

# order_enforce off: the environment itself refuses a step before reset, with a SeasonStateError (an LmagError);
# make_env, not the class: see its docstring
register(id="lmag/DSSATMaize-v0", entry_point="lmag_core.env.maize:make_env", order_enforce=False)

__all__ = [
    "BASELINES", "N_ACTIONS", "PRESETS", "STATE_VARIABLES", "VARIABLES",
    "DSSATMaizeEnv", "RewardWeights", "as_weights", "available_baselines", "available_sites",
    "decode", "encode", "flat_names", "get_site", "make_baseline", "variable",
    "ConfigError", "DataFileError", "DataFileNotFoundError", "DataFileWarning", "DSSATExecutableError", "DSSATRunError", "InvalidActionError",
    "InvalidWeightsError", "LmagError", "ModelNotAvailableError", "SeasonNotMaturedWarning", "UnknownSiteError",
]
