"""Tables 2 and 3 over seeds: the ``paper_tables`` grid's cells, per site, reward and agent the IQM of the
held-out seeds' greedy returns with its 95 % stratified-bootstrap interval, beside the site's baseline and
best schedule under that reward; and the paper's claims (LM against MLP) as probabilities of improvement.

    lmag experiment run paper_tables                 # trains the cells: resumable; on a cluster add --address
    lmag experiment run pretraining                  # the random-weight MiniLM cells the pretraining claim needs
    python benchmarks/paper_grid.py                  # writes results/tables/tables_2_3_seeds.csv, .md, claims.csv

It first rewrites the grid's table (``results/experiments/paper_tables.csv``) from the run folders in
``--runs-dir``, keeping the rows recorded there for cells whose run folder is not on this machine, so a fresh
clone reproduces the tables from the committed table alone. A cell enters Tables 2-3 with at least
``--min-seeds`` seeds done (3; the claims ask 5). The statistics: :mod:`lmag_core.results.intervals`.
"""

from __future__ import annotations

import argparse
import datetime as dt
import sys
from pathlib import Path

import pandas as pd

from lmag_core.env.sites import get_site
from lmag_core.grid.runner import write_table
from lmag_core.grid.spec import load_grid
from lmag_core.report import short_commit, to_markdown
from lmag_core.results import CLAIMS_TABLE, SEED_TABLE, experiment_table, policy_tables
from lmag_core.results.intervals import iqm, probability_of_improvement, seed_table

ROOT = Path(__file__).resolve().parents[1]
RESULTS = ROOT / "results"
GRID = "paper_tables"
CLAIM_GRIDS = ("paper_tables", "pretraining")  # the cells the claims read
CLAIMS = (  # (claim, agent X, agent Y, reward): "X beats Y", over both sites as tasks
    ("LM beats MLP (RF1)", "lm", "mlp", "RF1"),
    ("pretrained MiniLM beats the same MiniLM with random weights (RF1)", "lm", "lm-random", "RF1"),
)
CLAIM_SEEDS = 5
CLAIM_COLUMNS = ("claim", "x", "y", "reward", "tasks", "seeds_x", "seeds_y", "iqm_x", "iqm_y", "p_improvement",
                 "ci_low", "ci_high")


def references(sites: list[str], rewards: list[str]) -> dict[tuple[str, str], dict]:
    """Per (site, reward): the site's baseline and the shipped best schedule, under that reward, from the
    committed policy tables (one greedy season on the site's default weather, as the grid's cells are scored)."""
    refs = {}
    for site in sites:
        table = policy_tables(site, results=RESULTS).set_index("policy")
        baseline = get_site(site).baseline
        for reward in rewards:
            refs[(site, reward)] = {"baseline": baseline, "baseline_return": float(table.loc[baseline, reward]),
                                    "best_schedule_return": float(table.loc[f"schedule:{site}/{reward}", reward])}
    return refs


def claims(cells: pd.DataFrame, sites: list[str]) -> pd.DataFrame:
    """Each claim with the seeds it has: its probability of improvement once both agents have CLAIM_SEEDS
    seeds done on every site (until then the row says how many each has)."""
    done = cells[cells["state"] == "done"]
    rows = []
    for claim, x, y, reward in CLAIMS:
        runs = {a: [done.loc[(done["site"] == s) & (done["reward"] == reward) & (done["agent"] == a), "return"]
                    .to_numpy(float) for s in sites] for a in (x, y)}
        row = {"claim": claim, "x": x, "y": y, "reward": reward, "tasks": " ".join(sites),
               "seeds_x": " ".join(str(len(r)) for r in runs[x]), "seeds_y": " ".join(str(len(r)) for r in runs[y])}
        if all(len(r) >= CLAIM_SEEDS for a in (x, y) for r in runs[a]):
            p, low, high = probability_of_improvement(runs[x], runs[y])
            row |= {"iqm_x": iqm(pd.concat([pd.Series(r) for r in runs[x]])),
                    "iqm_y": iqm(pd.concat([pd.Series(r) for r in runs[y]])), "p_improvement": p, "ci_low": low,
                    "ci_high": high}
        rows.append(row)
    return pd.DataFrame(rows, columns=list(CLAIM_COLUMNS))


def markdown(table: pd.DataFrame, partial: pd.DataFrame, claim_rows: pd.DataFrame, cells: pd.DataFrame,
             min_seeds: int) -> str:
    done = cells[cells["state"] == "done"]
    hours = done["wall_minutes"].sum() / 60
    shown = table.drop(columns=["baseline", "median_seed", "seasons"]).rename(columns={
        "pct_of_best_schedule": "% of best", "n_kg_ha": "N", "irrigation_mm": "W", "yield_kg_ha": "yield",
        "leaching_kg_ha": "leaching"})
    lines = ["# Tables 2 and 3 over seeds (the `paper_tables` grid)", "",
             f"- command: `python benchmarks/paper_grid.py` after `lmag experiment run {GRID}`",
             f"- date: {dt.date.today().isoformat()}; cells done: {len(done)} of {len(cells)}; trained at "
             f"{', '.join(sorted({short_commit(str(c)) for c in done['commit']})) or '-'}",
             f"- training: {hours:.1f} wall-hours on 2 cores (each cell used both: ~{2 * hours:.1f} CPU-hours), "
             "with other work sharing the machine, so minutes are not comparable; budgets are seasons",
             "- seeds: held out (10-14), never used to choose the recipe; each seed's number is its best "
             "checkpoint's greedy season on the site's default weather under the cell's reward",
             f"- IQM and 95 % stratified-bootstrap interval over the seeds (lmag_core.results.intervals); a cell is "
             f"shown with at least {min_seeds} seeds done; N, W (mm), yield and leaching (kg/ha) are the median "
             "seed's", "",
             to_markdown(shown, index=False) if len(shown) else "No cell has its seeds done yet.", ""]
    if len(partial):
        lines += ["## Cells with fewer seeds done so far", "",
                  to_markdown(partial[["site", "reward", "agent", "seeds", "returns", "baseline_return",
                                       "best_schedule_return"]], index=False), ""]
    lines += ["## The paper's claims", "",
              f"Probability of improvement (a run of X above a run of Y on the same site) with its 95 % interval, "
              f"once both agents have {CLAIM_SEEDS} seeds on both sites; the seeds columns say how many each has.",
              "", to_markdown(claim_rows, index=False)]
    return "\n".join(lines) + "\n"


def main(argv: list[str] | None = None) -> int:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--runs-dir", default=str(ROOT / "runs" / "experiments"),
                        help="the grid's run folders (default runs/experiments of this checkout)")
    parser.add_argument("--min-seeds", type=int, default=3, help="seeds done for a cell to enter the tables")
    args = parser.parse_args(argv)
    for name in CLAIM_GRIDS:
        write_table(load_grid(name), args.runs_dir, RESULTS / "experiments")
    grid = load_grid(GRID)
    cells = experiment_table(GRID, results=RESULTS)
    claim_cells = pd.concat([experiment_table(name, results=RESULTS) for name in CLAIM_GRIDS], ignore_index=True)
    sites = sorted({c.config.site for c in grid.cells})
    refs = references(sites, sorted({c.config.reward for c in grid.cells}))
    every = seed_table(cells, refs)
    table = every[every["seeds"].str.split().str.len() >= args.min_seeds].reset_index(drop=True)
    partial = every[every["seeds"].str.split().str.len() < args.min_seeds].reset_index(drop=True)
    claim_rows = claims(claim_cells, sites)
    out = RESULTS / "tables"
    table.to_csv(out / SEED_TABLE, index=False)
    claim_rows.to_csv(out / CLAIMS_TABLE, index=False)
    (out / "tables_2_3_seeds.md").write_text(markdown(table, partial, claim_rows, cells, args.min_seeds))
    print(to_markdown(table[["site", "reward", "agent", "seeds", "iqm", "ci_low", "ci_high", "baseline_return",
                             "best_schedule_return"]], index=False) if len(table) else "no cell with its seeds done")
    print(f"written: {out / 'tables_2_3_seeds.csv'}, .md, {out / 'claims.csv'}")
    return 0


if __name__ == "__main__":
    sys.exit(main())
