"""Throughput of `wmr-ftc tune`'s inner loop: one design on a paired batch of sampled-data runs.

    python benchmarks/tune_throughput.py [SPEC] [RUNS] [TUNED.toml]

Reports ratios, not absolute promises (the machine is shared): threads 2 vs 1 through the
batch API (``simulate_batch(..., summary=True)``, the path a trial uses), the sampled
kernel's share of a run (the rest: signal reconstruction, result assembly, metrics), and
one RK4 step per sample (max_step = period) against 1 ms sub-steps. The design is the one
in TUNED.toml (a `wmr-ftc tune` result: its runs go the whole horizon), else the spec's
anchor (the base design's values clipped into the search ranges). Noise-free, exact speeds.
"""

from __future__ import annotations

import dataclasses
import os
import sys
import time
from pathlib import Path

from wmr_ftc.studies.tune.design import complete_design, evaluate_design, run_data
from wmr_ftc.studies.tune.spec import load_tune_spec
from wmr_ftc.studies.tune.study import _anchor
from wmr_ftc.studies.tune.design import initial_states, pose_starts  # noqa: PLC2701 - benchmark of the internals

ROOT = Path(__file__).resolve().parents[1]


def main() -> None:
    spec_path = Path(sys.argv[1]) if len(sys.argv) > 1 else ROOT / "examples" / "tune" / "paper_200hz.toml"
    runs_n = int(sys.argv[2]) if len(sys.argv) > 2 else 20
    spec = load_tune_spec(spec_path).with_budgets(runs_per_trial=runs_n)
    starts = pose_starts(initial_states(spec, spec.campaign))
    design = complete_design(spec, _anchor(spec, starts), starts)
    if len(sys.argv) > 3:
        from wmr_ftc.presets import load_scenario
        from wmr_ftc.scenario_format import scenario_to_dict
        from wmr_ftc.studies.tune.spec import SEARCHABLE

        tuned = scenario_to_dict(load_scenario(sys.argv[3]))
        design = {}
        for key in SEARCHABLE:
            node = tuned
            for part in key.split("."):
                node = node[part]
            design[key] = float(node)
    # noise-free and exact speeds
    quiet = {"noise_x": 0.0, "noise_y": 0.0, "noise_theta": 0.0, "encoder_cpr": 0}
    runs = run_data(spec.campaign)
    evaluate_design(design, runs[:2], workers=1, sampled=quiet)   # compile / load the cache
    out = {}
    for workers in (1, 2):
        t = time.perf_counter()
        ev = evaluate_design(design, runs, workers=workers, batch_size=len(runs), sampled=quiet)
        out[workers] = time.perf_counter() - t
        print(f"workers {workers}: {runs_n} runs in {out[workers]:.2f} s = {runs_n / out[workers]:.2f} runs/s "
              f"({ev.held}/{ev.runs_done} held)")
    print(f"speed-up of 2 threads over 1: {out[1] / out[2]:.2f}x")
    from wmr_ftc.engines.sampled import simulate_sampled
    from wmr_ftc.scenario_format import scenario_from_dict
    from wmr_ftc.studies.tune.design import design_scenario_data

    data = design_scenario_data(runs[0][1], design)
    data["sampled"].update(quiet)
    scn = scenario_from_dict(data)
    for max_step in (spec.deployment["max_step"], 1e-3):
        sd = dataclasses.replace(scn.sampled, max_step=max_step)
        simulate_sampled(scn, sd)
        t = time.perf_counter()
        res = simulate_sampled(scn, sd)
        wall = time.perf_counter() - t
        kernel = res.provenance["wall_time_s"]
        print(f"max_step {max_step:g} s: one run {wall * 1e3:.0f} ms, sampled kernel {100 * kernel / wall:.0f} % "
              f"of it, {len(res.t)} output rows, x(T) = {res['x'][-1]:.12f}")
    print(f"load average during the run: {os.getloadavg()}")


if __name__ == "__main__":
    main()
