"""Every notebook runs end to end through papermill with small parameters, and a failing one is reported."""

from __future__ import annotations

import sys
import time
from pathlib import Path

import nbformat
import pytest
from notebook_harness import notebooks, run_notebook, stream_text
from papermill.exceptions import PapermillExecutionError

RESULTS = str(Path(__file__).resolve().parents[1] / "results")  # papermill runs each notebook in a temporary folder
# Small parameters per notebook (defaults are already small; these keep the test run short).
SMALL = {
    "00_quickstart": {"sentence_days": [0, 30]},
    "01_reward_weights": {"policies": ["florida-guideline", "null"], "best_schedule_s": 5.0},
    "02_step_through_a_season": {"steps": 3},
    "03_train_an_agent": {"episodes": 6, "lm_episodes": 1, "wait_for_lm": True, "must_cross": False,
                          "results": RESULTS},
    "04_paper_results": {"results": RESULTS},
}


def test_every_notebook_has_small_parameters():
    assert {p.stem for p in notebooks()} == set(SMALL)


@pytest.mark.parametrize("path", notebooks(), ids=lambda p: p.stem)
def test_notebook_structure(path):
    """Cell 1 imports, cell 2 is the tagged parameters cell (typed, commented), the last cell asserts."""
    nb = nbformat.read(path, as_version=4)
    assert nb.metadata.kernelspec.name == "python3"
    code = [c for c in nb.cells if c.cell_type == "code"]
    assert nb.cells[0].cell_type == "code" and "import" in nb.cells[0].source
    params = nb.cells[1]
    assert "parameters" in params.metadata.get("tags", [])
    for line in params.source.splitlines():
        assert ": " in line.split("=")[0] and "#" in line, f"parameter without type or comment: {line!r}"
    assert "assert" in code[-1].source
    assert not any(c.get("outputs") for c in code), "commit notebooks without outputs"


@pytest.mark.slow
@pytest.mark.parametrize("path", notebooks(), ids=lambda p: p.stem)
def test_notebook_runs(path, tmp_path):
    start = time.perf_counter()
    nb = run_notebook(path, tmp_path, SMALL[path.stem])
    elapsed = time.perf_counter() - start
    assert "OK" in stream_text(nb), "the final checking cell did not report"
    print(f"{path.stem}: {elapsed:.1f} s")


def _tmp_notebook(tmp_path: Path, body: str) -> Path:
    nb = nbformat.v4.new_notebook(metadata={"kernelspec": {"name": "python3", "display_name": "Python 3",
                                                           "language": "python"}})
    params = nbformat.v4.new_code_cell("x: int = 1  # a parameter")
    params.metadata["tags"] = ["parameters"]
    nb.cells = [nbformat.v4.new_code_cell("import sys"), params, nbformat.v4.new_code_cell(body)]
    path = tmp_path / "scratch.ipynb"
    nbformat.write(nb, path)
    return path


def test_harness_reports_a_failing_notebook(tmp_path):
    path = _tmp_notebook(tmp_path, "raise ValueError(f'deliberate failure, x={x}')")
    with pytest.raises(PapermillExecutionError) as err:
        run_notebook(path, tmp_path / "out", {"x": 7})
    assert err.value.ename == "ValueError"
    assert "deliberate failure, x=7" in err.value.evalue


def test_harness_kernel_is_this_interpreter(tmp_path):
    path = _tmp_notebook(tmp_path, "print(sys.executable)")
    nb = run_notebook(path, tmp_path / "out")
    assert Path(stream_text(nb).strip()).resolve() == Path(sys.executable).resolve()
