"""Agents: Q-networks (MLP and language model), replay, the DQN learner; every agent is a Policy."""

from lmag_core.agents.dqn import DQN, DQNConfig
from lmag_core.agents.lm_models import MINILM, RANDOM_DISTILBERT, RANDOM_MINILM, load_encoder
from lmag_core.agents.lm_qnetwork import LMQNetwork, LMQNetworkConfig
from lmag_core.agents.mlp import MLPQNetwork
from lmag_core.agents.policy import Agent, LMAgent, MLPAgent, make_agent
from lmag_core.agents.replay import ReplayBuffer, ReplaySamples

__all__ = [
    "DQN",
    "DQNConfig",
    "MINILM",
    "RANDOM_DISTILBERT",
    "RANDOM_MINILM",
    "Agent",
    "LMAgent",
    "LMQNetwork",
    "LMQNetworkConfig",
    "MLPAgent",
    "MLPQNetwork",
    "ReplayBuffer",
    "ReplaySamples",
    "load_encoder",
    "make_agent",
]
