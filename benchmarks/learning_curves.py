"""Learning curves of the lab recipe: greedy return against wall-clock minutes and seasons (the paper's Figure 2).

For each cell of ``CELLS`` (agent × site × seed) this trains with ``DQNConfig.for_agent(agent, "lab")`` on two
environment workers, evaluates greedily on the site's fixed weather every ``eval_every`` seasons, and stops a
run when its greedy return reaches 90 % of the best-schedule reference or when its budget of seasons is spent
(minutes are recorded beside seasons; ``--max-minutes`` caps a run's time as well).
Run folders live under ``runs/learning_curves/`` and an unfinished run is resumed, so the benchmark can be
spread over several sittings; each finished run leaves ``done.json`` there (a run that stopped at a smaller
budget is resumed when a larger one is asked for). A cell with no run folder here (``runs/`` is not committed)
whose rows are in the committed ``curves.csv`` counts as done, as in ``lmag experiment run``: on a fresh clone
the benchmark prints the committed medians without training, and deleting a cell's rows trains it again.

Writes ``results/learning_curves/curves.csv`` (one row per greedy evaluation), ``references.csv``, ``summary.csv`` and
``figure2.png`` (return vs minutes, with the baseline and the best-schedule reference as lines), and prints,
per agent and site, the median minutes and seasons to beat the baseline and to reach 90 % of the reference.

    python benchmarks/learning_curves.py                       # every cell, default budgets
    python benchmarks/learning_curves.py --only mlp --sites florida-1982 --budget-scale 0.5
    python benchmarks/learning_curves.py --only lm --seeds 1    # one lane of two on a 2-core machine
    python benchmarks/learning_curves.py --fresh                # measure every cell again with this code
    python benchmarks/learning_curves.py --rows-from GRID florida-1982__RF1__seed0 \
        --keep-replaced NAME                         # a grid cell's curve as the benchmark's rows

``--rows-from GRID CELL`` takes a grid cell that ran what the benchmark runs (its config equal to the
benchmark's but for the grid's ``extra`` labels, within the benchmark's budget) as that agent, site and seed's
rows: its greedy curve from ``results/experiments/GRID_curves.csv``, cut where the benchmark would have stopped
it (the first evaluation at 90 % of the reference, or the season budget). The rows it replaces go to
``results/recipe_search/KEEP/curves.csv``; then the summary and figure are written as with ``--no-train``.
"""

from __future__ import annotations

import argparse
import json
import os
import statistics
import subprocess
import time
from pathlib import Path

import pandas as pd

from lmag_core.agents.dqn import DQNConfig
from lmag_core.env.baselines import make_baseline
from lmag_core.env.sites import get_site
from lmag_core.errors import ConfigError
from lmag_core.evaluation import evaluate
from lmag_core.grid.spec import load_grid
from lmag_core.policies.schedule import load_schedule
from lmag_core.report import short_commit
from lmag_core.results import learning_curves, run_curve
from lmag_core.training import runs
from lmag_core.training.loop import train

ROOT = Path(__file__).resolve().parents[1]
RUNS = ROOT / "runs" / "learning_curves"
RESULTS = ROOT / "results" / "learning_curves"  # what lmag_core.results.learning_curves reads
EXPERIMENTS = ROOT / "results" / "experiments"
REPLACED = ROOT / "results" / "recipe_search"  # --keep-replaced NAME: rows a grid's curve replaced, in NAME/
REWARD = "RF1"
FRACTION = 0.9  # a run stops at this share of the best-schedule return
SITES = ("florida-1982", "zaragoza-1995")
# the shipped best schedules' own returns (lmag_core/policies/schedules, fixed weather): the targets' reference
BEST_SCHEDULE = {site: load_schedule(f"schedule:{site}/{REWARD}").outcome.season_return for site in SITES}
# agent -> (seeds per site, budget in training seasons); the LM agent reads compact text with frozen MiniLM.
AGENTS = {"mlp": ({"florida-1982": 3, "zaragoza-1995": 1}, 500), "lm": ({"florida-1982": 3, "zaragoza-1995": 1}, 650)}


def baseline_return(site: str) -> float:
    name = get_site(site).baseline
    return float(evaluate(make_baseline(name), site=site, reward=REWARD).summary.loc["mean", "return"])


def benchmark_config(agent: str, site: str, seed: int) -> DQNConfig:
    """What the benchmark trains for one cell: the lab recipe on two environment workers, one torch thread."""
    return DQNConfig.for_agent(agent, "lab", site=site, reward=REWARD, seed=seed, n_envs=2, episodes=AGENTS[agent][1],
                               checkpoint_every=10, torch_threads=1)


def run_cell(agent: str, site: str, seed: int, budget: int, target: float, max_minutes: float | None = None) -> Path:
    """Train (or resume) one cell until it reaches ``target`` or has played ``budget`` seasons (or, with
    ``max_minutes``, spent that much time); returns its run folder."""
    run_dir = RUNS / f"{site}__{agent}__{seed}"
    done = json.loads((run_dir / "done.json").read_text()) if (run_dir / "done.json").is_file() else None
    if done and (done["stopped"] == "target" or done.get("budget_seasons", 0) >= budget):
        return run_dir  # finished: at the target, or at a budget at least this large
    reason = {"stopped": "budget", "budget_seasons": budget}
    if runs.is_run_folder(run_dir) and any(r["return"] >= target for r in runs.read_log(run_dir, runs.EVAL_LOG)):
        reason["stopped"] = "target"  # got there before it was interrupted: done
        runs.write_atomic(run_dir / "done.json", json.dumps(reason) + "\n")
        return run_dir

    def stop(event: str, row: dict) -> bool:
        if event == "evaluation" and row["return"] >= target:
            reason["stopped"] = "target"
            return True
        if max_minutes is not None and row["elapsed_s"] >= 60 * max_minutes:
            reason["stopped"] = "minutes"
            return True
        return False

    if runs.is_run_folder(run_dir):
        train(resume=run_dir, episodes=budget, progress=False, callback=stop)
    else:
        train(benchmark_config(agent, site, seed).replace(episodes=budget), run_dir, progress=False, callback=stop)
    runs.write_atomic(run_dir / "done.json", json.dumps(reason) + "\n")
    return run_dir


def cut_at(curve: pd.DataFrame, target: float) -> pd.DataFrame:
    """The curve up to its first evaluation at ``target``: where the benchmark stops a run (an evaluation comes
    back a few seasons after it was asked for, and the run stops then)."""
    reached = curve.index[curve["return"] >= target]
    return curve.loc[: reached[0]] if len(reached) else curve


def take_rows(grid_name: str, cell_id: str, keep: str, target: float) -> str:
    """Make grid cell ``cell_id``'s greedy curve the benchmark's rows of its agent, site and seed (see the module
    docstring); the replaced rows are appended to ``results/recipe_search/<keep>/curves.csv``. Returns a line
    saying what was taken, and at which commit the grid cell ran."""
    grid = load_grid(grid_name)
    cell = grid.cell(cell_id)
    agent, site, seed = cell.config.agent, cell.config.site, cell.config.seed
    seeds, budget = AGENTS.get(agent, ({}, 0.0))
    if seed not in range(seeds.get(site, 0)):
        raise SystemExit(f"cell {cell_id} is {agent} on {site} seed {seed}, which is not a benchmark cell")
    wanted, got = benchmark_config(agent, site, seed).to_dict(), cell.config.to_dict()
    differ = sorted(k for k in wanted if k not in ("extra", "episodes") and got.get(k) != wanted[k])
    if differ:
        raise SystemExit(f"cell {cell_id} does not train what the benchmark trains ({', '.join(differ)} differ): "
                         "its curve cannot stand for the benchmark's")
    if runs.is_run_folder(RUNS / f"{site}__{agent}__{seed}"):
        raise SystemExit(f"{RUNS / f'{site}__{agent}__{seed}'} exists and its run gives that cell's rows: "
                         "move it away first")
    table = EXPERIMENTS / f"{grid.name}_curves.csv"
    curve = pd.read_csv(table) if table.is_file() else pd.DataFrame(columns=["cell", "curve"])
    curve = curve[(curve["cell"] == cell_id) & (curve["curve"] == "greedy")].drop(columns=["cell", "curve"])
    if curve.empty:
        raise SystemExit(f"{table} has no greedy curve of cell {cell_id}: run `lmag experiment table {grid.name}`")
    reached = curve.index[curve["return"] >= target]
    curve = cut_at(curve, target)
    if not len(reached) and cell.config.episodes < budget:
        raise SystemExit(f"cell {cell_id} ran {cell.config.episodes} seasons without reaching {target:.1f}; the "
                         f"benchmark's budget is {budget} seasons")
    curve = curve[curve["seasons"] <= budget]
    results = pd.read_csv(EXPERIMENTS / f"{grid.name}.csv")  # read before anything is written
    commit = str(results.loc[results["cell"] == cell_id, "commit"].iloc[0])
    recorded = pd.read_csv(RESULTS / "curves.csv")
    mine = (recorded["agent"] == agent) & (recorded["site"] == site) & (recorded["seed"] == seed)
    kept = REPLACED / keep / "curves.csv"
    kept.parent.mkdir(parents=True, exist_ok=True)
    old = pd.concat([pd.read_csv(kept), recorded[mine]]) if kept.is_file() else recorded[mine]
    old.drop_duplicates().to_csv(kept, index=False)
    at = int(mine.to_numpy().argmax()) if mine.any() else len(recorded)  # in the replaced rows' place
    rest = recorded[~mine]
    pd.concat([rest[rest.index < at], curve[list(recorded.columns)], rest[rest.index > at]]).to_csv(
        RESULTS / "curves.csv", index=False)
    diff = subprocess.run(["git", "diff", "--name-only", commit, "--", "lmag_core"], cwd=ROOT, capture_output=True,
                          text=True)
    changed = diff.stdout.split() if diff.returncode == 0 else [f"unknown (git diff: {diff.stderr.strip()[:80]})"]
    return (f"{agent} {site} seed {seed}: {len(curve)} rows from {grid.name} {cell_id} (trained at {short_commit(commit)}; "
            f"changed since: {', '.join(changed) or 'nothing in lmag_core'}); the {int(mine.sum())} rows replaced are in "
            f"{kept.relative_to(ROOT)}")


def first(curve: pd.DataFrame, threshold: float) -> tuple[float, float]:
    """Minutes and seasons at the first greedy evaluation at or above ``threshold`` (NaN if never)."""
    hit = curve[curve["return"] >= threshold]
    if hit.empty:
        return float("nan"), float("nan")
    return float(hit["minutes"].iloc[0]), float(hit["seasons"].iloc[0])


def summary_row(curve: pd.DataFrame, agent: str, site: str, seed: int, reference: dict) -> dict:
    """Best return, length, and the first minutes and seasons at the baseline and at 90 % of one run's curve."""
    target = FRACTION * reference["best_schedule"]
    beat, near = first(curve, reference["baseline"]), first(curve, target)
    return {"agent": agent, "site": site, "seed": seed, "baseline": reference["baseline"], "target": target,
            "best_return": float(curve["return"].max()), "minutes_run": float(curve["minutes"].iloc[-1]),
            "seasons_run": int(curve["seasons"].iloc[-1]), "minutes_to_beat_baseline": beat[0],
            "seasons_to_beat_baseline": beat[1], "minutes_to_90pct": near[0], "seasons_to_90pct": near[1]}


def main() -> None:
    p = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    p.add_argument("--only", choices=list(AGENTS), help="one agent only")
    p.add_argument("--sites", nargs="+", default=list(BEST_SCHEDULE), choices=list(BEST_SCHEDULE))
    p.add_argument("--seeds", nargs="+", type=int, help="these seeds only (two sittings can share the machine)")
    p.add_argument("--budget-scale", type=float, default=1.0, help="multiply every season budget (default 1)")
    p.add_argument("--max-minutes", type=float, help="also stop a run after this many training minutes")
    p.add_argument("--no-train", action="store_true", help="only summarise the runs there are")
    p.add_argument("--fresh", action="store_true", help="train the chosen cells even where curves.csv has their rows "
                   "(the new rows replace them)")
    p.add_argument("--rows-from", nargs=2, metavar=("GRID", "CELL"),
                   help="take a grid cell's curve as its agent, site and seed's rows, then summarise (no training)")
    p.add_argument("--keep-replaced", metavar="NAME", help="with --rows-from: keep the replaced rows in "
                   "results/recipe_search/NAME/")
    args = p.parse_args()
    if (args.rows_from is None) != (args.keep_replaced is None):
        p.error("--rows-from and --keep-replaced go together")
    os.environ.setdefault("HF_HUB_OFFLINE", "1")
    RESULTS.mkdir(parents=True, exist_ok=True)
    # A cell with no run folder here (a fresh clone: runs/ is not committed) but with rows in the committed
    # curves.csv counts as done, as `lmag experiment run` treats its recorded cells: deleting its rows trains it
    # again. The files are rewritten for every cell, so a run of some cells keeps the others' rows.
    references = {site: {"baseline": baseline_return(site), "best_schedule": BEST_SCHEDULE[site]}
                  for site in BEST_SCHEDULE}
    if args.rows_from:
        grid, cell = args.rows_from
        try:
            site = load_grid(grid).cell(cell).config.site
        except ConfigError as err:
            raise SystemExit(str(err)) from None
        print(take_rows(grid, cell, args.keep_replaced, FRACTION * references[site]["best_schedule"]), flush=True)
        args.no_train = True
    recorded = learning_curves(results=ROOT / "results")[0]
    pd.DataFrame([{"site": site, "reward": REWARD, "baseline": get_site(site).baseline,
                   "baseline_return": ref["baseline"], "best_schedule_return": ref["best_schedule"]}
                  for site, ref in references.items()]).to_csv(RESULTS / "references.csv", index=False)
    curves, rows, kept = [], [], []
    for agent, (seeds, budget) in AGENTS.items():
        for site in BEST_SCHEDULE:
            target = FRACTION * references[site]["best_schedule"]
            for seed in range(seeds[site]):
                chosen = ((args.only is None or agent == args.only) and site in args.sites
                          and (args.seeds is None or seed in args.seeds))
                run_dir = RUNS / f"{site}__{agent}__{seed}"
                committed = recorded[(recorded["agent"] == agent) & (recorded["site"] == site)
                                     & (recorded["seed"] == seed)]
                if runs.is_run_folder(run_dir) or committed.empty or (chosen and args.fresh):
                    if chosen and not args.no_train:
                        start = time.time()
                        run_cell(agent, site, seed, round(budget * args.budget_scale), target, args.max_minutes)
                        print(f"{site} {agent} seed {seed}: {time.time() - start:.0f} s this sitting", flush=True)
                    curve = run_curve(run_dir) if runs.is_run_folder(run_dir) else None
                    if curve is None or curve.empty or (curve["curve"] != "greedy").any():
                        continue  # not started, or no greedy evaluation yet
                    curve = cut_at(curve.drop(columns="curve"), target)
                else:
                    curve = committed
                    kept += [f"{site} {agent} seed {seed}"] if chosen else []
                curves.append(curve)
                rows.append(summary_row(curve, agent, site, seed, references[site]))
    if kept:
        print(f"done as recorded in {RESULTS.relative_to(ROOT)}/curves.csv (no run folder here; delete a cell's "
              f"rows to train it again): {', '.join(kept)}")
    if not rows:
        print("no runs yet")
        return
    pd.concat(curves).to_csv(RESULTS / "curves.csv", index=False)
    summary = pd.DataFrame(rows)
    summary.to_csv(RESULTS / "summary.csv", index=False)
    print(summary.to_string(index=False))
    for (agent, site), group in summary.groupby(["agent", "site"], sort=False):
        def median(column: str, group: pd.DataFrame = group) -> float:  # never got there: infinitely late
            return statistics.median(v if v == v else float("inf") for v in group[column])

        print(f"{agent} {site}: median minutes to beat the baseline {median('minutes_to_beat_baseline'):.1f}, "
              f"to 90% of the best schedule {median('minutes_to_90pct'):.1f}; median seasons "
              f"{median('seasons_to_beat_baseline'):.0f} / {median('seasons_to_90pct'):.0f} "
              f"(best greedy return: median {group['best_return'].median():.1f}, highest {group['best_return'].max():.1f}; "
              f"over {len(group)} seeds)")
    plot(pd.concat(curves), references)


def plot(curves: pd.DataFrame, references: dict) -> None:
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    sites = list(references)
    # against minutes (what a lab waits) and against seasons (what a busy machine does not change)
    fig, axes = plt.subplots(2, len(sites), figsize=(6 * len(sites), 8.4), squeeze=False)
    for row, (x, xlabel) in enumerate([("minutes", "training minutes (2 workers, 2-core CPU)"),
                                       ("seasons", "training seasons")]):
        for ax, site in zip(axes[row], sites, strict=True):
            for (agent, seed), curve in curves[curves["site"] == site].groupby(["agent", "seed"]):
                ax.plot(curve[x], curve["return"].clip(lower=-500), label=f"{agent} seed {seed}",
                        color={"mlp": "tab:blue", "lm": "tab:red"}[agent], alpha=0.6 + 0.2 * (seed == 0))
            ax.axhline(references[site]["baseline"], color="gray", ls="--", label=f"{get_site(site).baseline}")
            ax.axhline(references[site]["best_schedule"], color="black", ls=":", label="best schedule (shipped)")
            ax.axhline(FRACTION * references[site]["best_schedule"], color="black", ls="-", lw=0.5, label="90%")
            ax.set(title=f"{site}, {REWARD}, greedy", xlabel=xlabel, ylabel="return ($/ha; below -500 clipped)")
            ax.legend(fontsize=7)
    fig.tight_layout()
    fig.savefig(RESULTS / "figure2.png", dpi=110)


if __name__ == "__main__":
    main()
