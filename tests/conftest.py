import os
from pathlib import Path

import pytest

DATA = os.environ.get("LMAG_DSSAT_DATA", "")
HAVE_DATA = bool(DATA) and (Path(DATA) / "Maize" / "UFGA8201.MZX").is_file()
if os.environ.get("CI") and not HAVE_DATA:
    # In CI the data must be there: a skipped environment test would hide a broken set-up.
    raise RuntimeError("CI run without LMAG_DSSAT_DATA pointing at DSSAT's public data (../shared/dssat)")

needs_data = pytest.mark.skipif(
    not HAVE_DATA,
    reason="LMAG_DSSAT_DATA does not point at DSSAT's public data (make test sets it when ../shared/dssat exists)",
)


# Property tests (tests/test_properties_*.py): the same examples on every run by default (make test); another
# seed's with `--hypothesis-profile=seeded --hypothesis-seed=N`. No example database: nothing is written.
try:
    from hypothesis import HealthCheck, settings
except ImportError:  # the dev extra is not installed: only the property tests need it
    pass
else:
    _quiet = [HealthCheck.too_slow, HealthCheck.filter_too_much, HealthCheck.data_too_large]
    settings.register_profile("lmag", derandomize=True, deadline=None, database=None, suppress_health_check=_quiet)
    settings.register_profile("seeded", derandomize=False, deadline=None, database=None, suppress_health_check=_quiet)
    settings.load_profile("lmag")
