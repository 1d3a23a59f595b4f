"""The research record stays out of the product's way: product grids are used, records are listed and frozen."""

from __future__ import annotations

import re
import tomllib
from pathlib import Path

ROOT = Path(__file__).resolve().parents[1]
RECORD = ROOT / "results" / "recipe_search"
RECORD_GRIDS = ROOT / "experiments" / "recipe_search"
MAX_PRODUCT_RESULT_FILES = 100  # results/ outside the record: what the product and its docs read
MAX_TRAINING_DOC_LINES = 250  # docs/training.md is the recipe's rationale; the run-by-run log is the record's
GRID_TABLE_SUFFIXES = ("_curves.csv", ".csv", ".md")  # lmag experiment table's files of one grid


def product_text() -> str:
    """What users and maintainers read: the docs, the tests (but this one) and the notebooks."""
    paths = [*(ROOT / "docs").rglob("*.md"), *(ROOT / "notebooks").glob("*.ipynb"),
             *(p for p in (ROOT / "tests").rglob("*.py") if p.name != Path(__file__).name)]
    return "\n".join(p.read_text(encoding="utf-8") for p in paths)


def readme_rows(readme: Path) -> set[str]:
    """The names in backticks in the first column of the README's table rows."""
    names = set()
    for line in readme.read_text(encoding="utf-8").splitlines():
        cells = line.split("|")
        if line.startswith("|") and len(cells) > 2 and not set(cells[1].strip()) <= set("-: "):
            names |= set(re.findall(r"`([^`]+)`", cells[1]))
    return names


def grid_of(table: Path) -> str:
    return next(table.name[: -len(s)] for s in GRID_TABLE_SUFFIXES if table.name.endswith(s))


def test_every_product_grid_is_used_by_docs_tests_or_notebooks():
    text = product_text()
    unused = [p.name for p in sorted((ROOT / "experiments").glob("*.toml"))
              if not re.search(rf"(?<![\w-]){re.escape(p.stem)}(?![\w-])", text)]
    assert not unused, (f"experiments/{', '.join(unused)}: no doc, test or notebook names it; a grid nothing uses "
                        "is a record: move it to experiments/recipe_search/ with the values it ran and a row in "
                        "results/recipe_search/README.md")


def test_results_outside_the_record_stay_few():
    files = [p for p in (ROOT / "results").rglob("*") if p.is_file() and RECORD not in p.parents]
    assert len(files) <= MAX_PRODUCT_RESULT_FILES, (
        f"results/ holds {len(files)} files outside results/recipe_search/ (at most {MAX_PRODUCT_RESULT_FILES}): "
        "move what only records a search there")


def test_the_training_doc_is_the_rationale_not_the_log():
    lines = (ROOT / "docs" / "training.md").read_text(encoding="utf-8").count("\n")
    assert lines <= MAX_TRAINING_DOC_LINES, (f"docs/training.md has {lines} lines (at most {MAX_TRAINING_DOC_LINES}): "
                                             "move run-by-run figures to results/recipe_search/log.md")


def test_every_record_has_a_row_in_the_record_readme():
    rows = readme_rows(RECORD / "README.md")
    groups = {p.name for p in RECORD.iterdir() if p.name not in ("README.md", "log.md", "experiments")}
    groups |= {grid_of(p) for p in (RECORD / "experiments").iterdir()}
    groups |= {p.stem for p in RECORD_GRIDS.glob("*.toml")}
    missing = sorted(groups - rows)
    assert not missing, f"results/recipe_search/README.md has no row for: {', '.join(missing)}"
    assert "results/recipe_search/README.md" in (RECORD_GRIDS / "README.md").read_text(encoding="utf-8")


def test_record_grids_are_frozen_and_their_tables_have_a_grid():
    grids = {p.stem: p for p in RECORD_GRIDS.glob("*.toml")}
    for path in grids.values():
        text = path.read_text(encoding="utf-8")
        assert text.startswith("# Record, not a product grid: ran at "), f"{path.name}: no record header"
        assert "rerun it from " in text, f"{path.name}: the header names no commit to rerun it from"
        assert "recipe" not in tomllib.loads(text)["training"], (
            f"{path.name}: a recipe name takes today's values; write out the values it ran with")
    orphans = sorted({grid_of(p) for p in (RECORD / "experiments").iterdir()} - set(grids))
    assert not orphans, f"results/recipe_search/experiments/ has tables of no grid in experiments/recipe_search/: {orphans}"
