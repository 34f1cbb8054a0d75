"""The cost of a law's own state on the compiled summary path (what campaigns run), issue 27
item 6: a stateful user law against a memoryless user law with the same arithmetic for u, in
one process, as ratios.

``memoryless`` is the paper's law (23) written as a user law; ``stateful`` computes the same u
and integrates two states it does not feed back (a clock, d/dt = 1, and the area under e,
d/dt = e), so the difference is the state's cost alone: the kernel's longer state vector
(7 entries instead of 5 in every stage, error norm and dense output), the law's wider call, and
the steps the error control takes for the extra entries. The built-in law (23) is the
baseline of both. Paper scenario, 60 s, rtol 1e-8, atol 1e-10, ``run_summary(sample_dt=0)``
(the accepted-step sampling of campaigns); medians of interleaved rounds (a shared machine's
load moves single runs by 1.5x).

Run:  python benchmarks/law_state.py [--rounds 7] [--out benchmarks/law_state.json]
"""

from __future__ import annotations

import argparse
import dataclasses
import json
import math
import platform
import statistics
import time
from pathlib import Path

import numba

import wmr_ftc
from wmr_ftc.controllers import Controller
from wmr_ftc.engines.compiled import run_summary
from wmr_ftc.user_laws import control_law, register_law

TARGET = 1.3  # stateful / memoryless wall time on the summary path (issue 27 item 6)


@control_law(gains={"lambda3": 10.0})
def memoryless(t, state, ref, env, ppc, robot, gains):
    gain = gains[0] * math.sqrt(ppc[11] ** 2 + ppc[12] ** 2)          # (23)
    return gain * ppc[13] * ppc[11], gain * ppc[14] * ppc[12]


@control_law(gains={"lambda3": 10.0}, states={"clock": 0.0, "area": 0.0}, units={"clock": "s", "area": "m s"})
def stateful(t, state, ref, env, ppc, robot, gains, xi):
    gain = gains[0] * math.sqrt(ppc[11] ** 2 + ppc[12] ** 2)          # (23), as above
    return gain * ppc[13] * ppc[11], gain * ppc[14] * ppc[12], 1.0, ppc[2]


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--rounds", type=int, default=7)
    parser.add_argument("--out", type=Path, default=Path(__file__).with_name("law_state.json"))
    args = parser.parse_args()
    register_law("bench_memoryless", memoryless)
    register_law("bench_stateful", stateful)
    base = wmr_ftc.load_scenario("paper")
    cases = {name: dataclasses.replace(base, controller=Controller(law=law))
             for name, law in (("builtin (23)", "mixed_gain"), ("memoryless user law", "bench_memoryless"),
                               ("stateful user law", "bench_stateful"))}
    runs = {name: [] for name in cases}
    nfev = {}
    for scn in cases.values():
        run_summary(scn, rtol=1e-8, atol=1e-10, sample_dt=0)  # compile / load from the cache
    for _ in range(args.rounds):
        for name, scn in cases.items():
            t0 = time.perf_counter()
            out = run_summary(scn, rtol=1e-8, atol=1e-10, sample_dt=0)
            runs[name].append(time.perf_counter() - t0)
            nfev[name] = out["nfev"]
            assert out["status"] == "success", out["message"]
    rows = {name: {"ms": 1e3 * statistics.median(t), "nfev": nfev[name],
                   "ns_per_eval": 1e9 * statistics.median(t) / nfev[name]} for name, t in runs.items()}
    ratio = rows["stateful user law"]["ms"] / rows["memoryless user law"]["ms"]
    per_eval = rows["stateful user law"]["ns_per_eval"] / rows["memoryless user law"]["ns_per_eval"]
    print("| law | ms | RHS evals | ns/eval | x builtin |")
    print("|---|---:|---:|---:|---:|")
    for name, row in rows.items():
        print(f"| {name} | {row['ms']:.1f} | {row['nfev']:,} | {row['ns_per_eval']:.0f} | "
              f"{row['ms'] / rows['builtin (23)']['ms']:.2f} |")
    print(f"stateful / memoryless: {ratio:.2f}x wall, {per_eval:.2f}x per RHS evaluation (target <= {TARGET})")
    args.out.write_text(json.dumps({"rows": rows, "stateful_over_memoryless": ratio,
                                    "per_eval_ratio": per_eval, "target": TARGET, "rounds": args.rounds,
                                    "machine": f"{platform.platform()}, Python {platform.python_version()}, "
                                               f"numba {numba.__version__}"}, indent=2) + "\n")


if __name__ == "__main__":
    main()
