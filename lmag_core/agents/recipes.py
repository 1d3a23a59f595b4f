"""Training recipes as data: named sets of DQNConfig values, applied by ``DQNConfig.for_agent(agent, recipe)``.

``paper`` is the paper's reference code (the DQNConfig defaults; its traditional MLP agent with batch 1024,
an update every 4 steps and a target copy every 120). ``lab`` is this project's recipe for agents that learn
in lab time on a 2-core CPU; ``docs/training.md`` justifies each departure from the paper by a measured
learning curve. Each recipe has values for every agent (``"all"``) and per agent (``"mlp"``, ``"lm"``).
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
            "double_dqn": True,
            # advantage learning: a day's actions differ by a few dollars (one irrigation costs $6.6-26) against a
            # ~$1,500 season, within the fit's noise; α 0.9 widens those gaps 10x (docs/training.md)
            "advantage_learning": 0.9,
            "dueling": True,  # a day's actions differ by dollars against a ~$1,500 return: learn the differences
            "loss": "huber",
            "batch_size": 128,
            "train_frequency": 1,  # one update per environment step: DSSAT, not the update, is the cost
            "target_network_frequency": 1,
            "tau": 0.005,  # soft target updates every step
            "learning_starts": 1000,
            "epsilon_decay_steps": 8000,  # ε per step, 1 -> 0.02 over about 60 seasons
            "epsilon_min": 0.02,
            "explore_n_prob": 0.05,  # a random day fertilises with p = 0.05, not 0.8: ~650 kg N/season, not 10,000
            "explore_w_prob": 0.1,  # and irrigates with p = 0.1: each non-zero day costs a DSSAT re-run
            "terminal_repeats": 1,
            # the site's baseline plays the first 30 seasons (each day noised with p 0.2): the replay starts with
            # the management agronomists use; the LM agent's best went from 949 to 1243 (docs/training.md)
            "demo_seasons": 30,
            "demo_epsilon": 0.2,
            "eval_every": 5,
        },
        # the greedy return plateaus and swings by ±150 $/ha at a constant 5e-4: anneal to 5e-5 (~300 seasons)
        "mlp": {"learning_rate": 5e-4, "learning_rate_final": 5e-5, "lr_decay_updates": 40_000},
        # frozen MiniLM, mean-pooled: the sentence embedding MiniLM was trained to give (its 1_Pooling config:
        # mean tokens; [CLS] was never trained as a summary), and it learned sooner and higher than [CLS]
        # (docs/training.md); a state's features are computed once (when acting) and cached for every replayed
        # update, and the cache holds every state the replay buffer can (1.5 kB each)
        # targets raised to the return each replayed season went on to get (fixed weather: a lower bound of Q*):
        # the LM's TD fit carries the harvest back slowly, and its greedy seasons stayed ~150 $/ha below the
        # MLP's (docs/training.md)
        # on a greedy day each N dose and each irrigation is left out with p 0.3: seasons short of some of the
        # greedy schedule's applications, which ε-greedy seldom plays. Against no omission, p 0.1 raised the best
        # on three florida seeds of three; p 0.2 raised it again on two of them and on two zaragoza seeds; p 0.3
        # took the benchmark's three LM cells past 90 % of the best schedule (p 0.2: two), higher on two of four
        # seeds (+61, +81), level or lower on two (-14, -6) and cost the first 100 seasons (docs/training.md)
        # the frozen MiniLM in bfloat16: its forward was 40 % of the learner's time (docs/training.md, "Speed")
        "lm": {"learning_rate": 1e-4, "return_bound": True, "explore_omit": 0.3,
               "lm": {"mode": "frozen", "pooling": "mean", "cache_size": 200_000, "frozen_dtype": "bfloat16"}},
    },
}


def recipe_values(recipe: str, agent: str) -> dict:
    """The DQNConfig values ``recipe`` sets for ``agent``."""
    if recipe not in RECIPES:
        from lmag_core.errors import ConfigError

        raise ConfigError(f"unknown recipe {recipe!r}; recipes: {', '.join(RECIPES)}")
    return {**RECIPES[recipe]["all"], **RECIPES[recipe].get(agent, {}), "recipe": recipe}
