"""Benchmark: the paper scenario (Zhang & Chai, Section 5; 60 s, rtol 1e-8, atol 1e-10) solved by

* python-control (``nlsys`` + ``input_output_response``) with a plain-Python update function,
* scipy ``solve_ivp`` (DOP853) with a plain-Python right-hand side,
* wmr_ftc's reference engine (scipy DOP853 over the numba laws),
* wmr_ftc's compiled engine (DOP853 and RK45), single run after warm-up,
* ``wmr_ftc.simulate_batch`` on 1,000 randomised scenarios (fault onsets and severities),

plus the compile time of the first call (fresh numba cache, in a subprocess), the start of a
second process (cache warm), and the cost of one RHS evaluation inside compiled code.

Run ``python benchmarks/run.py`` (``--quick`` for a smoke run). Prints a table and writes
``benchmarks/results.json``. One process; times are medians of several runs (wall clock).
The plain-Python right-hand sides below deliberately do not use wmr_ftc.laws: they are
the baseline a researcher writes by hand.
"""

from __future__ import annotations

import argparse
import dataclasses
import json
import math
import os
import platform
import statistics
import subprocess
import sys
import tempfile
import time
from pathlib import Path

import numpy as np
from scipy.integrate import solve_ivp

import wmr_ftc
from wmr_ftc import faults, laws
from wmr_ftc.presets import paper_scenario

HERE = Path(__file__).resolve().parent
RTOL, ATOL = 1e-8, 1e-10
HORIZON = 60.0
OUTPUT_DT = 1e-3


# --------------------------------------------------------------------------- plain Python
def paper_closed_loop():
    """The paper's closed loop written plainly (numpy + math), as a researcher would."""
    b, d, r = 0.75, 0.3, 0.15
    mc, mw, Ic, Iw, Im = 30.0, 1.0, 15.625, 0.005, 0.0025
    m = mc + 2 * mw
    I = mc * d**2 + 2 * mw * b**2 + Ic + 2 * Im
    c = r**2 / (4 * b**2)
    M = np.array([[c * (m * b**2 + I) + Iw, c * (m * b**2 - I)],
                  [c * (m * b**2 - I), c * (m * b**2 + I) + Iw]])
    Minv = np.linalg.inv(M)
    lam1 = lam2 = 5.0
    lam3 = 10.0

    def env(k0, kinf, mu, t):
        return (k0 - kinf) * math.exp(-mu * t) + kinf

    def p1(t):
        return 1.0 if t < 20 else 0.3 + 0.1 * math.sin(t)

    def p2(t):
        return 1.0 if t < 40 else 0.4 - 0.1 * math.cos(0.5 * t)

    def signals(t, x):
        X, Y, th, v1, v2 = x
        xd, yd = 5 * math.cos(0.1 * t + math.pi / 4), 5 * math.sin(0.1 * t + math.pi / 4)
        ex, ey = xd - X, yd - Y
        e = math.hypot(ex, ey)
        k = env(1.0, 0.02, 0.3, t)
        z2 = (ex * math.sin(th) - ey * math.cos(th)) / e
        s2 = (ex * math.cos(th) + ey * math.sin(th)) / e
        return e, k, z2, s2

    x0 = np.array([4.1355, 3.9355, 0.7584, 0.0, 0.0])
    sgn = math.copysign(1.0, signals(0.0, x0)[3])

    def rhs(t, x):
        X, Y, th, v1, v2 = x
        e, k, z2, s2 = signals(t, x)
        k2 = env(0.9, 0.1, 0.3, t)
        k3 = env(10.0, 0.5, 0.3, t)
        phi1 = math.log(e / (k - e))
        phi2 = math.log((k2 + z2) / (k2 - z2))
        a1 = lam1 * sgn * phi1
        a2 = -lam2 * sgn * phi2
        z3 = 0.5 * (a1 + a2) - v1
        z4 = 0.5 * (a1 - a2) - v2
        phi = np.array([math.log((k3 + z3) / (k3 - z3)), math.log((k3 + z4) / (k3 - z4))])
        rho = np.array([k3 / (k3**2 - z3**2), k3 / (k3**2 - z4**2)])
        u = lam3 * np.linalg.norm(phi) * rho * phi            # eq (23)
        tau = np.array([p1(t), p2(t)]) * u
        w = r * (v1 - v2) / (2 * b)
        C = np.array([[0.0, r**2 / (2 * b) * mc * d * w], [-(r**2 / (2 * b)) * mc * d * w, 0.0]])
        vdot = Minv @ (tau - C @ np.array([v1, v2]))
        speed = r * (v1 + v2) / 2
        return np.array([speed * math.cos(th), speed * math.sin(th), w, vdot[0], vdot[1]])

    return rhs, x0


def run_scipy_plain(horizon, grid):
    rhs, x0 = paper_closed_loop()
    count = [0]

    def f(t, x):
        count[0] += 1
        return rhs(t, x)

    start = time.perf_counter()
    sol = solve_ivp(f, (0.0, horizon), x0, method="DOP853", rtol=RTOL, atol=ATOL, t_eval=grid)
    return time.perf_counter() - start, count[0], sol.y[:, -1], sol.status


def run_python_control(horizon, grid):
    import control

    rhs, x0 = paper_closed_loop()
    count = [0]

    def updfcn(t, x, u, params):
        count[0] += 1
        return rhs(t, x)

    sys_ = control.nlsys(updfcn, None, states=5, inputs=0, outputs=5, name="wmr")
    start = time.perf_counter()
    resp = control.input_output_response(sys_, grid, 0, x0, solve_ivp_kwargs={"rtol": RTOL, "atol": ATOL})
    return time.perf_counter() - start, count[0], np.asarray(resp.states)[:, -1], "RK45 (python-control default)"


# --------------------------------------------------------------------------- helpers
def median_time(fn, repeats):
    times, last = [], None
    for _ in range(repeats):
        start = time.perf_counter()
        last = fn()
        times.append(time.perf_counter() - start)
    return statistics.median(times), last


def rhs_ns(n=2_000_000):
    """ns per closed_loop_rhs_into call in a jitted loop over states of a real trajectory."""
    import numba

    @numba.njit(nogil=True)
    def loop(params, ts, ys, reps):
        out = np.empty(5)
        acc = 0.0
        m = ts.shape[0]
        for k in range(reps):
            i = k % m
            laws.closed_loop_rhs_into(params, ts[i], ys[i], out)
            acc += out[3]
        return acc

    res = wmr_ftc.simulate(paper_scenario(), engine="compiled")
    ts, ys = res.t[::7].copy(), res.states[::7].copy()
    params = res.scenario.encode()
    loop(params, ts, ys, 10)
    best = math.inf
    for _ in range(5):
        start = time.perf_counter()
        loop(params, ts, ys, n)
        best = min(best, (time.perf_counter() - start) / n * 1e9)
    return best


def compile_times():
    """First call in a fresh process with an empty numba cache, then a second process (cache warm)."""
    code = ("import time; t0 = time.perf_counter(); import wmr_ftc; t1 = time.perf_counter(); "
            "wmr_ftc.simulate(wmr_ftc.paper_scenario(horizon=1.0), engine='compiled'); t2 = time.perf_counter(); "
            "wmr_ftc.simulate(wmr_ftc.paper_scenario(horizon=1.0), engine='compiled'); t3 = time.perf_counter(); "
            "print(t1 - t0, t2 - t1, t3 - t2)")
    out = {}
    with tempfile.TemporaryDirectory() as cache:
        env = dict(os.environ, WMR_FTC_CACHE_DIR=cache)
        for label in ("fresh_cache", "warm_cache"):
            text = subprocess.run([sys.executable, "-c", code], env=env, capture_output=True, text=True,
                                  check=True).stdout.split()
            imp, first, second = map(float, text)
            out[label] = {"import_s": imp, "first_call_s": first, "second_call_s": second}
    return out


def random_scenarios(n, seed=2024):
    rng = np.random.default_rng(seed)
    base = paper_scenario()
    out = []
    for _ in range(n):
        right = faults.Sinusoid(onset=float(rng.uniform(5, 40)), offset=float(rng.uniform(0.25, 0.8)),
                                amplitude=float(rng.uniform(0.0, 0.15)), omega=1.0)
        left = faults.Sinusoid(onset=float(rng.uniform(20, 55)), offset=float(rng.uniform(0.3, 0.8)),
                               amplitude=float(rng.uniform(0.0, 0.15)), omega=0.5, phase=-math.pi / 2)
        out.append(dataclasses.replace(base, faults=dataclasses.replace(base.faults, right=right, left=left)))
    return out


def main(argv=None):
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--quick", action="store_true", help="few repeats, 100-run batch (smoke test)")
    ap.add_argument("--control-horizon", type=float, default=HORIZON,
                    help="horizon for python-control (s); its time is scaled to 60 s if shorter")
    args = ap.parse_args(argv)
    reps = 2 if args.quick else 5
    n_batch = 100 if args.quick else 1000

    scn = paper_scenario()
    grid = scn.output_times()
    print("warming up (compile or load the numba cache) ...", flush=True)
    comp_times = compile_times()
    wmr_ftc.simulate(scn, engine="compiled")
    wmr_ftc.simulate(scn, engine="compiled", method="RK45")

    ref_time, ref = median_time(lambda: wmr_ftc.simulate(scn), max(2, reps - 2))
    y_ref = ref.states[-1]
    span = np.ptp(ref.states, axis=0)

    def agreement(y):
        return float(np.max(np.abs(np.asarray(y) - y_ref) / span))

    rows = []
    comp_time, comp = median_time(lambda: wmr_ftc.simulate(scn, engine="compiled"), 4 * reps)
    kern = statistics.median(wmr_ftc.simulate(scn, engine="compiled").provenance["wall_time_s"] for _ in range(2 * reps))
    rk_time, rk = median_time(lambda: wmr_ftc.simulate(scn, engine="compiled", method="RK45"), 4 * reps)
    rk_kern = statistics.median(wmr_ftc.simulate(scn, engine="compiled", method="RK45").provenance["wall_time_s"]
                                for _ in range(2 * reps))

    print("scipy solve_ivp, plain-Python RHS ...", flush=True)
    sp = [run_scipy_plain(HORIZON, grid) for _ in range(max(1, reps - 2))]
    sp_time = statistics.median(s[0] for s in sp)
    rows.append({"solver": "python-control nlsys + input_output_response"})
    rows.append({"solver": "scipy solve_ivp DOP853, plain-Python RHS", "wall_s": sp_time, "nfev": sp[0][1],
                 "final_state_vs_reference": agreement(sp[0][2])})
    rows.append({"solver": "wmr_ftc reference engine (scipy DOP853 + numba laws)", "wall_s": ref_time,
                 "nfev": ref.provenance["nfev"], "final_state_vs_reference": 0.0})
    rows.append({"solver": "wmr_ftc compiled engine DOP853 (simulate(), incl. signals)", "wall_s": comp_time,
                 "nfev": comp.provenance["nfev"], "final_state_vs_reference": agreement(comp.states[-1])})
    rows.append({"solver": "wmr_ftc compiled engine DOP853, integration only", "wall_s": kern,
                 "nfev": comp.provenance["nfev"], "final_state_vs_reference": agreement(comp.states[-1])})
    rows.append({"solver": "wmr_ftc compiled engine RK45 (simulate(), incl. signals)", "wall_s": rk_time,
                 "nfev": rk.provenance["nfev"], "final_state_vs_reference": agreement(rk.states[-1])})
    rows.append({"solver": "wmr_ftc compiled engine RK45, integration only", "wall_s": rk_kern,
                 "nfev": rk.provenance["nfev"], "final_state_vs_reference": agreement(rk.states[-1])})

    print(f"python-control (horizon {args.control_horizon:g} s) ...", flush=True)
    h = args.control_horizon
    cgrid = grid[grid <= h + 1e-12]
    pc = [run_python_control(h, cgrid) for _ in range(1 if h >= HORIZON or args.quick else 2)]
    pc_time = statistics.median(p[0] for p in pc) * (HORIZON / h)
    row = rows[0]
    row.update({"wall_s": pc_time, "nfev": int(pc[0][1] * HORIZON / h), "method": pc[0][3]})
    if h < HORIZON:
        row["solver"] += f" (measured on {h:g} s, scaled x{HORIZON / h:g})"
        row["final_state_vs_reference"] = None
    else:
        row["final_state_vs_reference"] = agreement(pc[0][2])

    for row in rows:
        row["ratio_to_compiled"] = row["wall_s"] / comp_time

    print(f"batch of {n_batch} randomised scenarios ...", flush=True)
    batch_scns = random_scenarios(n_batch)
    wmr_ftc.simulate_batch(batch_scns[:4], workers=2, summary=True)
    batch = {}
    for workers in (1, 2):
        subset = batch_scns if workers == 2 else batch_scns[: max(20, n_batch // 10)]
        start = time.perf_counter()
        sums = wmr_ftc.simulate_batch(subset, workers=workers, summary=True)
        wall = time.perf_counter() - start
        batch[f"workers={workers}"] = {"runs": len(subset), "wall_s": wall, "runs_per_s": len(subset) / wall,
                                       "statuses": {s: sum(x["status"] == s for x in sums)
                                                    for s in sorted({x["status"] for x in sums})}}
    ns = rhs_ns()
    ns_in_kernel = kern / comp.provenance["nfev"] * 1e9

    results = {
        "machine": {"python": sys.version.split()[0], "platform": platform.platform(), "cpus": os.cpu_count(),
                    "numpy": np.__version__, "numba": __import__("numba").__version__,
                    "scipy": __import__("scipy").__version__, "control": __import__("control").__version__,
                    "wmr_ftc": wmr_ftc.__version__},
        "scenario": {"name": "paper", "law": "mixed_gain", "horizon_s": HORIZON, "rtol": RTOL, "atol": ATOL,
                     "output_dt_s": OUTPUT_DT},
        "single_run": rows,
        "batch": batch,
        "compile": comp_times,
        "rhs_ns_isolated_loop": ns,
        "rhs_ns_in_integrator_incl_overhead": ns_in_kernel,
        "targets": {
            "compiled_vs_scipy_plain_ge_150x": rows[1]["ratio_to_compiled"] >= 150,
            "compiled_vs_python_control_ge_250x": rows[0]["ratio_to_compiled"] >= 250,
            "batch_ge_200_runs_per_s": batch["workers=2"]["runs_per_s"] >= 200,
            "rhs_le_150_ns": ns <= 150,
        },
    }
    (HERE / "results.json").write_text(json.dumps(results, indent=2))

    print()
    print(f"paper scenario, mixed_gain, {HORIZON:g} s, rtol {RTOL:g}, atol {ATOL:g}, output every {OUTPUT_DT:g} s; "
          f"{os.cpu_count()} CPUs")
    print(f"{'solver':<72} {'median s':>10} {'RHS evals':>10} {'x compiled':>11} {'final-state dev':>16}")
    for row in rows:
        dev = row["final_state_vs_reference"]
        print(f"{row['solver']:<72} {row['wall_s']:>10.4f} {row['nfev']:>10d} {row['ratio_to_compiled']:>11.1f} "
              f"{'n/a' if dev is None else format(dev, '.1e'):>16}")
    for key, b in batch.items():
        print(f"simulate_batch {key}: {b['runs']} runs in {b['wall_s']:.2f} s = {b['runs_per_s']:.1f} runs/s "
              f"{b['statuses']}")
    fc, wc = comp_times["fresh_cache"], comp_times["warm_cache"]
    print(f"first call, fresh cache: import {fc['import_s']:.2f} s + compile/first run {fc['first_call_s']:.2f} s; "
          f"second process (cache warm): import {wc['import_s']:.2f} s + first run {wc['first_call_s']:.2f} s")
    print(f"RHS: {ns:.0f} ns per closed_loop_rhs_into in a jitted loop; {ns_in_kernel:.0f} ns per RHS evaluation "
          "inside the integrator (integration time / nfev, incl. step control and dense output)")
    print("targets:", results["targets"])
    print(f"wrote {HERE / 'results.json'}")


if __name__ == "__main__":
    main()
