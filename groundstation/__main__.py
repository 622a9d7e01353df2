"""``python -m groundstation ...``: the same as the ``groundstation`` console script (groundstation.cli)."""

import sys

from groundstation.cli import main

sys.exit(main())
