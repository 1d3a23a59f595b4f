"""How lmag stamps and prints what it measured: the commit of the code (one reader, one short form) and
Markdown tables (one number format)."""

from __future__ import annotations

import subprocess
from pathlib import Path

import numpy as np
import pandas as pd

CHECKOUT = Path(__file__).resolve().parents[1]  # the source checkout, when lmag runs from one
SHORT = 7  # what `git rev-parse --short` gives here


def commit_stamp(where: str | Path = CHECKOUT) -> dict:
    """``{"commit": full hash, "dirty": tracked files differ}`` of the checkout at ``where``; both None outside
    git (a pip-installed lmag)."""
    try:
        head = subprocess.run(["git", "-C", str(where), "rev-parse", "HEAD"], capture_output=True, text=True,
                              timeout=30, check=True).stdout.strip()
        changes = subprocess.run(["git", "-C", str(where), "status", "--porcelain", "--untracked-files=no"],
                                 capture_output=True, text=True, timeout=30, check=True).stdout.strip()
    except (OSError, subprocess.SubprocessError):
        return {"commit": None, "dirty": None}
    return {"commit": head or None, "dirty": bool(changes) if head else None}


def full_commit(stamp: dict | None = None) -> str:
    """A stamp as ``<full hash>`` or ``<full hash>-dirty``, the form records keep; ``unknown`` without one."""
    stamp = commit_stamp() if stamp is None else stamp
    if not stamp.get("commit"):
        return "unknown"
    return stamp["commit"] + ("-dirty" if stamp.get("dirty") else "")


def short_commit(stamp: dict | str | None = None) -> str:
    """A stamp (or a recorded ``<hash>[-dirty]``, ``<hash>[+dirty]``) as ``d23ed4a`` or ``d23ed4a-dirty``; ``unknown``
    without one.
    No argument: this checkout's."""
    stamp = commit_stamp() if stamp is None else stamp
    if isinstance(stamp, dict):
        commit, dirty = stamp.get("commit"), bool(stamp.get("dirty"))
    else:  # records say "<hash>-dirty" or, a grid's table, "<hash>+dirty"
        commit = str(stamp).removesuffix("-dirty").removesuffix("+dirty")
        dirty = commit != str(stamp)
    if not commit or commit == "unknown":
        return "unknown"
    return commit[:SHORT] + ("-dirty" if dirty else "")


def fmt(value, digits: int = 1) -> str:
    """A table cell: floats to ``digits`` decimals, None as ``-``, the rest as text."""
    if value is None:
        return "-"
    if isinstance(value, float | np.floating):
        return f"{value:.{digits}f}"
    return str(value)


def to_markdown(df: pd.DataFrame, index: bool = True) -> str:
    """A GitHub Markdown table of ``df`` (no tabulate dependency)."""
    header = ([df.index.name or ""] if index else []) + [str(c) for c in df.columns]
    lines = ["| " + " | ".join(header) + " |", "|" + "---|" * len(header)]
    for key, row in df.iterrows():
        cells = ([str(key)] if index else []) + [fmt(v) for v in row.tolist()]
        lines.append("| " + " | ".join(cells) + " |")
    return "\n".join(lines) + "\n"
