"""Latency of RealTimeController.step() from Python, against the budget of a 1 kHz loop.

Measures microseconds per call (median and 99th percentile of batches, plus single-call
percentiles with perf_counter_ns) for the three compared laws, inside the envelopes and
with out-of-envelope / NaN measurements (the safety-policy paths), and the memory that
stays allocated after many steps (tracemalloc). Not a test; prints a table and writes
JSON.

Run:  python benchmarks/realtime_latency.py [--out realtime_latency.json] [--steps 200000]
"""

from __future__ import annotations

import argparse
import json
import math
import platform
import time
import tracemalloc

import numpy as np

import wmr_ftc
from wmr_ftc.realtime import RealTimeController

BUDGET_US = 1000.0        # one period of a 1 kHz loop
TARGET_US = 5.0           # the aim per step
BATCH = 1000

CASES = {
    "inside": ((4.1355, 3.9355, 0.7584), (0.0, 0.0)),
    "out_of_envelope": ((100.0, 3.9, 0.7), (0.0, 0.0)),
    "nan": ((math.nan, 3.9355, 0.7584), (math.inf, 0.0)),
}


def batch_times(ctrl: RealTimeController, pose, speeds, steps: int) -> np.ndarray:
    step = ctrl.step
    out = []
    for b in range(steps // BATCH):
        t0 = time.perf_counter()
        for i in range(BATCH):
            step(1e-3 * i, pose, speeds)
        out.append((time.perf_counter() - t0) / BATCH * 1e6)
    return np.array(out)


def single_times(ctrl: RealTimeController, pose, speeds, n: int) -> np.ndarray:
    step = ctrl.step
    clock = time.perf_counter_ns
    out = np.empty(n)
    for i in range(n):
        t0 = clock()
        step(1e-3 * i, pose, speeds)
        out[i] = clock() - t0
    return out / 1e3


def retained_bytes(ctrl: RealTimeController, steps: int) -> int:
    pose, speeds = CASES["inside"]
    tracemalloc.start()
    before = tracemalloc.take_snapshot()
    for i in range(steps):
        ctrl.step(1e-3 * i, pose, speeds)
    after = tracemalloc.take_snapshot()
    tracemalloc.stop()
    return int(sum(s.size_diff for s in after.compare_to(before, "filename")))


def main(argv: list[str] | None = None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--out", default="realtime_latency.json")
    ap.add_argument("--steps", type=int, default=200_000)
    args = ap.parse_args(argv)
    rows = []
    t_build = time.perf_counter()
    ctrl = RealTimeController(wmr_ftc.paper_scenario())
    ctrl.step(0.0, *CASES["inside"])
    first_call_s = time.perf_counter() - t_build
    for law in wmr_ftc.COMPARED:
        ctrl = RealTimeController(wmr_ftc.paper_scenario(law))
        for case, (pose, speeds) in CASES.items():
            ctrl.reset(0.0)
            ctrl.step(0.0, pose, speeds)
            batches = batch_times(ctrl, pose, speeds, args.steps)
            singles = single_times(ctrl, pose, speeds, min(args.steps, 100_000))
            rows.append({"law": law, "case": case, "us_per_step_median": float(np.median(batches)),
                         "us_per_step_p99_batch": float(np.percentile(batches, 99)),
                         "single_call_us_p50": float(np.percentile(singles, 50)),
                         "single_call_us_p99": float(np.percentile(singles, 99)),
                         "single_call_us_max": float(singles.max())})
    retained = retained_bytes(RealTimeController(wmr_ftc.paper_scenario()), 50_000)
    result = {"budget_us_1khz": BUDGET_US, "target_us": TARGET_US, "steps": args.steps,
              "construction_and_first_call_s": first_call_s, "retained_bytes_after_50000_steps": retained,
              "python": platform.python_version(), "machine": platform.machine(),
              "processor": platform.processor(), "rows": rows}
    print(f"{'law':15s} {'case':16s} {'median us':>10s} {'p99 batch':>10s} {'single p50':>11s} "
          f"{'single p99':>11s} {'% of 1 kHz':>10s}")
    for r in rows:
        print(f"{r['law']:15s} {r['case']:16s} {r['us_per_step_median']:10.2f} {r['us_per_step_p99_batch']:10.2f} "
              f"{r['single_call_us_p50']:11.2f} {r['single_call_us_p99']:11.2f} "
              f"{100 * r['us_per_step_median'] / BUDGET_US:9.2f}%")
    worst = max(r["us_per_step_median"] for r in rows)
    print(f"worst median {worst:.2f} us per step (target <= {TARGET_US:g} us: "
          f"{'met' if worst <= TARGET_US else 'NOT met'}); memory retained after 50000 steps: {retained} B; "
          f"construction + first call {first_call_s:.2f} s")
    with open(args.out, "w", encoding="utf-8") as fh:
        json.dump(result, fh, indent=2)
    print(f"wrote {args.out}")
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
