"""``wmr-ftc scenario show | list | keys | check``: the presets and the scenario format."""

from __future__ import annotations

import argparse
import contextlib
import sys

from ..presets import PRESETS, get_preset, load_scenario
from ..scenario_format import scenario_to_json, scenario_to_toml
from ..scenario_keys import keys_table
from ..user_laws import is_user_law, no_import
from .common import EXIT_OK, Parser


def _cmd_scenario_show(args: argparse.Namespace) -> int:
    kwargs = {} if args.controller is None else {"controller": args.controller}
    scn = get_preset(args.name, **kwargs)
    sys.stdout.write(scenario_to_json(scn) if args.json else scenario_to_toml(scn, comments=not args.plain))
    return EXIT_OK


def _cmd_scenario_list(args: argparse.Namespace) -> int:
    width = max(map(len, PRESETS))
    for name, make in sorted(PRESETS.items()):
        summary = (make.__doc__ or "").strip().split("\n")[0]
        print(f"{name:<{width}}  {summary}")
    return EXIT_OK


def _cmd_scenario_keys(args: argparse.Namespace) -> int:
    sys.stdout.write(keys_table(args.section))
    return EXIT_OK


def _cmd_scenario_check(args: argparse.Namespace) -> int:
    with no_import() if args.no_import else contextlib.nullcontext():
        scn = load_scenario(args.scenario)
    unchecked = args.no_import and is_user_law(scn.controller.law)
    print(f"{args.scenario}: valid ({scn.controller.law}, horizon {scn.horizon:g} s, "
          f"{'forward' if scn.direction > 0 else 'reverse'} driving)"
          + ("; the law was not imported: its gains and its output are unchecked" if unchecked else ""))
    return EXIT_OK


CHECK_HELP = ("validate a scenario file. A user law (law = \"package.module:function\") is imported to be checked, "
              "and importing a module runs its code: a scenario file that names one is as trusted as a Python file "
              "(__main__ and standard-library modules are refused, never imported); --no-import checks the rest "
              "without importing it")


def register_cli(sub: argparse._SubParsersAction, groups: dict) -> None:
    scn = sub.add_parser("scenario", help="scenario presets and files")
    scn_sub = scn.add_subparsers(dest="scenario_command", required=True, parser_class=Parser)
    show = scn_sub.add_parser("show", help="print a preset as commented TOML, ready to copy and edit")
    show.add_argument("name", help="preset name (wmr-ftc scenario list)")
    show.add_argument("--controller", default=None, help="law to put in the preset (default: the preset's)")
    how = show.add_mutually_exclusive_group()
    how.add_argument("--plain", action="store_true", help="no comments, keys in the library's order")
    how.add_argument("--json", action="store_true", help="as JSON (the same keys; load it from a *.json file)")
    show.set_defaults(func=_cmd_scenario_show)
    lst = scn_sub.add_parser("list", help="list the presets, one line each")
    lst.set_defaults(func=_cmd_scenario_list)
    keys = scn_sub.add_parser("keys", help="list a section's keys with types, units and defaults")
    keys.add_argument("section", help="e.g. robot, faults.right.step, disturbance.noise, sampled, "
                      "envelopes.k; empty ('') for the top level")
    keys.set_defaults(func=_cmd_scenario_keys)
    check = scn_sub.add_parser("check", help="validate a scenario file (naming a user law imports its module)",
                               description=CHECK_HELP)
    check.add_argument("scenario", help="scenario file (TOML, or JSON if named *.json), or a preset name")
    check.add_argument("--no-import", action="store_true",
                       help="do not import a user law's module (its path is checked; its gains and output are not)")
    check.set_defaults(func=_cmd_scenario_check)

