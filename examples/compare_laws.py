"""Compare the three control laws on the paper scenario under a harsher fault.

Run:  python examples/compare_laws.py [--out DIR]
Writes DIR/compare_u1.png and prints a table of peak torque and tracking error.
"""

from __future__ import annotations

import argparse
from dataclasses import replace
from pathlib import Path

import wmr_ftc
from wmr_ftc import metrics, plotting


def main(out: Path, horizon: float = 30.0) -> dict[str, dict]:
    base = wmr_ftc.paper_scenario(horizon=horizon)
    # a harsher right-wheel fault than the paper's: 15 % effectiveness from t = 10 s
    faults = replace(base.faults, right=wmr_ftc.Step(onset=10.0, level=0.15))
    results = {}
    for law in wmr_ftc.COMPARED:
        scn = replace(base, faults=faults, controller=wmr_ftc.Controller(law))
        results[law] = wmr_ftc.simulate(scn)
    rows = {}
    print(f"{'law':<15}{'status':<20}{'max e/k':>9}{'peak |tau1|':>13}{'IAE e':>9}")
    for law, r in results.items():
        s = metrics.summarize(r)
        peak_tau = max(w["tau_peak"][0] for w in s["windows"])
        rows[law] = s
        print(f"{law:<15}{r.status:<20}{s['max_e_over_k']:>9.4f}{peak_tau:>13.3f}{s['iae_e']:>9.3f}")
    out.mkdir(parents=True, exist_ok=True)
    fig = plotting.plot_control_overlay(results, wheel=1)
    fig.savefig(out / "compare_u1.png", dpi=100)
    return rows


if __name__ == "__main__":
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--out", type=Path, default=Path("compare_out"))
    main(parser.parse_args().out)
