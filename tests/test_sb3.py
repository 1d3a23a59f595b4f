"""Stable-Baselines3 uses the environment as it is: its checker is silent on shapes, DQN and PPO learn.

On the embedded ``florida`` site (no DSSAT data needed). Seasons are cut at 60 days (TimeLimit) so the few
hundred steps of learning span several episodes, resets included, and the test stays short.
"""

import warnings

import gymnasium as gym
import numpy as np
import pytest
import torch
from gymnasium.utils.env_checker import check_env as gym_check_env
from stable_baselines3 import DQN, PPO  # a dev dependency (pyproject.toml)
from stable_baselines3.common.env_checker import check_env as sb3_check_env

import lmag_core  # noqa: F401  (registers lmag/DSSATMaize-v0)

SEASON_DAYS = 60


def checker_warnings(env) -> list[str]:
    """Messages of every warning Gymnasium's and SB3's check_env give on ``env`` (all recorded, none filtered)."""
    with warnings.catch_warnings(record=True) as caught:
        warnings.simplefilter("always")
        gym_check_env(env, skip_render_check=True)
        sb3_check_env(env, warn=True)
    return [str(w.message) for w in caught]


@pytest.mark.parametrize("observation", ["dict", "vector"])
def test_check_env_gives_no_shape_warning(observation):
    env = gym.make("lmag/DSSATMaize-v0", observation=observation)
    messages = checker_warnings(env.unwrapped)
    assert not [m for m in messages if "shape" in m.lower()], messages
    env.close()


class ZeroDimensional(gym.Env):
    """The observation the environment used to have: a Dict of 0-d Boxes."""

    observation_space = gym.spaces.Dict({"dap": gym.spaces.Box(0.0, 300.0, shape=(), dtype=np.float32)})
    action_space = gym.spaces.Discrete(25)

    def reset(self, *, seed=None, options=None):
        super().reset(seed=seed)
        return {"dap": np.zeros((), np.float32)}, {}

    def step(self, action):
        return {"dap": np.ones((), np.float32)}, 0.0, True, False, {}


def test_the_shape_check_can_fail():
    """SB3 warns of the 0-d Boxes' 'unconventional shape': the assertion above has teeth."""
    with warnings.catch_warnings(record=True) as caught:
        warnings.simplefilter("always")
        try:
            sb3_check_env(ZeroDimensional(), warn=True)
        except ValueError:
            pass  # after the warnings, SB3's check of the returned values fails on 0-d arrays too
    assert any("shape" in str(w.message).lower() for w in caught)


def learn_and_act(model, env, total_timesteps: int) -> None:
    """``model`` learns (its weights move), then its greedy action is a valid step of ``env``."""
    before = {k: v.clone() for k, v in model.policy.state_dict().items()}
    model.learn(total_timesteps=total_timesteps)
    after = model.policy.state_dict()
    assert model.num_timesteps == total_timesteps
    assert any(not torch.equal(before[k], after[k]) for k in before)
    obs, _ = env.reset(seed=1)
    action, _ = model.predict(obs, deterministic=True)
    assert env.action_space.contains(action)
    obs, reward, *_ = env.step(action)
    assert env.observation_space.contains(obs) and np.isfinite(reward)
    env.close()


def make_env(**kwargs) -> gym.Env:
    """The registered environment on the embedded site, its seasons cut at SEASON_DAYS."""
    return gym.wrappers.TimeLimit(gym.make("lmag/DSSATMaize-v0", site="florida", **kwargs), SEASON_DAYS)


def test_dqn_multi_input_policy_learns_on_the_dict_observation():
    dict_env = make_env()
    model = DQN("MultiInputPolicy", dict_env, learning_starts=50, buffer_size=1_000, batch_size=32,
                train_freq=4, target_update_interval=50, seed=0, device="cpu")
    learn_and_act(model, dict_env, 300)


def test_ppo_mlp_policy_learns_on_the_vector_observation():
    vector_env = make_env(observation="vector")
    assert vector_env.observation_space.shape == (len(vector_env.unwrapped.observation_names),)
    model = PPO("MlpPolicy", vector_env, n_steps=64, batch_size=32, n_epochs=2, seed=0, device="cpu")
    learn_and_act(model, vector_env, 256)
