"""Run a notebook through papermill, as the tests (and `make demo`) do: a failing cell fails the run.

``run_notebook`` executes into ``out_dir`` with the ``python3`` kernel, from ``out_dir`` as working directory
(so runs/ and build/ files a notebook writes stay out of the checkout). A cell that raises makes papermill
raise ``PapermillExecutionError``, naming the cell and the exception.
"""

from __future__ import annotations

from pathlib import Path

import nbformat

KERNEL_NAME = "python3"  # jupyter_client runs a 'python' kernelspec with the interpreter running the tests
NOTEBOOKS_DIR = Path(__file__).resolve().parents[1] / "notebooks"


def notebooks() -> list[Path]:
    return sorted(NOTEBOOKS_DIR.glob("*.ipynb"))


def run_notebook(path: str | Path, out_dir: str | Path, parameters: dict | None = None,
                 timeout_s: float = 600) -> nbformat.NotebookNode:
    """Execute ``path`` with ``parameters``; returns the executed notebook (also written to ``out_dir``)."""
    import papermill as pm

    path, out_dir = Path(path), Path(out_dir)
    out_dir.mkdir(parents=True, exist_ok=True)
    out = out_dir / path.name
    pm.execute_notebook(str(path), str(out), parameters=parameters or {}, kernel_name=KERNEL_NAME,
                        cwd=str(out_dir), execution_timeout=timeout_s, progress_bar=False, log_output=False)
    return nbformat.read(out, as_version=4)


def stream_text(notebook: nbformat.NotebookNode) -> str:
    """All printed output of an executed notebook."""
    return "".join(o.get("text", "") for c in notebook.cells if c.cell_type == "code"
                   for o in c.get("outputs", []) if o.get("output_type") == "stream")
