"""The simulation layer: the crop season on DSSAT and the vocabulary every layer above shares.

``variables`` (the state schema), ``actions`` (the 25 decisions), ``rewards`` (RF1-RF5), ``totals`` (a
season's tally), ``policy`` (the one policy interface), ``baselines`` (rule policies as data), ``simulator``
(a season a day at a time on the stock DSSAT executable) and ``maize`` (the Gymnasium environment). No torch.
"""

from lmag_core.env.maize import DSSATMaizeEnv, make_env

__all__ = ["DSSATMaizeEnv", "make_env"]
