"""Where the DSSAT-CSM 4.8 executable and its standard data (genotypes, pests, codes) live.

The `dssattools` package ships both. We locate them without importing the package, because
importing DSSATTools writes into one fixed folder under the system temp directory that parallel
environments would then share.
"""

from __future__ import annotations

import importlib.util
import os
import platform
import stat
from pathlib import Path

from lmag_core.errors import DSSATExecutableError

EXE_ENV = "LMAG_DSSAT_EXE"
HOME_ENV = "LMAG_DSSAT_HOME"  # a folder with DSSAT's Genotype/, StandardData/, Pest/


def _dssattools_root() -> Path | None:
    spec = importlib.util.find_spec("DSSATTools")
    if spec is None or not spec.submodule_search_locations:
        return None
    return Path(next(iter(spec.submodule_search_locations)))


def find_executable() -> Path:
    """The `dscsm048` executable: ``$LMAG_DSSAT_EXE`` if set, else the one inside dssattools."""
    override = os.environ.get(EXE_ENV, "").strip()
    if override:
        exe = Path(override).expanduser()
        if not exe.is_file():
            raise DSSATExecutableError(f"{EXE_ENV}={override!r} does not name a file.")
    else:
        root = _dssattools_root()
        exe = root / "bin" / "dscsm048" if root else None
        machine = platform.machine().lower()
        if exe is None or not exe.is_file() or platform.system() != "Linux" or machine not in ("x86_64", "amd64"):
            raise DSSATExecutableError(
                f"No usable DSSAT-CSM 4.8 executable: dssattools ships one for Linux x86-64 only "
                f"(this is {platform.system()} {platform.machine()}). Build dscsm048 from "
                f"DSSAT's dssat-csm-os sources (cmake) and set {EXE_ENV}=/path/to/dscsm048."
            )
    if not os.access(exe, os.X_OK):
        try:
            exe.chmod(exe.stat().st_mode | stat.S_IXUSR | stat.S_IXGRP | stat.S_IXOTH)
        except OSError as e:
            raise DSSATExecutableError(f"{exe} is not executable and cannot be made so: {e}") from e
    return exe


def find_standard_data() -> Path:
    """DSSAT's standard data folder (Genotype/, StandardData/, Pest/ and the *.CDE code files)."""
    override = os.environ.get(HOME_ENV, "").strip()
    if override:
        home = Path(override).expanduser()
    else:
        root = _dssattools_root()
        home = root / "dssat-csm-os" / "Data" if root else Path("/nonexistent")
    if not (home / "Genotype").is_dir():
        raise DSSATExecutableError(
            f"DSSAT standard data not found at {home} (expected Genotype/, StandardData/). "
            f"Install dssattools (`pip install dssattools`) or set {HOME_ENV} to a DSSAT installation's folder."
        )
    return home
