"""Table 6 and missing sensors over seeds and held-out weather, on a grid's trained agents, no retraining.

``--study noise``: the paper's Table 6, measurement noise on what the agent observes
(``lmag_core.evaluation.noise_study``, ``TABLE6_NOISE``), each setting's change of the return against no noise.

``--study missing``: the CROPS follow-up's claim that an LM agent copes with unavailable variables. For every done seed of the ``paper_tables`` grid's cells of ``--site`` and ``--reward`` (the agents named),
the best checkpoint plays ``lmag_core.evaluation.missing_sensors_study``: all sensors read, then ``--draws``
sets of k = 1, 2, 4 of the paper's 17 state variables unavailable for the whole season, on ``--seasons``
held-out historical years (the site's UFGA years but the training year). The LM reads the sentence without
them; the MLP gets each missing value as its normalisation mid-range, and as the last reading before day
``--from-day``. Per agent, fill and k: the IQM over seeds of each seed's mean change against all read, with
its 95 % stratified-bootstrap interval (lmag_core.results.intervals).

    python benchmarks/robustness.py --study missing --runs-dir runs/experiments   # results/robustness/missing/
    python benchmarks/robustness.py --study noise --runs-dir runs/experiments     # results/robustness/noise/
"""

from __future__ import annotations

import argparse
import sys
from pathlib import Path

import pandas as pd

from lmag_core.env.sites import get_site
from lmag_core.evaluation import missing_sensors_study, noise_study
from lmag_core.grid.cell import RESULT_FILE
from lmag_core.grid.runner import cell_dir
from lmag_core.grid.spec import load_grid
from lmag_core.report import to_markdown
from lmag_core.results.intervals import interval

ROOT = Path(__file__).resolve().parents[1]
OUT = ROOT / "results" / "robustness"
FILLS = {"lm": ("absent",), "mlp": ("mid", "last")}  # how each agent meets a missing value


def parse(argv: list[str] | None) -> argparse.Namespace:
    p = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    p.add_argument("--study", choices=["missing", "noise"], default="missing")
    p.add_argument("--runs-dir", default=str(ROOT / "runs" / "experiments"))
    p.add_argument("--site", default="florida-1982")
    p.add_argument("--reward", default="RF1")
    p.add_argument("--agents", nargs="+", default=["mlp", "lm"])
    p.add_argument("--k", type=int, nargs="+", default=[1, 2, 4])
    p.add_argument("--draws", type=int, default=5, help="sets of k variables per k")
    p.add_argument("--seasons", type=int, default=5, help="held-out historical seasons per setting")
    p.add_argument("--from-day", type=int, default=30, help="the 'last' fill's last reading is the day before")
    p.add_argument("--out", type=Path, default=OUT)
    p.add_argument("--summary-only", action="store_true", help="summarise the sets.csv written before, no play")
    return p.parse_args(argv)


def play_cells(args: argparse.Namespace) -> pd.DataFrame:
    """One row per cell seed, fill and setting: its return and its change against the clean setting."""
    site = get_site(args.site)
    trained = site.name.rsplit("-", 1)[-1]  # the fixed weather's year the grid trained on (florida-1982: 1982)
    years = [y for y in site.historical_years() if str(y) != trained]
    rows = []
    for cell in load_grid("paper_tables").cells:
        agent, folder = cell.values["agent"], cell_dir(args.runs_dir, cell)
        if (cell.config.site, cell.config.reward) != (args.site, args.reward) or agent not in args.agents \
                or not (folder / RESULT_FILE).is_file():
            continue  # another cell, or not trained here yet
        if args.study == "noise":
            table = noise_study(folder, repeats=args.seasons, site=args.site, weather="historical", seed=cell.seed,
                                reward=args.reward, years=years).reset_index()
            tables = [table.assign(fill="noise", **{"return": table["mean"]})]
        else:
            tables = [missing_sensors_study(folder, tuple(args.k), args.draws, fill, args.from_day, args.site,
                                            "historical", args.seasons, cell.seed, args.reward, years=years)
                      .assign(setting=lambda t: t["k"], fill=fill) for fill in FILLS[agent]]
        for table in tables:
            clean = table["return"].iloc[0]  # all sensors read, no noise: played first
            table = table.assign(agent=agent, seed=cell.seed, change=table["return"] - clean,
                                 change_pct=100 * (table["return"] - clean) / abs(clean))
            rows.append(table[["agent", "seed", "fill", "setting", *(["missing"] if "missing" in table else []),
                               "return", "change", "change_pct"]])
            print(f"{cell.id} {table['fill'].iloc[0]}: clean {clean:.1f}; " + ", ".join(
                f"{k} {g['change'].mean():+.1f}" for k, g in table.iloc[1:].groupby("setting", sort=False)), flush=True)
    if not rows:
        raise SystemExit(f"no done {args.site} {args.reward} cell of {args.agents} in {args.runs_dir}")
    return pd.concat(rows, ignore_index=True)


def summarise(sets: pd.DataFrame) -> pd.DataFrame:
    """Per agent, fill and setting: the IQM over seeds of each seed's mean change ($/ha and %), with intervals."""
    first = sets.groupby(["agent", "seed", "fill"], sort=False).head(1).index
    studied = sets.drop(index=first)
    rows = []
    for (agent, fill, setting), group in studied.groupby(["agent", "fill", "setting"], sort=False):
        per_seed = group.groupby("seed")[["change", "change_pct"]].mean()
        change, low, high = interval([per_seed["change"].to_numpy()])
        pct, pct_low, pct_high = interval([per_seed["change_pct"].to_numpy()])
        rows.append({"agent": agent, "fill": fill, "setting": setting, "seeds": len(per_seed), "iqm_change": change,
                     "ci_low": low, "ci_high": high, "iqm_change_pct": pct, "pct_low": pct_low, "pct_high": pct_high})
    return pd.DataFrame(rows)


def main(argv: list[str] | None = None) -> int:
    args = parse(argv)
    out = args.out / args.study
    sets = pd.read_csv(out / "sets.csv") if args.summary_only else play_cells(args)
    summary = summarise(sets)
    out.mkdir(parents=True, exist_ok=True)
    sets.to_csv(out / "sets.csv", index=False)
    summary.to_csv(out / "summary.csv", index=False)
    title = "Missing sensors" if args.study == "missing" else "Measurement noise (Table 6)"
    what = f", {args.draws} sets of k variables per k" if args.study == "missing" else ""
    (out / "summary.md").write_text(
        f"# {title}: {args.site}, {args.reward}\n\n- command: `python benchmarks/robustness.py "
        f"{' '.join(argv or sys.argv[1:])}`\n- each seed's best checkpoint, no retraining; {args.seasons} held-out "
        f"historical seasons per setting{what}; the change of the return ($/ha, and % of the clean return) against "
        f"all sensors read and no noise on the same seasons, IQM over seeds with 95 % bootstrap intervals\n\n"
        + to_markdown(summary, index=False))
    print(to_markdown(summary, index=False))
    return 0


if __name__ == "__main__":
    sys.exit(main())
