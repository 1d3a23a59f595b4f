"""Exception hierarchy: every error names what is wrong and what to do about it."""

from __future__ import annotations

from pathlib import Path


class LmagError(Exception):
    """Base class of all lmag errors."""


class UnknownSiteError(LmagError, KeyError):
    """A site name that is not in the site registry."""

    def __str__(self) -> str:  # KeyError would quote the message
        return str(self.args[0])


class DataFileNotFoundError(LmagError, FileNotFoundError):
    """A DSSAT input file (FileX, weather, soil, climate) could not be found."""


class DataFileError(LmagError, ValueError):
    """A DSSAT input file that is damaged or incomplete; the message names the file, the line and the fix."""


class DataFileWarning(UserWarning):
    """A DSSAT input file that passes the checks but may not be what it should (e.g. it differs from
    DSSAT's public copy), or that was left out (a historical weather year)."""


class SeasonNotMaturedWarning(RuntimeWarning):
    """A season ended without physiological maturity (crop failure, or DSSAT stopped early): its grain
    yield is not a harvest. The message carries DSSAT's own words where it wrote any."""


class DSSATExecutableError(LmagError):
    """The DSSAT-CSM executable is missing or cannot run on this platform."""


class DSSATRunError(LmagError):
    """DSSAT ran but failed; the message carries DSSAT's own words."""


class InvalidActionError(LmagError, ValueError):
    """An action outside the action space."""


class InvalidWeightsError(LmagError, ValueError):
    """Reward weights that are not four finite numbers."""


class ModelNotAvailableError(LmagError):
    """A language model that cannot be loaded offline."""


class ConfigError(LmagError, ValueError):
    """A configuration value of the wrong type or out of range; the message names the field."""


class UnknownPolicyError(LmagError, KeyError):
    """A name of the shipped-policy form (``site/reward/agent``) that is not shipped; the message lists them."""

    def __str__(self) -> str:  # KeyError would quote the message
        return str(self.args[0])


class ShippingError(LmagError):
    """A trained agent that cannot be shipped as asked (name, training mode, size budget); says what to do."""


class PolicyNotFoundError(LmagError, FileNotFoundError):
    """A policy or schedule named by a path or name that is neither a known name nor an existing file or folder."""


class SeasonStateError(LmagError, RuntimeError):
    """A call the season's state does not allow: a step before reset, after the season ended, or after close."""


class TrainingDivergedError(LmagError):
    """A non-finite reward, TD target or loss during training; the message names the season, and the run's
    latest checkpoint (written before it) still resumes."""


class InvalidPolicyError(LmagError, TypeError):
    """An object given as a policy that is neither a policy nor a name or folder of one."""


class NoCheckpointError(LmagError, FileNotFoundError):
    """A run folder without the checkpoint asked for (no pointer yet: no season finished)."""


class RunFileError(LmagError):
    """A run or agent file that is missing, damaged or not this run's: the message names it and what to do."""

    def __init__(self, path: str | Path, problem: str, todo: str = "") -> None:
        self.path, self.problem, self.todo = Path(path), problem, todo
        super().__init__(f"{path}: {problem}" + (f"; {todo}" if todo else ""))

    def with_todo(self, todo: str) -> RunFileError:
        """The same error with another piece of advice."""
        return RunFileError(self.path, self.problem, todo)


def damaged(path: str | Path, err: BaseException, todo: str = "") -> RunFileError:
    """The RunFileError of a file that could not be read (``err``: what the reader raised)."""
    if isinstance(err, FileNotFoundError):
        return RunFileError(path, "missing", todo)
    text = str(err).strip().splitlines()[0] if str(err).strip() else ""
    return RunFileError(path, f"damaged or not the expected file ({type(err).__name__}: {text[:200]})", todo)
