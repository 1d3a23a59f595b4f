"""Train a DQN agent on DSSAT, read top to bottom: run folder -> envs -> agent -> loop -> logs and checkpoints.

``train(config, out)`` makes a run folder (layout in :mod:`lmag_core.runs`); ``train(resume=run_dir)``
continues from its latest checkpoint. The loop is CleanRL's, in named steps:

1. **collect**: one ε-greedy action per environment, from one Q-network forward for all of them (in the
   first ``demo_seasons`` seasons, a baseline's noised action instead: :mod:`lmag_core.agents.demonstrations`);
2. **store**: each environment's (n-step) transition in the replay buffer (those ending at harvest
   ``terminal_repeats`` times), and the step in its :class:`~lmag_core.totals.SeasonTotals`; at harvest, each
   of the season's rows gets its observed return to the end (:class:`~lmag_core.agents.replay.SeasonReturns`);
3. **update**: a TD update every ``train_frequency`` environment steps, a target sync every
   ``target_network_frequency``; done while the environment workers step (``step_async`` → updates →
   ``step_wait``), so DSSAT and the learner run at once, and the updates after a step sample the replay
   without that step's transitions;
4. **log and evaluate**: a row per finished season in ``episodes.jsonl``; every ``eval_every`` seasons a
   snapshot of the agent goes to a greedy evaluation in its own process (:mod:`lmag_core.evaluator`), whose
   row reaches ``evaluations.jsonl`` (and the callback) a few seasons later;
5. **checkpoint**: 'best' when the score (greedy return, or the training return without evaluations) beats
   the best so far, with the weights that were evaluated; 'latest' (resumable: networks, optimiser, replay,
   RNG states, the snapshots still being evaluated) every ``checkpoint_every`` seasons and at the end.

A non-finite reward or loss stops the run with :class:`~lmag_core.errors.TrainingDivergedError` naming the
season; the latest checkpoint, written before, still resumes.

A checkpoint holds ``agent/`` (agent.json + safetensors), ``target.safetensors``, ``optimizer.pt`` (read with
``torch.load(weights_only=True)``), ``replay.safetensors``, ``rng.safetensors`` and ``state.json`` (counters,
NumPy RNG state): nothing is unpickled. On resume the logs are cut back to the episodes the checkpoint had
seen, so every episode appears exactly once. Seasons in progress at the kill are replayed from a fresh reset
(the environments are reseeded from the episode count), so a resumed run is a valid continuation but not
bit-identical to an uninterrupted one.

Faults (docs/faults.md): the config, the site and the agent are built before the run folder is written, so a
bad setting leaves nothing behind; a session holds the folder's lock (:func:`lmag_core.runs.lock`), so a
second one is refused. The pointer of a checkpoint carries the checksum of each of its files; a resume whose
latest checkpoint is damaged falls back to the previous one (a :class:`~lmag_core.runs.RunWarning` says which
episodes are re-run), and one that cannot resume raises :class:`~lmag_core.runs.RunFileError` naming the file,
with the run folder unchanged.

Vector environments: ``n_envs > 1`` runs ``gymnasium.vector.AsyncVectorEnv`` (one subprocess per env, so
DSSAT runs use several cores); 1 runs a ``SyncVectorEnv`` in-process. Gymnasium 1.x autoresets on the
*next* step: the step after a terminal step only resets that env, and its transition is not stored.
"""

from __future__ import annotations

import contextlib
import functools
import json
import logging
import math
import time
import warnings
from collections.abc import Callable, Iterator
from contextlib import contextmanager
from dataclasses import asdict, dataclass, field
from pathlib import Path

import gymnasium as gym
import numpy as np
import torch
from tqdm.auto import tqdm

from lmag_core import runs
from lmag_core.actions import N_ACTIONS, NOTHING, from_levels, levels
from lmag_core.agents.demonstrations import Demonstrations
from lmag_core.agents.dqn import DQN, DQNConfig
from lmag_core.agents.policy import Agent, make_agent, split_batch
from lmag_core.agents.replay import NStepWindow, ReplayBuffer, SeasonReturns
from lmag_core.errors import ConfigError, LmagError, TrainingDivergedError
from lmag_core.evaluator import PENDING_FILE, BackgroundEvaluator, load_pending, save_pending
from lmag_core.rewards import PRESETS
from lmag_core.runs import CONFIG_FILE, EPISODE_LOG, EVAL_LOG, checkpoint_dir, read_log
from lmag_core.totals import SeasonTotals, info_at

LOG = logging.getLogger("lmag")  # notes (INFO) the lmag command prints; silent in Python by default
RESEED_STRIDE = 7919  # environment seeds after a resume: seed + stride * episodes_done
TRAINING_RETURN = "return"  # the name of the training reward's total in a season's tally


@dataclass
class EpisodeRow:
    """One line of ``episodes.jsonl``: a finished training season."""

    episode: int
    ret: float  # the season's return under the training reward ('return' in the log)
    n_kg_ha: float
    irrigation_mm: float
    yield_kg_ha: float | None  # None when the season was truncated before harvest
    leaching_kg_ha: float
    epsilon: float
    steps: int
    dssat_runs: int
    wall_s: float
    elapsed_s: float
    global_step: int
    updates: int
    loss: float | None
    q: float | None
    env: int
    rewards: dict  # the season's return under each preset RF1..RF5
    demonstration: str | None = None  # the baseline that played this season (demo_seasons), None: the agent

    def to_dict(self) -> dict:
        row = asdict(self)
        row["return"] = row.pop("ret")
        return row


EPISODE_FIELDS = tuple(EpisodeRow(0, 0, 0, 0, None, 0, 0, 0, 0, 0, 0, 0, 0, None, None, 0, {}).to_dict())


# -- environments ---------------------------------------------------------------------------------------
def _make_env(site: str, weather: str | None, env_mode: str, reward: str, max_episode_steps: int | None) -> gym.Env:
    from lmag_core.env import DSSATMaizeEnv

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


# -- counters and checkpoints ---------------------------------------------------------------------------
@dataclass
class TrainState:
    """Counters saved in every checkpoint."""

    episodes_done: int = 0
    global_step: int = 0  # environment steps (all envs; reset steps not counted)
    updates: int = 0
    best_return: float = -math.inf
    elapsed_s: float = 0.0  # training wall time over all sessions
    sessions: int = 1
    losses: list = field(default_factory=list)  # update stats since the last logged episode (not saved)


def save_checkpoint(run_dir: Path, name: str, agent: Agent, dqn: DQN | None = None,
                    replay: ReplayBuffer | None = None, rng: np.random.Generator | None = None,
                    state: TrainState | None = None, pending: dict | None = None) -> Path:
    """Write a checkpoint folder atomically and point ``name`` ('latest' or 'best') at it, with checksums.

    'latest' keeps the checkpoint before it as the pointer's ``previous`` (what a resume falls back to), and
    the snapshots of the evaluations still in flight (``pending``), which a resume sends out again.
    """
    from safetensors.torch import save_file

    folder = f"{name}-ep{state.episodes_done:06d}" if state is not None else name
    info = {"episodes_done": state.episodes_done} if state is not None else {}
    with runs.new_checkpoint(run_dir, name, folder, keep_previous=name == "latest", **info) as tmp:
        agent.save(tmp / runs.AGENT_DIR)
        if dqn is not None:  # a full, resumable checkpoint
            save_file({k: v.detach().contiguous() for k, v in dqn.target_network.state_dict().items()},
                      tmp / "target.safetensors")
            torch.save(dqn.optimizer.state_dict(), tmp / "optimizer.pt")
            save_file(replay.state_dict(), tmp / "replay.safetensors")
            save_file({"torch": torch.get_rng_state()}, tmp / "rng.safetensors")
            counters = {k: v for k, v in asdict(state).items() if k != "losses"}
            counters["best_return"] = None if counters["best_return"] == -math.inf else counters["best_return"]
            (tmp / "state.json").write_text(json.dumps(
                {"counters": counters, "replay": replay.counters(), "exploration_rng": rng.bit_generator.state},
                indent=2))
            save_pending(tmp, pending or {})
    return checkpoint_dir(run_dir, name)


def _part(path: Path, read: Callable[[Path], object]) -> object:
    """``read(path)``, a failure of which becomes a RunFileError naming the file."""
    try:
        return read(path)
    except runs.RunFileError:
        raise
    except Exception as err:  # safetensors, torch.load, JSON and state-dict errors alike: the file is bad
        raise runs.damaged(path, err) from None


def load_checkpoint(folder: Path, dqn: DQN, replay: ReplayBuffer, rng: np.random.Generator) -> TrainState:
    """Restore networks, optimiser, replay and RNG states from a full checkpoint; returns the counters.

    A missing, damaged or misfitting file raises :class:`~lmag_core.runs.RunFileError` naming it.
    """
    from safetensors.torch import load_file

    saved = Agent.load(folder / runs.AGENT_DIR)  # a RunFileError of its own names the agent's file
    _part(folder / runs.AGENT_DIR, lambda _: dqn.q_network.load_state_dict(saved.network.state_dict()))
    _part(folder / "target.safetensors", lambda p: dqn.target_network.load_state_dict(load_file(p)))
    _part(folder / "optimizer.pt", lambda p: dqn.optimizer.load_state_dict(torch.load(p, weights_only=True)))
    data = _part(folder / "state.json", lambda p: _state_json(json.loads(p.read_text())))
    _part(folder / "replay.safetensors",
          lambda p: replay.load_state_dict(load_file(p), data["replay"]["pos"], data["replay"]["full"]))

    def counters_and_rng(_: Path) -> None:
        replay.load_counters(data["replay"])
        rng.bit_generator.state = data["exploration_rng"]

    _part(folder / "state.json", counters_and_rng)
    _part(folder / "rng.safetensors", lambda p: torch.set_rng_state(load_file(p)["torch"]))
    counters = data["counters"]
    if counters["best_return"] is None:
        counters["best_return"] = -math.inf
    state = TrainState(**counters)
    dqn.updates = state.updates
    return state


def _state_json(data: object) -> dict:
    keys = {"counters", "replay", "exploration_rng"}
    if not isinstance(data, dict) or not keys <= set(data) or not isinstance(data["counters"], dict):
        raise ValueError(f"expected the keys {', '.join(sorted(keys))}")
    TrainState(**data["counters"])  # unknown or missing counters raise here
    return data


def restore(run_dir: Path, learner: Learner) -> tuple[TrainState, dict | None, str | None]:
    """The latest checkpoint loaded into ``learner`` (nothing is written): its counters, the pointer entry it
    came from and, when it is the previous checkpoint because the latest is damaged, a warning to show.

    No checkpoint yet: fresh counters. Neither checkpoint usable: RunFileError naming the damaged file.
    """
    entries = runs.checkpoint_entries(run_dir, "latest")
    failures: list[runs.RunFileError] = []
    for entry in entries:
        try:
            folder = runs.verify_checkpoint(run_dir, "latest", entry)
            state = load_checkpoint(folder, learner.dqn, learner.replay, learner.rng)
            learner.pending_evaluations = _part(folder / PENDING_FILE, lambda p: load_pending(p.parent))
        except runs.RunFileError as err:
            failures.append(err)
            continue
        state.sessions += 1
        if not failures:
            return state, entry, None
        logged = [r["episode"] for r in read_log(run_dir) if isinstance(r.get("episode"), int)]
        last = max([state.episodes_done - 1, *logged, entries[0].get("episodes_done", 0) - 1])
        done = state.episodes_done
        span = f"episode {done}" if last == done else f"episodes {done}-{last}"
        rerun = f"{span} (as numbered in {EPISODE_LOG}) will be re-run" if last >= done else "no episode is lost"
        bad = failures[0]
        return state, entry, (f"{bad.path}: {bad.problem}; resuming from the previous checkpoint "
                              f"{entry['checkpoint']} ({done} done): {rerun}")
    if not entries:
        return TrainState(), None, None
    first = failures[0]
    others = "".join(f"; the previous checkpoint is damaged too ({e.path}: {e.problem})" for e in failures[1:])
    raise runs.RunFileError(first.path, first.problem + others,
                            "no good checkpoint to resume from: restore the file from a copy, or start the run "
                            "again (lmag train --out <new folder>)")


def _check_best(run_dir: Path, state: TrainState) -> str | None:
    """A warning when the 'best' checkpoint is damaged; the next evaluated episode then writes a new one."""
    if not runs.has_checkpoint(run_dir, "best"):
        return None
    try:
        runs.verify_checkpoint(run_dir, "best", under=runs.AGENT_DIR)
    except runs.RunFileError as err:
        state.best_return = -math.inf
        return f"{err.path}: {err.problem}; the next evaluated episode writes a new best checkpoint"
    return None


# -- the run folder -------------------------------------------------------------------------------------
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
                runs.adopt(run_dir)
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
            with contextlib.suppress(OSError):
                run_dir.rmdir()


# -- the steps of the loop ------------------------------------------------------------------------------
def random_actions(rng: np.random.Generator, n: int, config: DQNConfig) -> np.ndarray:
    """Exploration's actions: uniform over the 25 (the paper), or N and water each applied with a probability."""
    if config.explore_n_prob is None and config.explore_w_prob is None:
        return rng.integers(0, N_ACTIONS, size=n)

    def level(p: float | None) -> np.ndarray:  # 0..4 on the 5-level grid; p: the chance of a non-zero level
        if p is None:
            return rng.integers(0, 5, size=n)
        return np.where(rng.random(n) < p, rng.integers(1, 5, size=n), 0)

    n_level = level(config.explore_n_prob)  # drawn first: the order of the draws seeds a run
    return from_levels(n_level, level(config.explore_w_prob))


def select_actions(agent: Agent, states: np.ndarray, epsilon: float, rng: np.random.Generator,
                   config: DQNConfig, skipping: np.ndarray | None = None,
                   omitting: np.ndarray | None = None) -> np.ndarray:
    """collect: ε-greedy actions for all environments, from one batched Q-network forward.

    ``skipping`` (with ``config.explore_skip_days``): days each environment still holds an exploring
    'nothing'; updated in place. Such a day does nothing, and a new exploring 'nothing' holds for n days.
    ``omitting`` (with ``config.explore_omit``): days each environment still leaves out the greedy N; updated
    in place.
    """
    n = len(states)
    explore = rng.random(n) < epsilon
    randoms = random_actions(rng, n, config)
    if skipping is not None and config.explore_skip_days is not None:
        held = skipping > 0
        skipping[held] -= 1
        starts = explore & ~held & (randoms == NOTHING)
        skipping[starts] = np.minimum(rng.zipf(2.0, size=int(starts.sum())), config.explore_skip_days) - 1
        explore, randoms = explore | held, np.where(held, NOTHING, randoms)
    greedy = agent.q_values_batch(states).argmax(axis=1) if not explore.all() else randoms
    if config.explore_omit is not None:
        greedy = omit_applications(greedy, rng, config.explore_omit, config.explore_omit_n_days, omitting, explore)
    return np.where(explore, randoms, greedy).astype(np.int64)


def omit_applications(actions: np.ndarray, rng: np.random.Generator, p: float, n_days: int = 1,
                      omitting: np.ndarray | None = None, exploring: np.ndarray | None = None) -> np.ndarray:
    """``actions`` with each non-zero N dose and each non-zero irrigation left out with probability ``p``.

    With ``omitting`` (days left, per environment, updated in place) an N omission on a day that is not
    ``exploring`` goes on for ``n_days`` days: every greedy N dose in them is left out.
    """
    n_level, w_level = levels(actions)
    drop_n, drop_w = rng.random(len(actions)) < p, rng.random(len(actions)) < p
    if omitting is not None and n_days > 1:
        held = omitting > 0
        omitting[held] -= 1
        starts = drop_n & ~held & (n_level > 0)
        if exploring is not None:
            starts &= ~exploring
        omitting[starts] = n_days - 1
        drop_n |= held
    return from_levels(np.where(drop_n, 0, n_level), np.where(drop_w, 0, w_level))


def learn(dqn: DQN, replay: ReplayBuffer, config: DQNConfig, state: TrainState, steps_before: int) -> None:
    """update: the TD updates and target syncs due between ``steps_before`` and ``state.global_step``.

    A non-finite loss raises :class:`~lmag_core.errors.TrainingDivergedError` naming the season."""
    def due(every: int) -> int:
        return state.global_step // every - steps_before // every

    n_updates = due(config.train_frequency) * config.gradient_steps if len(replay) >= config.min_transitions else 0
    if n_updates and dqn.updates == 0:  # before the first update: fit what depends on the data to the states so far
        dqn.agent.fit_to_states(replay.observations[:len(replay)])
        dqn.target_network.load_state_dict(dqn.q_network.state_dict())
    for _ in range(n_updates):
        stats = dqn.update(replay.sample(config.batch_size))
        if not math.isfinite(stats["loss"]):
            raise TrainingDivergedError(
                f"season {state.episodes_done + 1}: a TD update gave a loss of {stats['loss']} (non-finite targets "
                "or Q-values); the latest checkpoint still resumes: lower learning_rate or reward_scale")
        state.losses.append(stats)
        state.updates = dqn.updates
    for _ in range(due(config.target_network_frequency)):
        dqn.sync_target()


def episode_row(state: TrainState, totals: SeasonTotals, env: int, epsilon: float, started_s: float,
                elapsed_s: float, demonstration: str | None = None) -> EpisodeRow:
    """The log row of a season that just finished (the update stats since the previous row are consumed)."""
    losses, state.losses = state.losses, []
    mean = (lambda key: float(np.mean([u[key] for u in losses]))) if losses else (lambda key: None)
    return EpisodeRow(
        episode=state.episodes_done, ret=totals.returns[TRAINING_RETURN], n_kg_ha=totals.n_kg_ha,
        irrigation_mm=totals.irrigation_mm,
        yield_kg_ha=None if math.isnan(totals.yield_kg_ha) else totals.yield_kg_ha,
        leaching_kg_ha=totals.leaching_kg_ha, epsilon=epsilon, steps=totals.steps, dssat_runs=totals.dssat_runs,
        wall_s=time.time() - started_s, elapsed_s=elapsed_s, global_step=state.global_step, updates=state.updates,
        loss=mean("loss"), q=mean("q"), env=env, rewards={k: totals.returns[k] for k in PRESETS},
        demonstration=demonstration,
    )


# -- the loop -------------------------------------------------------------------------------------------
def train(config: DQNConfig | None = None, out: str | Path | None = None, *, resume: str | Path | None = None,
          episodes: int | None = None, progress: bool = True,
          callback: Callable[[str, dict], bool] | None = None) -> Path:
    """Train (or with ``resume`` continue) a run; returns the run folder.

    ``episodes`` overrides ``config.episodes`` (e.g. to extend a resumed run). ``callback(event, row)`` is
    called with ``("episode", log row)`` after each season and ``("evaluation", row)`` when a greedy
    evaluation is back (a few seasons after it was asked for: it runs beside training); returning True
    stops training (after the evaluations in flight and a final 'latest' checkpoint).
    """
    with open_run(config, out, resume, episodes) as (run_dir, learner, state):
        evaluator = BackgroundEvaluator(learner.config, learner.agent.n_layers) if learner.config.eval_every else None
        try:
            return _loop(run_dir, learner, state, progress, callback, evaluator)
        finally:
            if evaluator is not None:
                evaluator.close()


@dataclass
class _Session:
    """What the steps after a season share: the run folder, the learner, counters, clock and evaluator."""

    run_dir: Path
    learner: Learner
    state: TrainState
    callback: Callable[[str, dict], bool] | None
    evaluator: BackgroundEvaluator | None
    started: float = field(default_factory=time.time)
    elapsed0: float = 0.0

    def elapsed(self) -> float:
        return self.elapsed0 + time.time() - self.started


def _loop(run_dir: Path, learner: Learner, state: TrainState, progress: bool,
          callback: Callable[[str, dict], bool] | None, evaluator: BackgroundEvaluator | None) -> Path:
    """Steps 1-5 until ``config.episodes`` seasons are done (or the callback stops them).

    The environments step while the learner updates: ``step_async`` (DSSAT runs in the workers), then the
    updates due for the transitions stored so far, then ``step_wait``. The updates after a step therefore
    sample the replay without that step's transitions, which the next step's updates include.
    """
    config, envs, agent, dqn, replay, rng = (learner.config, learner.envs, learner.agent, learner.dqn,
                                             learner.replay, learner.rng)
    session = _Session(run_dir, learner, state, callback, evaluator, elapsed0=state.elapsed_s)
    _resubmit(session)

    def new_season() -> tuple[SeasonTotals, float]:
        return SeasonTotals(extra={TRAINING_RETURN: config.reward}), time.time()

    bar = tqdm(total=config.episodes, initial=state.episodes_done, disable=not progress, desc="episodes",
               dynamic_ncols=True)
    obs, _ = envs.reset(seed=config.seed + RESEED_STRIDE * state.episodes_done)
    observations = split_batch(obs)  # one dict per env: what a demonstrating baseline reads
    states = agent.preprocess_batch(observations)
    seasons = [new_season() for _ in range(config.n_envs)]
    demos = Demonstrations(config, config.n_envs, state.episodes_done)
    for i in range(config.n_envs):
        demos.start_season(i)
    windows = [NStepWindow(config.n_step, config.gamma) for _ in range(config.n_envs)]
    ledgers = [SeasonReturns(config.gamma) for _ in range(config.n_envs)]  # each row's return to harvest
    resetting = np.zeros(config.n_envs, dtype=bool)  # envs whose next step is an autoreset step
    skipping = np.zeros(config.n_envs, dtype=np.int64)  # days left of an exploring stretch of 'nothing'
    omitting = np.zeros(config.n_envs, dtype=np.int64)  # days left of an N omission (explore_omit_n_days)
    due_from = state.global_step  # updates are due for the steps from here to state.global_step
    try:
        while state.episodes_done < config.episodes:
            # 1. collect
            epsilon = config.epsilon(state.episodes_done, state.global_step)
            skipping[resetting] = 0  # a stretch ends with its season
            omitting[resetting] = 0
            actions = select_actions(agent, states, epsilon, rng, config, skipping, omitting)
            actions = demos.actions(observations, actions, ~resetting, rng, lambda n: random_actions(rng, n, config))
            # 3. update, while DSSAT runs the step: what the transitions stored so far made due
            next_obs, rewards, terminations, truncations, infos = _step_while(
                envs, actions, functools.partial(learn, dqn, replay, config, state, due_from))
            due_from = state.global_step
            next_observations = split_batch(next_obs)
            next_states = agent.preprocess_batch(next_observations)

            # 2. store
            if not np.isfinite(rewards[~resetting]).all():
                raise TrainingDivergedError(f"season {state.episodes_done + 1}: the reward {config.reward!r} "
                                            f"gave {rewards.tolist()}; choose finite reward weights")
            for i in range(config.n_envs):
                if resetting[i]:  # this step only reset env i: nothing to store, a new season begins
                    seasons[i] = new_season()
                    demos.start_season(i)
                    continue
                ended = bool(terminations[i] or truncations[i])
                ledgers[i].step(rewards[i])
                for *transition, done, horizon in windows[i].push(states[i], actions[i], rewards[i],
                                                                   next_states[i], bool(terminations[i]), ended):
                    ledgers[i].stored([replay.add(*transition, done, horizon)
                                       for _ in range(config.terminal_repeats if done else 1)])
                if ended:
                    ledgers[i].finish(replay, harvested=bool(terminations[i]))
                seasons[i][0].add(info_at(infos, i), bool(terminations[i]))
            state.global_step += int((~resetting).sum())

            # 4-5. finished seasons: log, evaluate, checkpoint
            stop = _collect_evaluations(session)
            for i in np.flatnonzero((terminations | truncations) & ~resetting):
                if state.episodes_done >= config.episodes:
                    break
                totals, started_s = seasons[i]
                row = episode_row(state, totals, int(i), epsilon, started_s, session.elapsed(),
                                  demos.playing(i)).to_dict()
                state.episodes_done += 1
                runs.append_log(run_dir, EPISODE_LOG, row)
                bar.update(1)
                bar.set_postfix(ret=f"{row['return']:.0f}", eps=f"{epsilon:.3f}", yld=row["yield_kg_ha"])
                stop = _end_of_episode(row, session) or stop
                if stop or state.episodes_done >= config.episodes:
                    learn(dqn, replay, config, state, due_from)  # the last step's updates, then the checkpoint
                    due_from = state.global_step
                    _finish(session)
                    return run_dir
            resetting = terminations | truncations
            observations, states = next_observations, next_states
    finally:
        bar.close()
    return run_dir


def _step_while(envs: gym.vector.VectorEnv, actions: np.ndarray, work: Callable[[], None]) -> tuple:
    """``envs.step(actions)`` with ``work()`` done while the workers step (in-process envs: before the step)."""
    if isinstance(envs, gym.vector.AsyncVectorEnv):
        envs.step_async(actions)
        work()
        return envs.step_wait()
    work()
    return envs.step(actions)


def _resubmit(session: _Session) -> None:
    """On resume: the evaluations a kill left out (saved in the checkpoint, not in the log) go out again, and
    'best' counts the evaluations logged after the checkpoint was written."""
    logged = [r for r in read_log(session.run_dir, EVAL_LOG) if isinstance(r.get("return"), int | float)]
    if logged:
        session.state.best_return = max(session.state.best_return, max(float(r["return"]) for r in logged))
    seen = {r.get("episodes_done") for r in logged}
    pending, session.learner.pending_evaluations = session.learner.pending_evaluations, {}
    for episodes, weights in pending.items():
        if episodes not in seen and session.evaluator is not None:
            session.evaluator.submit(episodes, session.elapsed(), weights)


def _collect_evaluations(session: _Session, wait: bool = False) -> bool:
    """Log the evaluations that are back (``wait``: all in flight); a better one becomes 'best'. True when the
    callback asked to stop."""
    if session.evaluator is None:
        return False
    stop = False
    for row, weights in session.evaluator.done(wait):
        runs.append_log(session.run_dir, EVAL_LOG, row)
        cb = session.callback
        stop = bool(cb and cb("evaluation", row)) or stop
        if row["return"] > session.state.best_return:
            session.state.best_return = row["return"]
            best = TrainState(**{**asdict(session.state), "episodes_done": row["episodes_done"]})
            save_checkpoint(session.run_dir, "best", session.learner.agent.copy_with(weights), state=best)
    return stop


def _end_of_episode(row: dict, session: _Session) -> bool:
    """evaluate (sent off) and checkpoint after a logged season; True when the callback asked to stop."""
    config, state = session.learner.config, session.state
    stop = bool(session.callback and session.callback("episode", row))
    evaluating = config.eval_every == 0 or state.episodes_done % config.eval_every == 0
    if config.eval_every and evaluating:
        session.evaluator.submit(state.episodes_done, session.elapsed(), session.learner.agent.snapshot())
    elif evaluating and row["return"] > state.best_return:  # without evaluations, 'best' tracks training returns
        state.best_return = row["return"]
        save_checkpoint(session.run_dir, "best", session.learner.agent, state=state)
    if not stop and state.episodes_done % config.checkpoint_every == 0 and state.episodes_done < config.episodes:
        _save_latest(session)
    return stop


def _save_latest(session: _Session) -> None:
    learner, state = session.learner, session.state
    state.elapsed_s = session.elapsed()
    pending = session.evaluator.pending if session.evaluator is not None else {}
    save_checkpoint(session.run_dir, "latest", learner.agent, learner.dqn, learner.replay, learner.rng, state,
                    pending)


def _finish(session: _Session) -> None:
    """The end of a session: wait for the evaluations in flight, then the final 'latest' checkpoint."""
    _collect_evaluations(session, wait=True)
    _save_latest(session)


__all__ = ["CONFIG_FILE", "EPISODE_FIELDS", "EPISODE_LOG", "EVAL_LOG", "EpisodeRow", "Learner", "TrainState",
           "build_agent", "checkpoint_dir", "episode_row", "learn", "load_checkpoint",
           "make_vector_env", "open_run", "read_config", "read_log", "restore", "save_checkpoint", "select_actions",
           "train"]
