"""``python -m wmr_ftc.cli``: the ``wmr-ftc`` command."""

import sys

from .main import main

sys.exit(main())
