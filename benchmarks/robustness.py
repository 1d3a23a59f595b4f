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


def main(argv: list[str] | None = None) -> int:
    p = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    p.add_argument("--study", choices=["missing", "noise"], default="missing")
    p.add_argument("--runs-dir", default=str(ROOT / "runs" / "experiments"))
    p.add_argument("--site", default="florida-1982")
    p.add_argument("--reward", default="RF1")
    p.add_argument("--agents", nargs="+", default=["mlp", "lm"])
    p.add_argument("--k", type=int, nargs="+", default=[1, 2, 4])
    p.add_argument("--draws", type=int, default=5, help="sets of k variables per k")
    p.add_argument("--seasons", type=int, default=5, help="held-out historical seasons per set")
    p.add_argument("--from-day", type=int, default=30, help="the 'last' fill's last reading is the day before")
    p.add_argument("--out", type=Path, default=OUT)
    args = p.parse_args(argv)
    site = get_site(args.site)
    trained = site.name.rsplit("-", 1)[-1]  # the fixed weather's year the grid trained on (florida-1982: 1982)
    years = [y for y in site.historical_years() if str(y) != trained]
    grid = load_grid("paper_tables")
    rows = []
    for cell in grid.cells:
        agent = cell.values["agent"]
        if cell.config.site != args.site or cell.config.reward != args.reward or agent not in args.agents:
            continue
        folder = cell_dir(args.runs_dir, cell)
        if not (folder / RESULT_FILE).is_file():
            continue  # not trained here yet
        if args.study == "noise":
            table = noise_study(folder, repeats=args.seasons, site=args.site, weather="historical", seed=cell.seed,
                                reward=args.reward, years=years).reset_index()
            table = table.assign(k=table["setting"], change_pct=-table["decrease_pct"], fill="noise")
            rows.append(table.assign(agent=agent, seed=cell.seed))
            print(f"{cell.id}: " + ", ".join(f"{s} {c:+.1f}%" for s, c in zip(table["setting"], table["change_pct"],
                                                                             strict=True)), flush=True)
            continue
        for fill in FILLS[agent]:
            table = missing_sensors_study(folder, tuple(args.k), args.draws, fill, args.from_day, args.site,
                                          "historical", args.seasons, cell.seed, args.reward, years=years)
            rows.append(table.assign(agent=agent, seed=cell.seed, fill=fill))
            print(f"{cell.id} {fill}: " + ", ".join(f"k={k} {g['change_pct'].mean():+.1f}%"
                                                    for k, g in table[table["k"] > 0].groupby("k")), flush=True)
    if not rows:
        raise SystemExit(f"no done {args.site} {args.reward} cell of {args.agents} in {args.runs_dir}")
    seasons = pd.concat(rows, ignore_index=True)
    summary = []
    studied = seasons[seasons["k"] != (0 if args.study == "missing" else "no noise")]
    for (agent, fill, k), group in studied.groupby(["agent", "fill", "k"], sort=False):
        per_seed = group.groupby("seed")["change_pct"].mean().to_numpy()
        point, low, high = interval([per_seed])
        summary.append({"agent": agent, "fill": fill, "k": k, "seeds": len(per_seed), "iqm_change_pct": point,
                        "ci_low": low, "ci_high": high})
    summary = pd.DataFrame(summary)
    args.out = args.out / args.study
    args.out.mkdir(parents=True, exist_ok=True)
    seasons.to_csv(args.out / "sets.csv", index=False)
    summary.to_csv(args.out / "summary.csv", index=False)
    (args.out / "summary.md").write_text(
        f"# {'Missing sensors' if args.study == 'missing' else 'Measurement noise (Table 6)'}: {args.site}, "
        f"{args.reward}\n\n- command: `python benchmarks/robustness.py "
        f"{' '.join(argv or sys.argv[1:])}`\n- {args.seasons} held-out historical seasons per setting"
        f"{f', {args.draws} sets per k' if args.study == 'missing' else ''}; change of the return against all "
        f"sensors read and no noise, IQM over seeds with a 95 % bootstrap interval\n\n" + to_markdown(summary, index=False))
    print(to_markdown(summary, index=False))
    return 0


if __name__ == "__main__":
    sys.exit(main())
