"""``python -m gppo.cli``: the console script."""

import sys

from gppo.cli import main

sys.exit(main())
