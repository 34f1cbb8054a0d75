"""Every law on the paper and not-strongly-controllable presets, 60 s, compiled engine, judged on
the performance spec e < k (docs/performance-spec.md prints this table): python examples/tables/all_laws.py"""
import dataclasses

import numpy as np

import wmr_ftc
from wmr_ftc.controllers import Controller

laws = ["mixed_gain", "variable_gain", "fixed_gain", "wmr_ftc.baselines.kanayama:kanayama",
        "wmr_ftc.baselines.funnel:funnel", "wmr_ftc.baselines.sliding_mode:sliding_mode",
        "wmr_ftc.baselines.ppc_feedforward:ppc_feedforward", "wmr_ftc.baselines.adaptive_ftc:adaptive_ftc"]
for preset in ("paper", "not-strongly-controllable"):
    print(f"## {preset}")
    print("| law | status | t_end (s) | final e (m) | max e/k | IAE e (m·s) | peak abs(tau) R/L (N·m), t >= 20 s |")
    print("|---|---|---:|---:|---:|---:|---:|")
    for law in laws:
        scn = dataclasses.replace(wmr_ftc.load_scenario(preset), controller=Controller(law=law))
        r = wmr_ftc.simulate(scn, engine="compiled")
        s = wmr_ftc.metrics.summarize(r)
        late = r.t >= 20.0
        tp = (np.abs(r["tau1"][late]).max(), np.abs(r["tau2"][late]).max()) if late.any() else (float("nan"),) * 2
        st = r.status if r.violated_constraint is None else f"{r.status} ({r.violated_constraint})"
        print(f"| `{law.split(':')[-1]}` | {st} | {r.t[-1]:.4g} | {s['final_e']:.4g} | {s['max_e_over_k']:.4f} | "
              f"{s['iae_e']:.4g} | {tp[0]:.3g} / {tp[1]:.3g} |")
