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

from .dssat.sites import cache_dir
from .errors import LmagError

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
