"""Running DSSAT-CSM once, in a private working folder, and reading back the daily outputs."""

from __future__ import annotations

import atexit
import datetime as dt
import os
import shutil
import subprocess
import tempfile
from pathlib import Path

from ..errors import DSSATRunError
from .executable import find_executable, find_standard_data
from .outputs import OUTPUT_FILES, SimulatedSeason, parse_season

FILEX_NAME = "LMAG0001.MZX"
_OPEN_FOLDERS: set[Path] = set()  # removed at interpreter exit if close() was never called


@atexit.register
def _remove_open_folders() -> None:
    for folder in list(_OPEN_FOLDERS):
        shutil.rmtree(folder, ignore_errors=True)
CO2_FILE = "CO2048.WDA"
CUL_FILE = "MZCER048.CUL"  # CERES-Maize cultivars


def trim_cultivars(path: Path, cultivars: tuple[str, ...]) -> str:
    """A cultivar file with its headers and comments but only the data rows of ``cultivars``."""
    keep = []
    for line in path.read_text(errors="replace").splitlines():
        if not line.strip() or line[0] in "*@!$" or line.split()[0] in cultivars:
            keep.append(line)
    return "\n".join(keep) + "\n"


def trim_co2(path: Path, first: int, last: int) -> str:
    """DSSAT's CO2 history with only the monthly rows of years first..last (header kept)."""
    out, in_table = [], False
    for line in path.read_text(errors="replace").splitlines():
        if line.startswith("@ YEAR"):
            in_table = True
            out.append(line)
            continue
        if in_table:
            tok = line.split()
            if tok and tok[0].isdigit() and not first <= int(tok[0]) <= last:
                continue
        out.append(line)
    return "\n".join(out) + "\n"


class DSSATRunner:
    """Owns one working folder; each :meth:`run` writes a FileX there, runs dscsm048 and parses it.

    ``inputs`` maps a file name to its text or to a path: weather files (``*.WTH``, ``*.CLI``) go to
    the folder's weather directory, soil files (``*.SOL``) beside the FileX. Parallel environments each
    own a runner, so they never share files. ``close()`` removes the folder.

    DSSAT parses its whole CO2 history (800 lines) and maize cultivar file (260 lines) at every start,
    a third of a short run's instructions. Given ``years`` (first, last) and ``cultivars`` (IDs), the
    runner gives it copies with only those rows; the values it uses, and so its outputs, are the same
    (tests compare against runs on the stock files).
    """

    def __init__(
        self,
        inputs: dict[str, str | Path],
        timeout_s: float = 60.0,
        years: tuple[int, int] | None = None,
        cultivars: tuple[str, ...] = (),
    ):
        self.exe = find_executable()
        self.home = find_standard_data()
        self.timeout_s = timeout_s
        # DSSAT truncates long paths (80 characters): keep the folder name short.
        self.folder = Path(tempfile.mkdtemp(prefix="lmag-", dir=os.environ.get("LMAG_TMP")))
        _OPEN_FOLDERS.add(self.folder)
        self.runs = 0  # DSSAT executions so far (the cost the environment minimises)
        try:
            self._standard_data(self.folder / "h", years, tuple(cultivars))
            weather = self.folder / "w"
            weather.mkdir()
            for name, content in inputs.items():
                target = (weather if name.upper().endswith((".WTH", ".CLI")) else self.folder) / name
                if isinstance(content, Path):
                    target.symlink_to(content.resolve())
                else:
                    target.write_text(content)
            f, h = self.folder, self.folder / "h"
            (self.folder / "DSSATPRO.L48").write_text(
                f"WED    {weather}\nCLD    {weather}\nWGD    {weather}\n"
                f"MMZ    {f} dscsm048 MZCER048\nCRD    {h}/Genotype\nPSD    {h}/Pest\n"
                f"SLD    {f}\nSTD    {h}/StandardData\n"
            )
        except BaseException:
            self.close()
            raise

    def _standard_data(self, h: Path, years: tuple[int, int] | None, cultivars: tuple[str, ...]) -> None:
        if years is None and not cultivars:
            h.symlink_to(self.home, target_is_directory=True)
            return
        trimmed = {}
        if years is not None:
            trimmed[("StandardData", CO2_FILE)] = trim_co2(self.home / "StandardData" / CO2_FILE, *years)
        if cultivars:
            trimmed[("Genotype", CUL_FILE)] = trim_cultivars(self.home / "Genotype" / CUL_FILE, cultivars)
        h.mkdir()
        for entry in self.home.iterdir():
            if entry.name not in {folder for folder, _ in trimmed}:
                (h / entry.name).symlink_to(entry)
                continue
            (h / entry.name).mkdir()
            for item in entry.iterdir():
                if (entry.name, item.name) not in trimmed:
                    (h / entry.name / item.name).symlink_to(item)
        for (folder, name), text in trimmed.items():
            (h / folder / name).write_text(text)

    def run(self, filex: str, start: dt.date, forced_end: dt.date | None = None, treatment: int = 1) -> SimulatedSeason:
        """Simulate one season from a FileX text; raises DSSATRunError with DSSAT's own message."""
        if not self.folder.exists():
            raise DSSATRunError("this DSSAT runner was closed; create a new environment")
        for name in (*OUTPUT_FILES, "WARNING.OUT", "ERROR.OUT"):
            (self.folder / name).unlink(missing_ok=True)
        (self.folder / FILEX_NAME).write_text(filex)
        env = {"PATH": os.environ.get("PATH", "/usr/bin:/bin"), "DSSAT_HOME": f"{self.folder / 'h'}/"}
        self.runs += 1
        try:
            proc = subprocess.run(
                [str(self.exe), "C", FILEX_NAME, str(treatment)],
                cwd=self.folder,
                env=env,
                stdin=subprocess.DEVNULL,  # on an error DSSAT waits for <ENTER>; never let it hang
                capture_output=True,
                text=True,
                errors="replace",
                timeout=self.timeout_s,
            )
        except subprocess.TimeoutExpired:
            raise DSSATRunError(
                f"DSSAT did not finish within {self.timeout_s:.0f} s (working folder {self.folder}); "
                "raise timeout_s if the machine is slow"
            ) from None
        try:
            if proc.returncode != 0 or "terminated" in proc.stdout.lower():
                raise DSSATRunError("DSSAT failed")
            return parse_season(self.folder, start, forced_end)
        except DSSATRunError as e:
            raise DSSATRunError(f"{e}\n{self.diagnostics(proc.stdout)}") from None

    def diagnostics(self, stdout: str) -> str:
        """DSSAT's own words: ERROR.OUT/MODEL.ERR, the end of WARNING.OUT and of stdout."""
        parts = []
        for name in ("ERROR.OUT", "MODEL.ERR"):
            p = self.folder / name
            if p.exists():
                parts.append(f"--- {name}\n" + p.read_text(errors="replace").strip()[-2000:])
        p = self.folder / "WARNING.OUT"
        if p.exists():
            lines = [ln.rstrip() for ln in p.read_text(errors="replace").splitlines() if ln.strip()]
            parts.append("--- WARNING.OUT (end)\n" + "\n".join(lines[-15:]))
        tail = "\n".join(ln for ln in stdout.splitlines() if ln.strip())[-1500:]
        parts.append("--- DSSAT stdout (end)\n" + tail)
        return "\n".join(parts)

    def close(self) -> None:
        shutil.rmtree(self.folder, ignore_errors=True)
        _OPEN_FOLDERS.discard(self.folder)

    def __enter__(self) -> DSSATRunner:
        return self

    def __exit__(self, *exc) -> None:
        self.close()

    def __del__(self) -> None:  # a forgotten close() must not leave folders behind
        try:
            self.close()
        except Exception:
            pass
