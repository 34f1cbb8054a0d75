"""Exception types of wmr-ftc.

Bad input raises :class:`ConfigError` (a ``ValueError``) with a message that names the
field in backticks, the expected and the received value; a numerical failure is data
(``SimulationResult.status``) unless the caller asks for :class:`SimulationError`.
"""

from __future__ import annotations


class ConfigError(ValueError):
    """A scenario, campaign or command-line input is invalid."""


class InfeasibleInitialState(ConfigError):
    """The initial state violates one of the paper's conditions (7), (12) or (19)."""


class UnsupportedByEngine(ConfigError):
    """The chosen engine cannot represent part of the scenario."""


class SimulationError(RuntimeError):
    """A simulation did not complete (raised only with ``throw=True``)."""


def field_error(field: str, expected: str, received: object, *, hint: str = "") -> ConfigError:
    """Build the house-style message: ```field`: expected ..., got ...``."""
    message = f"`{field}`: expected {expected}, got {received!r}"
    if hint:
        message += f" ({hint})"
    return ConfigError(message)
