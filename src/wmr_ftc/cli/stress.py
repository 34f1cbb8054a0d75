"""``wmr-ftc stress theorem | breakdown | rate``: thin commands over :mod:`wmr_ftc.studies`
(theorem, breakdown, rate)."""

from __future__ import annotations

import argparse
import collections
import dataclasses
import time
from pathlib import Path

from .._io import write_json
from ..controllers import LAWS
from ..errors import ConfigError
from ..presets import load_scenario
from ..scenario_format import scenario_to_toml
from ..user_laws import is_user_law
from ..studies import admissible, breakdown, theorem
from ..studies.rate import DEFAULT_NOISY_SEEDS, figures, rate_study, rated_scenario, report_markdown
from .common import EXIT_FAILURE, EXIT_OK, add_engine_argument, int_at_least, positive_float, subgroup, out_path


def _cmd_theorem(args: argparse.Namespace) -> int:
    started = time.perf_counter()
    counts: collections.Counter = collections.Counter()
    by_verdict: dict[str, list] = collections.defaultdict(list)
    out = Path(args.out) if args.out else None
    base = None if args.scenario is None else load_scenario(args.scenario)
    done = 0
    while done < args.cases:
        n = min(args.batch, args.cases - done)
        scns = admissible.sample_admissible(args.seed, n, start=done, space=args.space, horizon=args.horizon,
                                            base=base)
        if args.tau_max is not None:
            scns = [theorem.with_tau_max(s, args.tau_max) for s in scns]
        for o in theorem.check_theorem(scns, engine=args.engine, workers=args.workers):
            counts[theorem.VERDICT_LABELS[o.verdict]] += 1
            by_verdict[o.verdict].append(o)
        done += n
        print(f"{done}/{args.cases} cases: " + ", ".join(f"{k} {v}" for k, v in sorted(counts.items())), flush=True)
    findings, stalls = by_verdict[theorem.BROKEN], by_verdict[theorem.STALLED]
    for o in findings:
        print(f"FINDING {o.scenario.name}: {o.message}")
    for o in stalls:
        print(f"STALL {o.scenario.name}: {o.message}")
    if out:
        out.mkdir(parents=True, exist_ok=True)
        for o in findings:
            (out / f"{o.scenario.name}.toml").write_text(scenario_to_toml(o.scenario), encoding="utf-8")
        if stalls:
            (out / "near-barrier").mkdir(exist_ok=True)
        for o in stalls:
            (out / "near-barrier" / f"{o.scenario.name}.toml").write_text(scenario_to_toml(o.scenario),
                                                                          encoding="utf-8")
        write_json(out / "theorem.json", {
            "cases": args.cases, "seed": args.seed, "space": args.space, "horizon": args.horizon,
            "scenario": None if base is None else base.name,
            "tau_max": args.tau_max, "counts": dict(counts),
            "verdicts": {v: len(by_verdict[v]) for v in theorem.VERDICTS},
            "wall_time_s": time.perf_counter() - started,
            "findings": [{"name": o.scenario.name, "message": o.message, "constraint": o.violated_constraint,
                          "time": o.violation_time} for o in findings],
            "barrier_stalls": [{"name": o.scenario.name, "message": o.message, **(o.stall or {})} for o in stalls],
            "artefacts": [{"name": o.scenario.name, "message": o.message} for o in by_verdict[theorem.ARTEFACT]]})
        print(f"wrote {out}/theorem.json" + (f", {len(findings)} counterexample TOML files" if findings else "")
              + (f", {len(stalls)} near-barrier TOML files in near-barrier/" if stalls else ""))
    print(f"{args.cases} admissible cases in {time.perf_counter() - started:.1f} s")
    return EXIT_FAILURE if findings else EXIT_OK


def _cmd_breakdown(args: argparse.Namespace) -> int:
    controllers = args.controllers.split(",")
    families = args.families.split(",") if args.families else list(breakdown.FAMILIES)

    for c in controllers:
        if c not in LAWS and not is_user_law(c):
            raise ConfigError(f"`--controllers`: expected names from {sorted(LAWS)} or user laws "
                              f"\"package.module:function\", got {c!r}")
    for f in families:
        if f not in breakdown.FAMILIES:
            raise ConfigError(f"`--families`: expected names from {sorted(breakdown.FAMILIES)}, got {f!r}")

    scenario = load_scenario(args.scenario)
    if args.horizon is not None:
        scenario = dataclasses.replace(scenario, horizon=args.horizon)
    onset = breakdown.breakdown_onset(scenario, args.onset)
    searches = breakdown.breakdown(controllers, families, iterations=args.iterations, scenario=scenario, onset=onset,
                                engine=args.engine, workers=args.workers, progress=print)
    rows = breakdown.breakdown_table(searches)
    table = (f"# Breakdown on scenario `{scenario.name}`: faults from t = {onset:g} s, horizon {scenario.horizon:g} s"
             "\n\n" + breakdown.breakdown_markdown(rows))
    out = Path(args.out)
    out.mkdir(parents=True, exist_ok=True)
    (out / "breakdown.md").write_text(table, encoding="utf-8")
    write_json(out / "breakdown.json", rows)
    fig = breakdown.breakdown_figure(rows)
    fig.savefig(out / "breakdown.png", dpi=120)
    print(table)
    print(f"wrote {out}/breakdown.md, breakdown.json, breakdown.png")
    return EXIT_OK


def _cmd_rate(args: argparse.Namespace) -> int:
    scenario = load_scenario(args.scenario)
    laws = None
    if args.laws is not None:
        laws = [name.strip() for name in args.laws.split(",")]
        if not all(laws):
            raise ConfigError(f"`--laws`: expected comma-separated law names, got {args.laws!r}")
        for name in laws:   # before any run: each law must be able to take the scenario's controller place
            try:
                rated_scenario(scenario, name, scenario.horizon)
            except ConfigError as exc:
                raise ConfigError(f"`--laws`: {name!r} cannot rate on scenario {scenario.name!r}: {exc}") from None
    out = Path(args.out)
    study = rate_study(noise=args.noise, horizon=args.horizon, seed=args.seed, scenario=scenario,
                       laws=laws, ideal=args.ideal, seeds=args.seeds, progress=None if args.quiet else print)
    out.mkdir(parents=True, exist_ok=True)
    write_json(out / "rate.json", study)
    text = report_markdown(study)
    (out / "rate.md").write_text(text, encoding="utf-8")
    for name, fig in figures(study).items():
        fig.savefig(out / f"{name}.png", dpi=120)
        fig.savefig(out / f"{name}.pdf")
    print(text)
    print(f"wrote {out}/rate.md, rate.json, rate_margin.png" + (", rate_noise.png" if args.noise else ""))
    return 0


def register_cli(sub: argparse._SubParsersAction, groups: dict) -> None:
    """Add ``stress theorem``, ``stress breakdown`` and ``stress rate`` to the ``stress`` group."""
    grp = subgroup(sub, groups, "stress", "stress tests")
    th = grp.add_parser("theorem", help="Theorem 1 on random admissible scenarios (mixed_gain, or SCENARIO's)",
                        description="Without SCENARIO: random robots, references, envelopes, gains, faults, "
                        "disturbances and initial states inside Theorem 1's hypotheses. With SCENARIO (a preset "
                        "name or a TOML file): its robot, reference, envelopes, controller and horizon, with "
                        "random faults (Assumption 1), bounded disturbances and admissible initial states "
                        "((7), (12), (19)).")
    th.add_argument("scenario", nargs="?", default=None,
                    help="scenario TOML file or preset name whose robot, reference, envelopes and controller "
                         "are kept (default: all random)")
    th.add_argument("--cases", type=int_at_least(1), default=1000, help="random admissible scenarios to run")
    th.add_argument("--seed", type=int_at_least(0), default=0, help="master seed of the scenario sampler")
    th.add_argument("--horizon", type=positive_float, default=None,
                    help="seconds (default: SCENARIO's horizon, else random in the space's range)")
    th.add_argument("--space", choices=("wide", "ci"), default="wide",
                    help="the admissible space: wide, or ci (robots with authority, smaller initial errors)")
    th.add_argument("--batch", type=int_at_least(1), default=200, help="scenarios simulated per batch")
    add_engine_argument(th, default=None, help="default: the compiled engine")
    th.add_argument("--workers", type=int_at_least(1), default=None, help="threads (default: one per CPU)")
    th.add_argument("--tau-max", type=positive_float, default=None, dest="tau_max",
                    help="saturate every actuator at |tau| <= TAU_MAX N·m (default: unsaturated, as in Theorem 1)")
    th.add_argument("--out", type=out_path, default=None,
                    help="directory for theorem.json, counterexample and near-barrier TOML files")
    th.set_defaults(func=_cmd_theorem)

    bd = grp.add_parser("breakdown", help="bisect the most severe fault level each controller survives")
    bd.add_argument("scenario", nargs="?", default="paper",
                    help="scenario TOML file or preset name whose faults the families replace (default: paper)")
    bd.add_argument("--out", type=out_path, default="breakdown", help="output directory (default ./breakdown)")
    bd.add_argument("--controllers", default="mixed_gain,variable_gain,fixed_gain",
                    help="comma-separated laws: built-in names or user laws \"package.module:function\" "
                         "(a law with a state, a whole controller, or a policy on a scenario with [sampled])")
    bd.add_argument("--families", default=None, help="comma-separated (default: all)")
    bd.add_argument("--iterations", type=int_at_least(0), default=10, help="bisection steps per search")
    bd.add_argument("--horizon", type=positive_float, default=None, help="seconds (default: the scenario's)")
    bd.add_argument("--onset", type=float, default=None,
                    help="seconds; when the searched faults start (default: the scenario's first fault, "
                    "else a third of the horizon)")
    add_engine_argument(bd, default=None, help="default: the compiled engine")
    bd.add_argument("--workers", type=int_at_least(1), default=None, help="threads (default: one per CPU)")
    bd.set_defaults(func=_cmd_breakdown)

    p = grp.add_parser("rate", help="lowest control rate keeping the envelopes on the scenario's deployment",
                       description="Rates the scenario's own loop ([sampled]: delay, noise, encoders, limits; the "
                       "rate varied) or, with --ideal, the noise-free loop: a margin sweep, a bisection, and a "
                       "verification of every rate tested above the minimum, reported as measured.")
    p.add_argument("scenario", nargs="?", default="paper",
                   help="scenario TOML file or preset name (default: paper)")
    p.add_argument("--out", type=out_path, default="stress-rate", help="output directory (default stress-rate)")
    p.add_argument("--laws", default=None,
                   help="comma-separated laws to rate: built-in names, user laws \"package.module:function\" or "
                        "registered names (default: the scenario's own [controller] law, its gains kept)")
    p.add_argument("--ideal", action="store_true",
                   help="rate the ideal loop (no delay, exact state, no command limits) instead of the deployment")
    p.add_argument("--seeds", type=int_at_least(1), default=None,
                   help=f"noise realisations per tested rate on a noisy loop (default {DEFAULT_NOISY_SEEDS}; "
                        "a noise-free loop runs one)")
    p.add_argument("--noise", action="store_true",
                   help="also the ideal loop with the base sensor noise, and the noise-level study of the control "
                        "fluctuation")
    p.add_argument("--horizon", type=positive_float, default=None,
                   help="seconds (default: the scenario's horizon); must end after the first fault")
    p.add_argument("--seed", type=int_at_least(0), default=None,
                   help="first noise seed (default: the scenario's sampled.seed, else 0)")
    p.add_argument("--quiet", action="store_true", help="no progress lines")
    p.set_defaults(func=_cmd_rate)
