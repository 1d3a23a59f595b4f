"""Environment throughput: env steps/s and DSSAT runs per episode, beside the naive emulation.

The naive emulation is what stepping a model that cannot pause costs without care: every day it
re-runs the whole season (to maturity) with the management so far, DSSAT's standard output files and
DSSAT's stock standard data (no trimmed CO2 table), through the same runner and parser.
Both are measured in this one run, on the same action sequences; the ratio is per-episode wall time
ours / naive. A single full-season DSSAT run is the floor.

    python benchmarks/env_throughput.py [--site florida-1982] [--episodes 2]
Targets (issue 3): guideline ≤ 1/5 of naive; random actions ≤ 1/2 of naive.
"""

from __future__ import annotations

import argparse
import dataclasses
import time

import numpy as np

from lmag_core import DSSATMaizeEnv, make_baseline
from lmag_core.dssat.filex import Management, write_filex
from lmag_core.dssat.runner import DSSATRunner


def ours(env, choose, seed):
    obs, info = env.reset(seed=seed)
    t0, runs0, steps, applied = time.perf_counter(), env.dssat_runs, 0, []
    done = False
    while not done:
        obs, _, done, _, info = env.step(choose(obs))
        applied.append((env.current_date, info["n_kg_ha"], info["irrigation_mm"]))
        steps += 1
    return time.perf_counter() - t0, env.dssat_runs - runs0, steps, applied


def naive(env, applied):
    """Re-run the whole season every day with the schedule so far (standard outputs, no cache)."""
    setup = env._setup
    controls = dataclasses.replace(setup.controls, outputs="standard")
    m = Management()
    with DSSATRunner(setup.inputs) as runner:
        t0 = time.perf_counter()
        for date, n, w in applied:
            if n:
                m.fertilizer[date] = n
            if w:
                m.irrigation[date] = w
            filex = write_filex(setup.experiment, setup.treatment, m, controls)
            runner.run(filex, controls.start)
        return time.perf_counter() - t0, len(applied)


def main():
    p = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    p.add_argument("--site", default="florida-1982")
    p.add_argument("--weather", default=None)
    p.add_argument("--episodes", type=int, default=3)
    args = p.parse_args()
    print(f"site {args.site}, {args.episodes} episode(s) per policy, seconds per episode\n")
    print(f"{'policy':<18}{'lookahead':<11}{'steps/s':>9}{'runs/ep':>9}{'s/ep':>8}{'naive s/ep':>12}{'naive runs':>11}{'ratio':>8}")
    rows = []
    for policy in ("random", "florida-guideline", "null"):
        for lookahead in ("adaptive", "next-day", "maturity"):
            env_kw = dict(site=args.site, weather=args.weather, lookahead=lookahead)
            if policy == "random":
                env = DSSATMaizeEnv(**env_kw)
                rng = np.random.default_rng(0)
                choose = lambda obs, rng=rng: int(rng.integers(25))  # noqa: E731
            else:
                env = DSSATMaizeEnv(**env_kw, action_format="dict")
                base = make_baseline(policy)
                base.reset()
                choose = base.act
            t_ours, t_naive, runs, nruns, steps = [], [], [], [], 0
            for ep in range(args.episodes):
                if policy != "random":
                    base.reset()
                t, r, s, applied = ours(env, choose, seed=ep)
                tn, rn = naive(env, applied) if lookahead == "adaptive" or not rows else (np.nan, 0)
                t_ours.append(t)
                runs.append(r)
                t_naive.append(tn)
                nruns.append(rn)
                steps += s
            env.close()
            to, tn = float(np.mean(t_ours)), float(np.mean(t_naive))
            if np.isnan(tn):
                tn = next(x[4] for x in rows if x[0] == policy)
            rows.append((policy, lookahead, to, np.mean(runs), tn, np.mean(nruns)))
            print(f"{policy:<18}{lookahead:<11}{steps / sum(t_ours):>9.1f}{np.mean(runs):>9.1f}{to:>8.2f}"
                  f"{tn:>12.2f}{np.mean(nruns):>11.0f}{to / tn:>8.3f}")
    env = DSSATMaizeEnv(site=args.site, weather=args.weather)
    env.reset(seed=0)
    t0 = time.perf_counter()
    for _ in range(10):
        env._run(Management(), None)
    floor = (time.perf_counter() - t0) / 10
    env.close()
    print(f"\nfloor: one full-season DSSAT run (write, run, parse) = {floor * 1000:.1f} ms")
    for policy, target in (("florida-guideline", 1 / 5), ("random", 1 / 2)):
        r = next(x for x in rows if x[0] == policy and x[1] == "adaptive")
        verdict = "meets" if r[2] / r[4] <= target else "MISSES"
        print(f"{policy}: ours/naive = {r[2] / r[4]:.3f} (target <= {target:.2f}) -> {verdict}")


if __name__ == "__main__":
    main()
