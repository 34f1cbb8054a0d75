"""``python -m wmr_ftc.cli``: the ``wmr-ftc`` command."""

import sys

from .app import main

sys.exit(main())
