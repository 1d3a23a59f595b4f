"""The training loop on real DSSAT: logs, checkpoints, vector envs, autoreset, and resume after SIGKILL."""

import json
import math
import os
import signal
import subprocess
import sys
import time

import numpy as np
import pytest
import torch
from safetensors.torch import load_file

from lmag_core import DSSATMaizeEnv
from lmag_core.agents.dqn import DQN, DQNConfig
from lmag_core.agents.policy import Agent, make_agent
from lmag_core.agents.replay import ReplayBuffer
from lmag_core.policies.catalog import load_policy
from lmag_core.training.loop import (
    CONFIG_FILE,
    EPISODE_FIELDS,
    EPISODE_LOG,
    checkpoint_dir,
    load_checkpoint,
    read_log,
    train,
)


def tiny(**kw):
    base = dict(site="florida", episodes=3, max_episode_steps=10, buffer_size=400, batch_size=16,
                train_frequency=4, target_network_frequency=8, checkpoint_every=1, seed=0)
    return DQNConfig.for_agent("mlp", **{**base, **kw})


def test_run_folder_log_and_checkpoints(tmp_path):
    run = train(tiny(), tmp_path / "run", progress=False)
    assert DQNConfig.from_json(run / CONFIG_FILE) == tiny()
    log = read_log(run / EPISODE_LOG)
    assert [r["episode"] for r in log] == [0, 1, 2]
    assert set(EPISODE_FIELDS) <= set(log[0])
    assert all(r["steps"] == 10 and r["yield_kg_ha"] is None for r in log)  # truncated seasons: no harvest
    assert log[0]["epsilon"] == 1.0 and log[1]["epsilon"] == pytest.approx(0.994)
    for r in log:  # the training return is RF1 of the season's amounts (no yield before harvest)
        assert r["return"] == pytest.approx(r["rewards"]["RF1"])
        assert r["return"] == pytest.approx(-0.79 * r["n_kg_ha"] - 1.1 * r["irrigation_mm"])
    latest = checkpoint_dir(run, "latest")
    assert latest.name.endswith("ep000003")
    assert {p.name for p in latest.iterdir()} >= {"agent", "target.safetensors", "optimizer.pt",
                                                   "replay.safetensors", "rng.safetensors", "state.json"}
    state = json.loads((latest / "state.json").read_text())
    assert state["counters"]["episodes_done"] == 3 and state["counters"]["global_step"] == 30
    replay_file = load_file(latest / "replay.safetensors")
    assert replay_file["actions"].shape == (30,)  # 3 x 10 steps, none repeated
    assert replay_file["returns"].isnan().all()  # truncated seasons: their return to harvest is unknown
    assert isinstance(load_policy(run), Agent)  # the best checkpoint's agent
    assert len(list((run / "checkpoints").iterdir())) == 3  # only what latest.json (and its previous) and best.json name
    # a restored learner equals the saved one
    config = tiny()
    agent = make_agent(config, 9)
    dqn, replay, rng = DQN(agent, config), ReplayBuffer(400, agent.state_size, seed=123), np.random.default_rng(7)
    restored = load_checkpoint(latest, dqn, replay, rng)
    assert restored.episodes_done == 3 and len(replay) == 30 and dqn.updates == restored.updates > 0
    saved = Agent.load(latest / "agent").network.state_dict()
    assert all(torch.equal(v, saved[k]) for k, v in agent.network.state_dict().items())
    assert dqn.optimizer.state_dict()["state"]


def test_two_async_workers_skip_autoreset_steps(tmp_path):
    """With 2 subprocess envs, each season is logged once and no autoreset step enters the replay."""
    run = train(tiny(n_envs=2, episodes=4, max_episode_steps=6), tmp_path / "run", progress=False)
    log = read_log(run / EPISODE_LOG)
    assert [r["episode"] for r in log] == [0, 1, 2, 3]
    assert {r["env"] for r in log} == {0, 1}
    assert all(r["steps"] == 6 for r in log)
    state = json.loads((checkpoint_dir(run, "latest") / "state.json").read_text())
    replay = load_file(checkpoint_dir(run, "latest") / "replay.safetensors")
    # 4 seasons x 6 steps (a season in flight at the end may add some): never a reset step's transition
    assert replay["actions"].shape[0] == state["counters"]["global_step"]
    assert state["counters"]["global_step"] in (24, 25, 26, 27, 28, 29, 30)


def test_terminal_transition_is_stored_eight_times(tmp_path):
    """A whole season to harvest: yield logged, terminal transition stored terminal_repeats times."""
    run = train(tiny(episodes=1, max_episode_steps=None, batch_size=64), tmp_path / "run", progress=False)
    (row,) = read_log(run / EPISODE_LOG)
    assert row["yield_kg_ha"] > 0 and row["steps"] > 100
    replay = load_file(checkpoint_dir(run, "latest") / "replay.safetensors")
    assert replay["actions"].shape[0] == row["steps"] + 7
    dones = replay["dones"].numpy()
    assert dones.sum() == 8 and dones[-8:].all()
    # at harvest every row got the season's return from its step on, discounted by γ: the first row's is
    # the discounted season, the repeated terminal rows' the last reward
    rewards, to_go = replay["rewards"].numpy().astype(float), replay["returns"].numpy().astype(float)
    steps, gamma = row["steps"], tiny().gamma
    assert np.allclose(to_go[:steps - 1], rewards[:steps - 1] + gamma * to_go[1:steps], rtol=1e-5, atol=1e-2)
    assert np.allclose(to_go[steps - 1:], rewards[-1], rtol=1e-6)
    assert rewards[:steps].sum() == pytest.approx(row["return"], rel=1e-5)
    assert row["rewards"]["RF1"] == pytest.approx(
        0.158 * row["yield_kg_ha"] - 0.79 * row["n_kg_ha"] - 1.1 * row["irrigation_mm"])


def test_existing_run_is_not_overwritten(tmp_path):
    train(tiny(episodes=1), tmp_path / "run", progress=False)
    with pytest.raises(FileExistsError):
        train(tiny(episodes=1), tmp_path / "run", progress=False)


def test_sigkill_mid_training_then_resume_logs_each_episode_once(tmp_path):
    run = tmp_path / "killed"
    episodes = 6
    cmd = [sys.executable, "-m", "lmag_core.cli", "train", "--agent", "mlp", "--site", "florida",
           "--episodes", str(episodes), "--max-episode-steps", "8", "--set", "checkpoint_every=2",
           "--set", "batch_size=16", "--set", "buffer_size=300", "--no-progress", "--out", str(run)]
    proc = subprocess.Popen(cmd, stdout=subprocess.DEVNULL, stderr=subprocess.PIPE, env=os.environ.copy())
    deadline = time.time() + 240
    while time.time() < deadline and len(read_log(run / EPISODE_LOG)) < 3 and proc.poll() is None:
        time.sleep(0.05)
    proc.send_signal(signal.SIGKILL)
    proc.wait()
    assert proc.returncode == -signal.SIGKILL, proc.stderr.read().decode()
    logged_before = len(read_log(run / EPISODE_LOG))
    assert 3 <= logged_before < episodes
    done_at_kill = json.loads((checkpoint_dir(run, "latest") / "state.json").read_text())["counters"]["episodes_done"]
    assert done_at_kill == 2  # checkpoint_every=2: the third logged episode is past the checkpoint

    result = subprocess.run([sys.executable, "-m", "lmag_core.cli", "train", "--resume", str(run), "--no-progress"],
                            capture_output=True, text=True, timeout=300)
    assert result.returncode == 0, result.stderr
    log = read_log(run / EPISODE_LOG)
    assert [r["episode"] for r in log] == list(range(episodes))
    state = json.loads((checkpoint_dir(run, "latest") / "state.json").read_text())["counters"]
    assert state["episodes_done"] == episodes and state["sessions"] == 2
    assert log[-1]["epsilon"] == pytest.approx(0.994 ** (episodes - 1))  # ε continues where it stopped
    assert all(math.isfinite(r["return"]) for r in log)


@pytest.mark.parametrize("mode", ["full", "top-k", "frozen", "frozen+cls"])
def test_lm_agent_trains_checkpoints_and_resumes_in_each_mode(tmp_path, mode):
    """Each LM mode end to end on the real MiniLM and DSSAT: log, checkpoints, then resume one more season."""
    mode, _, pooling = mode.partition("+")
    config = DQNConfig(site="florida", agent="lm", lm={"mode": mode, "pooling": pooling or "flatten"},
                       episodes=2, max_episode_steps=6,
                       buffer_size=100, batch_size=4, train_frequency=2, target_network_frequency=4,
                       checkpoint_every=1, seed=0)
    run = train(config, tmp_path / "run", progress=False)
    log = read_log(run / EPISODE_LOG)
    assert [r["episode"] for r in log] == [0, 1]
    assert log[-1]["updates"] > 0 and np.isfinite(log[-1]["loss"])
    assert checkpoint_dir(run, "latest").name.endswith("ep000002")
    train(resume=run, episodes=3, progress=False)
    assert [r["episode"] for r in read_log(run / EPISODE_LOG)] == [0, 1, 2]
    agent = load_policy(run, which="latest")
    assert agent.network.config.pooling == (pooling or "flatten")
    assert agent.q_values(DSSATMaizeEnv(site="florida").reset(seed=0)[0]).shape == (25,)
