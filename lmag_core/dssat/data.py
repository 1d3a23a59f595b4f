"""``lmag data download``: DSSAT's public experiment, weather and soil files into the user cache.

Files come from DSSAT's public data repository at a pinned commit and are checked against the
SHA-256 sums in ``lmag_core/data_manifest.json``; each file is written to a temporary name and renamed
only once verified, so an interrupted download never leaves a half-written file behind.
"""

from __future__ import annotations

import hashlib
import json
import os
import urllib.error
import urllib.request
from importlib import resources
from pathlib import Path

from lmag_core.errors import DataFileNotFoundError, LmagError

DATA_ENV = "LMAG_DSSAT_DATA"
CACHE_ENV = "LMAG_CACHE"
DATA_COMMIT = "ac780c7532a4babafdf9156051358c5fdf0933e6"  # DSSAT/dssat-csm-data, pinned


def cache_dir() -> Path:
    """Where ``lmag data download`` puts DSSAT's public files."""
    base = os.environ.get(CACHE_ENV) or os.path.join(os.path.expanduser("~"), ".cache", "lmag")
    return Path(base) / "dssat-data" / DATA_COMMIT[:12]


def data_roots() -> list[Path]:
    """Folders searched for DSSAT's public files, in order: ``$LMAG_DSSAT_DATA``, then the user cache."""
    roots = []
    if os.environ.get(DATA_ENV, "").strip():
        roots.append(Path(os.environ[DATA_ENV]).expanduser())
    roots.append(cache_dir())
    return roots


def find_data_file(relative: str) -> Path:
    """A DSSAT data file such as ``Maize/UFGA8201.MZX``; raises naming the file and the folders searched."""
    roots = data_roots()
    for root in roots:
        if (root / relative).is_file():
            return root / relative
    searched = ", ".join(str(r) for r in roots)
    raise DataFileNotFoundError(
        f"DSSAT data file {relative!r} not found (searched: {searched}). Point {DATA_ENV} at a copy of "
        f"DSSAT's public data (folders Maize/, Weather/, Soil/), or run `lmag data download`."
    )
URL_ENV = "LMAG_DATA_URL"


class DataDownloadError(LmagError):
    """DSSAT's data could not be downloaded or did not match its checksum."""


def manifest() -> dict:
    return json.loads(resources.files("lmag_core").joinpath("data_manifest.json").read_text())


def base_url() -> str:
    m = manifest()
    default = f"https://raw.githubusercontent.com/{m['repository']}/{m['commit']}/"
    return os.environ.get(URL_ENV, default).rstrip("/") + "/"


def download(target: Path | None = None, timeout_s: float = 30.0, progress=print) -> Path:
    """Fetch every file of the manifest into ``target`` (default: the user cache); returns the folder."""
    target = Path(target) if target else cache_dir()
    files = manifest()["files"]
    url = base_url()
    for i, (relative, sha) in enumerate(sorted(files.items())):
        dest = target / relative
        if dest.is_file() and hashlib.sha256(dest.read_bytes()).hexdigest() == sha:
            continue
        try:
            with urllib.request.urlopen(url + relative, timeout=timeout_s) as response:
                content = response.read()
        except (urllib.error.URLError, TimeoutError, OSError) as e:
            raise DataDownloadError(
                f"could not download {relative} from {url} ({e}). Without a network, copy DSSAT's public data "
                f"(Maize/, Weather/, Soil/) to a folder and set LMAG_DSSAT_DATA to it."
            ) from None
        got = hashlib.sha256(content).hexdigest()
        if got != sha:
            raise DataDownloadError(f"{relative}: checksum {got[:12]}… does not match the pinned {sha[:12]}…")
        dest.parent.mkdir(parents=True, exist_ok=True)
        tmp = dest.with_name(dest.name + ".part")
        tmp.write_bytes(content)
        os.replace(tmp, dest)
        if progress:
            progress(f"[{i + 1}/{len(files)}] {relative}")
    return target
