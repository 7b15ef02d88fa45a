"""``python -m pipelines.cli``: the same entry point as the ``clear-data`` script."""

import sys

from pipelines.cli import main

sys.exit(main())
