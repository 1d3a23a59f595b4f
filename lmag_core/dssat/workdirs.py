"""Private working folders for DSSAT runs: creation, layout, removal, and the sweep of orphaned ones.

A folder is removed by ``remove_folder`` (``DSSATRunner.close``), else at interpreter exit; a process
killed outright runs neither, so each folder records its owner's pid and the next ``new_folder`` in the
same parent removes those whose process is gone.

Layout (short names: DSSAT truncates paths beyond 80 characters): ``w/`` weather files, ``h/`` or ``s/``
DSSAT's standard data (trimmed copy or link to the stock folder), soil files and the FileX at the top,
with ``DSSATPRO.L48`` telling DSSAT where each kind of file lives.
"""

from __future__ import annotations

import atexit
import os
import shutil
import tempfile
from pathlib import Path

FOLDER_PREFIX = "lmag-"
OWNER_FILE = "owner.pid"  # the process a working folder belongs to
WEATHER_DIR = "w"
_OPEN_FOLDERS: set[Path] = set()  # removed at interpreter exit if remove_folder() was never called


@atexit.register
def _remove_open_folders() -> None:
    for folder in list(_OPEN_FOLDERS):
        shutil.rmtree(folder, ignore_errors=True)


def remove_orphan_folders(parent: Path) -> None:
    """Remove working folders whose process is gone (killed: no close(), no atexit)."""
    try:
        candidates = [p for p in parent.iterdir() if p.name.startswith(FOLDER_PREFIX)]
    except OSError:
        return
    for folder in candidates:
        try:
            pid = int((folder / OWNER_FILE).read_text())
            os.kill(pid, 0)  # raises if no such process
        except ProcessLookupError:
            shutil.rmtree(folder, ignore_errors=True)
        except (OSError, ValueError):  # not ours, not readable, or a live process of another user
            continue


def new_folder() -> Path:
    """A fresh working folder under ``$LMAG_TMP`` (else the system temp folder), owned by this process."""
    parent = Path(os.environ.get("LMAG_TMP") or tempfile.gettempdir())
    remove_orphan_folders(parent)
    folder = Path(tempfile.mkdtemp(prefix=FOLDER_PREFIX, dir=parent))
    _OPEN_FOLDERS.add(folder)
    (folder / OWNER_FILE).write_text(str(os.getpid()))
    return folder


def remove_folder(folder: Path) -> None:
    shutil.rmtree(folder, ignore_errors=True)
    _OPEN_FOLDERS.discard(folder)


def write_profile(folder: Path, data: Path) -> None:
    """DSSATPRO.L48: where DSSAT finds weather, soil, genotype and standard data (``data``)."""
    weather = folder / WEATHER_DIR
    (folder / "DSSATPRO.L48").write_text(
        f"WED    {weather}\nCLD    {weather}\nWGD    {weather}\n"
        f"MMZ    {folder} dscsm048 MZCER048\nCRD    {data}/Genotype\nPSD    {data}/Pest\n"
        f"SLD    {folder}\nSTD    {data}/StandardData\n"
    )
