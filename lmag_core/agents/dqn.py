"""Deep Q-learning (Mnih et al. 2015): every hyperparameter in :class:`DQNConfig`, one update in :class:`DQN`.

Defaults are the paper's reference code for the LM agent: replay 1e5, batch 512, γ 0.99, an update every
16 environment steps, a hard target copy every 128 steps, Adam lr 1e-5, MSE loss with every gradient
clamped to [-1, 1], ε from 1.0 multiplied by 0.994 after each episode, the terminal transition stored 8
times. ``DQNConfig.for_agent("mlp")`` gives the traditional agent's values (batch 1024, update every 4,
target copy every 120). Options beyond the paper: Double DQN, advantage learning, a lower bound from the
returns of the seasons played (``return_bound``), Huber loss, soft target updates (``tau``), n-step returns,
ε per environment step, an exploration that applies N and water less often, reward scaling, demonstration
seasons (the first ``demo_seasons`` played by a baseline policy with noise, as in DQfD).
Named sets of values are recipes (:mod:`lmag_core.agents.recipes`): ``DQNConfig.for_agent("mlp", "lab")``.

The config is data: ``to_json``/``from_json`` round-trip it with a version stamp; unknown keys raise.
``USER_KNOBS`` names the fields a user sets and no recipe chooses.
"""

from __future__ import annotations

from dataclasses import dataclass, field

import torch
import torch.nn.functional as F

from lmag_core.agents.lm_qnetwork import LMQNetworkConfig
from lmag_core.agents.recipes import RECIPES, recipe_values
from lmag_core.agents.replay import ReplaySamples
from lmag_core.config import JSONConfig
from lmag_core.env.baselines import BASELINES
from lmag_core.env.maize import MODES as ENV_MODES
from lmag_core.errors import ConfigError

AGENTS = ("lm", "mlp")
LOSSES = ("mse", "huber")

# The fields a user sets for a run and no recipe chooses; every other field is a recipe's value or a grid's
# (tests/test_config_fields.py checks that each field is one of the three).
USER_KNOBS = (
    "site",  # where the season is grown (lmag train --site)
    "weather",  # which weather series the site plays (--weather)
    "reward",  # what the agent is paid for (--reward, --weights)
    "env_mode",  # what the agent controls, the rest by the site's baseline (--env-mode; the paper's Table 4)
    "max_episode_steps",  # short seasons for quick checks (--max-episode-steps)
    "agent",  # which Q-network (--agent)
    "mlp_hidden_sizes",  # the MLP's layers (--hidden; the paper's Table 5 compares 3 and 5)
    "recipe",  # which named set of the other values (--recipe)
    "episodes",  # the training budget in seasons (--episodes)
    "seed",  # the run's one seed (--seed)
    "n_envs",  # DSSAT workers: as many as the machine has cores to spare (--n-envs)
    "torch_threads",  # the learner's threads: the machine's cores again
    "checkpoint_every",  # how many seasons a kill may cost
    "eval_episodes",  # seasons per greedy evaluation: more for a stochastic weather series
    "eval_seed",  # the greedy evaluations' seasons
    "demo_policy",  # who demonstrates: the site's baseline unless the user names another
    "extra",  # the user's notes, stored with the run
    "grad_clamp",  # the paper's clamp at 1 (both recipes keep it); None turns it off
    "epsilon_start",  # ε's start, 1 in both recipes: lower it to resume exploring less
    "epsilon_decay",  # the paper's per-season ε decay, which epsilon_decay_steps replaces in the lab recipe
)


@dataclass
class DQNConfig(JSONConfig):
    """A training run: environment, agent and DQN hyperparameters (defaults: the paper's LM reference code)."""

    format_version = 2  # 2: the LM settings nested in `lm`
    # options no longer offered, at the defaults they had: a stored config may hold them (JSONConfig.from_saved)
    RETIRED = {"mlp_input_norm": False, "encoder_lr_scale": 1.0, "gradient_steps": 1, "explore_skip_days": None,
               "explore_omit_n_days": 1}

    # environment
    site: str = "florida-1982"  # site name (lmag_core.sites): florida, florida-1982, zaragoza-1995
    weather: str | None = None  # None: the site's default; 'fixed', 'historical' or 'generated'
    reward: str = "RF1"  # training reward: a preset RF1..RF5 or weights 'w1,w2,w3[,w4]'
    env_mode: str = "all"  # 'all', 'fertilization' (irrigation by baseline) or 'irrigation' (N by baseline)
    max_episode_steps: int | None = None  # truncate seasons after this many days (tests); None: to harvest
    # agent
    agent: str = "lm"  # 'lm' (language model reading compact text) or 'mlp' (the traditional agent)
    mlp_hidden_sizes: tuple[int, ...] = (256, 256, 256)  # MLP hidden layers (paper: 3 x 256; ablation: 5)
    dueling: bool = False  # Q-network ends in value + advantage streams (MLP and LM head; paper: no)
    lm: LMQNetworkConfig = field(default_factory=LMQNetworkConfig)  # the LM Q-network (seq_len, seed: set per run)
    # run
    recipe: str = "paper"  # the recipe the values came from (lmag_core.agents.recipes): 'paper' or 'lab'
    episodes: int = 300  # training seasons
    seed: int = 0  # seeds networks, exploration, replay sampling and the environments
    n_envs: int = 1  # parallel environments (>1: subprocess workers, AsyncVectorEnv)
    torch_threads: int | None = None  # torch.set_num_threads in the learner; None leaves torch's default
    # DQN
    buffer_size: int = 100_000  # replay capacity (transitions)
    batch_size: int = 512  # transitions per update
    gamma: float = 0.99  # discount factor
    learning_rate: float = 1e-5  # Adam step size
    learning_rate_final: float | None = None  # set: the step size falls linearly to this over lr_decay_updates
    lr_decay_updates: int = 100_000  # updates over which the step size falls to learning_rate_final
    train_frequency: int = 16  # environment steps between updates
    learning_starts: int | None = None  # transitions stored before the first update; None: batch_size
    target_network_frequency: int = 128  # environment steps between target updates
    tau: float = 1.0  # target update rate: 1.0 hard copy (paper); <1 soft (Polyak) update
    loss: str = "mse"  # 'mse' (paper) or 'huber'
    grad_clamp: float | None = 1.0  # clamp every gradient element to [-c, c] (paper: 1); None: off
    double_dqn: bool = False  # Double DQN targets (online argmax, target value)
    advantage_learning: float = 0.0  # α of Baird's advantage learning: targets lowered by α·(V(s) - Q(s, a))
    # targets raised to the return the season went on to get after (s, a), where it ended at harvest: one
    # continuation's value, so on a deterministic season (fixed weather) a lower bound of Q*(s, a) (He et al. 2017)
    return_bound: bool = False
    epsilon_start: float = 1.0  # exploration rate of the first episode
    epsilon_decay: float = 0.994  # ε multiplied by this after each episode
    epsilon_min: float = 0.01  # floor of ε
    epsilon_decay_steps: int | None = None  # set: ε falls linearly to epsilon_min over this many env steps
    explore_n_prob: float | None = None  # set: a random action applies N with this probability (else uniform)
    explore_w_prob: float | None = None  # set: a random action irrigates with this probability (else uniform)
    # set: on a greedy day each N dose and each irrigation is left out with this probability: seasons one
    # application short of the greedy schedule, which ε-greedy seldom plays (it changes the whole action)
    explore_omit: float | None = None
    n_step: int = 1  # n-step returns: rewards summed over n steps before bootstrapping (paper: 1)
    demo_seasons: int = 0  # the first seasons are played by demo_policy, each day noised (paper: 0, none)
    demo_policy: str | None = None  # the demonstrator: a baseline name (lmag_core.env.baselines); None: the site's
    demo_epsilon: float = 0.2  # chance that a demonstration day takes an exploring random action instead
    terminal_repeats: int = 8  # times the terminal transition is stored (paper: 8)
    reward_scale: float = 1.0  # rewards are multiplied by this before learning (logs keep $/ha)
    # logging and checkpoints
    checkpoint_every: int = 10  # episodes between 'latest' checkpoints (also at the end)
    eval_every: int = 0  # episodes between greedy evaluations (0: none; 'best' then tracks training returns)
    eval_episodes: int = 1  # seasons per greedy evaluation
    eval_seed: int = 10_000  # seed of the greedy evaluation seasons
    extra: dict = field(default_factory=dict)  # free-form notes stored with the run (not used by training)

    def __post_init__(self) -> None:
        from lmag_core.config import check_fields
        from lmag_core.env.rewards import TRAINABLE_RETURN, as_weights
        from lmag_core.env.sites import WEATHER_MODES, available_sites

        check_fields(self)  # each field's type, as from_dict checks it (a dict for lm becomes its config)
        if self.site not in available_sites():
            raise ConfigError(f"site must be one of {', '.join(available_sites())}, not {self.site!r}")
        if self.weather is not None and self.weather not in WEATHER_MODES:
            raise ConfigError(f"weather must be one of {', '.join(WEATHER_MODES)} or None, not {self.weather!r}")
        for name, choices in (("agent", AGENTS), ("loss", LOSSES), ("env_mode", ENV_MODES), ("recipe", RECIPES)):
            if getattr(self, name) not in choices:
                raise ConfigError(f"{name} must be one of {', '.join(choices)}, not {getattr(self, name)!r}")
        if not self.mlp_hidden_sizes or min(self.mlp_hidden_sizes) < 1:
            raise ConfigError(f"mlp_hidden_sizes must be positive integers, got {self.mlp_hidden_sizes}")
        if self.max_episode_steps is not None and self.max_episode_steps < 1:
            raise ConfigError(f"max_episode_steps must be a positive integer or None, got {self.max_episode_steps}")
        for name in (
            "episodes",
            "n_envs",
            "buffer_size",
            "batch_size",
            "train_frequency",
            "target_network_frequency",
            "terminal_repeats",
            "checkpoint_every",
            "eval_episodes",
            "n_step",
            "lr_decay_updates",
        ):
            if int(getattr(self, name)) < 1:
                raise ConfigError(f"{name} must be a positive integer, got {getattr(self, name)!r}")
        if not 0.0 < self.tau <= 1.0:
            raise ConfigError(f"tau must lie in (0, 1], got {self.tau}")
        if not 0.0 <= self.epsilon_min <= self.epsilon_start <= 1.0:
            raise ConfigError("need 0 <= epsilon_min <= epsilon_start <= 1")
        if not 0.0 < self.epsilon_decay <= 1.0:
            raise ConfigError(f"epsilon_decay must lie in (0, 1], got {self.epsilon_decay}")
        if not 0.0 <= self.gamma <= 1.0:
            raise ConfigError(f"gamma must lie in [0, 1], got {self.gamma}")
        if not 0.0 <= self.advantage_learning < 1.0:
            raise ConfigError(f"advantage_learning must lie in [0, 1), got {self.advantage_learning}")
        if int(self.demo_seasons) < 0:
            raise ConfigError(f"demo_seasons must be a non-negative integer, got {self.demo_seasons!r}")
        if not 0.0 <= self.demo_epsilon <= 1.0:
            raise ConfigError(f"demo_epsilon must lie in [0, 1], got {self.demo_epsilon}")
        if self.demo_policy is not None:
            if self.demo_policy not in BASELINES:
                raise ConfigError(f"demo_policy must be a baseline ({', '.join(BASELINES)}) or None, "
                                  f"not {self.demo_policy!r}")
        for name in ("explore_n_prob", "explore_w_prob"):
            if getattr(self, name) is not None and not 0.0 <= getattr(self, name) <= 1.0:
                raise ConfigError(f"{name} must lie in [0, 1] or be None, got {getattr(self, name)}")
        if self.explore_omit is not None and not 0.0 <= self.explore_omit <= 1.0:
            raise ConfigError(f"explore_omit must lie in [0, 1] or be None, got {self.explore_omit}")
        if self.epsilon_decay_steps is not None and self.epsilon_decay_steps < 1:
            raise ConfigError(f"epsilon_decay_steps must be a positive integer or None, got {self.epsilon_decay_steps}")
        try:  # refused before anything is written: a run on weights whose returns are not finite learns nan
            weights = as_weights(self.reward)
        except ConfigError:
            raise
        except ValueError as err:
            raise ConfigError(f"reward: {err}") from None
        if not self.reward_scale > 0:
            raise ConfigError(f"reward_scale must be a positive number, got {self.reward_scale!r}")
        if weights.return_bound() * self.reward_scale > TRAINABLE_RETURN:
            raise ConfigError(f"reward {self.reward!r} with reward_scale={self.reward_scale!r} makes returns up to "
                              f"{weights.return_bound() * self.reward_scale:.3g}, beyond the {TRAINABLE_RETURN:g} a "
                              "Q-network can learn in float32; give smaller weights or a smaller reward_scale")

    @classmethod
    def for_agent(cls, agent: str, recipe: str = "paper", **overrides) -> DQNConfig:
        """``recipe``'s values for ``agent`` ('lm' or 'mlp'), then ``overrides`` (``lm`` may be a dict of changes)."""
        return cls().replace(agent=agent, **recipe_values(recipe, agent)).replace(**overrides)

    @property
    def agent_label(self) -> str:
        """'mlp' or 'lm-<mode>', as in run names and tables."""
        return self.agent if self.agent == "mlp" else f"lm-{self.lm.mode}"

    @property
    def min_transitions(self) -> int:
        return self.batch_size if self.learning_starts is None else self.learning_starts

    def epsilon(self, episodes_done: int, global_step: int = 0) -> float:
        """ε now: per episode (the paper: decayed after each finished one) or linear in environment steps."""
        if self.epsilon_decay_steps is not None:
            fraction = min(1.0, global_step / self.epsilon_decay_steps)
            return self.epsilon_start + fraction * (self.epsilon_min - self.epsilon_start)
        return max(self.epsilon_min, self.epsilon_start * self.epsilon_decay**episodes_done)



class DQN:
    """The learner: online network (the agent's), a separate target network, Adam, TD updates."""

    def __init__(self, agent, config: DQNConfig) -> None:
        self.agent, self.config = agent, config
        self.q_network = agent.network
        self.target_network = agent.make_target()
        self.trainable = agent.trainable_parameters()  # collected once: walking the LM's module tree costs ms
        # foreach: one kernel per step for all tensors, the same arithmetic as the per-tensor loop (tested)
        self.optimizer = torch.optim.Adam(self.trainable, lr=config.learning_rate, foreach=True)
        # what a sync moves: the tensors the two networks do not share. The LM's frozen encoder (22M weights) is
        # shared with the target, so copying or averaging it onto itself changed nothing and cost more than the
        # rest of an update.
        self.synced = [
            (t, o)
            for t, o in zip([*self.target_network.parameters(), *self.target_network.buffers()],
                            [*self.q_network.parameters(), *self.q_network.buffers()], strict=True)
            if t is not o and t.is_floating_point()
        ]
        self._sync_pairs = ([t for t, _ in self.synced], [o for _, o in self.synced])
        self.updates = 0

    def td_target(self, samples: ReplaySamples) -> torch.Tensor:
        c = self.config
        with torch.no_grad():
            if c.advantage_learning:  # the target network on next and current states in one forward
                both = self.agent.q_of(self.target_network,
                                       torch.cat([samples.next_observations, samples.observations]))
                next_q, q_here = both.split(len(samples.rewards))
            else:
                next_q = self.agent.q_of(self.target_network, samples.next_observations)
            if c.double_dqn:
                best = self.agent.q_of(self.q_network, samples.next_observations).argmax(dim=1, keepdim=True)
                next_value = next_q.gather(1, best).squeeze(1)
            else:
                next_value = next_q.max(dim=1).values
            rewards = samples.rewards * c.reward_scale
            discount = c.gamma if samples.horizons is None else c.gamma**samples.horizons  # n-step: γ^n
            target = rewards + discount * next_value * (1.0 - samples.dones)
            if c.advantage_learning:
                # Bellemare et al. 2016: the greedy action keeps its target, every other action's falls by α
                # times its gap, so gaps of a few dollars (one irrigation) grow by 1/(1-α) over the fit's noise
                taken = q_here.gather(1, samples.actions[:, None]).squeeze(1)
                target = target - c.advantage_learning * (q_here.max(dim=1).values - taken)
            if c.return_bound and samples.returns is not None:
                # fmax: rows whose season has no observed return (NaN) keep the TD target
                target = torch.fmax(target, samples.returns * c.reward_scale)
            return target

    def learning_rate(self) -> float:
        """The step size of the next update (constant, or falling linearly to ``learning_rate_final``)."""
        c = self.config
        if c.learning_rate_final is None:
            return c.learning_rate
        fraction = min(1.0, self.updates / c.lr_decay_updates)
        return c.learning_rate + fraction * (c.learning_rate_final - c.learning_rate)

    def update(self, samples: ReplaySamples) -> dict[str, float]:
        """One gradient step on a batch; returns the loss and the mean Q of the taken actions."""
        c = self.config
        for group in self.optimizer.param_groups:
            group["lr"] = self.learning_rate()
        target = self.td_target(samples)
        q = (
            self.agent.q_of(self.q_network, samples.observations)
            .gather(1, samples.actions[:, None])
            .squeeze(1)
        )
        loss = F.mse_loss(q, target) if c.loss == "mse" else F.smooth_l1_loss(q, target)
        self.optimizer.zero_grad()
        loss.backward()
        if c.grad_clamp is not None:
            grads = [p.grad for p in self.trainable if p.grad is not None]
            torch._foreach_clamp_min_(grads, -c.grad_clamp)
            torch._foreach_clamp_max_(grads, c.grad_clamp)
        self.optimizer.step()
        self.updates += 1
        return {"loss": float(loss.detach()), "q": float(q.detach().mean())}

    def sync_target(self) -> None:
        """Hard copy (tau=1, the paper) or Polyak average of the online weights into the target network."""
        targets, onlines = self._sync_pairs
        with torch.no_grad():
            if self.config.tau >= 1.0:
                torch._foreach_copy_(targets, onlines)
            else:
                torch._foreach_lerp_(targets, onlines, self.config.tau)
