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
