"""Exception types of wmr-ftc, and the helpers that write their messages (field_error, elide, did_you_mean).

Bad input raises :class:`ConfigError` (a ``ValueError``) with a message that names the
field in backticks, the expected and the received value; a numerical failure is data
(``SimulationResult.status``) unless the caller asks for :class:`SimulationError`.
"""

from __future__ import annotations

import difflib
from typing import Iterable


ELIDE_CHARS = 120                       # a value echoed in a message is cut to about this


def elide(text: str, limit: int = ELIDE_CHARS) -> str:
    """``text`` cut in the middle to about ``limit`` characters, saying how long it was."""
    text = str(text)
    if len(text) <= limit:
        return text
    half = max(limit // 2 - 10, 8)
    return f"{text[:half]}…{text[-half:]} ({len(text)} characters)"


class ConfigError(ValueError):
    """A scenario, campaign or command-line input is invalid."""


class InfeasibleInitialState(ConfigError):
    """The initial state violates one of the paper's conditions (7), (12) or (19)."""


class UnsupportedByEngine(ConfigError):
    """The chosen engine cannot represent part of the scenario."""


class EnvironmentFailure(RuntimeError):
    """The environment failed, not the input: a file system (full, read-only), a Dask
    cluster without live workers, a lost scheduler, not enough memory. The command line
    prints its one-line message and exits with status 1."""


class CampaignInterrupted(KeyboardInterrupt):
    """A campaign stopped by SIGINT (Ctrl-C) or SIGTERM after closing its session in the
    manifest; ``message`` says how to resume, ``signum`` is the signal."""

    def __init__(self, message: str, signum: int) -> None:
        super().__init__(message)
        self.message = message
        self.signum = signum


class SimulationError(RuntimeError):
    """A simulation did not complete (raised only with ``throw=True``)."""


def field_error(field: str, expected: str, received: object, *, hint: str = "") -> ConfigError:
    """Build the house-style message: ```field`: expected ..., got ...``."""
    try:
        shown = elide(repr(received))
    except Exception:  # noqa: BLE001 - a value whose repr raises is still named
        shown = f"<a {type(received).__name__} that cannot be printed>"
    message = f"`{field}`: expected {expected}, got {shown}"
    if hint:
        message += f" ({hint})"
    return ConfigError(message)


def did_you_mean(received: object, choices: Iterable[str]) -> str:
    """``"did you mean `x`?"`` for the choice closest to ``received``, or ``""``."""
    if not isinstance(received, str):
        return ""
    # separators and case are the commonest slips (mixed-gain for mixed_gain); compare without them
    normal = {c.replace("-", "_").lower(): c for c in choices}
    match = difflib.get_close_matches(received.replace("-", "_").lower(), list(normal), n=1, cutoff=0.75)
    return f"did you mean `{normal[match[0]]}`?" if match else ""


def closest(received: object, choices: Iterable[str]) -> str:
    """:func:`did_you_mean` as a message suffix: ``" (did you mean `x`?)"`` or ``""``."""
    hint = did_you_mean(received, choices)
    return f" ({hint})" if hint else ""
