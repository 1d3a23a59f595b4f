"""The ``lmag`` command: train, resume, evaluate, compare baselines, fetch data.

Examples::

    lmag train --site florida-1982 --reward RF1 --agent mlp --recipe lab --n-envs 2 --out runs/mlp
    lmag train --site florida-1982 --reward RF1 --agent lm --mode top-k --episodes 300 --out runs/x
    lmag train --resume runs/x
    lmag evaluate --policy runs/x --site florida-1982 --episodes 10
    lmag evaluate --policy florida-guideline --noise table6 --episodes 5
    lmag baseline --site florida-1982
    lmag optimise --site florida-1982 --reward RF1 --budget 1000 --seed 0 --out florida-rf1.json
    lmag evaluate --policy schedule:florida-1982/RF1
    lmag ship runs/x --name florida-1982/RF1/mlp  # a shipped policy (lmag_core/policies/registry)
    lmag evaluate --policy florida-1982/RF1/mlp
    lmag experiment run paper_tables          # a grid of cells on Ray (lmag_core/grid/grids/, ./experiments/)
    lmag experiment status paper_tables
    lmag data download

Bad arguments (unknown site, bad reward weights, ...) exit with status 2 and a one-line message; a run that
cannot be used (a damaged or missing file, a run another process holds) exits with status 1 and a line
``lmag <command>: error: <file>: <what is wrong>; <what to do>`` (docs/faults.md). ``--resume`` keeps the
run's settings: flags that would change them are refused, and ``--episodes`` sets its new length.
"""

from __future__ import annotations

import logging
import os
import sys
import warnings

from lmag_core.cli.commands import _baseline, _data, _evaluate, _experiment, _optimise, _ship, _train
from lmag_core.cli.parser import _UsageError, build_parser
from lmag_core.errors import LmagError

COMMANDS = {"train": _train, "evaluate": _evaluate, "baseline": _baseline, "optimise": _optimise,
            "experiment": _experiment, "ship": _ship, "data": _data}


def main(argv: list[str] | None = None) -> int:
    from lmag_core.errors import ConfigError
    from lmag_core.training.runs import RunWarning

    parser = build_parser()
    args = parser.parse_args(argv)
    show = warnings.showwarning

    def one_line(message, category, *rest, **kw) -> None:  # a run's warnings as "lmag train: warning: ..."
        if issubclass(category, RunWarning):
            print(f"lmag {args.command}: warning: {message}", file=sys.stderr)
        else:
            show(message, category, *rest, **kw)

    warnings.showwarning = one_line
    notes = logging.StreamHandler(sys.stderr)  # the library's notes, e.g. a resumed run's new length
    notes.setFormatter(logging.Formatter(f"lmag {args.command}: note: %(message)s"))
    log = logging.getLogger("lmag")
    level = log.level
    log.addHandler(notes)
    log.setLevel(logging.INFO)
    try:
        return COMMANDS[args.command](args)
    except (_UsageError, ConfigError) as err:  # a value that does not fit what was asked: usage
        parser.exit(2, f"lmag {args.command}: error: {err}\n")
    except (LmagError, FileNotFoundError, FileExistsError) as err:
        parser.exit(1, f"lmag {args.command}: error: {err}\n")
    except KeyboardInterrupt:
        return 130
    except BrokenPipeError:  # the reader went away (`lmag ... | head`): stop quietly, as Unix tools do
        os.dup2(os.open(os.devnull, os.O_WRONLY), sys.stdout.fileno())  # so the exit's flush cannot fail again
        return 141
    finally:
        warnings.showwarning = show
        log.removeHandler(notes)
        log.setLevel(level)

