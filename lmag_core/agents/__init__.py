"""Agents: language-model Q-networks."""

from lmag_core.agents.lm_models import MINILM, RANDOM_DISTILBERT, load_encoder
from lmag_core.agents.lm_qnetwork import LMQNetwork, LMQNetworkConfig, make_online_and_target

__all__ = [
    "MINILM",
    "RANDOM_DISTILBERT",
    "LMQNetwork",
    "LMQNetworkConfig",
    "load_encoder",
    "make_online_and_target",
]
