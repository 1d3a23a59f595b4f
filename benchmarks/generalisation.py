"""Generalisation (issue 12, item 4): do closed-loop agents beat a fixed schedule when the weather is new?

Trains the Florida RF1 agents of ``TRAINED`` on DSSAT's generated weather (WGEN: a new season from the UFGA
climate file every episode), then evaluates greedily, next to agents trained on 1982 alone (the shipped
policies), the site's guideline and the schedule found for 1982 applied unchanged:

- ``historical``: every UFGA year with a full weather file (``Site.historical_years``: 29 years, 1958-2022).
  None was seen by the generated-weather agents; 1982 is the training season of the others and of the
  schedule, so the summary's ``held-out years`` leave it out;
- ``generated``: 20 WGEN seasons from environment seeds 20000-20019 (training draws its seasons from other
  environment seeds; the greedy evaluations that pick the best checkpoint use seeds 10000-10002).

Training resumes (runs under ``runs/generalisation/``) and stops at ``--seasons``. An agent whose run folder is
not here but which is shipped (``SHIPPED``: run folders do not outlive a sitting, shipped policies do) is
evaluated from the shipped policy, not retrained; its manifest entry says how it was trained. Writes
``results/generalisation/seasons.csv`` (one row per policy and season), ``meta.json`` (command, commit,
evaluation time, the trained agents' checkpoints), ``summary.csv`` and ``summary.md`` (mean ± std per weather
set, medians, season-by-season wins) and prints the summary.

    python benchmarks/generalisation.py                      # train (or resume), then evaluate
    python benchmarks/generalisation.py --no-train           # evaluate the runs there are
    python benchmarks/generalisation.py --summary-only       # rewrite the summary from seasons.csv
"""

from __future__ import annotations

import argparse
import json
import os
import time
from pathlib import Path

import numpy as np
import pandas as pd

from lmag_core.agents.dqn import DQNConfig
from lmag_core.agents.policy import one_torch_thread
from lmag_core.env.sites import get_site
from lmag_core.evaluation import evaluate
from lmag_core.policies import shipped
from lmag_core.policies.catalog import load_policy
from lmag_core.report import short_commit, to_markdown
from lmag_core.results import GENERALISATION_METRICS, generalisation_summary
from lmag_core.training import runs
from lmag_core.training.loop import train

ROOT = Path(__file__).resolve().parents[1]
RUNS = ROOT / "runs" / "generalisation"
RESULTS = ROOT / "results" / "generalisation"
SITE, REWARD, TRAINING_YEAR = "florida-1982", "RF1", 1982
GENERATED_SEEDS = range(20000, 20020)
# label -> (agent, seed): agents trained on generated weather with the lab recipe
TRAINED = {"mlp (generated weather)": ("mlp", 0), "lm (generated weather)": ("lm", 0)}
# label -> the shipped policy made from that run (lmag ship), evaluated when the run folder is not here
SHIPPED = {"mlp (generated weather)": "florida-1982/RF1/mlp-generated",
           "lm (generated weather)": "florida-1982/RF1/lm-generated"}
# label -> policy name: what was fitted to 1982 alone, and the guideline
REFERENCES = {
    "mlp (1982 only)": "florida-1982/RF1/mlp",
    "lm (1982 only)": "florida-1982/RF1/lm",
    "1982 schedule": "schedule:florida-1982/RF1",
    "guideline": "florida-guideline",
}


def run_dir(agent: str, seed: int) -> Path:
    return RUNS / f"{SITE}__{agent}__generated__{seed}"


def train_cell(agent: str, seed: int, seasons: int) -> Path:
    """Train (or resume) one agent on generated weather to ``seasons`` seasons."""
    folder = run_dir(agent, seed)
    if runs.is_run_folder(folder):
        train(resume=folder, episodes=seasons, progress=False)
    else:
        config = DQNConfig.for_agent(agent, "lab", site=SITE, reward=REWARD, weather="generated", seed=seed,
                                     n_envs=2, episodes=seasons, checkpoint_every=10, torch_threads=1,
                                     eval_episodes=3)
        train(config, folder, progress=False)
    return folder


def seasons_of(policy, label: str) -> pd.DataFrame:
    """The policy's greedy seasons: each historical year once, then the generated seeds."""
    policy = load_policy(policy)  # once: an LM agent's encoder loads in seconds
    frames = []
    for year in get_site(SITE).historical_years():
        r = evaluate(policy, site=SITE, weather="historical", years=[year], reward=REWARD).episodes
        frames.append(r.assign(weather="historical", year=year))
    r = evaluate(policy, site=SITE, weather="generated", episodes=len(GENERATED_SEEDS), seed=GENERATED_SEEDS[0],
                 reward=REWARD).episodes
    frames.append(r.assign(weather="generated", year=np.nan))
    return pd.concat(frames, ignore_index=True).assign(policy=label)


def wins(held: pd.DataFrame, a: str, b: str) -> str:
    """In how many of the seasons of ``held`` policy ``a``'s return beat ``b``'s (same seasons, same order)."""
    pa = held[held["policy"] == a].reset_index(drop=True)
    pb = held[held["policy"] == b].reset_index(drop=True)
    return f"{int((pa['return'] > pb['return']).sum())} of {len(pa)}"


def trained_source(label: str, folder: Path) -> Path | str | None:
    """What to evaluate for a generated-weather agent: its run folder, else its shipped policy, else nothing."""
    if runs.has_checkpoint(folder, "best"):
        return folder
    return SHIPPED[label] if SHIPPED[label] in shipped.names() else None


def trained_meta(policies: dict) -> dict:
    """Per generated-weather agent: its run, best checkpoint, seasons trained and training minutes."""
    meta = {}
    for label in TRAINED:
        source = policies.get(label)
        if isinstance(source, str):  # shipped: the manifest keeps the run's name and its best checkpoint
            entry = shipped.entry(source)
            meta[label] = {"run": f"{entry['source']['run']} (shipped as {source})",
                           "checkpoint": entry["source"]["checkpoint"], "best_at_seasons": entry["seasons_trained"],
                           "seasons_trained": entry["source"]["config"]["episodes"], "training_minutes": None}
        elif source is not None:
            best = json.loads((source / "best.json").read_text())
            episodes = runs.read_log(source)
            meta[label] = {"run": str(source.relative_to(ROOT)), "checkpoint": best["checkpoint"],
                           "best_at_seasons": best.get("episodes_done"), "seasons_trained": len(episodes),
                           "training_minutes": round(episodes[-1]["elapsed_s"] / 60, 1) if episodes else None}
    return meta


def write_summary() -> str:
    """summary.csv and summary.md from seasons.csv and meta.json (what the evaluation recorded)."""
    seasons = pd.read_csv(RESULTS / "seasons.csv")
    meta = json.loads((RESULTS / "meta.json").read_text())
    summary = generalisation_summary(seasons, TRAINING_YEAR)
    summary.to_csv(RESULTS / "summary.csv", index=False)
    table = summary.assign(**{c: [f"{m:.1f} ± {s:.1f}" for m, s in zip(summary[c], summary[f"{c}_std"], strict=True)]
                              for c in GENERALISATION_METRICS})
    table = table[["weather", "policy", "seasons", *GENERALISATION_METRICS]]
    table.columns = ["weather", "policy", "seasons", "RF1 return ($/ha)", "N (kg/ha)", "irrigation (mm)",
                     "yield (kg/ha)"]
    years = [y for y in get_site(SITE).historical_years() if y != TRAINING_YEAR]
    if not years:  # the years come from the weather files, so without them the summary would list none
        raise SystemExit(f"no UFGA weather files for {SITE}: set LMAG_DSSAT_DATA to DSSAT's public files "
                         "(make does, from ../shared/dssat) or run `lmag data download`")
    lines = [
        "# Generalisation: Florida RF1 agents on weather they were not trained on",
        "",
        f"- command: `{meta['command']}`; commit {meta['commit']}; {meta['seasons']} greedy seasons, "
        f"{meta['evaluation_minutes']} min of evaluation on the 2-core CPU",
        f"- held-out years ({len(years)}): {', '.join(map(str, years))}",
        f"- generated: WGEN seasons of environment seeds {GENERATED_SEEDS[0]}-{GENERATED_SEEDS[-1]}",
        "- policies: " + "; ".join(f"`{label}` = {policy}" for label, policy in meta["policies"].items()),
        "- trained on generated weather (lab recipe, seed 0; best checkpoint by the mean greedy return on 3 "
        "validation seasons, env seeds 10000-10002): "
        + "; ".join(f"`{label}`: {m['run']}, {m['checkpoint']} (best at season {m['best_at_seasons']} of "
                    f"{m['seasons_trained']}"
                    + (f", {m['training_minutes']} min of training)" if m["training_minutes"] is not None else ")")
                    for label, m in meta["trained"].items()),
        "",
        to_markdown(table, index=False),
    ]
    for set_name, held in (("held-out years", seasons[(seasons["weather"] == "historical")
                                                        & (seasons["year"] != TRAINING_YEAR)]),
                           ("generated seasons", seasons[seasons["weather"] == "generated"])):
        medians = held.groupby("policy", sort=False)["return"].median()
        lines += [f"On the {set_name}: median RF1 return " + ", ".join(f"{p} {m:.0f}" for p, m in medians.items())
                  + "; seasons in which the first policy's return beat the second's:", ""]
        agents = [p for p in meta["policies"] if p not in ("1982 schedule", "guideline")]
        for a in agents:
            for b in ("1982 schedule", "guideline"):
                lines.append(f"- {a} vs {b}: {wins(held, a, b)}")
        for a, b in (("lm (generated weather)", "mlp (generated weather)"), ("lm (1982 only)", "mlp (1982 only)")):
            if a in agents and b in agents:  # the paper's question, on weather neither agent trained on
                lines.append(f"- {a} vs {b}: {wins(held, a, b)}")
        lines.append("")
    text = "\n".join(lines)
    (RESULTS / "summary.md").write_text(text)
    return text


def main() -> None:
    p = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    p.add_argument("--seasons", type=int, default=150, help="training seasons per agent (default 150)")
    p.add_argument("--no-train", action="store_true", help="only evaluate (the runs there are, else the shipped agents)")
    p.add_argument("--summary-only", action="store_true", help="only rewrite the summary from seasons.csv")
    args = p.parse_args()
    os.environ.setdefault("HF_HUB_OFFLINE", "1")
    RESULTS.mkdir(parents=True, exist_ok=True)
    if not args.summary_only:
        policies = {}
        for label, (agent, seed) in TRAINED.items():
            folder = run_dir(agent, seed)
            # resume a run that is here; start one only where no shipped policy stands for it
            if not args.no_train and (runs.is_run_folder(folder) or SHIPPED[label] not in shipped.names()):
                train_cell(agent, seed, args.seasons)
            if (source := trained_source(label, folder)) is not None:
                policies[label] = source
        policies.update(REFERENCES)
        started = time.time()
        with one_torch_thread():
            seasons = pd.concat([seasons_of(policy, label) for label, policy in policies.items()],
                                ignore_index=True)
        columns = ["policy", "weather", "year", "seed", "return", "n_kg_ha", "irrigation_mm", "yield_kg_ha",
                   "leaching_kg_ha"]
        seasons[columns].to_csv(RESULTS / "seasons.csv", index=False)
        commit = short_commit()
        meta = {"command": "python benchmarks/generalisation.py" + (f" --seasons {args.seasons}"
                                                                    if args.seasons != 150 else ""),
                "commit": commit, "seasons": len(seasons), "evaluation_minutes": round((time.time() - started) / 60, 1),
                "policies": {label: str(Path(p).relative_to(ROOT)) if isinstance(p, Path) else p
                             for label, p in policies.items()},
                "trained": trained_meta(policies)}
        (RESULTS / "meta.json").write_text(json.dumps(meta, indent=1) + "\n")
    print(write_summary())


if __name__ == "__main__":
    main()
