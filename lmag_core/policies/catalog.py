"""Every policy a name or a folder can refer to: baselines, ``"manual"``, shipped policies, agent and run folders.

``load_policy`` is what the ``lmag`` command, evaluation, the season stepper and the lab call to turn what a
user typed into a :class:`~lmag_core.env.policy.Policy`. Torch is imported only when a folder holds an agent.
"""

from __future__ import annotations

import os
from pathlib import Path
from typing import Any

from lmag_core.arguments import shown
from lmag_core.env.baselines import BASELINES, make_baseline
from lmag_core.env.policy import MANUAL, ManualPolicy, Policy
from lmag_core.errors import ConfigError, InvalidPolicyError, PolicyNotFoundError
from lmag_core.policies import shipped
from lmag_core.training import runs


def policy_names() -> list[str]:
    """The names ``load_policy`` accepts besides folders: baselines, manual and the shipped policies."""
    return [*BASELINES, MANUAL, *shipped.names()]


def load_policy(spec: Any, which: str = "best", name: str | None = None) -> Policy:
    """A policy from a baseline name, ``"manual"``, a shipped policy's name (``florida-1982/RF1/mlp``, see
    :mod:`lmag_core.policies.shipped`), an agent folder, a training run folder, or a policy object.

    For a run folder ``which`` picks the ``best`` (default) or ``latest`` checkpoint's agent, whose files are
    checked against the pointer's checksums; a missing or damaged file raises
    :class:`~lmag_core.training.runs.RunFileError` naming it. An open-loop schedule (a shipped one by name,
    ``schedule:<site>/<reward>`` e.g. ``schedule:florida-1982/RF1``, a schedule ``.json`` file, or a folder
    holding ``schedule.json``) gives a :class:`~lmag_core.policies.schedule.SchedulePolicy`.
    """
    if not isinstance(which, str) or which not in runs.POINTERS:
        raise ConfigError(f"which must be one of {', '.join(map(repr, runs.POINTERS))} (a run's checkpoint), "
                          f"not {shown(which)}")
    if name is not None and not isinstance(name, str):
        raise ConfigError(f"name must be a string (the policy's label) or None, not {shown(name)}")
    if isinstance(spec, Policy):
        return spec
    if isinstance(spec, str) and not spec.strip():  # Path("") would be the current folder
        raise PolicyNotFoundError(f"policy {spec!r} is empty: give a baseline name ({', '.join(BASELINES)}), "
                                  f"{MANUAL!r}, a shipped policy's name, or an agent or run folder")
    if isinstance(spec, str) and (spec == MANUAL or spec in BASELINES):
        policy = ManualPolicy() if spec == MANUAL else make_baseline(spec)
        if name:  # the label asked for, as for every other kind of policy
            policy.name = name
        return policy
    from lmag_core.policies.schedule import is_schedule_spec, load_schedule_policy

    if is_schedule_spec(spec):
        return load_schedule_policy(spec, name)
    if shipped.resolve(spec):  # 'site/reward/agent'; one of that form that is not shipped raises, listing them
        return shipped.load(spec, label=name)
    if isinstance(spec, str | os.PathLike):
        path = Path(spec)
        if not runs.is_agent_folder(path) and not runs.is_run_folder(path):
            raise PolicyNotFoundError(
                f"unknown policy {os.fspath(spec)!r}: not a baseline ({', '.join(BASELINES)}), {MANUAL!r}, "
                "or an agent or run folder"
            )
        from lmag_core.agents.policy import Agent

        if runs.is_agent_folder(path):
            agent = Agent.load(path)
        else:  # a run folder: the pointer's checksums are checked, then the agent is loaded
            other = "latest" if which == "best" else "best"
            todo = (f"try the run's {other} checkpoint (--checkpoint {other}), or resume the run "
                    "(lmag train --resume) to write a new one")
            try:
                agent = Agent.load(runs.agent_folder(path, which))
            except runs.RunFileError as err:
                about_checkpoint = err.path in {path / p for p in runs.POINTERS.values()} or \
                    path / runs.CHECKPOINTS in err.path.parents
                raise (err.with_todo(todo) if about_checkpoint else err) from None
        agent.name = name or path.resolve().name
        return agent
    raise InvalidPolicyError(f"cannot use {shown(spec)} ({type(spec).__name__}) as a policy: give a baseline name, "
                             f"{MANUAL!r}, a run or agent folder, or an object with reset() and decide(obs)")
