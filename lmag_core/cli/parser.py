"""The ``lmag`` command line's parser and the checks of its arguments (each refusal: one usage line)."""

from __future__ import annotations

import argparse
import os
from pathlib import Path

from lmag_core.errors import LmagError


def cli_doc() -> str:
    """The package's docstring: its examples are the help's epilog."""
    import lmag_core.cli

    return lmag_core.cli.__doc__ or ""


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
        formatter_class=argparse.RawDescriptionHelpFormatter, epilog=cli_doc().split("Examples::")[1],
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
