"""The ``wmr-ftc`` command: :mod:`.entry` (the entry point, light to import: it handles
Ctrl-C before anything heavy loads), :mod:`.app` (the parser, exit codes, error handling),
:mod:`.common` (what every command shares) and one module per command group."""

from __future__ import annotations

from .entry import main

__all__ = ["main"]
