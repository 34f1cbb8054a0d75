"""The ``wmr-ftc`` command: :mod:`.main` (the parser, exit codes, error handling),
:mod:`.common` (what every command shares) and one module per command group."""

from __future__ import annotations

from .main import main

__all__ = ["main"]
