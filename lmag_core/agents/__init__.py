"""Agents: Q-networks (MLP and language model), replay, the DQN learner and the common agent interface."""

from lmag_core.agents.dqn import DQN, DQNConfig
from lmag_core.agents.lm_models import MINILM, RANDOM_DISTILBERT, load_encoder
from lmag_core.agents.lm_qnetwork import LMQNetwork, LMQNetworkConfig, make_online_and_target
from lmag_core.agents.mlp import MLPQNetwork
from lmag_core.agents.policy import Agent, LMAgent, MLPAgent, load_policy, make_agent
from lmag_core.agents.replay import ReplayBuffer, ReplaySamples

__all__ = [
    "DQN",
    "DQNConfig",
    "MINILM",
    "RANDOM_DISTILBERT",
    "Agent",
    "LMAgent",
    "LMQNetwork",
    "LMQNetworkConfig",
    "MLPAgent",
    "MLPQNetwork",
    "ReplayBuffer",
    "ReplaySamples",
    "load_encoder",
    "load_policy",
    "make_agent",
    "make_online_and_target",
]
