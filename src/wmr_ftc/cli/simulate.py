"""``wmr-ftc simulate SCENARIO --out DIR``: one run, its result file, metrics and figures."""

from __future__ import annotations

import argparse
from pathlib import Path

from ..presets import load_scenario
from ..studies.reproduce import simulate_to_dir
from .common import EXITS, EXIT_FAILURE, EXIT_OK, add_engine_argument, out_path


def _cmd_simulate(args: argparse.Namespace) -> int:
    scn = load_scenario(args.scenario)
    result = simulate_to_dir(scn, Path(args.out), engine=args.engine, figures=not args.no_figures)
    print(f"{scn.name}: {result.status}: {result.message}")
    print(f"wrote {args.out}/result.npz, metrics.json" + ("" if args.no_figures else ", figures/"))
    return EXIT_OK if result.success else EXIT_FAILURE


def register_cli(sub: argparse._SubParsersAction, groups: dict) -> None:
    sim = sub.add_parser("simulate", help="simulate one scenario file (or preset name)", epilog=EXITS)
    sim.add_argument("scenario", help="scenario file (TOML, or JSON if named *.json), or a preset name such as 'paper'")
    sim.add_argument("--out", type=out_path, required=True, help="output directory")
    add_engine_argument(sim)
    sim.add_argument("--no-figures", action="store_true", help="write result.npz and metrics.json only")
    sim.set_defaults(func=_cmd_simulate)

