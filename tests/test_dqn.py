"""DQN config, replay, agents and updates on real DSSAT observations; determinism of whole runs."""

import json

import numpy as np
import pytest
import torch

from lmag_core import DSSATMaizeEnv
from lmag_core.agents.dqn import DQN, DQNConfig
from lmag_core.agents.policy import Agent, LMAgent, MLPAgent, make_agent
from lmag_core.agents.replay import ReplayBuffer, ReplaySamples
from lmag_core.training.loop import EPISODE_LOG, checkpoint_dir, read_log, train


@pytest.fixture(scope="module")
def observations():
    """A few real observations from the embedded Florida site (9 soil layers)."""
    env = DSSATMaizeEnv(site="florida")
    obs, _ = env.reset(seed=0)
    out = [obs]
    for a in (0, 7, 0, 24, 3, 0, 0, 12):
        obs, *_ = env.step(a)
        out.append(obs)
    env.close()
    return out


def test_defaults_are_the_papers_reference_code():
    c = DQNConfig()
    assert (c.buffer_size, c.batch_size, c.gamma, c.train_frequency, c.target_network_frequency) == (
        100_000, 512, 0.99, 16, 128)
    assert (c.learning_rate, c.loss, c.grad_clamp, c.tau, c.double_dqn) == (1e-5, "mse", 1.0, 1.0, False)
    assert (c.epsilon_start, c.epsilon_decay, c.terminal_repeats) == (1.0, 0.994, 8)
    m = DQNConfig.for_agent("mlp")
    assert (m.agent, m.batch_size, m.train_frequency, m.target_network_frequency) == ("mlp", 1024, 4, 120)
    assert m.mlp_hidden_sizes == (256, 256, 256)
    assert c.epsilon(0) == 1.0 and c.epsilon(1) == pytest.approx(0.994)
    assert c.replace(epsilon_min=0.2).epsilon(1000) == 0.2


def test_config_json_round_trip_and_unknown_keys(tmp_path):
    c = DQNConfig.for_agent("mlp", seed=3, mlp_hidden_sizes=(64,) * 5, reward="0.158,0.79,1.1,0")
    back = DQNConfig.from_json(c.to_json(tmp_path / "config.json"))
    assert back == c and back.mlp_hidden_sizes == (64,) * 5
    data = json.loads((tmp_path / "config.json").read_text())
    assert data["format_version"] == 2 and data["lm"]["mode"] == "full"  # 2: LM settings nested in `lm`
    data["format_version"] = 1
    with pytest.raises(ValueError, match="format version 1 is not supported"):
        DQNConfig.from_dict(data)
    data["format_version"] = 2
    data["learning_rat"] = 1e-3
    with pytest.raises(ValueError, match="unknown DQNConfig keys: learning_rat"):
        DQNConfig.from_dict(data)
    with pytest.raises(ValueError):
        DQNConfig(loss="l1")
    with pytest.raises(ValueError):
        DQNConfig(tau=0.0)
    # every field is type-checked once, by name (the CLI, the API and the widgets share this check)
    for field, value, message in [("double_dqn", "maybe", "double_dqn must be true or false"),
                                  ("batch_size", "abc", "batch_size must be an integer"),
                                  ("mlp_hidden_sizes", [0, 0], "mlp_hidden_sizes must be positive"),
                                  ("lm", {"pooling": "max"}, "pooling must be one of")]:
        with pytest.raises(ValueError, match=message):
            c.replace(**{field: value})


def test_replay_buffer_samples_and_round_trip():
    buf = ReplayBuffer(4, 3, seed=0)
    writes = [buf.add(np.full(3, i, np.float32), i, float(i), np.full(3, i + 1, np.float32), i == 5)
              for i in range(6)]  # wraps around: keeps the last 4
    assert len(buf) == 4 and buf.full and writes == list(range(6))
    for w in writes:  # a season's return reaches only the rows still held (writes 2-5)
        buf.set_return(w, 10.0 * w)
    assert sorted(buf.returns.tolist()) == [20.0, 30.0, 40.0, 50.0]
    s = buf.sample(32)
    assert isinstance(s, ReplaySamples)
    assert set(s.actions.tolist()) <= {2, 3, 4, 5}
    assert torch.equal(s.observations[:, 0].long(), s.actions) and torch.equal(s.dones, (s.actions == 5).float())
    other = ReplayBuffer(4, 3, seed=99)
    other.load_state_dict(buf.state_dict(), buf.pos, buf.full)
    other.load_counters(json.loads(json.dumps(buf.counters())))  # counters survive JSON
    a, b = buf.sample(8), other.sample(8)
    assert all(torch.equal(x, y) for x, y in zip(a, b, strict=True))
    assert torch.equal(a.returns, a.actions * 10.0)


def test_mlp_agent_scaling_interface_and_save_load(tmp_path, observations):
    agent = MLPAgent(9, hidden_sizes=(32,) * 5, seed=1)  # the 5-layer ablation
    assert len([m for m in agent.network.modules() if isinstance(m, torch.nn.Linear)]) == 6
    states = agent.preprocess_batch(observations)
    assert states.shape == (len(observations), 25) and states.dtype == np.float32
    assert np.all(states >= -1e-6) and np.all(states <= 1 + 1e-6)  # real values lie inside the schema ranges
    i = agent.state_names.index("dap")
    assert states[-1, i] == pytest.approx(observations[-1]["dap"].item() / 300)
    q = agent.q_values(observations[0])
    assert q.shape == (25,) and agent.decide(observations[0]).action == int(np.argmax(q))
    assert np.array_equal(agent.decide(observations[0]).q_values, q)
    loaded = Agent.load(agent.save(tmp_path / "agent"))
    assert isinstance(loaded, MLPAgent) and loaded.hidden_sizes == (32,) * 5
    assert np.allclose(loaded.q_values(observations[3]), agent.q_values(observations[3]))


def test_lm_agent_reads_compact_text_and_saves(tmp_path, observations):
    config = DQNConfig(agent="lm", lm={"mode": "frozen"}, seed=2)
    agent = make_agent(config, 9)
    assert isinstance(agent, LMAgent)
    ids = agent.preprocess_batch(observations)
    assert ids.shape == (len(observations), 27) and ids.dtype == np.int64  # [CLS] + 25 values + [SEP]
    q = agent.q_values(observations[1])
    assert q.shape == (25,)
    loaded = Agent.load(agent.save(tmp_path / "lm-agent"))
    assert isinstance(loaded, LMAgent) and loaded.network.config.mode == "frozen"
    assert np.allclose(loaded.q_values(observations[1]), q, atol=1e-5)


def _batch(agent, observations, seed=0):
    rng = np.random.default_rng(seed)
    states = agent.preprocess_batch(observations)
    n = len(states) - 1
    return ReplaySamples(
        observations=torch.from_numpy(states[:-1]), actions=torch.from_numpy(rng.integers(0, 25, n)),
        next_observations=torch.from_numpy(states[1:]),
        rewards=torch.from_numpy(rng.normal(0, 100, n).astype(np.float32)),
        dones=torch.from_numpy((np.arange(n) == n - 1).astype(np.float32)),
    )


@pytest.mark.parametrize("agent_name, options", [("mlp", {}), ("mlp", {"double_dqn": True, "loss": "huber"}),
                                                 ("mlp", {"tau": 0.5}), ("lm", {"tau": 0.5})])
def test_update_moves_online_only_until_target_sync(observations, agent_name, options):
    config = DQNConfig.for_agent(agent_name, learning_rate=1e-3, **options)
    if agent_name == "lm":  # the lab's frozen encoder, shared by the target: a soft update must still average all
        config = config.replace(lm={"mode": "frozen", "pooling": "cls"})
    agent = make_agent(config, 9)
    dqn = DQN(agent, config)
    assert dqn.target_network is not agent.network
    shared = {id(p) for p in dqn.target_network.parameters()} & {id(p) for p in agent.network.parameters()}
    assert not shared if agent_name == "mlp" else shared == {id(p) for p in agent.network.embeddings.parameters()} | {
        id(p) for p in agent.network.lower.parameters()}
    target_before = {k: v.clone() for k, v in dqn.target_network.state_dict().items()}
    online_before = {k: v.clone() for k, v in agent.network.state_dict().items()}
    stats = dqn.update(_batch(agent, observations))
    assert np.isfinite(stats["loss"]) and stats["loss"] > 0
    for p in agent.trainable_parameters():  # every gradient clamped to [-1, 1]
        assert p.grad.abs().max() <= 1.0
    online = agent.network.state_dict()
    assert any(not torch.equal(online[k], online_before[k]) for k in online)
    assert all(torch.equal(v, target_before[k]) for k, v in dqn.target_network.state_dict().items())
    dqn.sync_target()
    for k, v in dqn.target_network.state_dict().items():
        expected = online[k] if config.tau == 1.0 else target_before[k] + 0.5 * (online[k] - target_before[k])
        assert torch.allclose(v, expected), k
    assert any(not torch.equal(v, target_before[k]) for k, v in dqn.target_network.state_dict().items())


def test_the_trained_encoder_layers_step_at_the_heads_rate(observations):
    # Adam's first step moves each weight by about lr * sign(gradient): the largest move shows each part's rate
    config = DQNConfig.for_agent("lm", "lab", learning_rate=1e-3, grad_clamp=None, lm={"mode": "top-k", "top_k": 1})
    agent = make_agent(config, 9)
    dqn = DQN(agent, config)
    before = {k: v.clone() for k, v in agent.network.state_dict().items()}
    dqn.update(_batch(agent, observations))
    moved = {part: max(float((v - before[k]).abs().max()) for k, v in agent.network.state_dict().items()
                       if k.startswith(part)) for part in ("head.", "upper.", "lower.")}
    assert moved["lower."] == 0.0  # frozen
    assert moved["head."] == pytest.approx(1e-3, rel=0.05)
    assert moved["upper."] == pytest.approx(1e-3, rel=0.05)


@pytest.mark.parametrize("agent_name", ["mlp", "lm"])
def test_advantage_learning_lowers_only_the_targets_of_non_greedy_actions(observations, agent_name):
    config = DQNConfig.for_agent(agent_name, "lab", site="florida", double_dqn=False, advantage_learning=0.0)
    agent = make_agent(config, 9)
    samples = _batch(agent, observations, seed=1)
    plain = DQN(agent, config).td_target(samples)
    dqn = DQN(agent, config.replace(advantage_learning=0.5))
    lowered = dqn.td_target(samples)
    with torch.no_grad():
        q = agent.q_of(dqn.target_network, samples.observations)
    gap = q.max(dim=1).values - q.gather(1, samples.actions[:, None]).squeeze(1)
    assert torch.allclose(lowered, plain - 0.5 * gap, atol=1e-6)
    greedy = samples.actions == q.argmax(dim=1)
    assert torch.equal(lowered[greedy], plain[greedy]) and bool((lowered[~greedy] < plain[~greedy]).all())
    with pytest.raises(ValueError, match=r"advantage_learning must lie in \[0, 1\)"):
        config.replace(advantage_learning=1.0)


@pytest.mark.parametrize("agent_name", ["mlp", "lm"])
def test_return_bound_raises_targets_to_the_observed_return_where_one_is_known(observations, agent_name):
    config = DQNConfig.for_agent(agent_name, "lab", site="florida", return_bound=False)  # the LM's recipe has it
    agent = make_agent(config, 9)
    samples = _batch(agent, observations, seed=1)
    plain = DQN(agent, config).td_target(samples)
    n = len(plain)
    known = torch.arange(n) % 2 == 0  # every other row's season ended at harvest; the rest have NaN
    # returns ($/ha) either side of each row's TD target (k$/ha), so the bound binds on some rows only
    offsets = torch.where(torch.arange(n) % 4 == 0, 0.3, -0.3)
    returns = torch.where(known, (plain + offsets) / config.reward_scale, torch.nan)
    bounded = DQN(agent, config.replace(return_bound=True)).td_target(samples._replace(returns=returns))
    assert torch.equal(bounded[~known], plain[~known])
    assert torch.allclose(bounded[known], torch.maximum(plain, plain + offsets)[known], atol=1e-6)
    assert bool((bounded[known] > plain[known]).any()) and bool((bounded[known] == plain[known]).any())
    # without the option the observed returns are ignored
    assert torch.equal(DQN(agent, config).td_target(samples._replace(returns=returns)), plain)


def _tiny(seed, **kw):
    return DQNConfig.for_agent("mlp", site="florida", seed=seed, episodes=3, max_episode_steps=12,
                               buffer_size=300, batch_size=16, train_frequency=4, target_network_frequency=8,
                               learning_rate=1e-3, epsilon_decay=0.7, checkpoint_every=3, **kw)


def test_same_seed_same_run(tmp_path):
    """Two runs with one seed give identical actions (hence amounts), returns, losses and weights."""
    runs = [train(_tiny(5), tmp_path / f"run{i}", progress=False) for i in range(2)]
    other = train(_tiny(6), tmp_path / "other", progress=False)
    logs = [read_log(r / EPISODE_LOG) for r in (*runs, other)]
    keys = ("return", "n_kg_ha", "irrigation_mm", "loss", "q", "updates")
    strip = [[{k: row[k] for k in keys} for row in log] for log in logs]
    assert strip[0] == strip[1]
    assert strip[0] != strip[2]  # a different seed explores differently
    assert all(row["updates"] > 0 for row in logs[0][1:])
    weights = [Agent.load(checkpoint_dir(r, "latest") / "agent").network.state_dict() for r in runs]
    assert all(torch.equal(weights[0][k], weights[1][k]) for k in weights[0])
