"""What each ``lmag`` command does, on the library's public API."""

from __future__ import annotations

import datetime as dt
import shlex
import sys
from contextlib import nullcontext
from pathlib import Path

from lmag_core.cli.parser import _check_out, _check_reward, _check_site, _UsageError
from lmag_core.errors import LmagError


def _train(args) -> int:
    from lmag_core.agents.dqn import DQNConfig
    from lmag_core.errors import ConfigError
    from lmag_core.training import runs
    from lmag_core.training.loop import train

    if args.resume:
        return _resume(args)
    if args.config:
        if args.agent or args.recipe:
            raise _UsageError("--agent and --recipe pick the values --config FILE already holds; drop them, or "
                              "change the file (or --set agent=...)")
        try:
            values = DQNConfig.from_json(args.config).to_dict()
        except ConfigError as err:
            raise _UsageError(str(err)) from None
    else:
        defaults = DQNConfig()
        values = DQNConfig.for_agent(args.agent or defaults.agent, args.recipe or defaults.recipe).to_dict()
    _apply_flags(values, args)
    _check_site(values["site"], values["weather"])
    try:
        config = DQNConfig.from_dict(values)
    except ConfigError as err:
        raise _UsageError(str(err)) from None
    if args.out and Path(args.out).exists() and not Path(args.out).is_dir():
        raise _UsageError(f"--out {args.out} is a file; give a folder for the run")
    if args.out and runs.holds_run(args.out):
        raise _UsageError(f"{args.out} already holds a run; use --resume {args.out} or another --out")
    try:
        run = train(config, args.out, progress=not args.no_progress)
    except ConfigError as err:  # the agent cannot be built (e.g. --top-k beyond the encoder's layers)
        raise _UsageError(str(err)) from None
    print(run)
    return 0


def _apply_flags(values: dict, args) -> dict:
    """``values`` (a DQNConfig dict) with the settings the train flags give; a flag not given changes nothing."""
    reward = args.weights or args.reward
    given = {"site": args.site, "env_mode": args.env_mode, "weather": args.weather,
             "reward": _check_reward(reward) if reward else None, "episodes": args.episodes, "seed": args.seed,
             "n_envs": args.n_envs, "max_episode_steps": args.max_episode_steps}
    values.update({k: v for k, v in given.items() if v is not None})
    lm = {"mode": args.mode, "top_k": args.top_k, "encoder": args.encoder}
    values["lm"].update({k: v for k, v in lm.items() if v is not None})
    if args.hidden:
        try:
            values["mlp_hidden_sizes"] = [int(h) for h in args.hidden.split(",")]
        except ValueError:
            raise _UsageError(f"--hidden must be integers like 256,256,256, got {args.hidden!r}") from None
    for item in args.set:
        _set_value(values, item)
    return values


def _resume(args) -> int:
    """``train --resume RUN``: the run's own settings; flags that would change them are refused."""
    import copy

    from lmag_core.agents.dqn import DQNConfig
    from lmag_core.errors import ConfigError
    from lmag_core.training import runs
    from lmag_core.training.loop import read_config, train

    if not runs.is_run_folder(args.resume):
        raise _UsageError(f"{args.resume} is not a run folder (no {runs.CONFIG_FILE})")
    if args.config:
        raise _UsageError(f"--config cannot change a run: --resume {args.resume} uses its own config.json")
    if args.out and Path(args.out).resolve() != Path(args.resume).resolve():
        raise _UsageError(f"--out cannot move a run: --resume {args.resume} continues it in its own folder")
    config = read_config(args.resume)
    saved = config.to_dict()
    asked = _apply_flags(copy.deepcopy(saved), args)
    asked.update({"agent": args.agent or saved["agent"], "recipe": args.recipe or saved["recipe"],
                  "episodes": saved["episodes"]})
    try:
        asked = DQNConfig.from_dict(asked).to_dict()
    except ConfigError as err:
        raise _UsageError(str(err)) from None
    changes = [f"{key} {saved[key]!r} -> {asked[key]!r}" for key in saved if key != "lm" and asked[key] != saved[key]]
    changes += [f"lm.{key} {saved['lm'][key]!r} -> {value!r}" for key, value in asked["lm"].items()
                if value != saved["lm"][key]]
    if changes:
        raise _UsageError(f"--resume continues {args.resume} with the settings it was started with; these flags "
                          f"would change them: {', '.join(changes)}. Drop them, or start a new run with --out "
                          "(only --episodes may change on resume)")
    try:
        run = train(resume=args.resume, episodes=args.episodes, progress=not args.no_progress)
    except ConfigError as err:  # e.g. --episodes fewer than the run has done
        raise _UsageError(str(err)) from None
    print(run)
    return 0


def _set_value(values: dict, item: str) -> None:
    """Apply ``--set KEY=VALUE`` (``lm.KEY`` for the LM settings); the value is read as JSON, else text."""
    import json

    key, sep, text = item.partition("=")
    *parents, leaf = key.split(".")
    target = values
    for parent in parents:
        target = target.get(parent) if isinstance(target.get(parent), dict) else None
        if target is None:
            break
    known = sorted(k for k in values if k != "format_version") + [f"lm.{k}" for k in values["lm"]]
    if not sep or target is None or leaf not in target or leaf == "format_version":
        raise _UsageError(f"--set {item!r}: expected KEY=VALUE with KEY one of {', '.join(known)}")
    try:
        target[leaf] = json.loads(text)
    except json.JSONDecodeError:
        target[leaf] = text


def _write(result_table, args, markdown: str, frame=None) -> None:
    print(markdown)
    if args.out:
        out = Path(args.out)
        out.parent.mkdir(parents=True, exist_ok=True)
        (frame if frame is not None else result_table).to_csv(out.with_suffix(".csv"))
        out.with_suffix(".md").write_text(markdown)


def _evaluate(args) -> int:
    from lmag_core.agents.policy import one_torch_thread
    from lmag_core.env.baselines import BASELINES
    from lmag_core.evaluation import TABLE6_NOISE, evaluate, noise_study
    from lmag_core.policies import shipped
    from lmag_core.policies.catalog import load_policy
    from lmag_core.policies.schedule import is_schedule_spec, load_schedule
    from lmag_core.report import to_markdown
    from lmag_core.training import runs
    from lmag_core.training.loop import read_config

    _check_out(args.out)
    if args.noise and args.noise != "table6":
        raise _UsageError(f"--noise must be 'table6', not {args.noise!r}")
    scheduled = load_schedule(args.policy) if is_schedule_spec(args.policy) else None  # its site is the default
    try:
        ship_name = shipped.resolve(args.policy)  # site/reward/agent of lmag_core/policies
    except LmagError as err:  # of that form but not shipped: the message lists the shipped names
        raise _UsageError(str(err)) from None
    if args.policy not in BASELINES and not Path(args.policy).is_dir() and not scheduled and not ship_name:
        raise _UsageError(f"--policy {args.policy!r} is neither a baseline ({', '.join(BASELINES)}), a shipped "
                          "policy nor a folder")
    trained = (read_config(args.policy) if runs.is_run_folder(args.policy)
               else shipped.trained_on(ship_name) if ship_name else None)
    site = args.site or (trained.site if trained else scheduled.site if scheduled else "florida-1982")
    mode = trained.env_mode if trained else "all"  # what the agent controls, as in training
    _check_site(site, args.weather)
    if args.reward:
        _check_reward(args.reward)
    policy = load_policy(args.policy, args.checkpoint)
    name = args.policy if args.policy in BASELINES or ship_name else policy.name if scheduled else Path(args.policy).name
    # an agent acts on one thread, as its shipped results row was measured (torch is loaded only for agents)
    with one_torch_thread() if "torch" in sys.modules else nullcontext():
        if args.noise:
            table = noise_study(policy, TABLE6_NOISE, repeats=args.episodes, site=site, weather=args.weather,
                                seed=args.seed, reward=args.reward or "RF1", distribution=args.distribution,
                                max_episode_steps=args.max_episode_steps, mode=mode)
            _write(table, args, _noise_header(args, policy.name) + to_markdown(table))
            return 0
        result = evaluate(policy, site=site, weather=args.weather, episodes=args.episodes, seed=args.seed,
                          reward=args.reward, mode=mode, max_episode_steps=args.max_episode_steps, name=name)
    _write(result.summary, args, result.to_markdown(), frame=result.episodes)
    return 0


def _noise_header(args, name: str) -> str:
    """What made a noise table, above it in its Markdown (the command, the commit, the seasons behind each row)."""
    from lmag_core.report import short_commit

    options = [("--policy", args.policy), ("--site", args.site), ("--weather", args.weather),
               ("--noise", args.noise), ("--episodes", args.episodes), ("--seed", args.seed),
               ("--reward", args.reward), ("--distribution", args.distribution)]
    command = "lmag evaluate" + "".join(f" {flag} {shlex.quote(str(v))}" for flag, v in options if v is not None)
    return (f"# Table 6, measurement noise: {name}\n\n- command: `{command}`\n- commit: "
            f"{short_commit()}\n- date: {dt.date.today().isoformat()}\n- each row: {args.episodes} "
            f"greedy season(s) from seed {args.seed}, {args.distribution} noise on what the agent observes; "
            "`decrease_pct` against the row without noise\n\n")


def _baseline(args) -> int:
    from lmag_core.env.baselines import available_baselines
    from lmag_core.evaluation import compare, score_policies
    from lmag_core.report import to_markdown

    _check_out(args.out)
    site = args.site or "florida-1982"
    _check_site(site, args.weather)
    if args.reward:
        _check_reward(args.reward)
    table = compare(score_policies(available_baselines(), site, args.weather, args.episodes, args.seed, args.reward,
                                   max_episode_steps=args.max_episode_steps, spread=True))
    _write(table, args, to_markdown(table))
    return 0


def _data(args) -> int:
    from lmag_core.dssat import data

    data.download()
    return 0


def _optimise(args) -> int:
    from lmag_core.policies.schedule_search import optimise_command

    return optimise_command(args)


def _experiment(args) -> int:
    from lmag_core.grid.runner import experiment_command

    return experiment_command(args)


def _ship(args) -> int:
    from lmag_core.policies.shipping import ship_command

    return ship_command(args)
