"""Environment throughput: env steps/s and DSSAT runs per episode, beside the naive emulation.

The naive emulation is what stepping a model that cannot pause costs without care: every day it
re-runs the whole season (to maturity) with the management so far, DSSAT's standard output files and
DSSAT's stock standard data (no trimmed tables), through the same runner and parser.
Both are measured in this one run, on the same action sequences, episode by episode (ours, then the
naive replay of the same schedule). Cost is measured two ways:

* CPU seconds: this process, its finished DSSAT children (``os.times``) and the live DSSAT batch
  processes of our environments (``/proc/<pid>/stat``): the work done.
* wall seconds. The targets are checked on both: these shared virtual machines move either by
  +-15% between identical episodes.

Each ratio is the median over episodes of ours / naive for that episode. A single full-season DSSAT
run is the floor.

    python benchmarks/env_throughput.py [--site florida-1982] [--episodes 3]
Targets (issue 3): guideline <= 1/5 of naive; random actions <= 1/2 of naive.
"""

from __future__ import annotations

import argparse
import dataclasses
import os
import statistics
import time

import numpy as np

from lmag_core import DSSATMaizeEnv, make_baseline
from lmag_core.dssat import batch
from lmag_core.dssat.filex import Management, write_filex
from lmag_core.dssat.runner import DSSATRunner

TARGETS = {"florida-guideline": 1 / 5, "random": 1 / 2}


class Clock:
    """Wall and CPU seconds (this process, its waited-for children, live DSSAT servers) since construction."""

    def __init__(self) -> None:
        self.wall, self.cpu = time.perf_counter(), self._cpu()

    @staticmethod
    def _cpu() -> float:
        t = os.times()
        live = 0
        for proc in list(batch._LIVE):  # batch servers run all season: not yet in children's times
            try:
                fields = open(f"/proc/{proc.pid}/stat").read().rsplit(")", 1)[1].split()
                live += int(fields[11]) + int(fields[12])  # utime, stime (clock ticks)
            except (OSError, IndexError, ValueError):
                pass
        return t.user + t.system + t.children_user + t.children_system + live / os.sysconf("SC_CLK_TCK")

    def read(self) -> tuple[float, float]:
        return time.perf_counter() - self.wall, self._cpu() - self.cpu


def ours(env, choose, seed):
    obs, info = env.reset(seed=seed)
    runs0, steps, applied = env.dssat_runs, 0, []
    clock = Clock()
    done = False
    while not done:
        obs, _, done, _, info = env.step(choose(obs))
        applied.append((env.current_date, info["n_kg_ha"], info["irrigation_mm"]))
        steps += 1
    return (*clock.read(), env.dssat_runs - runs0, steps, applied)


def naive(env, applied):
    """Re-run the whole season every day with the schedule so far (standard outputs, stock files)."""
    setup = env.simulator.setup
    controls = dataclasses.replace(setup.controls, outputs="standard")
    m = Management()
    with DSSATRunner(setup.inputs) as runner:
        clock = Clock()
        for date, n, w in applied:
            if n:
                m.fertilizer[date] = n
            if w:
                m.irrigation[date] = w
            filex = write_filex(setup.experiment, setup.treatment, m, controls)
            runner.run(filex, controls.start)
        return (*clock.read(), len(applied))


def make_policy(policy: str, env_kw: dict):
    if policy == "random":
        env = DSSATMaizeEnv(**env_kw)
        rng = np.random.default_rng(0)
        return env, (lambda obs: int(rng.integers(25))), None
    env = DSSATMaizeEnv(**env_kw, action_format="dict")
    base = make_baseline(policy)
    return env, (lambda obs: base.decide(obs).env_action()), base


def main():
    p = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    p.add_argument("--site", default="florida-1982")
    p.add_argument("--weather", default=None)
    p.add_argument("--episodes", type=int, default=3)
    args = p.parse_args()
    print(f"site {args.site}, {args.episodes} episode(s) per policy; seconds per episode (CPU / wall)\n")
    print(
        f"{'policy':<18}{'lookahead':<10}{'steps/s':>8}{'runs/ep':>8}{'cpu s':>7}{'wall s':>7}"
        f"{'naive cpu':>10}{'naive wall':>11}{'ratio cpu':>10}{'ratio wall':>11}"
    )
    verdicts = {}
    for policy in ("random", "florida-guideline", "null"):
        naive_means = None
        for lookahead in ("adaptive", "next-day", "maturity"):
            env, choose, base = make_policy(policy, dict(site=args.site, weather=args.weather, lookahead=lookahead))
            cpu, wall, runs, steps, naive_cpu, naive_wall = [], [], [], 0, [], []
            for ep in range(args.episodes):
                if base is not None:
                    base.reset()
                w, c, r, s, applied = ours(env, choose, seed=ep)
                wall.append(w)
                cpu.append(c)
                runs.append(r)
                steps += s
                if lookahead == "adaptive":  # the naive cost does not depend on our lookahead
                    nw, nc, _ = naive(env, applied)
                    naive_wall.append(nw)
                    naive_cpu.append(nc)
            env.close()
            if lookahead == "adaptive":
                ratio_cpu = statistics.median(c / n for c, n in zip(cpu, naive_cpu, strict=True))
                ratio_wall = statistics.median(w / n for w, n in zip(wall, naive_wall, strict=True))
                naive_means = float(np.mean(naive_cpu)), float(np.mean(naive_wall))
                if policy in TARGETS:
                    verdicts[policy] = (ratio_cpu, ratio_wall)
            else:  # against the naive episodes measured for this policy above
                ratio_cpu, ratio_wall = np.mean(cpu) / naive_means[0], np.mean(wall) / naive_means[1]
            print(
                f"{policy:<18}{lookahead:<10}{steps / sum(wall):>8.1f}{np.mean(runs):>8.1f}{np.mean(cpu):>7.2f}"
                f"{np.mean(wall):>7.2f}{naive_means[0]:>10.2f}{naive_means[1]:>11.2f}{ratio_cpu:>10.3f}"
                f"{ratio_wall:>11.3f}",
                flush=True,
            )
    env = DSSATMaizeEnv(site=args.site, weather=args.weather)
    env.reset(seed=0)
    clock = Clock()
    for _ in range(10):
        env.simulator.run(Management(), None)
    floor_wall, floor_cpu = clock.read()
    env.close()
    print(
        f"\nfloor: one full-season DSSAT run of the environment (write, run, parse) = {floor_cpu * 100:.1f} ms CPU, "
        f"{floor_wall * 100:.1f} ms wall"
    )
    for policy, target in TARGETS.items():
        ratio_cpu, ratio_wall = verdicts[policy]
        verdict = "meets" if max(ratio_cpu, ratio_wall) <= target else "MISSES"
        print(
            f"{policy} (adaptive): ours/naive = {ratio_cpu:.3f} CPU, {ratio_wall:.3f} wall "
            f"(target <= {target:.2f}) -> {verdict}"
        )


if __name__ == "__main__":
    main()
