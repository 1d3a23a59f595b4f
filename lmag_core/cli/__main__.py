"""``python -m lmag_core.cli``: the ``lmag`` command."""

import sys

from lmag_core.cli import main

sys.exit(main())
