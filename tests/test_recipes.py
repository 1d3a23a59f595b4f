"""Training recipes as data, n-step transitions, batched acting, demonstration seasons, and a short lab run
that learns."""

from dataclasses import asdict

import numpy as np
import pytest

from lmag_core import DSSATMaizeEnv
from lmag_core.agents.demonstrations import Demonstrations
from lmag_core.agents.dqn import DQNConfig
from lmag_core.agents.policy import make_agent, split_batch
from lmag_core.agents.recipes import RECIPES
from lmag_core.agents.replay import NStepWindow
from lmag_core.env.sites import Site, available_sites, get_site
from lmag_core.errors import ConfigError
from lmag_core.evaluation import evaluate
from lmag_core.policies.catalog import load_policy
from lmag_core.training.loop import random_actions, read_log, select_actions, train


@pytest.mark.parametrize("agent", ["mlp", "lm"])
@pytest.mark.parametrize("recipe", list(RECIPES))
def test_recipe_round_trips_as_data(tmp_path, recipe, agent):
    config = DQNConfig.for_agent(agent, recipe, site="florida", seed=4)
    assert config.recipe == recipe and config.seed == 4
    assert DQNConfig.from_json(config.to_json(tmp_path / "config.json")) == config
    for key, value in {**RECIPES[recipe]["all"], **RECIPES[recipe][agent]}.items():
        assert getattr(config, key) == (config.lm.replace(**value) if key == "lm" else value), key
    with pytest.raises(ConfigError, match="unknown recipe 'fast'"):
        DQNConfig.for_agent(agent, "fast")


def test_paper_recipe_is_the_papers_reference_code():
    assert DQNConfig.for_agent("lm", "paper") == DQNConfig()  # the defaults are the paper's LM values
    mlp = DQNConfig.for_agent("mlp", "paper")
    assert (mlp.batch_size, mlp.train_frequency, mlp.target_network_frequency, mlp.n_step) == (1024, 4, 120, 1)


def test_nstep_window_folds_discounted_returns():
    one = NStepWindow(1, 0.9)
    assert one.push("s0", 1, 2.0, "s1", False, False) == [("s0", 1, 2.0, "s1", False, 1)]
    window = NStepWindow(3, 0.5)
    assert window.push("s0", 0, 1.0, "s1", False, False) == []
    assert window.push("s1", 1, 2.0, "s2", False, False) == []
    assert window.push("s2", 2, 4.0, "s3", False, False) == [("s0", 0, 1.0 + 0.5 * 2 + 0.25 * 4, "s3", False, 3)]
    # at harvest every held step is folded up to the terminal observation, with its own horizon
    assert window.push("s3", 3, 8.0, "end", True, True) == [
        ("s1", 1, 2.0 + 0.5 * 4 + 0.25 * 8, "end", True, 3),
        ("s2", 2, 4.0 + 0.5 * 8, "end", True, 2),
        ("s3", 3, 8.0, "end", True, 1),
    ]
    assert not window.steps


def test_sparse_exploration_applies_n_and_water_at_the_set_rates():
    config = DQNConfig.for_agent("mlp", "lab")
    actions = random_actions(np.random.default_rng(0), 20_000, config)
    assert 0.04 < np.mean(actions % 5 > 0) < 0.06  # explore_n_prob 0.05
    assert 0.09 < np.mean(actions // 5 > 0) < 0.11  # explore_w_prob 0.1
    uniform = random_actions(np.random.default_rng(0), 20_000, DQNConfig.for_agent("mlp", "paper"))
    assert 0.95 < np.mean(uniform > 0) < 0.97 and set(np.unique(uniform)) == set(range(25))


@pytest.fixture(scope="module")
def observations():
    env = DSSATMaizeEnv(site="florida")
    obs, _ = env.reset(seed=0)
    out = [obs]
    for a in (0, 7, 0, 24, 3, 0, 12, 5, 0):
        obs, *_ = env.step(a)
        out.append(obs)
    env.close()
    return out


class AppliesBoth:
    """Greedy Q-values that always pick 'N 120 kg/ha and 18 mm' (action 5 * 3 + 3)."""

    def q_values_batch(self, states: np.ndarray) -> np.ndarray:
        q = np.zeros((len(states), 25), dtype=np.float32)
        q[:, 18] = 1.0
        return q


def test_explore_omit_leaves_out_the_greedy_days_n_and_water_each_with_its_probability():
    """explore_omit: on a greedy day each application is left out with p, independently; the rest is kept."""
    config = DQNConfig.for_agent("lm", "lab", explore_omit=0.25)
    rng, states = np.random.default_rng(0), np.zeros((4, 9), dtype=np.float32)
    actions = np.concatenate([select_actions(AppliesBoth(), states, 0.0, rng, config) for _ in range(5000)])
    n_level, w_level = actions % 5, actions // 5
    assert set(n_level) == {0, 3} and set(w_level) == {0, 3}  # left out or kept: never another amount
    assert abs(np.mean(n_level == 0) - 0.25) < 0.02 and abs(np.mean(w_level == 0) - 0.25) < 0.02
    assert abs(np.mean((n_level == 0) & (w_level == 0)) - 0.25**2) < 0.01  # independent of each other
    off = DQNConfig.for_agent("lm", "lab", explore_omit=None)
    assert (select_actions(AppliesBoth(), states, 0.0, rng, off) == 18).all()
    with pytest.raises(ConfigError, match="explore_omit"):
        DQNConfig.for_agent("lm", "lab", explore_omit=1.5)


@pytest.mark.parametrize("agent", ["mlp", "lm"])
def test_batched_acting_equals_one_at_a_time(observations, agent):
    config = DQNConfig.for_agent(agent, "lab", site="florida", seed=1, explore_omit=None)  # omissions: above
    policy = make_agent(config, 9)
    batch = {k: np.stack([o[k] for o in observations]) for k in observations[0]}  # as a vector env returns it
    states = policy.preprocess_batch(split_batch(batch))
    greedy = select_actions(policy, states, 0.0, np.random.default_rng(0), config)  # one forward for all
    one_by_one = [policy.decide(o) for o in observations]
    assert list(greedy) == [d.action for d in one_by_one]
    assert np.allclose(policy.q_values_batch(states), np.stack([d.q_values for d in one_by_one]), atol=1e-5)


@pytest.mark.slow
def test_lab_recipe_improves_the_greedy_return_of_an_untrained_agent(tmp_path):
    """A short, seeded MLP run on the embedded site: its greedy season beats the untrained agent's."""
    config = DQNConfig.for_agent("mlp", "lab", site="florida", seed=0, episodes=6, eval_every=0,
                                 learning_starts=100, epsilon_decay_steps=400, buffer_size=2000)
    before = evaluate(make_agent(config, 9), site="florida", seed=0, reward="RF1").summary.loc["mean", "return"]
    run = train(config, tmp_path / "run", progress=False)
    after = evaluate(load_policy(run, "latest"), site="florida", seed=0, reward="RF1").summary.loc["mean", "return"]
    assert after > before + 100, (before, after)


def test_demonstration_seasons_play_the_sites_baseline_on_the_action_grid(tmp_path):
    """demo_seasons: the guideline plays the first seasons (N 40+40+150+130 snapped to 40+40+160+120), then the agent."""
    config = DQNConfig.for_agent("mlp", "paper", site="florida", seed=0, episodes=3, n_envs=2, demo_seasons=2,
                                 demo_epsilon=0.0, buffer_size=2000, checkpoint_every=1)
    log = read_log(train(config, tmp_path / "run", progress=False))
    assert [r["demonstration"] for r in log] == ["florida-guideline", "florida-guideline", None]
    for demo in log[:2]:  # the guideline's events, and 12 mm for each of its 12.7 mm irrigations
        assert demo["n_kg_ha"] == 360.0 and demo["irrigation_mm"] > 0 and demo["irrigation_mm"] % 12 == 0
    assert log[2]["n_kg_ha"] > 2000  # the paper's exploration: uniform random actions, N on 4 days in 5


def test_demonstration_noise_and_resume_count():
    """Noise replaces a day's action by an exploring one; a resumed run goes on with the seasons still owed."""
    config = DQNConfig.for_agent("mlp", "lab", site="florida-1982", demo_seasons=3, demo_epsilon=1.0)
    demos = Demonstrations(config, n_envs=2, seasons_started=2)  # resumed with 2 seasons done
    demos.start_season(0)
    demos.start_season(1)
    assert (demos.playing(0), demos.playing(1)) == ("lean", None)  # florida-1982's demonstrator
    env = DSSATMaizeEnv(site="florida")
    obs, _ = env.reset(seed=0)
    env.close()
    agent_actions = np.array([7, 7])
    actions = demos.actions([obs, obs], agent_actions, np.array([True, True]), np.random.default_rng(0),
                            lambda n: np.full(n, 24))
    assert list(actions) == [24, 7]  # env 0: noise (p = 1) instead of the guideline; env 1: the agent's own


@pytest.mark.parametrize("site", available_sites())
def test_each_site_demonstrates_its_demonstrator_else_its_baseline(site):
    """The site spec names who demonstrates (data, not a branch); ``demo_policy`` overrides it."""
    spec = get_site(site)
    config = DQNConfig.for_agent("mlp", "lab", site=site)
    assert Demonstrations(config, n_envs=1, seasons_started=0).name == spec.demonstrator
    override = DQNConfig.for_agent("mlp", "lab", site=site, demo_policy="null")
    assert Demonstrations(override, n_envs=1, seasons_started=0).name == "null"


@pytest.mark.parametrize("key", ["baseline", "demonstrator"])
def test_a_site_spec_naming_an_unknown_policy_is_refused_at_load(key):
    spec = {**asdict(get_site("florida-1982")), key: "farmer"}
    with pytest.raises(ValueError, match=rf"site spec 'florida-1982' names an unknown {key} 'farmer'; baselines: "):
        Site.from_dict(spec)
    assert getattr(Site.from_dict({**spec, key: "lean"}), key) == "lean"
    unnamed = {**asdict(get_site("zaragoza-1995")), "demonstrator": None}
    assert Site.from_dict(unnamed).demonstrator == "zaragoza-survey"  # a spec that names none: its baseline


def test_demonstration_settings_are_checked():
    with pytest.raises(ConfigError, match="demo_policy must be a baseline"):
        DQNConfig(demo_policy="farmer")
    with pytest.raises(ConfigError, match="demo_epsilon must lie in"):
        DQNConfig(demo_epsilon=1.5)
    with pytest.raises(ConfigError, match="demo_seasons must be"):
        DQNConfig(demo_seasons=-1)
