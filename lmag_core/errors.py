"""Exception hierarchy: every error names what is wrong and what to do about it."""


class LmagError(Exception):
    """Base class of all lmag errors."""


class UnknownSiteError(LmagError, KeyError):
    """A site name that is not in the site registry."""

    def __str__(self) -> str:  # KeyError would quote the message
        return str(self.args[0])


class DataFileNotFoundError(LmagError, FileNotFoundError):
    """A DSSAT input file (FileX, weather, soil, climate) could not be found."""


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
