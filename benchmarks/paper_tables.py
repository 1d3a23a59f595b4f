"""The paper's Tables 2 (florida-1982) and 3 (zaragoza-1995) from this project's policies, as committed files.

Per site, one greedy season on the site's default (fixed) weather of: the site's empirical baseline,
gym-dssat-expert where it was made for the site's experiment (UFGA8201: florida-1982 only), null, every
shipped trained policy of the site (``lmag_core/policies/registry``) and the shipped schedule-search policy of each
reward preset (``lmag_core/policies/schedules``). Writes ``results/tables/<site>.csv`` (one row per policy) and
``<site>.md`` (a header saying what made it, how each policy was made, the table, and the table beside the
paper's rows with the cells we have no policy for yet marked), then prints a short summary: per preset,
which of our policies trained for it beat the empirical baseline under it, and the LM, MLP and
schedule-search returns under RF1. With florida-1982 it also writes ``results/tables/tables_4_5.md``: the
paper's Tables 4 and 5 beside ours (``lmag_core.results.ablation_tables``: the ``ablations_mlp`` grid's cells,
results/experiments/ablations_mlp.csv, and rows of the florida table).

The library does the work (``lmag_core.results``: ``evaluate_policy_table``, ``write_policy_table``;
``policy_tables`` reads the files back, as ``notebooks/04_paper_results.ipynb`` does). Run it again after
shipping a policy or a schedule: it evaluates everything afresh and replaces both files whole, so the same
policies give the same CSV (the Markdown's date, commit and wall time change).

Takes ~30 s on a 2-core CPU with trainings running beside it (2026-12: florida-1982's 10 policies 17 s,
zaragoza-1995's 7 policies 8 s; a schedule or baseline season is ~1-2 s, a shipped agent's ~5-10 s, its
first load of torch and MiniLM a few more)::

    python benchmarks/paper_tables.py
    python benchmarks/paper_tables.py --sites florida-1982
"""

from __future__ import annotations

import argparse
import datetime as dt
import shlex
import sys
import time
from pathlib import Path

from lmag_core.report import short_commit
from lmag_core.results import (
    PAPER_TABLE,
    evaluate_policy_table,
    policy_tables,
    table_summary,
    write_ablation_tables,
    write_policy_table,
)

RESULTS = Path(__file__).resolve().parents[1] / "results"  # this checkout's, committed
SEED = 0  # the seasons' seed (the fixed weather does not draw on it; recorded so a rerun is the same)


def main(argv: list[str] | None = None) -> int:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--sites", nargs="+", default=list(PAPER_TABLE), help="case studies (default: both)")
    args = parser.parse_args(argv)
    commit = short_commit()
    command = "python benchmarks/paper_tables.py" + "".join(f" {shlex.quote(a)}" for a in (argv or sys.argv[1:]))
    for site in args.sites:
        start = time.perf_counter()
        table = evaluate_policy_table(site, seed=SEED)
        wall_s = time.perf_counter() - start
        about = {"command": f"`{command}`", "commit": commit, "date": dt.date.today().isoformat(),
                 "wall time": f"{wall_s:.0f} s (this site)", "seeds": f"season seed {SEED}, fixed weather; "
                 "training and search seeds per policy below"}
        csv, md = write_policy_table(site, table, about, RESULTS)
        print(f"{site} ({len(table)} policies, {wall_s:.0f} s): {csv}, {md}")
        for line in table_summary(policy_tables(site, results=RESULTS)):  # what was written, read back
            print(f"  {line}")
    if "florida-1982" in args.sites:  # Tables 4 and 5 read the florida table just written
        md = write_ablation_tables({"command": f"`{command}`", "commit": commit, "date": dt.date.today().isoformat()},
                                   RESULTS)
        print(f"Tables 4 and 5: {md}")
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
