"""A training session's parts: its vector environments, its learner, and the run folder opened for it.

``open_run`` makes a new run folder for a config, or opens one to resume (its latest checkpoint restored), and
holds the folder's lock (:func:`lmag_core.training.lock.lock`) while training runs. The config, the site and the agent
are built before anything is written, so a bad setting leaves nothing behind (docs/faults.md).

Vector environments: ``n_envs > 1`` runs ``gymnasium.vector.AsyncVectorEnv`` (one subprocess per env, so
DSSAT runs use several cores); 1 runs a ``SyncVectorEnv`` in-process. Gymnasium 1.x autoresets on the
*next* step: the step after a terminal step only resets that env, and its transition is not stored.
"""

from __future__ import annotations

import functools
import json
import logging
import warnings
from collections.abc import Iterator
from contextlib import contextmanager, suppress
from dataclasses import dataclass, field
from pathlib import Path

import gymnasium as gym
import numpy as np
import torch

from lmag_core.agents.dqn import DQN, DQNConfig
from lmag_core.agents.policy import Agent, make_agent
from lmag_core.agents.replay import ReplayBuffer
from lmag_core.errors import ConfigError, LmagError
from lmag_core.training import runs
from lmag_core.training.checkpoints import TrainState, _check_best, restore
from lmag_core.training.runs import CONFIG_FILE

LOG = logging.getLogger("lmag")  # notes (INFO) the lmag command prints; silent in Python by default


def _make_env(site: str, weather: str | None, env_mode: str, reward: str, max_episode_steps: int | None) -> gym.Env:
    from lmag_core.env.maize import DSSATMaizeEnv

    env = DSSATMaizeEnv(site=site, weather=weather, mode=env_mode, reward=reward)
    if max_episode_steps is not None:
        env = gym.wrappers.TimeLimit(env, max_episode_steps=max_episode_steps)
    return env


def make_vector_env(config: DQNConfig) -> gym.vector.VectorEnv:
    """``config.n_envs`` DSSAT environments: subprocesses (AsyncVectorEnv) when more than one."""
    factory = functools.partial(_make_env, config.site, config.weather, config.env_mode, config.reward,
                                config.max_episode_steps)
    fns = [factory] * config.n_envs
    mode = gym.vector.AutoresetMode.NEXT_STEP
    if config.n_envs == 1:
        return gym.vector.SyncVectorEnv(fns, autoreset_mode=mode)
    return gym.vector.AsyncVectorEnv(fns, autoreset_mode=mode)


@dataclass
class Learner:
    """What a session trains with: its environments, agent, DQN, replay and exploration RNG."""

    config: DQNConfig
    envs: gym.vector.VectorEnv
    agent: Agent
    dqn: DQN
    replay: ReplayBuffer
    rng: np.random.Generator
    pending_evaluations: dict = field(default_factory=dict)  # restored: evaluations a kill left out


def read_config(run_dir: str | Path) -> DQNConfig:
    """A run folder's config; a damaged config.json raises RunFileError naming it."""
    path = Path(run_dir) / CONFIG_FILE
    try:
        return DQNConfig.from_json(path)
    except ConfigError as err:
        problem = str(err).removeprefix(f"{path}: ")
        raise runs.RunFileError(path, problem, "the run cannot be resumed or evaluated without it: restore it from "
                                               "a copy, or start a new run (lmag train --out <new folder>)") from None


def build_agent(config: DQNConfig, n_layers: int) -> Agent:
    """``make_agent``, with what the config asks for that cannot be built (top_k, encoder) as a ConfigError."""
    try:
        return make_agent(config, n_layers)
    except LmagError:
        raise
    except (ValueError, TypeError, OSError) as err:
        raise ConfigError(f"cannot build the {config.agent_label} agent: {err}") from None


def _build_learner(config: DQNConfig) -> Learner:
    """Seed, then build the environments, agent, DQN and replay (the caller closes ``envs``)."""
    torch.manual_seed(config.seed)
    if config.torch_threads:
        torch.set_num_threads(config.torch_threads)
    rng = np.random.default_rng(config.seed)  # exploration
    envs = make_vector_env(config)
    try:
        agent = build_agent(config, envs.single_observation_space["sw"].shape[0])
        dqn = DQN(agent, config)
        replay = ReplayBuffer(config.buffer_size, agent.state_size, agent.state_dtype, seed=config.seed)
    except BaseException:
        envs.close()
        raise
    return Learner(config, envs, agent, dqn, replay, rng)


def _write_config(run_dir: Path, config: DQNConfig) -> None:
    runs.write_atomic(run_dir / CONFIG_FILE, json.dumps(config.to_dict(), indent=2) + "\n")


@contextmanager
def open_run(config: DQNConfig | None, out: str | Path | None, resume: str | Path | None,
             episodes: int | None) -> Iterator[tuple[Path, Learner, TrainState]]:
    """The run folder, locked, with its learner and counters: a new folder for ``config``, or ``resume``'s.

    Everything that can fail is checked before anything is written: the config, the site and the agent (the
    environments and the agent are built first), and on resume the checkpoint (its checksums, then loading
    it; a damaged latest falls back to the previous one with a RunWarning). A folder holding only a failed
    start's config.json is taken over by a new run. The lock is held until the context ends.
    """
    if resume is not None:
        run_dir = Path(resume)
        if not runs.is_run_folder(run_dir):
            raise FileNotFoundError(f"{run_dir} is not a run folder (no {CONFIG_FILE})")
        with runs.lock(run_dir):
            saved = read_config(run_dir)
            config = saved if episodes is None else saved.replace(episodes=int(episodes))
            try:
                learner = _build_learner(config)
            except ConfigError as err:
                raise runs.RunFileError(run_dir / CONFIG_FILE, str(err), "this run cannot be resumed; start a new "
                                        "run (lmag train --out <new folder>)") from None
            try:
                state, entry, warning = restore(run_dir, learner)
                if state.episodes_done > config.episodes:
                    raise ConfigError(f"{run_dir} has done {state.episodes_done} episodes already, more than "
                                      f"episodes={config.episodes}: ask for {state.episodes_done} or more")
                best_warning = _check_best(run_dir, state)
                # all checked: now write
                for text in (warning, best_warning):
                    if text:
                        warnings.warn(runs.RunWarning(text), stacklevel=2)
                if config.episodes != saved.episodes:  # asked for: a note (the lmag command shows it), no warning
                    LOG.info("%s: the run's length changes from %d to %d episodes", run_dir, saved.episodes,
                             config.episodes)
                if warning:
                    runs.point(run_dir, "latest", entry)
                if config != saved:
                    _write_config(run_dir, config)
                runs.cut_logs(run_dir, state.episodes_done)
                yield run_dir, learner, state
            finally:
                learner.envs.close()
        return
    config = config or DQNConfig()
    run_dir = Path(out) if out is not None else Path("runs") / runs.run_name(config)
    if run_dir.exists() and not run_dir.is_dir():
        raise FileExistsError(f"{run_dir} is a file, not a run folder; choose another folder")
    if runs.holds_run(run_dir):
        raise FileExistsError(f"{run_dir} already holds a run; resume it or choose another folder")
    learner = _build_learner(config)
    created = not run_dir.exists()
    try:
        run_dir.mkdir(parents=True, exist_ok=True)
        with runs.lock(run_dir):
            runs.start_run(run_dir)  # refuses a run that another process started meanwhile
            _write_config(run_dir, config)
            created = False
            yield run_dir, learner, TrainState()
    finally:
        learner.envs.close()
        if created:  # this call made the folder and started nothing in it
            with suppress(OSError):
                run_dir.rmdir()
