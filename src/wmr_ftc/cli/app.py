"""The ``wmr-ftc`` command: the parser over every command group, the exit codes, one-line errors.

Exit codes (``EXITS``): 0 success; 1 a simulation that ran but did not succeed (envelope
violation, step budget, integration failure: the message says which and when), or a failure
of the environment (a full or read-only disk, no live Dask worker, a lost scheduler, not
enough memory, a closed output pipe); 2 bad input (a :class:`~wmr_ftc.errors.ConfigError`,
an unreadable file, a path that cannot be one); 130 / 143 an interrupted campaign (SIGINT /
SIGTERM), with the command that resumes it (any other SIGINT or SIGTERM is :mod:`.entry`'s,
whose ``main`` calls this one). Always one line on stderr, never a traceback.
Each command group is one module of this package with ``register_cli(sub, groups)``
(:data:`COMMAND_MODULES`, in the order of ``--help``).
"""

from __future__ import annotations

import argparse
import os
import sys
from typing import Sequence

from .._io import describe_os_error
from .._version import package_version
from ..errors import CampaignInterrupted, ConfigError, EnvironmentFailure, elide
from . import campaign, compare, export, report, reproduce, scenario, simulate, stress, tune
from .common import BAD_PATH_ERRNOS, EXITS, EXIT_FAILURE, EXIT_USAGE, Parser

MAX_MESSAGE_CHARS = 2000         # one error line at most (long values inside it are elided)
COMMAND_MODULES = (reproduce, simulate, scenario, compare, stress, campaign, tune, report, export)


def build_parser() -> argparse.ArgumentParser:
    parser = Parser(prog="wmr-ftc", description="Simulate, compare and stress-test fault-tolerant "
                    "prescribed-performance controllers of wheeled mobile robots.", epilog=EXITS)
    parser.add_argument("--version", action="version", version=f"wmr-ftc {package_version()}")
    sub = parser.add_subparsers(dest="command", required=True, parser_class=Parser)
    groups: dict[str, argparse._SubParsersAction] = {"": sub}
    for module in COMMAND_MODULES:
        module.register_cli(sub, groups)
    return parser


def _one_line(message: str) -> str:
    """The error message as one line of bounded length: every long word elided."""
    words = [elide(w, 200) if len(w) > 200 else w for w in str(message).replace("\n", " ").split(" ")]
    return elide(" ".join(words), MAX_MESSAGE_CHARS)


def _error(message: str) -> None:
    try:
        print(f"wmr-ftc: error: {_one_line(message)}", file=sys.stderr)
    except (OSError, ValueError):
        pass  # stderr itself is gone


def main(argv: Sequence[str] | None = None) -> int:
    try:
        parser = build_parser()
        args = parser.parse_args(argv)
        code = int(args.func(args))
        sys.stdout.flush()   # a closed pipe shows up here, inside the handlers below
        return code
    except ConfigError as exc:
        _error(str(exc))
        return EXIT_USAGE
    except CampaignInterrupted as exc:
        _error(exc.message)
        return 128 + int(exc.signum)
    except BrokenPipeError:
        # the reader of stdout went away (``| head``): stop writing, say so on stderr
        try:
            devnull = os.open(os.devnull, os.O_WRONLY)
            os.dup2(devnull, sys.stdout.fileno())
        except (OSError, ValueError):
            pass
        _error("the output pipe was closed before all output was written (BrokenPipeError)")
        return EXIT_FAILURE
    except EnvironmentFailure as exc:
        _error(str(exc))
        return EXIT_FAILURE
    except OSError as exc:
        _error(describe_os_error(exc))
        return EXIT_USAGE if exc.errno in BAD_PATH_ERRNOS else EXIT_FAILURE
    except MemoryError:
        _error("out of memory (MemoryError); use a smaller input (a shorter horizon, a coarser "
               "`solver.output_dt`, fewer runs per chunk)")
        return EXIT_FAILURE
    except RecursionError:
        _error("an input nested too deeply to process (RecursionError)")
        return EXIT_USAGE


if __name__ == "__main__":  # pragma: no cover
    sys.exit(main())
