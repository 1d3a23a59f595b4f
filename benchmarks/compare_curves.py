"""Two sets of learning curves, run by run: the greedy return's median, lower quartile and worst per window of seasons.

A recipe change is judged on the whole curve, not only on its best evaluation (which one lucky greedy season
can set): this prints, for every run (agent, site, seed) the two ``curves.csv`` files share, the median, 25th
percentile and minimum of the greedy return, and the median N and irrigation, over windows of training seasons.

    python benchmarks/compare_curves.py results/recipe_search/learning_curves_demos_only/curves.csv \\
        results/learning_curves/curves.csv
"""

from __future__ import annotations

import argparse

import pandas as pd


def window_stats(curve: pd.DataFrame, low: int, high: int) -> str:
    part = curve[(curve["seasons"] > low) & (curve["seasons"] <= high)]
    if part.empty:
        return "-"
    ret = part["return"]
    return (f"median {ret.median():6.0f}  q25 {ret.quantile(0.25):6.0f}  min {ret.min():6.0f}  "
            f"N {part['n_kg_ha'].median():4.0f}  W {part['irrigation_mm'].median():4.0f}  ({len(part)})")


def main() -> None:
    p = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    p.add_argument("before", help="curves.csv of the earlier recipe")
    p.add_argument("after", help="curves.csv of the later recipe")
    p.add_argument("--windows", nargs="+", type=int, default=[0, 100, 200, 300, 400],
                   help="window edges in training seasons (default 0 100 200 300 400)")
    args = p.parse_args()
    before, after = pd.read_csv(args.before), pd.read_csv(args.after)
    keys = ["agent", "site", "seed"]
    runs = {label: dict(iter(curves.groupby(keys))) for label, curves in (("before", before), ("after", after))}
    for agent, site, seed in sorted(runs["before"].keys() & runs["after"].keys()):
        print(f"{agent} {site} seed {seed}")
        for low, high in zip(args.windows, args.windows[1:], strict=False):
            for label, by_run in runs.items():
                print(f"  seasons {low:3d}-{high:<3d} {label:6s} {window_stats(by_run[agent, site, seed], low, high)}")


if __name__ == "__main__":
    main()
