"""Tolerance choice made visible (issue 10, item 5): every summary metric's error at a loose
solver tolerance against a rtol 1e-12 solution.

    python benchmarks/tolerance.py [--cases N] [--seed S] [--workers W] [--out FILE.json]

Not part of the test suite. One process. Scenarios: the paper scenario (Section 5, 60 s)
and N random admissible scenarios of the Theorem 1 check (``wmr-ftc stress theorem``'s
sampler, WIDE space, seeded; case i is the same whatever N is), each under the three
compared laws. Every scenario runs with the campaign's solver settings (``Solver()``: 1 ms
summary grid, step budget 2,000,000) through the campaign's summary path,
``simulate_batch(..., summary=True, whole_run=True)`` (on the compiled engine the metrics
accumulated inside the integrator, ``engines.compiled.run_summary``), at

    rtol 1e-6, 1e-7, 1e-8 (atol = rtol / 100, the pair of the default 1e-8 / 1e-10)

and against the reference solution at rtol 1e-12, atol 1e-14. (A self-check compares rtol
1e-11 against 1e-12 on the paper scenario: the reference's own error.)

Relative error of a metric value m against the reference value m_ref:

    err = |m - m_ref| / max(|m_ref|, floor_F)

where F is the metric's family (e.g. ``windows.u_tv_per_s``: every window and wheel) and
floor_F = FLOOR_FRACTION (1e-3) x the median of |m_ref| over the non-zero reference values
of the family across all runs of the study. Why: a value a thousand times below its
family's typical magnitude (a total variation in a window where u is nearly constant, a
controllability margin crossing 0, a final error near a crossing of the reference) carries
no relative meaning; its absolute error is then measured against 1e-3 of the typical
magnitude, so at the 1e-4 decision threshold a near-zero metric must still be right to
1e-7 of its family's scale. The floor of every family and how many comparisons it
governed are printed and written to the JSON. Integer metrics (s2_sign_changes, samples)
and strings/None are compared exactly (mismatches counted). ``nfev`` and ``wall_time_s``
are cost, not metrics: they are reported as the speed-up over rtol 1e-8.

A run whose status at a tolerance differs from its reference status is a *status flip*
(the worst error: a campaign row would say "violated" for a run that held, or the
reverse); its metrics are not compared. Runs with a non-success status at the same status
both ways are compared on the metrics they have.
"""

from __future__ import annotations

import argparse
import json
import math
import os
import platform
import re
import statistics
import sys
import time
from collections import defaultdict
from pathlib import Path

import numpy as np

# ----------------------------------------------------------------- wmr_ftc's public names, in one place
import wmr_ftc
from wmr_ftc import Solver, paper_scenario, simulate, simulate_batch
from wmr_ftc.metrics import summarize

try:  # the Theorem 1 sampler (may move to wmr_ftc.studies.theorem)
    from wmr_ftc.stress import WIDE, sample_admissible
except ImportError:  # pragma: no cover - after the move
    from wmr_ftc.studies.theorem import WIDE, sample_admissible  # type: ignore[no-redef]
LAWS = ("mixed_gain", "variable_gain", "fixed_gain")   # wmr_ftc.COMPARED
# ----------------------------------------------------------------- settings
LOOSE = (1e-6, 1e-7, 1e-8)
REF_RTOL = 1e-12
SELF_CHECK_RTOL = 1e-11
ATOL_OVER_RTOL = 1e-2
FLOOR_FRACTION = 1e-3
DECISION = 1e-4            # issue 10: a looser campaign default must keep every metric within this
SUCCESS = "success"
COST_KEYS = {".nfev", ".wall_time_s"}
IGNORED = {".message", ".engine"}   # the message's text follows the status; the engine is fixed
STRUCTURE = ("t_start", "t_end", "samples")   # the windows' layout: compared exactly, not tabled
INCONCLUSIVE = ("step_budget", "barrier_stall", "integration_failure")  # a reference that decides nothing


def atol_of(rtol: float) -> float:
    return rtol * ATOL_OVER_RTOL


def flat(data, prefix=""):
    out = {}
    if isinstance(data, dict):
        for key, value in data.items():
            out.update(flat(value, f"{prefix}.{key}"))
    elif isinstance(data, list):
        for i, value in enumerate(data):
            out.update(flat(value, f"{prefix}[{i}]"))
    else:
        out[prefix] = data
    return out


def family(key: str) -> str:
    """``.windows[2].u_peak[1]`` -> ``windows.u_peak``; ``.whole_run.u_rms[0]`` -> ``whole_run.u_rms``."""
    return re.sub(r"\[\d+\]", "", key).lstrip(".")


def scenarios(cases: int, seed: int):
    """(label, scenario) for the paper scenario and ``cases`` admissible ones, per law."""
    out = []
    for law in LAWS:
        out.append((f"paper/{law}", paper_scenario(law)))
        if cases:
            for i, scn in enumerate(sample_admissible(seed, cases, space=WIDE, law=law, solver=Solver())):
                out.append((f"admissible-{seed}-{i}/{law}", scn))
    return out


def run_all(scns, rtol: float, workers: int):
    started = time.perf_counter()
    sums = simulate_batch(scns, summary=True, whole_run=True, workers=workers, rtol=rtol, atol=atol_of(rtol))
    return sums, time.perf_counter() - started


def path_check(workers: int) -> float:
    """The summary path against summarize() of a full run (paper scenario, three laws, rtol 1e-8):
    the largest relative difference of any float metric (tests/test_summary.py holds it at 1e-10)."""
    worst = 0.0
    scns = [paper_scenario(law) for law in LAWS]
    for scn, fast in zip(scns, simulate_batch(scns, summary=True, workers=workers)):
        full = flat(summarize(simulate(scn, engine="compiled")))
        for key, value in flat(fast).items():
            if key in COST_KEYS or not isinstance(value, float):
                continue
            ref = full[key]
            worst = max(worst, abs(value - ref) / max(abs(ref), 1e-300))
    return worst


def compare(labels, ref_sums, loose_sums, floors):
    """Errors per family, status flips and structure mismatches of ``loose_sums`` against
    ``ref_sums``; runs whose reference is inconclusive (step budget, stall, failure) are
    set aside (``undecided``)."""
    per_family = defaultdict(list)     # family -> [(err, abs, floor_governed, label, key)]
    discrete = defaultdict(int)        # family -> mismatches
    discrete_n = defaultdict(int)
    flips, structural, undecided = [], [], []
    for label, ref, loose in zip(labels, ref_sums, loose_sums):
        if ref["status"] in INCONCLUSIVE:
            undecided.append({"run": label, "reference": ref["status"], "loose": loose["status"]})
            continue
        if ref["status"] != loose["status"]:
            flips.append({"run": label, "reference": ref["status"], "loose": loose["status"],
                          "reference_margin": ref["envelope_margin"], "reference_violation_time": ref["violation_time"],
                          "loose_violation_time": loose["violation_time"]})
            continue
        a, b = flat(ref), flat(loose)
        if list(a) != list(b):
            structural.append(label)
            continue
        for key, rv in a.items():
            if key in COST_KEYS or key in IGNORED:
                continue
            lv, fam = b[key], family(key)
            if fam.endswith(STRUCTURE):
                if rv != lv:
                    structural.append(f"{label} {key}")
            elif isinstance(rv, float) and isinstance(lv, float):
                floor = floors.get(fam, 0.0)
                den = max(abs(rv), floor)
                diff = abs(lv - rv)
                err = diff / den if den > 0 else (0.0 if diff == 0 else math.inf)
                per_family[fam].append((err, diff, abs(rv) < floor, label, key))
            else:
                discrete_n[fam] += 1
                if rv != lv:
                    discrete[fam] += 1
    return per_family, discrete, discrete_n, flips, structural, undecided


def floors_of(ref_sums):
    """FLOOR_FRACTION x the median |value| of each float family over the decided references."""
    values = defaultdict(list)
    for s in ref_sums:
        if s["status"] in INCONCLUSIVE:
            continue
        for key, v in flat(s).items():
            if key in COST_KEYS or not isinstance(v, float) or v == 0.0 or not math.isfinite(v):
                continue
            values[family(key)].append(abs(v))
    return {fam: FLOOR_FRACTION * statistics.median(v) for fam, v in values.items()}


def p99(values):
    return float(np.percentile(values, 99)) if values else float("nan")


def group_report(labels, ref_sums, loose, walls):
    floors = floors_of(ref_sums)
    out = {"runs": len(labels), "floors": floors,
           "reference_statuses": dict(sorted(_count(s["status"] for s in ref_sums).items())), "tolerances": {}}
    for rtol in LOOSE:
        sums = loose[rtol]
        fam, disc, disc_n, flips, structural, undecided = compare(labels, ref_sums, sums, floors)
        # against the single-run default 1e-8 (what a looser campaign default would change)
        vs_default = [{"run": l, "at_1e-8": d["status"], "loose": s["status"]}
                      for l, d, s in zip(labels, loose[1e-8], sums) if d["status"] != s["status"]]
        nfev_ratio = [s["nfev"] / d["nfev"] for s, d in zip(sums, loose[1e-8]) if d["nfev"]]
        out["tolerances"][f"{rtol:g}"] = {
            "families": {f: {"max": max(e for e, *_ in v), "p99": p99([e for e, *_ in v]), "n": len(v),
                             "floor_governed": sum(1 for _, _, g, *_ in v if g),
                             "max_abs": max(d for _, d, *_ in v),
                             "max_over_median": (max(d for _, d, *_ in v) / (floors[f] / FLOOR_FRACTION)
                                                 if f in floors else None),
                             "worst": (lambda w: {"run": w[3], "key": w[4], "err": w[0], "abs": w[1]})(
                                 max(v, key=lambda x: x[0]))}
                         for f, v in fam.items()},
            "discrete": {f: {"mismatches": disc[f], "n": disc_n[f]} for f in disc_n},
            "flips": flips, "status_changes_vs_1e-8": vs_default, "structural_mismatches": structural,
            "undecided_reference": undecided,
            "non_success": sum(1 for s in sums if s["status"] != SUCCESS),
            "statuses": dict(sorted(_count(s["status"] for s in sums).items())),
            "nfev_over_1e-8_median": statistics.median(nfev_ratio) if nfev_ratio else None,
            "nfev_total": sum(s["nfev"] for s in sums),
            "batch_wall_s_all_groups": walls[rtol],
        }
    return out


def main() -> int:
    ap = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    ap.add_argument("--cases", type=int, default=100, help="random admissible scenarios per law (default 100)")
    ap.add_argument("--seed", type=int, default=0, help="master seed of the admissible sampler (default 0)")
    ap.add_argument("--workers", type=int, default=2, help="simulate_batch threads (default 2)")
    ap.add_argument("--out", default=None, help="JSON file to write (default: none)")
    ap.add_argument("--raw", default=None, help="also write every summary (per run and tolerance) to this JSON file")
    args = ap.parse_args()

    load = os.getloadavg()
    print(f"# tolerance study: {args.cases} admissible cases (seed {args.seed}) + paper scenario, laws {LAWS}; "
          f"load average {load[0]:.2f} {load[1]:.2f} {load[2]:.2f} at start", file=sys.stderr)
    simulate_batch([paper_scenario("mixed_gain", horizon=1.0)], summary=True, workers=1)  # JIT cache warm
    path_err = path_check(args.workers)
    print(f"# summary path vs summarize(simulate()) at rtol 1e-8: max rel diff {path_err:.1e}", file=sys.stderr)

    items = scenarios(args.cases, args.seed)
    labels = [label for label, _ in items]
    scns = [scn for _, scn in items]
    ref_sums, ref_wall = run_all(scns, REF_RTOL, args.workers)
    print(f"# reference rtol {REF_RTOL:g}: {len(scns)} runs in {ref_wall:.1f} s", file=sys.stderr)
    loose, walls = {}, {}
    for rtol in LOOSE:
        loose[rtol], walls[rtol] = run_all(scns, rtol, args.workers)
        print(f"# rtol {rtol:g}: {walls[rtol]:.1f} s", file=sys.stderr)
    # the reference's own error: rtol 1e-11 against 1e-12 on the paper scenario
    paper_idx = [i for i, label in enumerate(labels) if label.startswith("paper/")]
    self_sums, _ = run_all([scns[i] for i in paper_idx], SELF_CHECK_RTOL, args.workers)
    self_fam, *_ = compare([labels[i] for i in paper_idx], [ref_sums[i] for i in paper_idx], self_sums,
                           floors_of([ref_sums[i] for i in paper_idx]))
    self_err = max((e for v in self_fam.values() for e, *_ in v), default=0.0)
    load_end = os.getloadavg()

    groups = {"paper scenario": paper_idx,
              "admissible scenarios": [i for i in range(len(labels)) if i not in paper_idx]}
    if not groups["admissible scenarios"]:
        del groups["admissible scenarios"]
    report = {
        "command": "python benchmarks/tolerance.py " + " ".join(sys.argv[1:]),
        "cases": args.cases, "seed": args.seed, "space": WIDE.name, "workers": args.workers, "laws": LAWS,
        "runs": len(scns), "loose_rtols": LOOSE, "atol_over_rtol": ATOL_OVER_RTOL, "reference_rtol": REF_RTOL,
        "reference_atol": atol_of(REF_RTOL), "floor_fraction": FLOOR_FRACTION, "decision_threshold": DECISION,
        "summary_path_vs_summarize_max_rel": path_err,
        "reference_self_check": {"rtol": SELF_CHECK_RTOL, "max_rel_err_paper": self_err},
        "reference_wall_s": ref_wall, "reference_nfev_total": sum(s["nfev"] for s in ref_sums),
        "groups": {name: group_report([labels[i] for i in idx], [ref_sums[i] for i in idx],
                                      {r: [loose[r][i] for i in idx] for r in LOOSE}, walls)
                   for name, idx in groups.items()},
        "load_average": {"start": load, "end": load_end},
        "machine": {"cpus": os.cpu_count(), "platform": platform.platform(), "python": platform.python_version(),
                    "wmr_ftc": wmr_ftc.__version__},
    }
    print(markdown(report))
    if args.raw:
        Path(args.raw).write_text(json.dumps({"labels": labels, "reference": ref_sums, "paper_self_check": self_sums,
                                              **{f"{r:g}": loose[r] for r in LOOSE}}, default=str) + "\n")
    if args.out:
        Path(args.out).write_text(json.dumps(report, indent=1, default=str) + "\n")
    return 0


def _count(items):
    out = defaultdict(int)
    for x in items:
        out[x] += 1
    return out


def markdown(report) -> str:
    keys = [f"{r:g}" for r in LOOSE]
    lines = [f"Reference rtol {REF_RTOL:g}; atol = rtol x {ATOL_OVER_RTOL:g}; relative error = |m - m_ref| / "
             f"max(|m_ref|, floor), floor = {FLOOR_FRACTION:g} x the family's median |m_ref|. "
             f"Reference self-check (rtol {SELF_CHECK_RTOL:g} vs {REF_RTOL:g}, paper, 3 laws): "
             f"{report['reference_self_check']['max_rel_err_paper']:.1e}. Summary path vs "
             f"summarize(simulate()) at 1e-8: {report['summary_path_vs_summarize_max_rel']:.1e}.", ""]
    for name, g in report["groups"].items():
        res = g["tolerances"]
        families = sorted(set().union(*(set(res[k]["families"]) | set(res[k]["discrete"]) for k in keys)))
        lines += [f"### {name}: {g['runs']} runs (reference statuses {g['reference_statuses']})", "",
                  "| metric | floor | " + " | ".join(f"rtol {k}: max / p99" for k in keys) + " |",
                  "|---|---:|" + "---:|" * len(keys)]
        for fam in families:
            cells = []
            for k in keys:
                f, d = res[k]["families"].get(fam), res[k]["discrete"].get(fam)
                if f:
                    cells.append(f"{f['max']:.1e} / {f['p99']:.1e}")
                elif d:
                    cells.append(f"{d['mismatches']} of {d['n']} differ")
                else:
                    cells.append("–")
            floor = g["floors"].get(fam)
            lines.append(f"| {fam} | {'' if floor is None else f'{floor:.2g}'} | " + " | ".join(cells) + " |")
        worst = {k: max((f["max"] for f in res[k]["families"].values()), default=0.0) for k in keys}
        row = lambda title, fn: lines.append(f"| {title} | | " + " | ".join(fn(res[k]) for k in keys) + " |")
        lines.append("| **every metric** | | " + " | ".join(f"**{worst[k]:.1e}**" for k in keys) + " |")
        row("status flips vs reference", lambda r: str(len(r["flips"])))
        row("status changes vs rtol 1e-8", lambda r: str(len(r["status_changes_vs_1e-8"])))
        row("reference undecided (set aside)", lambda r: str(len(r["undecided_reference"])))
        row("non-success runs", lambda r: f"{r['non_success']} {dict(r['statuses'])}")
        row("window layout mismatches", lambda r: str(len(r["structural_mismatches"])))
        row("RHS evaluations / those at 1e-8 (median)", lambda r: f"{r['nfev_over_1e-8_median']:.2f}")
        lines.append("")
        for k in keys:
            ok = worst[k] <= DECISION and not res[k]["flips"]
            lines.append(f"- rtol {k}: every metric within {DECISION:g} and no status flip: {'yes' if ok else 'NO'}"
                         + "".join(f"; flip {f['run']} {f['reference']} -> {f['loose']}" for f in res[k]["flips"]))
        lines.append("")
    lines.append("Batch wall time, all groups: " + ", ".join(
        f"rtol {k}: {next(iter(report['groups'].values()))['tolerances'][k]['batch_wall_s_all_groups']:.1f} s"
        for k in keys) + f", reference: {report['reference_wall_s']:.1f} s.")
    return "\n".join(lines)


if __name__ == "__main__":
    sys.exit(main())
