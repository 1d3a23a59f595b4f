"""Train a DQN agent on DSSAT, read top to bottom: run folder -> envs -> agent -> loop -> logs and checkpoints.

``train(config, out)`` makes a run folder (layout in :mod:`lmag_core.training.runs`); ``train(resume=run_dir)``
continues from its latest checkpoint. The loop is CleanRL's, in named steps:

1. **collect**: one ε-greedy action per environment, from one Q-network forward for all of them (in the
   first ``demo_seasons`` seasons, a baseline's noised action instead: :mod:`lmag_core.agents.demonstrations`);
2. **store**: each environment's (n-step) transition in the replay buffer (those ending at harvest
   ``terminal_repeats`` times), and the step in its :class:`~lmag_core.env.totals.SeasonTotals`; at harvest, each
   of the season's rows gets its observed return to the end (:class:`~lmag_core.agents.replay.SeasonReturns`);
3. **update**: a TD update every ``train_frequency`` environment steps, a target sync every
   ``target_network_frequency``; done while the environment workers step (``step_async`` → updates →
   ``step_wait``), so DSSAT and the learner run at once, and the updates after a step sample the replay
   without that step's transitions;
4. **log and evaluate**: a row per finished season in ``episodes.jsonl``; every ``eval_every`` seasons a
   snapshot of the agent goes to a greedy evaluation in its own process (:mod:`lmag_core.training.evaluator`), whose
   row reaches ``evaluations.jsonl`` (and the callback) a few seasons later;
5. **checkpoint**: 'best' when the score (greedy return, or the training return without evaluations) beats
   the best so far, with the weights that were evaluated; 'latest' (resumable: networks, optimiser, replay,
   RNG states, the snapshots still being evaluated) every ``checkpoint_every`` seasons and at the end.

A non-finite reward or loss stops the run with :class:`~lmag_core.errors.TrainingDivergedError` naming the
season; the latest checkpoint, written before, still resumes.

Checkpoints (what one holds, restoring from it) are :mod:`lmag_core.training.checkpoints`; the run folder opened,
locked and its learner built, :mod:`lmag_core.training.sessions`; exploration, :mod:`lmag_core.agents.exploration`.
On resume the logs are cut back to the episodes the checkpoint had seen, so every episode appears exactly
once. Seasons in progress at the kill are replayed from a fresh reset (the environments are reseeded from the
episode count), so a resumed run is a valid continuation but not bit-identical to an uninterrupted one.
"""

from __future__ import annotations

import functools
import math
import time
from collections.abc import Callable
from dataclasses import asdict, dataclass, field
from pathlib import Path

import gymnasium as gym
import numpy as np
from tqdm.auto import tqdm

from lmag_core.agents.demonstrations import Demonstrations
from lmag_core.agents.dqn import DQN, DQNConfig
from lmag_core.agents.exploration import random_actions, select_actions
from lmag_core.agents.policy import split_batch
from lmag_core.agents.replay import NStepWindow, ReplayBuffer, SeasonReturns
from lmag_core.env.rewards import PRESETS
from lmag_core.env.totals import SeasonTotals, info_at
from lmag_core.errors import TrainingDivergedError
from lmag_core.training import runs
from lmag_core.training.checkpoints import TrainState, load_checkpoint, restore, save_checkpoint
from lmag_core.training.evaluator import BackgroundEvaluator
from lmag_core.training.runs import CONFIG_FILE, EPISODE_LOG, EVAL_LOG, checkpoint_dir, read_log
from lmag_core.training.sessions import Learner, build_agent, make_vector_env, open_run, read_config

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


# -- the steps of the loop ------------------------------------------------------------------------------
def learn(dqn: DQN, replay: ReplayBuffer, config: DQNConfig, state: TrainState, steps_before: int) -> None:
    """update: the TD updates and target syncs due between ``steps_before`` and ``state.global_step``.

    A non-finite loss raises :class:`~lmag_core.errors.TrainingDivergedError` naming the season."""
    def due(every: int) -> int:
        return state.global_step // every - steps_before // every

    n_updates = due(config.train_frequency) if len(replay) >= config.min_transitions else 0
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


class _Seasons:
    """Each environment's season in progress: its tally, its n-step window and its ledger of returns, and the
    demonstrations (which env plays one)."""

    def __init__(self, config: DQNConfig, episodes_done: int) -> None:
        self.config = config
        self.totals = [self._new_tally() for _ in range(config.n_envs)]
        self.demos = Demonstrations(config, config.n_envs, episodes_done)
        for i in range(config.n_envs):
            self.demos.start_season(i)
        self.windows = [NStepWindow(config.n_step, config.gamma) for _ in range(config.n_envs)]
        self.ledgers = [SeasonReturns(config.gamma) for _ in range(config.n_envs)]  # each row's return to harvest

    def _new_tally(self) -> tuple[SeasonTotals, float]:
        return SeasonTotals(extra={TRAINING_RETURN: self.config.reward}), time.time()

    def store(self, replay: ReplayBuffer, resetting: np.ndarray, states: np.ndarray, actions: np.ndarray,
              rewards: np.ndarray, next_states: np.ndarray, terminations: np.ndarray, truncations: np.ndarray,
              infos: dict) -> None:
        """store: each env's (n-step) transitions in the replay, and the step in its tally; a reset step only
        begins the env's next season."""
        for i in range(self.config.n_envs):
            if resetting[i]:  # this step only reset env i: nothing to store, a new season begins
                self.totals[i] = self._new_tally()
                self.demos.start_season(i)
                continue
            ended = bool(terminations[i] or truncations[i])
            self.ledgers[i].step(rewards[i])
            for *transition, done, horizon in self.windows[i].push(states[i], actions[i], rewards[i],
                                                                   next_states[i], bool(terminations[i]), ended):
                repeats = self.config.terminal_repeats if done else 1
                self.ledgers[i].stored([replay.add(*transition, done, horizon) for _ in range(repeats)])
            if ended:
                self.ledgers[i].finish(replay, harvested=bool(terminations[i]))
            self.totals[i][0].add(info_at(infos, i), bool(terminations[i]))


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
    bar = tqdm(total=config.episodes, initial=state.episodes_done, disable=not progress, desc="episodes",
               dynamic_ncols=True)
    obs, _ = envs.reset(seed=config.seed + RESEED_STRIDE * state.episodes_done)
    observations = split_batch(obs)  # one dict per env: what a demonstrating baseline reads
    states = agent.preprocess_batch(observations)
    seasons = _Seasons(config, state.episodes_done)
    resetting = np.zeros(config.n_envs, dtype=bool)  # envs whose next step is an autoreset step
    due_from = state.global_step  # updates are due for the steps from here to state.global_step
    try:
        while state.episodes_done < config.episodes:
            # 1. collect
            epsilon = config.epsilon(state.episodes_done, state.global_step)
            actions = select_actions(agent, states, epsilon, rng, config)
            actions = seasons.demos.actions(observations, actions, ~resetting, rng,
                                            lambda n: random_actions(rng, n, config))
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
            seasons.store(replay, resetting, states, actions, rewards, next_states, terminations, truncations, infos)
            state.global_step += int((~resetting).sum())

            # 4-5. finished seasons: log, evaluate, checkpoint
            stop = _collect_evaluations(session)
            finished = np.flatnonzero((terminations | truncations) & ~resetting)
            stop = _log_seasons(session, seasons, finished, epsilon, bar, stop)
            if stop or state.episodes_done >= config.episodes:  # an evaluation back, or a season, said so
                learn(dqn, replay, config, state, due_from)  # the last step's updates, then the checkpoint
                _finish(session)
                return run_dir
            resetting = terminations | truncations
            observations, states = next_observations, next_states
    finally:
        bar.close()
    return run_dir


def _log_seasons(session: _Session, seasons: _Seasons, finished: np.ndarray, epsilon: float, bar: tqdm,
                 stop: bool) -> bool:
    """log each season that just ended, then evaluate and checkpoint after it, until ``config.episodes`` are
    done or one asks to ``stop`` (the callback, now or on an evaluation before); returns ``stop``."""
    config, state = session.learner.config, session.state
    for i in finished:
        if state.episodes_done >= config.episodes:
            break
        totals, started_s = seasons.totals[i]
        row = episode_row(state, totals, int(i), epsilon, started_s, session.elapsed(),
                          seasons.demos.playing(i)).to_dict()
        state.episodes_done += 1
        runs.append_log(session.run_dir, EPISODE_LOG, row)
        bar.update(1)
        bar.set_postfix(ret=f"{row['return']:.0f}", eps=f"{epsilon:.3f}", yld=row["yield_kg_ha"])
        stop = _end_of_episode(row, session) or stop
        if stop or state.episodes_done >= config.episodes:
            break
    return stop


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
           "build_agent", "checkpoint_dir", "episode_row", "learn", "load_checkpoint", "make_vector_env",
           "open_run", "random_actions", "read_config", "read_log", "restore", "save_checkpoint",
           "select_actions", "train"]
