"""The ``wmr-ftc`` command: :mod:`.app` (the parser, exit codes, error handling),
:mod:`.common` (what every command shares) and one module per command group."""

from __future__ import annotations

from .app import main

__all__ = ["main"]
