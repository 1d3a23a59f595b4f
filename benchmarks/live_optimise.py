"""The live best schedule (``lmag_core.policies.best_schedule``) against a cold 1,000-evaluation search, same weights.

Seeded random reward weights on florida-1982 and zaragoza-1995. Two phases, so that the untimed part can run
any time and the timed part alone:

    python benchmarks/live_optimise.py --phase cold    # 1,000 evaluations from nothing per (site, weights):
                                                       # counts, not seconds; writes results/live_optimise_cold.json
    python benchmarks/live_optimise.py --phase live    # timed (run it on a machine doing nothing else): the live
                                                       # search at a 60 s budget; writes results/live_optimise.csv

The live phase stops a vector once its best passes 98 % of the cold return (the best so far only grows, so
its return at 60 s is then at least that; ``--full`` runs every vector the whole budget). The CSV has one row
per (site, weights): ``live_s`` the seconds the live search ran, ``s_to_98`` the seconds it needed to reach
98 % of ``cold_return`` (empty: never), ``ratio`` = live_return / cold_return. Targets (issue 40): a median
``s_to_98`` of at most 30 s and no ``ratio`` below 0.95.
"""

from __future__ import annotations

import argparse
import csv
import json
import os
import statistics
import time
from pathlib import Path

import numpy as np

from lmag_core.policies.best_schedule import clear_cache, find_best_schedule
from lmag_core.policies.schedule_search import optimise
from lmag_core.report import full_commit

SITES = ("florida-1982", "zaragoza-1995")
# the weights' ranges: around the presets' prices (rewards.PRESETS), w1 high enough for a season to pay
RANGES = {"w1": (0.12, 0.25), "w2": (0.2, 2.0), "w3": (0.2, 2.0), "w4": (0.0, 5.0)}
COLD_BUDGET = 1000
TARGET, FLOOR = 0.98, 0.95
RESULTS = Path("results")
COLD_FILE, CSV_FILE = RESULTS / "live_optimise_cold.json", RESULTS / "live_optimise.csv"


def weight_vectors(n: int, seed: int) -> list[str]:
    """``n`` reward weights 'w1,w2,w3,w4' drawn uniformly in ``RANGES``, rounded to 3 decimals."""
    rng = np.random.default_rng(seed)
    return [",".join(f"{rng.uniform(*RANGES[w]):.3f}" for w in RANGES) for _ in range(n)]


def cases(n: int, seed: int) -> list[tuple[str, str]]:
    return [(site, weights) for weights in weight_vectors(n, seed) for site in SITES]


def cold_phase(args) -> None:
    """The cold searches (seed 0, no start), kept in COLD_FILE after each, so a stopped phase resumes."""
    done = json.loads(COLD_FILE.read_text()) if COLD_FILE.exists() else {"searches": {}}
    for site, weights in cases(args.vectors, args.seed):
        key = f"{site} {weights}"
        if key in done["searches"]:
            continue
        started = time.perf_counter()
        found = optimise(site, weights, COLD_BUDGET, seed=0, progress=None)
        done["searches"][key] = {"site": site, "weights": weights, "cold_return": found.schedule.outcome.season_return,
                                 "cold_s": round(time.perf_counter() - started, 1),
                                 "cold_evaluations": found.schedule.search.evaluations,
                                 "schedule": found.schedule.describe()}
        done["commit"] = full_commit()
        tmp = COLD_FILE.with_suffix(".tmp")
        tmp.write_text(json.dumps(done, indent=1) + "\n")
        os.replace(tmp, COLD_FILE)
        print(f"cold {key}: {found.schedule.outcome.season_return:.1f} in {done['searches'][key]['cold_s']} s",
              flush=True)


def live_phase(args) -> list[dict]:
    """The timed live searches against the cold returns; writes CSV_FILE (or ``--out``)."""
    if not COLD_FILE.exists():
        raise SystemExit(f"{COLD_FILE} is missing: run --phase cold first")
    cold = json.loads(COLD_FILE.read_text())["searches"]
    rows = []
    for site, weights in cases(args.vectors, args.seed)[:args.limit]:
        key = f"{site} {weights}"
        if key not in cold:
            raise SystemExit(f"no cold search of {key} in {COLD_FILE}: run --phase cold first")
        target = TARGET * cold[key]["cold_return"]
        clear_cache()  # every vector from the shipped schedules alone
        result = find_best_schedule(site, weights, time_budget_s=args.budget_s,
                                    progress=None if args.full else (lambda n, best, target=target: best >= target))
        reached = result.seconds_to(target)
        rows.append({"site": site, "weights": weights, "live_s": round(result.wall_s, 2),
                     "live_return": round(result.season_return, 1), "cold_return": cold[key]["cold_return"],
                     "ratio": round(result.season_return / cold[key]["cold_return"], 4),
                     "s_to_98": "" if reached is None else round(reached, 2),
                     "stopped_at_98": result.cancelled, "live_evaluations": result.evaluations,
                     "cold_s": cold[key]["cold_s"], "cold_evaluations": cold[key]["cold_evaluations"]})
        print(json.dumps(rows[-1]), flush=True)
    out = Path(args.out or CSV_FILE)
    out.parent.mkdir(parents=True, exist_ok=True)
    with out.open("w", newline="") as f:
        writer = csv.DictWriter(f, fieldnames=list(rows[0]))
        writer.writeheader()
        writer.writerows(rows)
    reached = [r["s_to_98"] for r in rows]
    median = statistics.median(float("inf") if s == "" else s for s in reached)
    worst = min(r["ratio"] for r in rows)
    print(f"wrote {out}: {len(rows)} searches; median {median:.1f} s to 98 % of cold (target <= 30), "
          f"worst ratio {worst:.3f} (target >= {FLOOR}); commit {full_commit()}")
    return rows


def main() -> None:
    p = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    p.add_argument("--phase", choices=["cold", "live"], required=True)
    p.add_argument("--vectors", type=int, default=10, help="random weight vectors, each on both sites (default 10)")
    p.add_argument("--seed", type=int, default=0, help="seed of the weight vectors (default 0)")
    p.add_argument("--budget-s", type=float, default=60.0, help="the live search's time budget (default 60)")
    p.add_argument("--full", action="store_true", help="run every live search its whole budget")
    p.add_argument("--limit", type=int, default=None, help="live phase: only the first LIMIT searches (a check)")
    p.add_argument("--out", default=None, help=f"live phase: the CSV (default {CSV_FILE})")
    args = p.parse_args()
    cold_phase(args) if args.phase == "cold" else live_phase(args)


if __name__ == "__main__":
    main()
