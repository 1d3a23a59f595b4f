"""Train a DQN agent on DSSAT, read top to bottom: config -> envs -> agent -> loop -> logs and checkpoints.

``train(config, out)`` makes a run folder::

    runs/<site>__<reward>__<agent>__<seed>__<time>/
        config.json         the DQNConfig that made the run (loading rejects unknown keys)
        episodes.jsonl      one line per finished training season (see EPISODE_FIELDS)
        evaluations.jsonl   greedy evaluations (when config.eval_every > 0)
        latest.json, best.json   pointers to checkpoint folders, each replaced atomically
        checkpoints/ep000123/    agent/ (agent.json + safetensors), target.safetensors, optimizer.pt,
                                 replay.safetensors, rng.safetensors, state.json (counters, RNG states)

Checkpoint folders are written under a temporary name and renamed; the pointer files are written to a
temporary file and ``os.replace``d, so a kill at any moment leaves the previous checkpoint usable. Nothing
is unpickled: weights and replay are safetensors, the optimiser state is read with
``torch.load(weights_only=True)``, counters and NumPy RNG states are JSON.

``train(resume=run_dir)`` continues from the latest checkpoint: the episode log is cut back to the episodes
the checkpoint had seen, so every episode appears exactly once. Seasons in progress at the kill are
replayed from a fresh reset (the environments are reseeded from the episode count), so a resumed run is
a valid continuation but not bit-identical to an uninterrupted one.

Vector environments: ``n_envs > 1`` runs ``gymnasium.vector.AsyncVectorEnv`` (one subprocess per env, so
DSSAT runs use several cores); 1 runs a ``SyncVectorEnv`` in-process. Gymnasium 1.x autoresets on the
*next* step: the step after a terminal step only resets that env, and its transition is not stored.
"""

from __future__ import annotations

import functools
import json
import math
import os
import shutil
import time
from collections.abc import Callable
from dataclasses import dataclass, field
from pathlib import Path

import gymnasium as gym
import numpy as np
import torch
from tqdm.auto import tqdm

from lmag_core.agents.dqn import DQN, DQNConfig
from lmag_core.agents.policy import Agent, make_agent, split_batch
from lmag_core.agents.replay import ReplayBuffer
from lmag_core.rewards import PRESETS, as_weights

CONFIG_FILE = "config.json"
EPISODE_LOG = "episodes.jsonl"
EVAL_LOG = "evaluations.jsonl"
CHECKPOINTS = "checkpoints"
POINTERS = {"latest": "latest.json", "best": "best.json"}
EPISODE_FIELDS = (
    "episode", "return", "n_kg_ha", "irrigation_mm", "yield_kg_ha", "leaching_kg_ha", "epsilon", "steps",
    "dssat_runs", "wall_s", "elapsed_s", "global_step", "updates", "loss", "q", "env", "rewards",
)
RESEED_STRIDE = 7919  # environment seeds after a resume: seed + stride * episodes_done


# -- run folder -----------------------------------------------------------------------------------------
def run_name(config: DQNConfig) -> str:
    """``{site}__{reward}__{agent}__{seed}__{time}`` (CleanRL's convention)."""
    agent = config.agent if config.agent == "mlp" else f"lm-{config.lm_mode}"
    reward = config.reward.replace(",", "_")
    return f"{config.site}__{reward}__{agent}__{config.seed}__{time.strftime('%Y%m%d-%H%M%S')}"


def _write_atomic(path: Path, text: str) -> None:
    tmp = path.with_name(f".{path.name}.tmp-{os.getpid()}")
    tmp.write_text(text)
    os.replace(tmp, path)


def checkpoint_dir(run_dir: str | Path, which: str = "latest") -> Path:
    """The checkpoint folder that ``latest.json`` or ``best.json`` points to (best falls back to latest)."""
    run_dir = Path(run_dir)
    for name in ((which, "latest") if which == "best" else (which,)):
        pointer = run_dir / POINTERS[name]
        if pointer.is_file():
            return run_dir / CHECKPOINTS / json.loads(pointer.read_text())["checkpoint"]
    raise FileNotFoundError(f"{run_dir} has no {which} checkpoint (no {POINTERS[which]}); is it a training run?")


def read_log(path: str | Path) -> list[dict]:
    """The complete lines of a JSONL log (a torn last line from a kill is skipped)."""
    path = Path(path)
    if not path.is_file():
        return []
    rows = []
    for line in path.read_text().splitlines():
        try:
            rows.append(json.loads(line))
        except json.JSONDecodeError:
            continue
    return rows


def _cut_log(path: Path, episodes_done: int) -> None:
    rows = [r for r in read_log(path) if r["episode"] < episodes_done]
    _write_atomic(path, "".join(json.dumps(r) + "\n" for r in rows))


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
                    state: TrainState | None = None) -> Path:
    """Write a checkpoint folder atomically and point ``name`` ('latest' or 'best') at it."""
    from safetensors.torch import save_file

    folder = f"{name}-ep{state.episodes_done:06d}" if state is not None else name
    root = run_dir / CHECKPOINTS
    tmp = root / f".tmp-{folder}-{os.getpid()}"
    final = root / folder
    shutil.rmtree(tmp, ignore_errors=True)
    tmp.mkdir(parents=True)
    agent.save(tmp / "agent")
    if dqn is not None:  # a full, resumable checkpoint
        save_file({k: v.detach().contiguous() for k, v in dqn.target_network.state_dict().items()},
                  tmp / "target.safetensors")
        torch.save(dqn.optimizer.state_dict(), tmp / "optimizer.pt")
        save_file(replay.state_dict(), tmp / "replay.safetensors")
        save_file({"torch": torch.get_rng_state()}, tmp / "rng.safetensors")
        counters = {k: v for k, v in state.__dict__.items() if k != "losses"}
        counters["best_return"] = None if counters["best_return"] == -math.inf else counters["best_return"]
        (tmp / "state.json").write_text(json.dumps(
            {"counters": counters, "replay": replay.counters(), "exploration_rng": rng.bit_generator.state},
            indent=2))
    if final.exists():
        shutil.rmtree(final)
    os.rename(tmp, final)
    _write_atomic(run_dir / POINTERS[name], json.dumps({"checkpoint": folder}) + "\n")
    _remove_unreferenced(run_dir)
    return final


def _remove_unreferenced(run_dir: Path) -> None:
    keep = set()
    for pointer in POINTERS.values():
        if (run_dir / pointer).is_file():
            keep.add(json.loads((run_dir / pointer).read_text())["checkpoint"])
    for child in (run_dir / CHECKPOINTS).iterdir():
        if child.name not in keep and not child.name.startswith(".tmp-"):
            shutil.rmtree(child, ignore_errors=True)


def load_checkpoint(folder: Path, dqn: DQN, replay: ReplayBuffer, rng: np.random.Generator) -> TrainState:
    """Restore networks, optimiser, replay and RNG states from a full checkpoint; returns the counters."""
    from safetensors.torch import load_file

    saved = Agent.load(folder / "agent")
    dqn.q_network.load_state_dict(saved.network.state_dict())
    dqn.target_network.load_state_dict(load_file(folder / "target.safetensors"))
    dqn.optimizer.load_state_dict(torch.load(folder / "optimizer.pt", weights_only=True))
    data = json.loads((folder / "state.json").read_text())
    replay.load_state_dict(load_file(folder / "replay.safetensors"), data["replay"]["pos"], data["replay"]["full"])
    replay.load_counters(data["replay"])
    rng.bit_generator.state = data["exploration_rng"]
    torch.set_rng_state(load_file(folder / "rng.safetensors")["torch"])
    counters = data["counters"]
    if counters["best_return"] is None:
        counters["best_return"] = -math.inf
    state = TrainState(**counters)
    dqn.updates = state.updates
    return state


# -- the loop -------------------------------------------------------------------------------------------
@dataclass
class _Season:
    """Running totals of one environment's current season."""

    start_s: float
    dssat_runs_start: int
    ret: float = 0.0
    rewards: dict = field(default_factory=lambda: dict.fromkeys(PRESETS, 0.0))
    n_kg_ha: float = 0.0
    irrigation_mm: float = 0.0
    leaching_kg_ha: float = 0.0
    steps: int = 0


def train(config: DQNConfig | None = None, out: str | Path | None = None, *, resume: str | Path | None = None,
          episodes: int | None = None, progress: bool = True,
          callback: Callable[[str, dict], bool] | None = None) -> Path:
    """Train (or with ``resume`` continue) a run; returns the run folder.

    ``episodes`` overrides ``config.episodes`` (e.g. to extend a resumed run). ``callback(event, row)`` is
    called with ``("episode", log row)`` after each season and ``("evaluation", row)`` after each greedy
    evaluation; returning True stops training (after a final 'latest' checkpoint).
    """
    # -- 1. the run folder and its config ------------------------------------------------------------
    if resume is not None:
        run_dir = Path(resume)
        config = DQNConfig.from_json(run_dir / CONFIG_FILE)
    else:
        config = config or DQNConfig()
        run_dir = Path(out) if out is not None else Path("runs") / run_name(config)
        if (run_dir / CONFIG_FILE).exists():
            raise FileExistsError(f"{run_dir} already holds a run; resume it or choose another folder")
        run_dir.mkdir(parents=True, exist_ok=True)
    if episodes is not None:
        config = config.replace(episodes=int(episodes))
    config.to_json(run_dir / CONFIG_FILE)
    (run_dir / CHECKPOINTS).mkdir(exist_ok=True)
    weights = as_weights(config.reward)

    # -- 2. seeding, environments, agent, learner, replay --------------------------------------------
    torch.manual_seed(config.seed)
    if config.torch_threads:
        torch.set_num_threads(config.torch_threads)
    rng = np.random.default_rng(config.seed)  # exploration
    envs = make_vector_env(config)
    n_layers = envs.single_observation_space["sw"].shape[0]
    agent = make_agent(config, n_layers)
    dqn = DQN(agent, config)
    replay = ReplayBuffer(config.buffer_size, agent.state_size, agent.state_dtype, seed=config.seed)
    state = TrainState()
    if resume is not None and (run_dir / POINTERS["latest"]).is_file():
        state = load_checkpoint(checkpoint_dir(run_dir, "latest"), dqn, replay, rng)
        state.sessions += 1
    for log in (EPISODE_LOG, EVAL_LOG):  # drop episodes after the checkpoint (all of them without one)
        _cut_log(run_dir / log, state.episodes_done)
    episode_log = (run_dir / EPISODE_LOG).open("a")
    session_start = time.time()
    elapsed0 = state.elapsed_s

    def elapsed() -> float:
        return elapsed0 + time.time() - session_start

    def checkpoint() -> None:
        state.elapsed_s = elapsed()
        save_checkpoint(run_dir, "latest", agent, dqn, replay, rng, state)

    bar = tqdm(total=config.episodes, initial=state.episodes_done, disable=not progress, desc="episodes",
               dynamic_ncols=True)
    obs, infos = envs.reset(seed=config.seed + RESEED_STRIDE * state.episodes_done)
    states = agent.preprocess_batch(split_batch(obs))
    seasons = [_Season(time.time(), int(infos["dssat_runs"][i])) for i in range(config.n_envs)]
    resetting = np.zeros(config.n_envs, dtype=bool)  # envs whose next step is an autoreset step

    # -- 3. interact, store, learn --------------------------------------------------------------------
    try:
        while state.episodes_done < config.episodes:
            epsilon = config.epsilon(state.episodes_done)
            explore = rng.random(config.n_envs) < epsilon
            random_actions = rng.integers(0, envs.single_action_space.n, size=config.n_envs)
            greedy = agent.q_values_batch(states).argmax(axis=1) if not explore.all() else random_actions
            actions = np.where(explore, random_actions, greedy).astype(np.int64)
            next_obs, rewards, terminations, truncations, infos = envs.step(actions)
            next_states = agent.preprocess_batch(split_batch(next_obs))

            for i in range(config.n_envs):
                if resetting[i]:  # this step only reset env i: nothing to store, a new season begins
                    seasons[i] = _Season(time.time(), int(infos["dssat_runs"][i]))
                    continue
                for _ in range(config.terminal_repeats if terminations[i] else 1):
                    replay.add(states[i], actions[i], rewards[i], next_states[i], bool(terminations[i]))
                s = seasons[i]
                s.ret += float(rewards[i])
                for key in PRESETS:
                    s.rewards[key] += float(infos["rewards"][key][i])
                s.n_kg_ha += float(infos["n_kg_ha"][i])
                s.irrigation_mm += float(infos["irrigation_mm"][i])
                s.leaching_kg_ha += float(next_obs["tleachd"][i])
                s.steps += 1
            active = int((~resetting).sum())
            before, state.global_step = state.global_step, state.global_step + active

            # learn every train_frequency environment steps, sync the target every target_network_frequency
            if len(replay) >= config.min_transitions:
                for _ in range(state.global_step // config.train_frequency - before // config.train_frequency):
                    state.losses.append(dqn.update(replay.sample(config.batch_size)))
                    state.updates = dqn.updates
            for _ in range(state.global_step // config.target_network_frequency
                           - before // config.target_network_frequency):
                dqn.sync_target()

            # finished seasons: log, evaluate, checkpoint
            done = (terminations | truncations) & ~resetting
            for i in np.flatnonzero(done):
                if state.episodes_done >= config.episodes:
                    break
                s = seasons[i]
                yield_kg_ha = float(infos["grain_yield_kg_ha"][i]) if terminations[i] else None
                row = {
                    "episode": state.episodes_done, "return": s.ret, "n_kg_ha": s.n_kg_ha,
                    "irrigation_mm": s.irrigation_mm,
                    "yield_kg_ha": yield_kg_ha,
                    "leaching_kg_ha": s.leaching_kg_ha, "epsilon": epsilon, "steps": s.steps,
                    "dssat_runs": int(infos["dssat_runs"][i]) - s.dssat_runs_start,
                    "wall_s": time.time() - s.start_s, "elapsed_s": elapsed(), "global_step": state.global_step,
                    "updates": state.updates,
                    "loss": float(np.mean([u["loss"] for u in state.losses])) if state.losses else None,
                    "q": float(np.mean([u["q"] for u in state.losses])) if state.losses else None, "env": int(i), "rewards": s.rewards,
                }
                state.losses = []
                state.episodes_done += 1
                episode_log.write(json.dumps(row) + "\n")
                episode_log.flush()
                bar.update(1)
                bar.set_postfix(ret=f"{s.ret:.0f}", eps=f"{epsilon:.3f}", yld=row["yield_kg_ha"])
                score = s.ret
                stop = bool(callback and callback("episode", row))
                if config.eval_every and state.episodes_done % config.eval_every == 0:
                    evaluation = _greedy_evaluation(agent, config, weights, state, run_dir, elapsed())
                    score = evaluation["return"]
                    stop = bool(callback and callback("evaluation", evaluation)) or stop
                if (config.eval_every == 0 or state.episodes_done % config.eval_every == 0) \
                        and score > state.best_return:
                    state.best_return = score
                    save_checkpoint(run_dir, "best", agent, state=state)
                if stop or state.episodes_done % config.checkpoint_every == 0 \
                        or state.episodes_done == config.episodes:
                    checkpoint()
                if stop:
                    return run_dir
            resetting = terminations | truncations
            obs, states = next_obs, next_states
    finally:
        bar.close()
        episode_log.close()
        envs.close()
    return run_dir


def _greedy_evaluation(agent: Agent, config: DQNConfig, weights, state: TrainState, run_dir: Path,
                       elapsed_s: float) -> dict:
    """Greedy return under the training reward (mean over eval_episodes), logged to evaluations.jsonl."""
    from lmag_core.evaluation import evaluate

    result = evaluate(agent, site=config.site, weather=config.weather, episodes=config.eval_episodes,
                      seed=config.eval_seed, reward=weights, mode=config.env_mode,
                      max_episode_steps=config.max_episode_steps)
    means = result.summary.loc["mean"].to_dict()
    row = {"episode": state.episodes_done - 1, "episodes_done": state.episodes_done, "elapsed_s": elapsed_s,
           **{k: float(v) for k, v in means.items()}}
    with (run_dir / EVAL_LOG).open("a") as f:
        f.write(json.dumps(row) + "\n")
    return row
