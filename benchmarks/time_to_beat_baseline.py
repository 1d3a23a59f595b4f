"""Time for a DQN agent to beat a baseline: train until the greedy return exceeds the baseline's.

Greedy evaluation every ``--eval-every`` episodes (florida-1982 has fixed weather, so one season suffices);
stops at the first evaluation above the baseline or after ``--max-minutes``. Prints one JSON summary.

    python benchmarks/time_to_beat_baseline.py --agent mlp --n-envs 2 --max-minutes 30 --out runs/ttb-mlp
    python benchmarks/time_to_beat_baseline.py --agent lm --mode frozen --max-minutes 60 --out runs/ttb-lm

Departures from the paper's defaults are flags (``--set key=value``), recorded in the run's config.json.
"""

from __future__ import annotations

import argparse
import json
import time

from lmag_core.agents.dqn import DQNConfig
from lmag_core.env.baselines import make_baseline
from lmag_core.evaluation import evaluate
from lmag_core.training.loop import EVAL_LOG, read_log, train


def main() -> None:
    p = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    p.add_argument("--agent", default="mlp", choices=["mlp", "lm"])
    p.add_argument("--mode", default="frozen", choices=["full", "top-k", "frozen"], help="LM mode")
    p.add_argument("--site", default="florida-1982")
    p.add_argument("--reward", default="RF1")
    p.add_argument("--baseline", default=None, help="baseline to beat (default: the site's)")
    p.add_argument("--target", type=float, default=None, help="return to beat (default: the baseline's, measured)")
    p.add_argument("--eval-every", type=int, default=10)
    p.add_argument("--max-minutes", type=float, default=30.0)
    p.add_argument("--n-envs", type=int, default=2)
    p.add_argument("--seed", type=int, default=0)
    p.add_argument("--set", action="append", default=[], metavar="KEY=VALUE", help="DQNConfig overrides (JSON values)")
    p.add_argument("--out", required=True)
    args = p.parse_args()

    target = args.target
    if target is None:
        from lmag_core.env.sites import get_site

        name = args.baseline or get_site(args.site).baseline
        target = float(evaluate(make_baseline(name), site=args.site, reward=args.reward).summary.loc["mean", "return"])
    overrides = {k: json.loads(v) for k, v in (item.split("=", 1) for item in args.set)}
    config = DQNConfig.for_agent(args.agent, site=args.site, reward=args.reward, lm={"mode": args.mode},
                                 episodes=1_000_000, n_envs=args.n_envs, seed=args.seed, eval_every=args.eval_every,
                                 checkpoint_every=50, **overrides)
    start = time.time()
    best = {"return": -float("inf")}

    def callback(event: str, row: dict) -> bool:
        if event == "evaluation":
            if row["return"] > best["return"]:
                best.update(row)
            print(json.dumps({"episodes": row["episodes_done"], "greedy_return": round(row["return"], 1),
                              "n_kg_ha": row["n_kg_ha"], "irrigation_mm": row["irrigation_mm"],
                              "minutes": round((time.time() - start) / 60, 2)}), flush=True)
            return row["return"] > target
        return time.time() - start > 60 * args.max_minutes

    run = train(config, args.out, progress=False, callback=callback)
    evals = read_log(run / EVAL_LOG)
    beaten = next((r for r in evals if r["return"] > target), None)
    print(json.dumps({
        "run": str(run), "agent": args.agent if args.agent == "mlp" else f"lm-{args.mode}", "target": target,
        "beaten": beaten is not None, "minutes_to_beat": None if beaten is None else round(beaten["elapsed_s"] / 60, 2),
        "episodes_to_beat": None if beaten is None else beaten["episodes_done"],
        "best_greedy_return": best["return"], "best_at_episodes": best.get("episodes_done"),
        "wall_minutes": round((time.time() - start) / 60, 2), "overrides": overrides,
    }, indent=2))


if __name__ == "__main__":
    main()
