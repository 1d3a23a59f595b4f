"""The ``lmag`` command: train, resume, evaluate, compare baselines, fetch data.

Examples::

    lmag train --site florida-1982 --reward RF1 --agent mlp --recipe lab --n-envs 2 --out runs/mlp
    lmag train --site florida-1982 --reward RF1 --agent lm --mode top-k --episodes 300 --out runs/x
    lmag train --resume runs/x
    lmag evaluate --policy runs/x --site florida-1982 --episodes 10
    lmag evaluate --policy florida-guideline --noise table6 --episodes 5
    lmag baseline --site florida-1982
    lmag optimise --site florida-1982 --reward RF1 --budget 1000 --seed 0 --out florida-rf1.json
    lmag evaluate --policy schedule:florida-1982/RF1
    lmag ship runs/x --name florida-1982/RF1/mlp  # a shipped policy (lmag_core/policies)
    lmag evaluate --policy florida-1982/RF1/mlp
    lmag experiment run paper_tables          # a grid of cells on Ray (experiments/*.toml)
    lmag experiment status paper_tables
    lmag data download

Bad arguments (unknown site, bad reward weights, ...) exit with status 2 and a one-line message; a run that
cannot be used (a damaged or missing file, a run another process holds) exits with status 1 and a line
``lmag <command>: error: <file>: <what is wrong>; <what to do>`` (docs/faults.md). ``--resume`` keeps the
run's settings: flags that would change them are refused, and ``--episodes`` sets its new length.
"""

from __future__ import annotations

import argparse
import datetime as dt
import logging
import os
import shlex
import sys
import warnings
from contextlib import nullcontext
from pathlib import Path

from lmag_core.errors import LmagError


class _UsageError(Exception):
    """A bad argument found after parsing (reported like argparse's own errors, exit status 2)."""


def _check_site(site: str, weather: str | None) -> None:
    from lmag_core.env.sites import available_sites, get_site

    try:
        spec = get_site(site)
    except (LmagError, KeyError):
        raise _UsageError(f"unknown site {site!r}; available: {', '.join(available_sites())}") from None
    if weather is not None and weather not in spec.weather_modes:
        raise _UsageError(f"site {site!r} offers weather {', '.join(spec.weather_modes)}, not {weather!r}")


def _check_reward(reward: str) -> str:
    from lmag_core.env.rewards import as_weights

    try:
        as_weights(reward)
    except (LmagError, ValueError) as err:
        raise _UsageError(str(err)) from None
    return reward


def _positive_int(text: str) -> int:
    """argparse type: an integer of at least 1 (a bad one is a usage error, exit status 2)."""
    try:
        value = int(text)
    except ValueError:
        raise argparse.ArgumentTypeError(f"must be a positive integer, got {text!r}") from None
    if value < 1:
        raise argparse.ArgumentTypeError(f"must be a positive integer, got {value}")
    return value


def _check_out(out: str | None) -> None:
    """``--out NAME`` of evaluate/baseline: a file name (NAME.csv, NAME.md) in a folder that can be written."""
    if out is None:
        return
    path = Path(out)
    if out.endswith(("/", os.sep)) or path.name in ("", ".", "..") or path.is_dir():
        raise _UsageError(f"--out {out!r} is a folder; give a file name without extension, "
                          f"e.g. --out {Path(out) / 'evaluation'} (writes evaluation.csv and evaluation.md)")
    folder = path.absolute().parent
    try:
        folder.mkdir(parents=True, exist_ok=True)  # where the results go: made now, not after the evaluation
    except OSError as err:
        raise _UsageError(f"--out {out!r}: cannot make its folder {folder} ({err.strerror})") from None
    if not os.access(folder, os.W_OK | os.X_OK):
        raise _UsageError(f"--out {out!r}: cannot write in {folder}")


def build_parser() -> argparse.ArgumentParser:
    from lmag_core.agents.dqn import AGENTS, ENV_MODES, DQNConfig
    from lmag_core.agents.lm_qnetwork import MODES
    from lmag_core.agents.recipes import RECIPES
    from lmag_core.env.play import DISTRIBUTIONS
    from lmag_core.training.runs import POINTERS

    defaults = DQNConfig()
    parser = argparse.ArgumentParser(
        prog="lmag", description="Language models (and MLPs) learn maize N and irrigation management on DSSAT.",
        formatter_class=argparse.RawDescriptionHelpFormatter, epilog=__doc__.split("Examples::")[1],
    )
    sub = parser.add_subparsers(dest="command", required=True, metavar="{train,evaluate,baseline,optimise,experiment,ship,data}")

    t = sub.add_parser("train", help="train a DQN agent (or --resume a run)",
                       description="Train a DQN agent; defaults are the paper's reference hyperparameters "
                                   "(MLP: batch 1024, update every 4, target copy every 120).")
    t.add_argument("--resume", metavar="RUN_DIR", help="continue the run in RUN_DIR from its latest checkpoint")
    t.add_argument("--config", metavar="FILE", help="the DQNConfig in FILE (JSON) instead of --site/--reward/--agent; other flags still apply")
    t.add_argument("--site", help=f"site (default {defaults.site})")
    t.add_argument("--weather", default=None, help="fixed, historical or generated (default: the site's)")
    t.add_argument("--reward", help=f"training reward preset RF1..RF5 (default {defaults.reward})")
    t.add_argument("--weights", help="custom reward weights 'w1,w2,w3[,w4]' (overrides --reward)")
    t.add_argument("--env-mode", choices=ENV_MODES, help=f"what the agent controls (default {defaults.env_mode})")
    t.add_argument("--agent", choices=AGENTS, help=f"Q-network (default {defaults.agent})")
    t.add_argument("--recipe", choices=list(RECIPES),
                   help="hyperparameters: 'paper' (the paper's reference code) or 'lab' (learns in lab time; "
                        f"docs/training.md) (default {defaults.recipe})")
    t.add_argument("--mode", default=None, choices=MODES, help=f"LM training mode (default {defaults.lm.mode})")
    t.add_argument("--top-k", type=int, default=None, help="trainable top layers in top-k mode")
    t.add_argument("--encoder", default=None, help=f"LM encoder name or folder (default {defaults.lm.encoder})")
    t.add_argument("--hidden", default=None, help="MLP hidden sizes, e.g. 256,256,256,256,256")
    t.add_argument("--episodes", type=_positive_int, default=None,
                   help=f"training seasons (default {defaults.episodes}; with --resume: the run's new length)")
    t.add_argument("--seed", type=int, default=None, help="seed (default 0)")
    t.add_argument("--n-envs", type=_positive_int, default=None, help="parallel environments (subprocesses when > 1)")
    t.add_argument("--max-episode-steps", type=_positive_int, default=None, help="truncate seasons (for quick tests)")
    t.add_argument("--set", action="append", default=[], metavar="KEY=VALUE",
                   help="any other DQNConfig field, e.g. --set batch_size=64 --set double_dqn=true --set lm.pooling=cls")
    t.add_argument("--out", help="run folder (default runs/<site>__<reward>__<agent>__<seed>__<time>)")
    t.add_argument("--no-progress", action="store_true", help="no progress bar")

    e = sub.add_parser("evaluate", help="evaluate a trained run, an agent folder or a baseline",
                       description="Greedy evaluation: N, irrigation, yield, leaching and RF1..RF5 per season.")
    e.add_argument("--policy", required=True, help="run folder, agent folder, baseline name, shipped policy "
                   "(e.g. florida-1982/RF1/mlp), or a schedule "
                   "(schedule:SITE/REWARD, e.g. schedule:florida-1982/RF1, or a schedule's .json)")
    e.add_argument("--checkpoint", default="best", choices=list(POINTERS), help="which checkpoint of a run")
    _add_eval_args(e)
    e.add_argument("--noise", default=None,
                   help="'table6' runs the paper's measurement-noise study (episodes = repeats per setting)")
    e.add_argument("--distribution", default=DISTRIBUTIONS[0], choices=DISTRIBUTIONS, help="noise distribution")

    b = sub.add_parser("baseline", help="evaluate every baseline on a site (the table of Tables 2/3)")
    _add_eval_args(b)

    d = sub.add_parser("data", help="DSSAT data management")
    d.add_argument("action", choices=["download"], help="download: fetch DSSAT's public data")

    from lmag_core.policies.schedule_search import add_optimise_parser

    add_optimise_parser(sub)  # handler: lmag_core.policies.schedule_search.optimise_command

    from lmag_core.grid.runner import add_experiment_parser

    add_experiment_parser(sub)  # handler: lmag_core.grid.runner.experiment_command

    from lmag_core.policies.shipping import add_parser as add_ship_parser

    add_ship_parser(sub)  # handler: lmag_core.policies.shipping.ship_command
    return parser


def _add_eval_args(p: argparse.ArgumentParser) -> None:
    p.add_argument("--site", default=None, help="site (default: the run's, else florida-1982)")
    p.add_argument("--weather", default=None, help="fixed, historical or generated (default: the site's)")
    p.add_argument("--episodes", type=_positive_int, default=1, help="seasons (default %(default)s)")
    p.add_argument("--seed", type=int, default=0, help="seed of the first season (default %(default)s)")
    p.add_argument("--reward", default=None, help="also report the return under this reward (preset or weights)")
    p.add_argument("--max-episode-steps", type=_positive_int, default=None, help=argparse.SUPPRESS)
    p.add_argument("--out", help="write <out>.csv and <out>.md (a file name, checked before evaluating)")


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
    from lmag_core.env.baselines import available_baselines, make_baseline
    from lmag_core.evaluation import compare, evaluate
    from lmag_core.report import to_markdown

    _check_out(args.out)
    site = args.site or "florida-1982"
    _check_site(site, args.weather)
    if args.reward:
        _check_reward(args.reward)
    results = [evaluate(make_baseline(name), site=site, weather=args.weather, episodes=args.episodes, seed=args.seed,
                        reward=args.reward, max_episode_steps=args.max_episode_steps, name=name)
               for name in available_baselines()]
    table = compare(results)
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


COMMANDS = {"train": _train, "evaluate": _evaluate, "baseline": _baseline, "optimise": _optimise,
            "experiment": _experiment, "ship": _ship, "data": _data}


def main(argv: list[str] | None = None) -> int:
    from lmag_core.errors import ConfigError
    from lmag_core.training.runs import RunWarning

    parser = build_parser()
    args = parser.parse_args(argv)
    show = warnings.showwarning

    def one_line(message, category, *rest, **kw) -> None:  # a run's warnings as "lmag train: warning: ..."
        if issubclass(category, RunWarning):
            print(f"lmag {args.command}: warning: {message}", file=sys.stderr)
        else:
            show(message, category, *rest, **kw)

    warnings.showwarning = one_line
    notes = logging.StreamHandler(sys.stderr)  # the library's notes, e.g. a resumed run's new length
    notes.setFormatter(logging.Formatter(f"lmag {args.command}: note: %(message)s"))
    log = logging.getLogger("lmag")
    level = log.level
    log.addHandler(notes)
    log.setLevel(logging.INFO)
    try:
        return COMMANDS[args.command](args)
    except (_UsageError, ConfigError) as err:  # a value that does not fit what was asked: usage
        parser.exit(2, f"lmag {args.command}: error: {err}\n")
    except (LmagError, FileNotFoundError, FileExistsError) as err:
        parser.exit(1, f"lmag {args.command}: error: {err}\n")
    except KeyboardInterrupt:
        return 130
    except BrokenPipeError:  # the reader went away (`lmag ... | head`): stop quietly, as Unix tools do
        os.dup2(os.open(os.devnull, os.O_WRONLY), sys.stdout.fileno())  # so the exit's flush cannot fail again
        return 141
    finally:
        warnings.showwarning = show
        log.removeHandler(notes)
        log.setLevel(level)


if __name__ == "__main__":
    sys.exit(main())
