"""What the fast loop changed, checked against the arithmetic it replaced: the DQN update against a reference
written out tensor by tensor, greedy evaluations in their own process against the same evaluation in this
one, a resume that evaluates what a kill left out, the divergence guard, and the frozen encoder in bfloat16."""

import json

import numpy as np
import pytest
import torch
import torch.nn.functional as F

from lmag_core.agents.dqn import DQN, DQNConfig
from lmag_core.agents.lm_qnetwork import LMQNetwork, LMQNetworkConfig
from lmag_core.agents.policy import Agent, make_agent
from lmag_core.agents.replay import ReplayBuffer
from lmag_core.errors import TrainingDivergedError
from lmag_core.training.evaluator import PENDING_FILE, greedy_row, load_pending
from lmag_core.training.loop import open_run, train
from lmag_core.training.runs import EVAL_LOG, append_log, checkpoint_dir, read_log


def reference_update(dqn: DQN, samples) -> None:
    """One update as written before the fast path: a forward per network and input, a clamp per tensor,
    Adam's per-tensor loop and a lerp per tensor."""
    c, agent = dqn.config, dqn.agent
    with torch.no_grad():
        next_q = agent.q_of(dqn.target_network, samples.next_observations)
        best = agent.q_of(dqn.q_network, samples.next_observations).argmax(dim=1, keepdim=True)
        target = samples.rewards * c.reward_scale + c.gamma**samples.horizons * next_q.gather(1, best).squeeze(1) * (
            1.0 - samples.dones)
        q_here = agent.q_of(dqn.target_network, samples.observations)
        target = target - c.advantage_learning * (q_here.max(dim=1).values - q_here.gather(
            1, samples.actions[:, None]).squeeze(1))
        target = torch.fmax(target, samples.returns * c.reward_scale)
    q = agent.q_of(dqn.q_network, samples.observations).gather(1, samples.actions[:, None]).squeeze(1)
    loss = F.smooth_l1_loss(q, target)
    for group in dqn.optimizer.param_groups:
        group["lr"] = dqn.learning_rate()
    dqn.updates += 1
    dqn.optimizer.zero_grad()
    loss.backward()
    for p in dqn.trainable:
        p.grad.clamp_(-c.grad_clamp, c.grad_clamp)
    dqn.optimizer.step()
    with torch.no_grad():
        for t, o in dqn.synced:
            t.lerp_(o, c.tau)


@pytest.mark.parametrize("agent_name", ["mlp", "lm"])
def test_update_is_bit_identical_to_the_tensor_by_tensor_reference(agent_name):
    config = DQNConfig.for_agent(agent_name, "lab", seed=3, return_bound=True)  # every term of the target
    assert config.double_dqn and config.advantage_learning and config.return_bound and config.tau < 1
    if agent_name == "lm":
        config = config.replace(lm=config.lm.replace(frozen_dtype="float32"))
    runs = {}
    for label in ("reference", "fast"):
        torch.manual_seed(0)
        agent = make_agent(config, 9)
        dqn = DQN(agent, config)
        if label == "reference":  # Adam's per-tensor loop, as before foreach
            dqn.optimizer = torch.optim.Adam(dqn.trainable, lr=config.learning_rate, foreach=False)
        rng = np.random.default_rng(1)
        replay = ReplayBuffer(600, agent.state_size, agent.state_dtype, seed=0)
        size = agent.state_size

        def draw(size=size, rng=rng):
            return rng.random(size).astype(np.float32) if agent_name == "mlp" else rng.integers(1000, 3000, size)

        for _ in range(500):
            write = replay.add(draw(), int(rng.integers(25)), float(rng.normal()), draw(), bool(rng.random() < 0.05), 8)
            if rng.random() < 0.5:
                replay.set_return(write, float(rng.normal()))
        for _ in range(12):
            samples = replay.sample(config.batch_size)
            if label == "reference":
                reference_update(dqn, samples)
            else:
                dqn.update(samples)
                dqn.sync_target()
        runs[label] = [t.detach().clone() for t in [*dqn.trainable, *(t for t, _ in dqn.synced)]]
    assert len(runs["fast"]) == len(runs["reference"])
    assert all(torch.equal(a, b) for a, b in zip(runs["fast"], runs["reference"], strict=True))


def small(agent: str = "mlp", **kw) -> DQNConfig:
    base = dict(site="florida", episodes=4, max_episode_steps=12, buffer_size=400, batch_size=16,
                learning_starts=32, demo_seasons=1, eval_every=2, checkpoint_every=2, seed=0)
    return DQNConfig.for_agent(agent, "lab", **{**base, **kw})


def test_background_evaluations_equal_the_same_evaluation_here(tmp_path):
    run = train(small(), tmp_path / "run", progress=False)
    rows = read_log(run, EVAL_LOG)
    assert [r["episodes_done"] for r in rows] == [2, 4]  # each once, in order, all back before train returns
    best = max(rows, key=lambda r: r["return"])
    agent = Agent.load(checkpoint_dir(run, "best") / "agent")  # the weights that were evaluated
    again = greedy_row(agent, small(), best["episodes_done"], best["elapsed_s"])
    assert json.dumps(again) == json.dumps(best)  # exactly, NaN yields (truncated seasons) included


def test_a_resume_evaluates_what_a_kill_left_out_exactly_once(tmp_path):
    run = tmp_path / "run"

    def crash(event, row):
        if event == "episode" and row["episode"] == 2:  # after the checkpoint of season 2, before season 4
            raise KeyboardInterrupt
        return False

    with pytest.raises(KeyboardInterrupt):
        train(small(), run, progress=False, callback=crash)
    latest = checkpoint_dir(run, "latest")
    assert latest.name.endswith("ep000002")
    pending = load_pending(latest)
    assert list(pending) == [2]  # sent off just before the checkpoint: still out when it was written
    rows = [r for r in read_log(run, EVAL_LOG) if r["episodes_done"] != 2]  # as if the kill came first
    (run / "evaluations.jsonl").write_text("")
    for r in rows:
        append_log(run, EVAL_LOG, r)
    train(resume=run, progress=False)
    assert [r["episodes_done"] for r in read_log(run, EVAL_LOG)] == [2, 4]
    assert not (checkpoint_dir(run, "latest") / PENDING_FILE).exists()  # none out at the end


def test_a_diverging_run_stops_naming_the_season_and_stays_resumable(tmp_path):
    run = tmp_path / "run"
    config = small(learning_rate=1e30, learning_rate_final=None, eval_every=0, checkpoint_every=1)  # weights blow up
    with pytest.raises(TrainingDivergedError, match=r"^season \d+: a TD update gave a loss of (nan|inf)"):
        train(config, run, progress=False)
    with open_run(None, None, run, None) as (_, _, state):  # the latest checkpoint, from before, restores
        assert state.episodes_done >= 1


def test_frozen_encoder_in_bfloat16_is_close_and_caches_float32():
    config = LMQNetworkConfig(mode="frozen", pooling="mean", seq_len=27)
    exact = LMQNetwork(config)
    fast = LMQNetwork(config.replace(frozen_dtype="bfloat16"), encoder_model=None)
    rng = np.random.default_rng(0)
    ids = torch.as_tensor(rng.integers(1000, 3000, (16, 27)))
    a, b = exact.head_input(ids), fast.head_input(ids)
    assert b.dtype == torch.float32 and next(iter(fast.cache._stores.values())).data.dtype == torch.float32
    spread = (a - a.mean(0)).norm(dim=1)
    assert not torch.equal(a, b)
    assert ((a - b).norm(dim=1) / spread).median() < 0.1  # measured ~0.02 on a season's states
    assert torch.equal(fast.head_input(ids), b)  # served from the cache: the same features every time
    with pytest.raises(ValueError, match="frozen_dtype"):
        LMQNetworkConfig(frozen_dtype="float16")


def test_a_callback_stops_training_on_an_evaluation_that_comes_back_later(tmp_path):
    seen = []

    def stop_at_first(event, row):
        seen.append(event)
        return event == "evaluation"

    run = train(small(episodes=40), tmp_path / "run", progress=False, callback=stop_at_first)
    done = len(read_log(run))
    # stopped soon after (the evaluations back by then are all logged), not at the season budget
    assert 1 <= seen.count("evaluation") <= 3 and done < 40
    assert checkpoint_dir(run, "latest").name.endswith(f"ep{done:06d}")  # and checkpointed where it stopped
