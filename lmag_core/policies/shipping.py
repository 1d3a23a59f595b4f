"""Shipping a trained agent into the registry of :mod:`lmag_core.policies.shipped`, with its results row (``lmag ship``).

    lmag ship runs/learning_curves/florida-1982__mlp__0 --name florida-1982/RF1/mlp \\
        --command "python benchmarks/learning_curves.py" --commit b2f5703

:func:`ship` does, in this order, and writes nothing into the registry until every step has passed:

1. the agent: a run folder's ``best`` checkpoint (its files checked against the pointer), or an agent folder
   (with the run around it, or ``config``: the DQNConfig it was trained with);
2. the name: ``<site>/<reward>/<label>`` with the run's site and reward, and a label that starts with the
   agent's kind; an LM agent trained in ``full`` mode is refused, since its compact copy would be the encoder;
3. the compact copy (``Agent.save(folder, compact=True)``), in a hidden work folder of the registry, loaded
   back as a user loads it; an LM copy's frozen part (the local encoder) must equal the checkpoint's;
4. the size budget: the registry, manifest included, stays within ``SIZE_BUDGET_BYTES`` (20 MB), else it
   refuses and says by how much;
5. the results row: one greedy season of the *shipped* copy on the site's default weather, under the run's
   reward and control mode (:func:`~lmag_core.evaluation.evaluate`, seed 0, one torch thread so that the row
   reproduces to the last digit), and the same season of the float32 checkpoint beside it;
6. the folder is moved into place and the manifest replaced atomically.

:func:`reproduce` replays a shipped policy's results row; ``tests/test_shipped.py`` runs it for every name in
the manifest.
"""

from __future__ import annotations

import argparse
import json
import os
import shutil
import time
from dataclasses import dataclass
from pathlib import Path

from lmag_core.errors import ShippingError
from lmag_core.policies import shipped
from lmag_core.report import short_commit
from lmag_core.training import runs

RESULT_FIELDS = ("n_kg_ha", "irrigation_mm", "yield_kg_ha", "leaching_kg_ha", "return",
                 "RF1", "RF2", "RF3", "RF4", "RF5", "steps")
EVAL_SEED = 0


@dataclass
class Source:
    """What is shipped: the agent folder and the training that made it."""

    agent_dir: Path
    config: object  # DQNConfig
    run_dir: Path | None
    checkpoint: str | None
    run_id: str | None
    seasons_trained: int | None


# -- 1. the source ---------------------------------------------------------------------------------------
def find_source(source: str | Path, which: str = "best", config=None) -> Source:
    """The agent folder of a run (``which`` checkpoint) or an agent folder, with its training config."""
    from lmag_core.agents.dqn import DQNConfig
    from lmag_core.training.loop import read_config

    path = Path(source)
    if runs.is_run_folder(path):
        run_dir, agent_dir = path, runs.agent_folder(path, which)
    elif runs.is_agent_folder(path):
        run_dir = path.parent.parent.parent  # <run>/checkpoints/<checkpoint>/agent
        agent_dir = path
        if path.parent.parent.name != runs.CHECKPOINTS or not runs.is_run_folder(run_dir):
            run_dir = None
    else:
        raise ShippingError(f"{path} is neither a run folder (no {runs.CONFIG_FILE}) nor an agent folder "
                            f"(no {runs.AGENT_FILE}); give the folder of a training run")
    if config is None and run_dir is None:
        raise ShippingError(f"{path} is an agent folder outside a run: give the DQNConfig it was trained with "
                            "(--config FILE), or ship its run folder")
    if config is None:
        config = read_config(run_dir)
    elif not isinstance(config, DQNConfig):
        config = DQNConfig.from_json(config)
    checkpoint = agent_dir.parent.name if run_dir is not None else None
    seasons = None
    if run_dir is not None:
        for name in runs.POINTERS:
            for pointed in runs.checkpoint_entries(run_dir, name):
                if pointed["checkpoint"] == checkpoint and "episodes_done" in pointed:
                    seasons = int(pointed["episodes_done"])
    rid = runs.run_id(run_dir) if run_dir is not None else None
    return Source(agent_dir, config, run_dir, checkpoint, rid, seasons)


# -- 2. the name -----------------------------------------------------------------------------------------
def expected_name(config, kind: str) -> str:
    return f"{config.site}/{config.reward.replace(',', '_')}/{kind}"


def check_name(name: str, config, kind: str) -> None:
    """``name`` is ``<site>/<reward>/<label>`` of this training, its label starting with the agent's kind."""
    example = expected_name(config, kind)
    if not shipped.looks_like_name(name):
        raise ShippingError(f"--name {name!r} must be <site>/<reward>/<agent> of letters, digits and ._+-, "
                            f"e.g. {example}")
    site, reward, label = name.split("/")
    if (site, reward) != tuple(example.split("/")[:2]):
        raise ShippingError(f"--name {name!r} does not say what the agent was trained on (site {config.site!r}, "
                            f"reward {config.reward!r}): name it {example} (or {example}-<variant>)")
    if not label.startswith(kind):
        raise ShippingError(f"--name {name!r}: the last part must start with the agent's kind {kind!r}, "
                            f"e.g. {example} or {example}-<variant>")


def check_mode(agent, source: Path) -> None:
    """An LM agent trained in 'full' mode changed every encoder weight: its compact copy would be the encoder."""
    if agent.kind != "lm" or agent.network.config.mode != "full":
        return
    n = sum(p.numel() for p in agent.network.parameters())
    raise ShippingError(
        f"{source}: the LM agent was trained in 'full' mode, so every weight of its encoder "
        f"{agent.network.config.encoder!r} changed and shipping it would copy the encoder ({2 * n / 1e6:.0f} MB "
        "in float16); ship a run trained with --mode frozen or --mode top-k")


def describe(agent) -> str:
    """One line: what network the agent is."""
    if agent.kind == "mlp":
        return f"MLP {'-'.join(map(str, agent.hidden_sizes))}{', dueling' if agent.dueling else ''}"
    c = agent.network.config
    mode = f"top-{c.top_k} layers trained" if c.mode == "top-k" else c.mode
    return (f"LM {c.encoder} ({mode}), {c.pooling} pooling, head {'-'.join(map(str, c.hidden_sizes))}"
            f"{', dueling' if c.dueling else ''}")


# -- 3. the compact copy ---------------------------------------------------------------------------------
def check_frozen_part(agent, copy, name: str) -> None:
    """The compact copy's frozen part (the local encoder) equals the checkpoint's, tensor for tensor."""
    import torch

    if agent.kind != "lm":
        return
    trained = set(agent.network.trained_keys())
    mine = copy.network.state_dict()
    for key, tensor in agent.network.state_dict().items():
        if key not in trained and not torch.equal(tensor, mine[key]):
            raise ShippingError(
                f"{name}: the local encoder {agent.network.config.encoder!r} differs from the one the agent was "
                f"trained on ({key} differs), so a copy without the encoder would not act like it; ship it "
                "where the encoder it was trained with is installed")


def encoder_record(agent) -> dict | None:
    if agent.kind != "lm":
        return None
    c = agent.network.config
    trained = set(agent.network.trained_keys())
    counts = {True: 0, False: 0}
    for key, tensor in agent.network.state_dict().items():
        counts[key in trained] += tensor.numel()
    return {"name": c.encoder, "mode": c.mode, "top_k": c.top_k if c.mode == "top-k" else None,
            "fingerprint": shipped.frozen_fingerprint(agent),
            "shipped_values": counts[True], "left_out_values": counts[False]}


# -- 4. the size budget ----------------------------------------------------------------------------------
def manifest_text(manifest: dict) -> str:
    return json.dumps(manifest, indent=1) + "\n"


def with_policy(manifest: dict, name: str, record: dict) -> dict:
    policies = {**manifest["policies"], name: record}
    policies = dict(sorted(policies.items()))
    return {**manifest, "size_budget_bytes": shipped.SIZE_BUDGET_BYTES,
            "policy_bytes": sum(p["bytes"] for p in policies.values()), "policies": policies}


def check_budget(registry: Path, name: str, manifest: dict, new_bytes: int, budget: int) -> int:
    """The registry's size once ``name`` (``new_bytes``) and ``manifest`` are written; refuses beyond ``budget``."""
    old = manifest_bytes = 0
    if (registry / name).is_dir():
        old = sum(r["bytes"] for r in shipped.file_records(registry / name).values())
    if shipped.manifest_path(registry).is_file():
        manifest_bytes = shipped.manifest_path(registry).stat().st_size
    total = shipped.total_bytes(registry) - old - manifest_bytes + new_bytes + len(manifest_text(manifest).encode())
    if total > budget:
        raise ShippingError(
            f"shipping {name} ({new_bytes / 1e6:.2f} MB) would make {registry} {total / 1e6:.2f} MB, "
            f"{(total - budget) / 1e6:.2f} MB over its {budget / 1e6:g} MB budget; ship a smaller agent "
            "(an MLP, or an LM agent in frozen mode), or replace a shipped policy (--replace)")
    return total


# -- 5. the results row ----------------------------------------------------------------------------------
def evaluation_settings(config) -> dict:
    """Where the results row is measured: the run's site on its default weather, reward and control mode."""
    from lmag_core.agents.policy import ACTING_THREADS
    from lmag_core.env.sites import get_site

    return {"site": config.site, "weather": get_site(config.site).default_weather, "mode": config.env_mode,
            "reward": config.reward, "seed": EVAL_SEED, "episodes": 1,
            "max_episode_steps": config.max_episode_steps, "torch_threads": ACTING_THREADS}


def season_row(policy, evaluation: dict) -> dict:
    """The greedy season ``evaluation`` describes: N, irrigation, yield, leaching, return (and RF1-RF5)."""
    from lmag_core.agents.policy import one_torch_thread
    from lmag_core.env.play import play

    settings = {k: v for k, v in evaluation.items() if k != "torch_threads"}
    with one_torch_thread():
        result = play(policy, **settings)
    row = result.episodes.iloc[0]
    return {k: int(row[k]) if k == "steps" else float(row[k]) for k in RESULT_FIELDS}


def reproduce(name: str, registry: Path = shipped.REGISTRY) -> dict:
    """The shipped policy's results row measured again (what the manifest records under ``results``)."""
    return season_row(shipped.load(name, registry), shipped.entry(name, registry)["evaluation"])


# -- 6. ship ---------------------------------------------------------------------------------------------
def ship(source: str | Path, name: str, command: str | None = None, *, commit: str | None = None,
         which: str = "best", config=None, note: str | None = None, replace: bool = False,
         registry: str | Path = shipped.REGISTRY, budget: int = shipped.SIZE_BUDGET_BYTES) -> dict:
    """Ship ``source`` (a run or agent folder) as ``name``; returns its manifest record (see the module doc).

    ``command``: what trained it (default ``lmag train --config`` with the config the record keeps);
    ``commit``: the lmag commit that trained it (runs do not record one; default: this checkout's HEAD).
    """
    from lmag_core.agents.policy import Agent

    registry = Path(registry)
    src = find_source(source, which, config)
    agent = Agent.load(src.agent_dir)
    check_name(name, src.config, agent.kind)
    check_mode(agent, Path(source))
    manifest = shipped.read_manifest(registry)
    if name in manifest["policies"] and not replace:
        raise ShippingError(f"{name} is shipped already; add --replace to replace it")
    registry.mkdir(parents=True, exist_ok=True)
    slug = f"{name.replace('/', '__')}-{os.getpid()}"
    work = registry / f"{runs.TMP_PREFIX}{slug}"
    shutil.rmtree(work, ignore_errors=True)
    try:
        try:
            agent.save(work, compact=True)
        except ValueError as err:  # e.g. a weight beyond float16's range
            raise ShippingError(f"{name}: {err}") from None
        for path in work.rglob("*"):  # package data, read by every user of an installation
            path.chmod(0o755 if path.is_dir() else 0o644)
        copy = Agent.load(work)
        check_frozen_part(agent, copy, name)
        files = shipped.file_records(work)
        record = {
            "kind": agent.kind,
            "agent": describe(agent),
            "note": note,
            "files": files,
            "bytes": sum(f["bytes"] for f in files.values()),
            **({"encoder": encoder_record(copy)} if agent.kind == "lm" else {}),
            "command": command or "lmag train --config config.json  # config.json: source.config below",
            "source": {
                "run": os.fspath(src.run_dir) if src.run_dir is not None else None,
                "checkpoint": src.checkpoint, "run_id": src.run_id,
                "commit": commit or short_commit(),
                "commit_from": "given when shipped" if commit else "HEAD of the checkout that shipped it",
                "config": src.config.to_dict(),
            },
            "seasons_trained": src.seasons_trained,
            "evaluation": evaluation_settings(src.config),
            "results": None,
            "source_results": None,
            "shipped": time.strftime("%Y-%m-%dT%H:%M:%S"),
        }
        check_budget(registry, name, with_policy(manifest, name, record), record["bytes"], budget)
        record["results"] = season_row(copy, record["evaluation"])  # the shipped float16 policy itself
        record["source_results"] = season_row(agent, record["evaluation"])  # its float32 checkpoint
        updated = with_policy(manifest, name, record)
        check_budget(registry, name, updated, record["bytes"], budget)
        install(registry, name, work, updated)
    finally:
        shutil.rmtree(work, ignore_errors=True)
    return record


def install(registry: Path, name: str, work: Path, manifest: dict) -> None:
    """Move ``work`` to ``registry/name`` (after the old one, if any) and replace the manifest atomically."""
    final = registry / name
    old = registry / f"{runs.TMP_PREFIX}old-{name.replace('/', '__')}-{os.getpid()}"
    if final.exists():
        os.rename(final, old)
    final.parent.mkdir(parents=True, exist_ok=True)
    os.rename(work, final)
    runs.write_atomic(shipped.manifest_path(registry), manifest_text(manifest))
    shutil.rmtree(old, ignore_errors=True)


# -- the command -----------------------------------------------------------------------------------------
def add_parser(sub) -> argparse.ArgumentParser:
    """``lmag ship`` on the ``lmag`` command's subparsers."""
    s = sub.add_parser("ship", help="ship a trained run as a named policy (lmag_core/policies/registry)",
                       description="Copy a run's best agent, compact (float16; an LM agent without its encoder), "
                                   "into lmag_core/policies/registry as <site>/<reward>/<agent>, with the greedy "
                                   "season of the shipped copy as its results row (docs/shipped_policies.md).")
    s.add_argument("source", metavar="RUN_DIR", help="a training run folder (or an agent folder)")
    s.add_argument("--name", required=True, help="site/reward/agent, e.g. florida-1982/RF1/mlp")
    s.add_argument("--checkpoint", default="best", choices=list(runs.POINTERS), help="which checkpoint of a run")
    # dest: args.command is already the subcommand's name
    s.add_argument("--command", dest="training_command", metavar="COMMAND", default=None,
                   help="the command that trained the run (recorded in the manifest)")
    s.add_argument("--commit", default=None,
                   help="the lmag commit that trained the run (runs do not record it; default: this checkout's HEAD)")
    s.add_argument("--note", default=None, help="one line on what the policy is (recorded in the manifest)")
    s.add_argument("--config", default=None, metavar="FILE", help="for an agent folder outside a run: its DQNConfig")
    s.add_argument("--replace", action="store_true", help="replace the policy shipped under this name")
    s.add_argument("--registry", default=None, help=argparse.SUPPRESS)  # tests ship into a scratch registry
    return s


def ship_command(args) -> int:
    """``lmag ship``: prints one line per shipped policy."""
    registry = Path(args.registry) if args.registry else shipped.REGISTRY
    record = ship(args.source, args.name, args.training_command, commit=args.commit, which=args.checkpoint,
                  config=args.config, note=args.note, replace=args.replace, registry=registry)
    r, e = record["results"], record["evaluation"]
    print(f"shipped {args.name} ({record['agent']}, {record['bytes'] / 1e3:.0f} kB) into {registry}: greedy "
          f"season on {e['site']} ({e['weather']} weather): N {r['n_kg_ha']:.0f} kg/ha, irrigation "
          f"{r['irrigation_mm']:.0f} mm, yield {r['yield_kg_ha']:.0f} kg/ha, {e['reward']} return "
          f"{r['return']:.1f}; the registry holds {shipped.total_bytes(registry) / 1e6:.2f} of "
          f"{shipped.SIZE_BUDGET_BYTES / 1e6:g} MB")
    return 0
