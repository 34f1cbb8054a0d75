"""``wmr-ftc stress rate``: how fast must the control loop be, and how much noise can it take.

For each compared controller (mixed_gain, variable_gain, fixed_gain) on a scenario (the
paper's by default, or any preset or TOML file: ``wmr-ftc stress rate my.toml``):

* the lowest control rate at which every envelope holds, found by geometric bisection on
  the rate (:func:`minimum_rate`), without noise and (``--noise``) with the sensor noise of
  :data:`NOISE` (seeded);
* the envelope margin min_t,i (1 - |z_i| / k_i) against the rate (a sweep, plotted);
* with ``--noise``: the control fluctuation (total variation of u per second,
  :func:`wmr_ftc.metrics.window_metrics`) against the noise level (multiples of
  :data:`NOISE`) at a fixed rate.

A horizon that ends before the scenario's first fault is refused (the minimum rate of
runs in which no fault happens does not answer the question); a scenario without faults
is studied as such and says so. Writes ``rate.md``, ``rate.json``, ``rate_margin.png``
(and ``rate_noise.png``) under ``--out``.
"""

from __future__ import annotations

import dataclasses
import math
from typing import Any, Callable

import numpy as np

from ..controllers import COMPARED
from ..engines.sampled import simulate_sampled
from ..errors import ConfigError
from ..faults import first_fault_start
from ..metrics import envelope_margin, window_metrics
from ..presets import paper_scenario
from ..scenario import SampledData, Scenario

# sensor noise of the "with noise" study (std): pose x, y (m), heading (rad), wheel speeds (rad/s)
NOISE = {"noise_x": 1e-5, "noise_y": 1e-5, "noise_theta": 1e-4, "noise_wheel": 0.01}
RATE_LOW, RATE_HIGH = 5.0, 5000.0          # Hz, the bisection bracket
REL_TOL = 0.02                             # bisection stops when hi / lo < 1 + REL_TOL
# from 5 Hz: below the 13-17 Hz where the laws start to fail, so the plot shows the failures
SWEEP_RATES = tuple(float(r) for r in np.round(np.geomspace(5.0, 3000.0, 16), 1))
NOISE_LEVELS = (0.0, 0.3, 1.0, 3.0, 10.0)  # multiples of NOISE
NOISE_STUDY_RATE = 1000.0                  # Hz


def _settings(rate: float, noise_scale: float, seed: int) -> SampledData:
    return SampledData(rate_hz=rate, seed=seed, **{k: v * noise_scale for k, v in NOISE.items()})


def minimum_rate(holds: Callable[[float], bool], *, low: float = RATE_LOW, high: float = RATE_HIGH,
                 rel_tol: float = REL_TOL) -> dict[str, Any]:
    """Geometric bisection for the lowest rate at which ``holds(rate)`` is true.

    Assumes monotonicity (a faster loop never hurts); returns ``{"min_rate_hz": hi,
    "max_failing_hz": lo, "evaluations": n, "bracket": "ok" | "fails_at_high" |
    "holds_at_low"}``; ``min_rate_hz`` is None when even ``high`` fails.
    """
    n = 0
    n += 1
    if not holds(high):
        return {"min_rate_hz": None, "max_failing_hz": high, "evaluations": n, "bracket": "fails_at_high"}
    n += 1
    if holds(low):
        return {"min_rate_hz": low, "max_failing_hz": None, "evaluations": n, "bracket": "holds_at_low"}
    lo, hi = low, high
    while hi / lo > 1.0 + rel_tol:
        mid = math.sqrt(lo * hi)
        n += 1
        if holds(mid):
            hi = mid
        else:
            lo = mid
    return {"min_rate_hz": hi, "max_failing_hz": lo, "evaluations": n, "bracket": "ok"}


def study_horizon(scenario: Scenario, horizon: float | None, *, field: str = "--horizon") -> tuple[float, float | None]:
    """The study's horizon (``scenario.horizon`` when None) and the first fault's start;
    :class:`ConfigError` when faults exist but none starts before the horizon."""
    horizon = scenario.horizon if horizon is None else float(horizon)
    start = first_fault_start(scenario.faults.right, scenario.faults.left)
    if start is not None and start >= horizon:
        raise ConfigError(f"`{field}`: expected a horizon after the first fault, which starts at {start:g} s, "
                          f"got {horizon:g} s (runs without a fault cannot answer a fault-tolerance question)")
    return horizon, start


def rate_study(*, noise: bool, horizon: float | None = None, seed: int = 0, scenario: Scenario | None = None,
               progress: Callable[[str], None] | None = None) -> dict[str, Any]:
    """Run the study (see the module documentation) on ``scenario`` (default: the paper's) for
    each compared law, the scenario's gains kept; returns JSON-ready data."""
    base = paper_scenario() if scenario is None else scenario
    horizon, first_fault = study_horizon(base, 60.0 if scenario is None and horizon is None else horizon)
    say = progress or (lambda _msg: None)
    cases = [("noise-free", 0.0)] + ([("noisy", 1.0)] if noise else [])
    out: dict[str, Any] = {"scenario": base.name, "horizon_s": horizon, "first_fault_s": first_fault,
                           "seed": seed, "noise": NOISE,
                           "bracket_hz": [RATE_LOW, RATE_HIGH], "rel_tol": REL_TOL,
                           "sweep_rates_hz": list(SWEEP_RATES), "controllers": {}}
    for law in COMPARED:
        scn = dataclasses.replace(base, horizon=horizon, controller=dataclasses.replace(base.controller, law=law))
        entry: dict[str, Any] = {}
        for label, scale in cases:
            def holds(rate: float) -> bool:
                return simulate_sampled(scn, _settings(rate, scale, seed)).success

            found = minimum_rate(holds)
            sweep = []
            for rate in SWEEP_RATES:
                res = simulate_sampled(scn, _settings(rate, scale, seed))
                sweep.append({"rate_hz": rate, "status": res.status, "margin": envelope_margin(res),
                              "violation_time": res.violation_time, "violated": res.violated_constraint})
            m = found["min_rate_hz"]
            found["monotone_in_sweep"] = m is None or all(s["status"] == "success" for s in sweep if s["rate_hz"] >= m)
            entry[label] = {"bisection": found, "sweep": sweep}
            say(f"{law} {label}: min rate {m if m is None else round(m, 1)} Hz")
        if noise:
            study = []
            for level in NOISE_LEVELS:
                res = simulate_sampled(scn, _settings(NOISE_STUDY_RATE, level, seed))
                t_end = float(res.t[-1]) if len(res.t) else 0.0
                w = window_metrics(res, 0.0, t_end, closed=True)
                study.append({"noise_scale": level, "status": res.status, "t_end": t_end,
                              "violated": res.violated_constraint,
                              "u_tv_per_s": w["u_tv_per_s"], "u_peak": w["u_peak"],
                              "margin": envelope_margin(res)})
            entry["noise_study"] = {"rate_hz": NOISE_STUDY_RATE, "levels": study}
            say(f"{law}: noise study done")
        out["controllers"][law] = entry
    return out


def _fmt_rate(found: dict[str, Any]) -> str:
    m = found["min_rate_hz"]
    if m is None:
        return f"> {RATE_HIGH:g} (fails at {RATE_HIGH:g})"
    if found["bracket"] == "holds_at_low":
        return f"<= {RATE_LOW:g}"
    text = f"{m:.1f} (fails at {found['max_failing_hz']:.1f})"
    return text if found.get("monotone_in_sweep", True) else text + " (not monotone in the sweep)"


def report_markdown(study: dict[str, Any]) -> str:
    noisy = any("noisy" in e for e in study["controllers"].values())
    fault = ("no fault in this scenario: fault-free rates" if study.get("first_fault_s") is None
             else f"first fault at {study['first_fault_s']:g} s")
    lines = [f"# Minimum control rate (scenario `{study['scenario']}`, sampled-data control)", "",
             f"Zero-order hold, no computation delay, horizon {study['horizon_s']:g} s ({fault}); bisection on the rate "
             f"in [{RATE_LOW:g}, {RATE_HIGH:g}] Hz to {100 * REL_TOL:g} %. A rate holds when the TRUE state "
             "keeps every envelope (6), (11), (18) for the whole run.", ""]
    if noisy:
        n = study["noise"]
        lines += [f"Noise (std, seed {study['seed']}): x, y {n['noise_x']:g} m, theta {n['noise_theta']:g} rad, "
                  f"wheel speeds {n['noise_wheel']:g} rad/s.", ""]
    header = "| controller | min rate, noise-free (Hz) |" + (" min rate, noisy (Hz) |" if noisy else "")
    lines += [header, "|---|---|" + ("---|" if noisy else "")]
    for law, entry in study["controllers"].items():
        row = f"| {law} | {_fmt_rate(entry['noise-free']['bisection'])} |"
        if noisy:
            row += f" {_fmt_rate(entry['noisy']['bisection'])} |"
        lines.append(row)
    lines += ["", "## Envelope margin against rate", "",
              "min over t and the four envelopes of 1 - |z_i|/k_i (0: the run left an envelope).", "",
              "| rate (Hz) | " + " | ".join(f"{law}{' ' + lab if noisy else ''}" for law in study["controllers"]
                                           for lab in (("noise-free", "noisy") if noisy else ("",))) + " |",
              "|---|" + "---|" * (len(study["controllers"]) * (2 if noisy else 1))]
    for i, rate in enumerate(study["sweep_rates_hz"]):
        cells = []
        for entry in study["controllers"].values():
            for lab in (("noise-free", "noisy") if noisy else ("noise-free",)):
                s = entry[lab]["sweep"][i]
                cells.append(f"{s['margin']:.3f}" if s["status"] == "success"
                             else f"fails {s['violation_time']:.1f} s")
        lines.append(f"| {rate:g} | " + " | ".join(cells) + " |")
    if noisy:
        lines += ["", f"## Control fluctuation against noise level ({NOISE_STUDY_RATE:g} Hz)", "",
                  "Total variation of u per second (right, left), N·m/s, over the run (up to a violation).", "",
                  "| controller | noise x | TV u1 | TV u2 | status |", "|---|---|---|---|---|"]
        for law, entry in study["controllers"].items():
            for lv in entry["noise_study"]["levels"]:
                tv = lv["u_tv_per_s"]
                status = lv["status"] if lv["status"] == "success" else f"{lv['violated']} at {lv['t_end']:.1f} s"
                lines.append(f"| {law} | {lv['noise_scale']:g} | {tv[0]:.3g} | {tv[1]:.3g} | {status} |")
    return "\n".join(lines) + "\n"


def figures(study: dict[str, Any]) -> dict[str, Any]:
    """``{"rate_margin": Figure, "rate_noise": Figure (with noise)}`` (matplotlib Figure, no pyplot)."""
    from matplotlib.figure import Figure

    figs = {}
    fig = Figure(figsize=(7, 4.5), layout="constrained")
    ax = fig.add_subplot()
    for law, entry in study["controllers"].items():
        for lab, style in (("noise-free", "-o"), ("noisy", "--s")):
            if lab not in entry:
                continue
            rates = [s["rate_hz"] for s in entry[lab]["sweep"]]
            margins = [s["margin"] if s["status"] == "success" else 0.0 for s in entry[lab]["sweep"]]
            (line,) = ax.semilogx(rates, margins, style, label=f"{law} ({lab})", markersize=4)
            failed = [r for r, s in zip(rates, entry[lab]["sweep"]) if s["status"] != "success"]
            if failed:
                ax.plot(failed, [0.0] * len(failed), "x", color=line.get_color(), markersize=8,
                        label=f"{law} ({lab}): violated")
    every = [s["rate_hz"] for e in study["controllers"].values() for lab in ("noise-free", "noisy")
             if lab in e for s in e[lab]["sweep"]]
    if every:
        ax.set_xlim(min(every) / 1.25, max(every) * 1.25)
    ax.axhline(0.0, color="black", linewidth=0.8)
    ax.set_xlabel("control rate (Hz)")
    ax.set_ylabel("min envelope margin  1 - |z|/k  (0 = violated)")
    ax.set_title(f"Envelope margin against control rate (scenario {study['scenario']})")
    ax.grid(True, which="both", alpha=0.3)
    ax.legend(fontsize=8)
    figs["rate_margin"] = fig
    if any("noise_study" in e for e in study["controllers"].values()):
        fig = Figure(figsize=(7, 4.5), layout="constrained")
        ax = fig.add_subplot()
        for law, entry in study["controllers"].items():
            levels = entry["noise_study"]["levels"]
            x = [max(lv["noise_scale"], 0.1) for lv in levels]
            for wheel, style in ((0, "-o"), (1, "--s")):
                ax.loglog(x, [lv["u_tv_per_s"][wheel] for lv in levels], style, markersize=4,
                          label=f"{law} u{wheel + 1}")
            for xi, lv in zip(x, levels):
                if lv["status"] != "success":
                    ax.plot([xi], [lv["u_tv_per_s"][0]], "kx", markersize=8)
        ax.set_xlabel("noise level (multiple of the base noise; 0 drawn at 0.1)")
        ax.set_ylabel("total variation of u per second (N·m/s)")
        ax.set_title(f"Control fluctuation against sensor noise at {NOISE_STUDY_RATE:g} Hz (x: run violated)")
        ax.grid(True, which="both", alpha=0.3)
        ax.legend(fontsize=7, ncol=2)
        figs["rate_noise"] = fig
    return figs


__all__ = ["NOISE", "minimum_rate", "rate_study", "report_markdown", "figures", "study_horizon"]
