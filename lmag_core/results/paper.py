"""The paper's Tables 2 and 3 as reported, and ours beside them.

``lmag_core/results/reported/`` holds the paper's reported Tables 2 and 3 (:func:`paper_tables`); ``lmag experiment table
<grid>`` writes ``results/experiments/<grid>.csv`` (:func:`experiment_table`); :func:`beside_paper` puts the
paper's rows of a site and ours in one table.

``benchmarks/paper_tables.py`` writes ``results/tables/<site>.csv`` and ``.md``: the paper's Tables 2 and 3
from this project's policies, one fixed-weather greedy season each of the site's baselines, every shipped
trained policy of the site and the shipped schedule-search policy of every preset
(:func:`table_policies`, :func:`evaluate_policy_table`, :func:`write_policy_table`); :func:`policy_tables`
reads them back (or evaluates them again, ``live=True``).
"""

from __future__ import annotations

import math
from collections.abc import Mapping, Sequence
from dataclasses import dataclass
from pathlib import Path

import pandas as pd

from lmag_core.env.baselines import BASELINES
from lmag_core.env.rewards import PRESETS
from lmag_core.env.sites import get_site
from lmag_core.policies import shipped
from lmag_core.policies.schedule import load_schedule, shipped_schedules
from lmag_core.report import short_commit, to_markdown
from lmag_core.results.measured import (
    BASELINE_EXPERIMENTS,
    COMPARISON_COLUMNS,
    KINDS,
    LIVE_SOURCE,
    NOT_TRAINED,
    PAPER,
    PAPER_SOURCE,
    PAPER_TABLE,
    TABLE_COLUMNS,
    TABLE_SOURCE,
    experiment_table,
    paper_tables,
    results_folder,
)
from lmag_core.training import runs


def _trained_as(label: str) -> tuple[str, str]:
    """(reward trained on, agent kind) of one of our table's row labels, as the paper's columns say them."""
    if shipped.looks_like_name(label):
        _, reward, agent = label.split("/")
        return reward, agent.split("-")[0]  # 'lm-topk' is an lm agent
    return ("", "baseline") if label in BASELINES else ("", "")


def beside_paper(site: str, ours: pd.DataFrame, experiment: pd.DataFrame | None = None,
                 grid: str = "paper_tables", source: str = LIVE_SOURCE, mark_missing: bool = False) -> pd.DataFrame:
    """The paper's rows of ``site`` and ours in one table (:data:`COMPARISON_COLUMNS`), ordered by reward trained.

    ``ours`` is a :func:`policy_tables` table (its ``trained_on`` and ``kind`` say the reward and agent), a
    :func:`lmag_core.evaluation.score_policies` table (its baseline and shipped names tell them) or both stacked,
    its rows labelled ``source`` unless it has a ``source`` column of its own; ``experiment`` an
    :func:`experiment_table` (its done cells of ``site``). Rows are grouped as the paper's tables are: the
    baselines first, then per preset RF1..RF5 the paper's MLP and LM rows, then ours (MLP before LM, as the
    paper's, then schedule-search). ``mark_missing`` adds, for each of the paper's trained rows that none of
    ours matches (same reward and agent), a row :data:`NOT_TRAINED` of ``source`` without numbers.
    """
    frames = [paper_tables(site).assign(source=PAPER_SOURCE)]
    ours = ours if "source" in ours.columns else ours.assign(source=source)
    # what a row does not say (a score_policies row, or the whole table) its label tells
    told = pd.DataFrame([_trained_as(str(label)) for label in ours["policy"]], index=ours.index,
                        columns=["trained_on", "kind"])
    said = ours.reindex(columns=["trained_on", "kind"]).fillna(told)
    frames.append(ours.assign(reward_trained=said["trained_on"], agent=said["kind"]))
    if experiment is not None and len(experiment):
        done = experiment[(experiment["state"] == "done") & (experiment["site"] == site)]
        frames.append(done.assign(source=f"ours: {grid} grid", policy=done["cell"], reward_trained=done["reward"]))
    if mark_missing:
        cell = ["reward_trained", "agent"]  # a paper row's cell: the reward it was trained on, its agent
        have = {tuple(c) for f in frames[1:] for c in f[cell].itertuples(index=False)}
        trained = frames[0].loc[frames[0]["agent"] != "baseline", cell]
        missing = trained[[tuple(c) not in have for c in trained.itertuples(index=False)]]
        frames.append(missing.assign(source=source, policy=NOT_TRAINED))
    table = pd.concat([f.reindex(columns=list(COMPARISON_COLUMNS)) for f in frames], ignore_index=True)
    orders = {"reward_trained": ["", *PRESETS], "source": [PAPER_SOURCE, LIVE_SOURCE, TABLE_SOURCE],
              "agent": ["baseline", "mlp", "lm", "schedule-search"]}
    key = pd.DataFrame({column: table[column].map(lambda v, o=order: o.index(v) if v in o else len(o))
                        for column, order in orders.items()})
    return table.loc[key.sort_values(list(orders), kind="stable").index].reset_index(drop=True)


NOT_IN_PAPER = "(not in the paper)"  # a row of ours the paper has no counterpart of
ABLATION_ROWS = "tables_4_5_rows.csv"  # in results/tables/: which of our policies or grid cells fills each row
ABLATION_TEMPLATE = "tables_4_5_template.md"  # in results/tables/: the page around the two tables (str.format)


def ablation_rows(results: str | Path | None = None) -> tuple[tuple, tuple]:
    """Tables 4 and 5's rows as data (``results/tables/tables_4_5_rows.csv``): Table 4's
    ``(agent, fertilization, irrigation, source)``, Table 5's ``(agent, the paper's architecture, source)``;
    a source is ``("policy", name)`` or ``("cell", grid, cell id)``."""
    rows = pd.read_csv(results_folder(results) / "tables" / ABLATION_ROWS, dtype=str, keep_default_na=False)

    def source(r) -> tuple[str, ...]:
        return ("cell", r["grid"], r["name"]) if r["source"] == "cell" else ("policy", r["name"])

    table4 = tuple((r["agent"], r["fertilization"], r["irrigation"], source(r)) for _, r in rows.iterrows()
                   if r["table"] == "4")
    table5 = tuple((r["agent"], r["paper_architecture"], source(r)) for _, r in rows.iterrows() if r["table"] == "5")
    return table4, table5


ABLATION_COLUMNS = ("n_kg_ha", "irrigation_mm", "yield_kg_ha", "RF1", "seasons", "paper_RF1")


def ablation_tables(experiments: Mapping[str, pd.DataFrame] | None = None, ours: pd.DataFrame | None = None,
                    results: str | Path | None = None) -> tuple[pd.DataFrame, pd.DataFrame]:
    """The paper's Tables 4 and 5 (florida-1982, RF1) with our rows beside its RF1.

    ``experiments``: grid name -> its table (a grid not given: results/experiments/<grid>.csv); ``ours``:
    florida-1982's policy table (default: results/tables/florida-1982.csv). A cell not run yet has empty
    numbers. Table 4 has the LM agent's rows (the paper's agent, the ``ablations`` grid) and the MLP's (the
    ``ablations_mlp`` grid, an earlier recipe), ``agent`` saying which; Table 5's rows are the ``ablations``
    grid's cells (one recipe) and the earlier recipe's unpretrained LM.
    """
    experiments = dict(experiments or {})
    ours = policy_tables("florida-1982", results=results) if ours is None else ours
    policies = ours.set_index("policy")

    def cells(grid: str) -> pd.DataFrame:
        if grid not in experiments:
            experiments[grid] = experiment_table(grid, results)
        table = experiments[grid]
        return table.set_index("cell") if table is not None else pd.DataFrame()

    def numbers(source: tuple[str, ...]) -> dict:
        if source[0] == "cell":
            table, name = cells(source[1]), source[2]
            if name not in table.index or table.loc[name, "state"] != "done":
                return {}
            row = table.loc[name]
            return {**{c: float(row[c]) for c in ABLATION_COLUMNS[:4]}, "seasons": int(row["seasons"])}
        name = source[1]
        row = policies.loc[name]
        seasons = shipped.entry(name).get("seasons_trained") if shipped.looks_like_name(name) else None
        return {**{c: float(row[c]) for c in ABLATION_COLUMNS[:4]}, "seasons": seasons}

    table4_rows, table5_rows = ablation_rows(results)
    paper4 = pd.read_csv(PAPER / "table4_ablation.csv").set_index(["fertilization", "irrigation"])["RF1"]
    paper5 = pd.read_csv(PAPER / "table5_architectures.csv").set_index("architecture")["RF1"]
    table4 = pd.DataFrame([{"agent": agent, "fertilization": f, "irrigation": w, **numbers(source),
                            "paper_RF1": paper4[(f, w)]} for agent, f, w, source in table4_rows])
    table5 = pd.DataFrame([{"agent": label, "paper_architecture": arch, **numbers(source),
                            "paper_RF1": paper5.get(arch, math.nan)} for label, arch, source in table5_rows])
    return (table4.reindex(columns=["agent", "fertilization", "irrigation", *ABLATION_COLUMNS]),
            table5.reindex(columns=["agent", "paper_architecture", *ABLATION_COLUMNS]))


# -- the paper's Tables 2 and 3 from our policies (results/tables/<site>.csv, .md) -------------------------
@dataclass(frozen=True)
class TablePolicy:
    """One row of a site's policy table before it is evaluated: what the policy is and how it was made."""

    name: str  # what load_policy takes: a baseline, a shipped name, schedule:<site>/<reward>
    kind: str  # one of KINDS
    trained_on: str  # the reward it was trained or searched for; "" for a baseline
    mode: str = "all"  # what it controls, as in training (a shipped agent's manifest says)
    seasons_trained: int | None = None  # a trained agent's training seasons (the manifest's)
    search_budget: int | None = None  # a schedule's DSSAT evaluations allowed (its JSON's)
    seed: int | None = None  # the training run's or the search's seed
    commit: str = ""  # the code that trained or searched it
    note: str = ""  # a baseline's description, an agent's architecture, a search's warm start

    def made(self) -> dict:
        """The Markdown header's columns of how the policy was made."""
        return {"policy": self.name, "kind": self.kind, "trained_on": self.trained_on,
                "seasons trained": _count(self.seasons_trained), "search budget": _count(self.search_budget),
                "seed": _count(self.seed), "commit": self.commit, "note": self.note}


def _count(value: int | None) -> str:
    return "" if value is None else str(value)


def table_baselines(site: str) -> list[str]:
    """The baselines of a site's table: its empirical baseline, those made for its experiment, then null."""
    spec = get_site(site)
    experiment = Path(spec.experiment or "").stem  # 'Maize/UFGA8201.MZX' -> 'UFGA8201'
    own = [name for name, made_for in BASELINE_EXPERIMENTS.items() if made_for == experiment]
    return list(dict.fromkeys([spec.baseline, *own, "null"]))


def table_policies(site: str) -> list[TablePolicy]:
    """The rows of ``site``'s table, in order: :func:`table_baselines`, then per preset the shipped trained
    policies of the site (MLP before LM) and the shipped schedule-search policy; custom rewards last."""
    rows = [TablePolicy(b, "baseline", "", note=BASELINES[b]["description"]) for b in table_baselines(site)]
    for name in shipped.names():
        trained_site, reward, _ = name.split("/")
        if trained_site == site:
            record = shipped.entry(name)
            rows.append(TablePolicy(name, record["kind"], reward, mode=record["evaluation"]["mode"],
                                    seasons_trained=record["seasons_trained"],
                                    seed=record["source"]["config"]["seed"],
                                    commit=short_commit(record["source"].get("commit")), note=record["agent"]))
    for name in shipped_schedules():
        schedule = load_schedule(name)
        if schedule.site == site:
            search = schedule.search
            note = f"{search.method}; {search.evaluations} evaluations, {search.wall_s:.0f} s" if search else ""
            if search and search.start:  # a warm start: the budget is this search's, on top of the earlier ones
                note += f"; warm-started from {len(search.start)} earlier schedules"
            rows.append(TablePolicy(name, "schedule-search", schedule.reward,
                                    search_budget=search.budget if search else None,
                                    seed=search.seed if search else None,
                                    commit=short_commit(search.commit) if search else "", note=note))

    presets, kinds = list(PRESETS), list(KINDS)

    def order(row: TablePolicy) -> tuple[bool, int, int]:
        preset = presets.index(row.trained_on) if row.trained_on in presets else len(presets)
        return (row.kind != "baseline", preset, kinds.index(row.kind) if row.kind in kinds else len(kinds))

    return sorted(rows, key=order)  # stable: the baselines keep table_baselines' order


def evaluate_policy_table(site: str, seed: int = 0, only: Sequence[str] | None = None) -> pd.DataFrame:
    """One greedy season on ``site``'s default (fixed) weather of each :func:`table_policies` row (``only``:
    those names), in :data:`TABLE_COLUMNS`. ~20 s for florida-1982's ten policies on a 2-core CPU.

    Agents act on one torch thread, as their manifest rows were measured (``agents.policy.one_torch_thread``):
    an agent acts on one state a day, and more threads only contend with DSSAT's processes.
    """
    from lmag_core.evaluation import score_policies

    rows = []
    for row in table_policies(site):
        if only is not None and row.name not in only:
            continue
        mean = score_policies([row.name], site=site, seed=seed, mode=row.mode).iloc[0]
        rows.append({"policy": row.name, "kind": row.kind, "trained_on": row.trained_on,
                     **{c: float(mean[c]) for c in TABLE_COLUMNS[3:]}})
    return pd.DataFrame(rows, columns=list(TABLE_COLUMNS))


def policy_tables(site: str, live: bool = False, results: str | Path | None = None, seed: int = 0) -> pd.DataFrame:
    """``site``'s committed policy table (``results/tables/<site>.csv``, :data:`TABLE_COLUMNS`); ``live``:
    evaluated again now by :func:`evaluate_policy_table` (``seed``), as ``benchmarks/paper_tables.py`` does."""
    if live:
        return evaluate_policy_table(site, seed)
    path = results_folder(results) / "tables" / f"{site}.csv"
    if not path.is_file():
        raise FileNotFoundError(f"{path} is not written yet: run `python benchmarks/paper_tables.py --sites {site}` "
                                "(or read it live: policy_tables(site, live=True))")
    # text as written: a policy named 'null' is no missing value, a baseline's trained_on is ""
    table = pd.read_csv(path, dtype={c: str for c in TABLE_COLUMNS[:3]}, keep_default_na=False,
                        na_values={c: ["", "nan"] for c in TABLE_COLUMNS[3:]})
    return table[list(TABLE_COLUMNS)]


def table_summary(table: pd.DataFrame) -> list[str]:
    """Lines saying, per preset, which of our policies trained for it beat the empirical baseline (the
    table's first row) under it, and the LM, MLP and schedule-search returns under RF1."""
    baseline = table.iloc[0]
    lines = []
    for preset in PRESETS:
        trained = table[table["trained_on"] == preset]
        verdicts = [f"{r.policy} {r[preset]:.1f} ({'beats' if r[preset] > baseline[preset] else 'does not beat'})"
                    for _, r in trained.iterrows()]
        untrained = [k for k in ("mlp", "lm") if k not in set(trained["kind"])]
        if untrained:
            verdicts.append(f"{' and '.join(untrained)} {NOT_TRAINED}")
        lines.append(f"{preset}: {baseline['policy']} {baseline[preset]:.1f}; " + ", ".join(verdicts))
    rf1 = table[table["trained_on"] == "RF1"]
    best = {kind: rf1.loc[rf1["kind"] == kind, "RF1"].max() for kind in ("lm", "mlp", "schedule-search")}
    lines.append("RF1 return, trained for RF1: " + ", ".join(
        f"{kind} {NOT_TRAINED if math.isnan(value) else f'{value:.1f}'}" for kind, value in best.items()))
    return lines


def _markdown(table: pd.DataFrame) -> str:
    """A GitHub Markdown table; numbers to one decimal, blanks where there are none."""

    shown = table.copy()
    for column in shown.columns:
        if pd.api.types.is_float_dtype(shown[column]):
            shown[column] = [f"{v:.1f}" if pd.notna(v) else "" for v in shown[column]]
    return to_markdown(shown.fillna(""), index=False)


def write_policy_table(site: str, table: pd.DataFrame, about: Mapping[str, str], results: str | Path | None = None
                       ) -> tuple[Path, Path]:
    """Write ``<results>/tables/<site>.csv`` (``table``, a :func:`evaluate_policy_table`) and ``<site>.md``: a header
    of ``about`` (command, commit, date, wall time, seeds: what made it), how each policy was made, the
    table, and the table beside the paper's rows with the cells we have no policy for marked. Each file is
    replaced whole (a reader never sees a torn one), so writing again is writing anew."""
    folder = results_folder(results) / "tables"
    folder.mkdir(parents=True, exist_ok=True)
    csv, md = folder / f"{site}.csv", folder / f"{site}.md"
    table = table.round(3)  # DSSAT reports to 2-3 decimals: what is below is float32 noise (368.2999945 mm)
    runs.write_atomic(csv, table.to_csv(index=False))
    made = pd.DataFrame([p.made() for p in table_policies(site) if p.name in set(table["policy"])])
    paper = beside_paper(site, table, source=TABLE_SOURCE, mark_missing=True)
    lines = [f"# {site}: the paper's {PAPER_TABLE.get(site, 'tables')} from this project's policies", "",
             *(f"- {key}: {value}" for key, value in about.items()), "",
             "One greedy season per policy on the site's default (fixed) weather; N kg/ha, irrigation mm, "
             "yield kg/ha, nitrate leaching kg N/ha, and the season's return under each reward RF1-RF5. "
             "`kind` baseline / mlp / lm / schedule-search; `trained_on` the reward a policy was trained or "
             "searched for.", "", "## How each policy was made", "", _markdown(made),
             "## Our policies", "", _markdown(table),
             f"## Beside the paper's {PAPER_TABLE.get(site, 'tables')}", "",
             f"The paper's rows (`{PAPER_SOURCE}`, lmag_core/results/reported/) and ours (`{TABLE_SOURCE}`), grouped by the "
             f"reward trained on; `{NOT_TRAINED}`: a cell of the paper we have no policy for yet. The paper "
             "reports no leaching. Read the order within a source, not dollars across sources: another DSSAT "
             "build and set-up, and far less training (notebooks/04_paper_results.ipynb says why).", "",
             _markdown(paper)]
    runs.write_atomic(md, "\n".join(lines))
    return csv, md


def write_ablation_tables(about: Mapping[str, str], results: str | Path | None = None) -> Path:
    """Write ``<results>/tables/tables_4_5.md``: :func:`ablation_tables` with a header of ``about`` (what made it)."""
    table4, table5 = (t.assign(**{c: [f"{v:.0f}" if pd.notna(v) else "" for v in t[c]] for c in ("seasons", "paper_RF1")})
                      for t in ablation_tables(results=results))
    made = []
    for name in dict.fromkeys(src[1] for *_, src in sum(ablation_rows(results), ()) if src[0] == "cell"):  # in order
        grid = experiment_table(name, results)
        done = grid.loc[grid["state"] == "done"] if grid is not None else grid
        made.append(f"`lmag experiment run {name}`, commits "
                    f"{', '.join(sorted({short_commit(c) for c in done['commit']}))}" if done is not None and len(done)
                    else f"`{name}` not run yet")
    folder = results_folder(results) / "tables"
    template = (folder / ABLATION_TEMPLATE).read_text()
    text = template.format(about="\n".join(f"- {key}: {value}" for key, value in about.items()), made="; ".join(made),
                           table4=_markdown(table4), table5=_markdown(table5))
    path = folder / "tables_4_5.md"
    runs.write_atomic(path, text)
    return path
