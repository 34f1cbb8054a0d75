"""The ``wmr-ftc`` command: thin sub-commands over the library.

Exit codes (``EXITS``): 0 success; 1 a simulation that ran but did not succeed (envelope
violation, step budget, integration failure: the message says which and when), or a failure
of the environment (a full or read-only disk, no live Dask worker, a lost scheduler, not
enough memory, a closed output pipe); 2 bad input (a :class:`~wmr_ftc.errors.ConfigError`,
an unreadable file, a path that cannot be one); 130 / 143 an interrupted campaign (SIGINT /
SIGTERM), with the command that resumes it. Always one line on stderr, never a traceback.
Sub-command groups of other modules register themselves through ``register_cli(subparsers)``
(see ``_GROUPS``).
"""

from __future__ import annotations

import argparse
import errno
import importlib
import os
import sys
from pathlib import Path
from typing import Callable, Sequence

from ._io import describe_os_error, elide
from .errors import CampaignInterrupted, ConfigError, EnvironmentFailure

EXIT_OK, EXIT_FAILURE, EXIT_USAGE = 0, 1, 2
EXITS = ("exit status: 0 success; 1 a simulation ran but did not succeed (envelope violation, step budget, "
         "integration failure: the message says which and when), or the environment failed (disk, cluster, "
         "memory, pipe); 2 bad input; 130/143 interrupted (SIGINT/SIGTERM); one line on stderr")
# an OSError with one of these errnos is a path that cannot be (bad input, exit 2); any
# other is the environment's (exit 1)
BAD_PATH_ERRNOS = frozenset({errno.ENOENT, errno.ENOTDIR, errno.ENAMETOOLONG, errno.EISDIR, errno.EEXIST, errno.ELOOP,
                             errno.EINVAL})
MAX_MESSAGE_CHARS = 2000         # one error line at most (long values inside it are elided)

# modules that add their own sub-commands with ``register_cli(sub, groups)``
_GROUPS = ("compare", "campaign_cli", "stress_cli", "rate_cli", "export", "report_cli", "tune_cli")


class _HelpFormatter(argparse.HelpFormatter):
    """Help text with each option's default, unless the text already states it."""

    def _get_help_string(self, action: argparse.Action) -> str | None:
        text = action.help or ""
        if (action.option_strings and action.default not in (None, False, argparse.SUPPRESS)
                and "default" not in text):
            text += " (default: %(default)s)"
        return text


class _Parser(argparse.ArgumentParser):
    def __init__(self, *args, **kwargs) -> None:
        kwargs.setdefault("formatter_class", _HelpFormatter)
        super().__init__(*args, **kwargs)

    def error(self, message: str) -> None:  # argparse's usage errors: exit 2, one message
        self.print_usage(sys.stderr)
        raise ConfigError(message)


# Argument parsers for every sub-command: argparse reports ArgumentTypeError as
# "argument NAME: MESSAGE" and exits 2.
def positive_float(text: str) -> float:
    """A finite number > 0."""
    try:
        value = float(text)
    except ValueError:
        raise argparse.ArgumentTypeError(f"expected a number > 0, got {text!r}") from None
    if not 0 < value < float("inf"):
        raise argparse.ArgumentTypeError(f"expected a finite number > 0, got {text!r}")
    return value


def int_at_least(minimum: int) -> Callable[[str], int]:
    """A parser of integers >= minimum."""
    def parse(text: str) -> int:
        try:
            value = int(text)
        except ValueError:
            raise argparse.ArgumentTypeError(f"expected an integer >= {minimum}, got {text!r}") from None
        if value < minimum:
            raise argparse.ArgumentTypeError(f"expected an integer >= {minimum}, got {text!r}")
        return value
    return parse


def _cmd_reproduce(args: argparse.Namespace) -> int:
    from .reproduce import reproduce

    report = reproduce(Path(args.out), horizon=args.horizon, engine=args.engine, progress=not args.quiet)
    print(report.claims_markdown)
    return EXIT_OK


def _cmd_simulate(args: argparse.Namespace) -> int:
    from .reproduce import simulate_to_dir
    from .scenarios import load_scenario

    scn = load_scenario(args.scenario)
    result = simulate_to_dir(scn, Path(args.out), engine=args.engine, figures=not args.no_figures)
    print(f"{scn.name}: {result.status}: {result.message}")
    print(f"wrote {args.out}/result.npz, metrics.json" + ("" if args.no_figures else ", figures/"))
    return EXIT_OK if result.success else EXIT_FAILURE


def _cmd_scenario_show(args: argparse.Namespace) -> int:
    from .scenarios import get_preset, scenario_to_toml

    kwargs = {} if args.controller is None else {"controller": args.controller}
    sys.stdout.write(scenario_to_toml(get_preset(args.name, **kwargs), comments=not args.plain))
    return EXIT_OK


def _cmd_scenario_list(args: argparse.Namespace) -> int:
    from .scenarios import PRESETS

    width = max(map(len, PRESETS))
    for name, make in sorted(PRESETS.items()):
        summary = (make.__doc__ or "").strip().split("\n")[0]
        print(f"{name:<{width}}  {summary}")
    return EXIT_OK


def _cmd_scenario_keys(args: argparse.Namespace) -> int:
    from .scenario_keys import keys_table

    sys.stdout.write(keys_table(args.section))
    return EXIT_OK


def _cmd_scenario_check(args: argparse.Namespace) -> int:
    from .scenarios import load_scenario

    scn = load_scenario(args.scenario)
    print(f"{args.scenario}: valid ({scn.controller.law}, horizon {scn.horizon:g} s, "
          f"{'forward' if scn.direction > 0 else 'reverse'} driving)")
    return EXIT_OK


def subgroup(sub: argparse._SubParsersAction, groups: dict, name: str, help: str) -> argparse._SubParsersAction:
    """The sub-command group ``name`` (e.g. ``stress``), created on first request, so that
    several modules can add commands to one group."""
    if name not in groups:
        group = sub.add_parser(name, help=help)
        groups[name] = group.add_subparsers(dest=f"{name}_command", required=True, parser_class=_Parser)
    return groups[name]


def build_parser() -> argparse.ArgumentParser:
    parser = _Parser(prog="wmr-ftc", description="Simulate, compare and stress-test fault-tolerant "
                     "prescribed-performance controllers of wheeled mobile robots.", epilog=EXITS)
    from .results import package_version

    parser.add_argument("--version", action="version", version=f"wmr-ftc {package_version()}")
    sub = parser.add_subparsers(dest="command", required=True, parser_class=_Parser)

    rep = sub.add_parser("reproduce", help="reproduce the paper's Section 5 (figures, metrics.json, claims.md)")
    rep.add_argument("--out", required=True, help="output directory")
    rep.add_argument("--horizon", type=positive_float, default=60.0, help="simulated seconds")
    rep.add_argument("--engine", default="reference", choices=("reference", "compiled"),
                     help="scipy solve_ivp (reference) or the numba engine (compiled)")
    rep.add_argument("--quiet", action="store_true", help="no progress display")
    rep.set_defaults(func=_cmd_reproduce)

    sim = sub.add_parser("simulate", help="simulate one scenario file (or preset name)", epilog=EXITS)
    sim.add_argument("scenario", help="scenario TOML file, or a preset name such as 'paper'")
    sim.add_argument("--out", required=True, help="output directory")
    sim.add_argument("--engine", default="reference", choices=("reference", "compiled"),
                     help="scipy solve_ivp (reference) or the numba engine (compiled)")
    sim.add_argument("--no-figures", action="store_true", help="write result.npz and metrics.json only")
    sim.set_defaults(func=_cmd_simulate)

    scn = sub.add_parser("scenario", help="scenario presets and files")
    scn_sub = scn.add_subparsers(dest="scenario_command", required=True, parser_class=_Parser)
    show = scn_sub.add_parser("show", help="print a preset as commented TOML, ready to copy and edit")
    show.add_argument("name", help="preset name (wmr-ftc scenario list)")
    show.add_argument("--controller", default=None, help="law to put in the preset (default: the preset's)")
    show.add_argument("--plain", action="store_true", help="no comments, keys in the library's order")
    show.set_defaults(func=_cmd_scenario_show)
    lst = scn_sub.add_parser("list", help="list the presets, one line each")
    lst.set_defaults(func=_cmd_scenario_list)
    keys = scn_sub.add_parser("keys", help="list a section's keys with types, units and defaults")
    keys.add_argument("section", help="e.g. robot, faults.right.step, disturbance.noise, sampled, "
                      "envelopes.k; empty ('') for the top level")
    keys.set_defaults(func=_cmd_scenario_keys)
    check = scn_sub.add_parser("check", help="validate a scenario file")
    check.add_argument("scenario", help="scenario TOML file, or a preset name")
    check.set_defaults(func=_cmd_scenario_check)

    groups: dict[str, argparse._SubParsersAction] = {"": sub}
    for module_name in _GROUPS:
        try:
            module = importlib.import_module(f"wmr_ftc.{module_name}")
        except ModuleNotFoundError as exc:
            if exc.name == f"wmr_ftc.{module_name}":
                continue  # that group is not part of this build
            raise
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
    except KeyboardInterrupt:
        _error("interrupted")
        return 130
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
