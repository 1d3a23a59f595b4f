"""Training recipes as data: named sets of DQNConfig values, applied by ``DQNConfig.for_agent(agent, recipe)``.

``paper`` is the paper's reference code (the DQNConfig defaults; its traditional MLP agent with batch 1024,
an update every 4 steps and a target copy every 120). ``lab`` is this project's recipe for agents that learn
in lab time on a 2-core CPU; ``docs/training.md`` justifies each departure from the paper by a measured
learning curve; the comments below give each value's reason in one line. Each recipe has values for every
agent (``"all"``) and per agent (``"mlp"``, ``"lm"``).
"""

from __future__ import annotations

RECIPES: dict[str, dict[str, dict]] = {
    "paper": {
        "all": {},
        "mlp": {"batch_size": 1024, "train_frequency": 4, "target_network_frequency": 120},
        "lm": {},
    },
    "lab": {
        "all": {
            "reward_scale": 1e-3,  # $/ha to k$/ha: the harvest reward (~1,700) and daily costs (~30) near 1
            "gamma": 1.0,  # the season is finite and dap is observed: score what is evaluated, undiscounted
            "n_step": 8,  # the yield arrives once, at harvest: n-step returns carry it back 8x faster
            "double_dqn": True,  # a standard stabiliser: the online network picks, the target network values
            "advantage_learning": 0.9,  # a day's actions differ by dollars, within the fit's noise: gaps 10x wider
            "dueling": True,  # a day's actions differ by dollars against a ~$1,500 return: learn the differences
            "loss": "huber",  # a standard stabiliser: a large TD error (the harvest's) gives a bounded gradient
            "batch_size": 128,  # many small updates: one (~1 ms) is cheap beside a DSSAT day
            "train_frequency": 1,  # one update per environment step: DSSAT, not the update, is the cost
            "target_network_frequency": 1,  # with tau: a soft target update every step
            "tau": 0.005,  # a standard stabiliser: the target follows the online network slowly, without jumps
            "learning_starts": 1000,  # the replay holds ~8 seasons before the first update
            "epsilon_decay_steps": 8000,  # ε per step, 1 -> 0.02 over about 60 seasons
            "epsilon_min": 0.02,  # ε's floor: 98 % of the days are greedy once it is reached
            "explore_n_prob": 0.05,  # a random day fertilises with p = 0.05, not 0.8: ~650 kg N/season, not 10,000
            "explore_w_prob": 0.1,  # and irrigates with p = 0.1: each non-zero day costs a DSSAT re-run
            "terminal_repeats": 1,  # n-step returns already carry the harvest: no need to repeat it
            "demo_seasons": 30,  # the site's demonstrator plays the first 30: the replay starts with sound seasons
            "demo_epsilon": 0.2,  # each of their days noised with p 0.2: seasons near the demonstrator's, not one
            "eval_every": 5,  # a greedy season every 5: 'best' follows the greedy policy, not exploration's returns
        },
        # the greedy return plateaus and swings at a constant 5e-4: anneal to 5e-5 over ~300 seasons
        "mlp": {"learning_rate": 5e-4, "learning_rate_final": 5e-5, "lr_decay_updates": 40_000},
        "lm": {
            "learning_rate": 1e-4,  # lower rates (3e-5, 1e-5) learned less, and an anneal no more
            "return_bound": True,  # the harvest crawls back through the LM's noisy TD fit: observed returns bound it
            "explore_omit": 0.3,  # greedy seasons one application short, which ε-greedy seldom plays
            "lm": {
                "mode": "frozen",  # only the head trains: a state's features are computed once, when acting
                "pooling": "mean",  # MiniLM's sentence embedding (its 1_Pooling config); [CLS] was never trained
                "cache_size": 200_000,  # the features of every state the replay can hold (1.5 kB each)
                "frozen_dtype": "bfloat16",  # the frozen forward was 40 % of the learner's time: 3x faster
            },
        },
    },
}


def recipe_values(recipe: str, agent: str) -> dict:
    """The DQNConfig values ``recipe`` sets for ``agent``."""
    if recipe not in RECIPES:
        from lmag_core.errors import ConfigError

        raise ConfigError(f"unknown recipe {recipe!r}; recipes: {', '.join(RECIPES)}")
    return {**RECIPES[recipe]["all"], **RECIPES[recipe].get(agent, {}), "recipe": recipe}
