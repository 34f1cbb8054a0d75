"""Campaign speed (issue 10): the summary path against the solvers a user would pick instead.

    python benchmarks/speed.py            # ~3 min on 2 cores; writes benchmarks/speed.json
    python benchmarks/speed.py --quick    # smoke run (3 repeats, short batch)

One process. Every contender runs the paper scenario (Section 5, law (23), 60 s, rtol 1e-8,
atol 1e-10) once per round, the rounds interleaved (so load from other jobs hits all alike),
and the table gives the median over the rounds (>= 5):

* ``summary, accepted steps``: ``compiled.run_summary(..., sample_dt=0)`` — every metric of
  ``summarize()`` accumulated inside the integrator at the Gauss–Legendre nodes of each
  accepted step and the turning points between them (what campaigns, stress commands and
  ``simulate_batch(..., summary=True)`` run);
* ``summary, 1 ms samples``: the same metrics on the 1 ms grid's samples (equal to
  ``summarize(simulate(...))`` up to rounding);
* ``summary, 10 ms samples``: the same with the metrics sampled every 10 ms;
* ``simulate``: ``simulate(engine="compiled")``, all 28 signals on the 1 ms grid;
* ``simulate + summarize``: the former path of a campaign row;
* ``array-RHS kernel``: the structure of the path before issue 10, rebuilt in this process:
  the same kernel over the array RHS (``laws.closed_loop_rhs_into``, which now also inlines
  the closed loop, so this is faster than the code before issue 10 was; compare that in
  separate processes) with the signals rebuilt and checked by numpy in ``build_result``,
  then ``summarize()``;
* ``numbalsoda dop853`` / ``lsoda`` (if installed: ``pip install ".[bench]"``): a numba
  cfunc of the same loop written by hand, states on the 1 ms grid;
* ``hand-written DP5 floor``: a specialised numba Dormand–Prince 5(4) kernel of the same
  loop (constants folded, scipy's step control), metrics kept at its accepted steps.

Accuracy is max_i |x_i - x_i,tight| / range(x_i,tight) over the 1 ms grid against a rtol
1e-13 solution of the compiled engine (summary rows: the largest relative error of any
summary metric against the metrics of that solution on a 0.1 ms grid).
"""

from __future__ import annotations

import argparse
import json
import math
import os
import platform
import statistics
import sys
import time
from pathlib import Path

import numba
import numpy as np

import wmr_ftc
from wmr_ftc import laws
from wmr_ftc.engines import compiled
from wmr_ftc.metrics import summarize
from wmr_ftc.results import build_result
from wmr_ftc.presets import paper_scenario

HERE = Path(__file__).resolve().parent
RTOL, ATOL = 1e-8, 1e-10

# ----------------------------------------------------------------- the paper loop, by hand
B_, D_, R_ = 0.75, 0.3, 0.15
MC, MW, IC, IW, IM = 30.0, 1.0, 15.625, 0.005, 0.0025
_M = MC + 2 * MW
_I = MC * D_**2 + 2 * MW * B_**2 + IC + 2 * IM
_C = R_**2 / (4 * B_**2)
_MM = np.array([[_C * (_M * B_**2 + _I) + IW, _C * (_M * B_**2 - _I)],
                [_C * (_M * B_**2 - _I), _C * (_M * B_**2 + _I) + IW]])
MI = np.linalg.inv(_MM)
MI00, MI01, MI10, MI11 = (float(v) for v in MI.ravel())
CORI = R_**2 / (2 * B_) * MC * D_
X0 = np.array([4.1355, 3.9355, 0.7584, 0.0, 0.0])


@numba.njit(inline="always")
def paper_rhs(t, X, Y, th, v1, v2):
    """The paper's closed loop (eqs 1, 2, 4-23, circle reference, its faults) with every
    constant folded; returns the derivative and (e, k, u1, u2, tau1, tau2)."""
    s = 0.1 * t + math.pi / 4
    ex = 5.0 * math.cos(s) - X
    ey = 5.0 * math.sin(s) - Y
    e = math.sqrt(ex * ex + ey * ey)
    dec = math.exp(-0.3 * t)
    k = 0.98 * dec + 0.02
    k2 = 0.8 * dec + 0.1
    k3 = 9.5 * dec + 0.5
    ct = math.cos(th)
    st = math.sin(th)
    z2 = (ex * st - ey * ct) / e
    phi1 = math.log(e / (k - e))
    phi2 = math.log((k2 + z2) / (k2 - z2))
    a1 = -5.0 * phi1         # lambda1 = lambda2 = 5, direction sign(s2(0)) = -1 (reverse)
    a2 = 5.0 * phi2
    z3 = 0.5 * (a1 + a2) - v1
    z4 = 0.5 * (a1 - a2) - v2
    phi3 = math.log((k3 + z3) / (k3 - z3))
    phi4 = math.log((k3 + z4) / (k3 - z4))
    rho3 = k3 / (k3 * k3 - z3 * z3)
    rho4 = k3 / (k3 * k3 - z4 * z4)
    g = 10.0 * math.sqrt(phi3 * phi3 + phi4 * phi4)
    u1 = g * rho3 * phi3
    u2 = g * rho4 * phi4
    p1 = 1.0 if t < 20.0 else 0.3 + 0.1 * math.sin(t)
    p2 = 1.0 if t < 40.0 else 0.4 - 0.1 * math.cos(0.5 * t)
    tau1 = p1 * u1
    tau2 = p2 * u2
    w = R_ * (v1 - v2) / (2 * B_)
    f1 = tau1 - CORI * w * v2
    f2 = tau2 + CORI * w * v1
    sp = 0.5 * R_ * (v1 + v2)
    inside = e < k and abs(z2) < k2 and abs(z3) < k3 and abs(z4) < k3
    dx = sp * ct if inside else math.nan
    return (dx, sp * st, w, MI00 * f1 + MI01 * f2, MI10 * f1 + MI11 * f2), (e, k, u1, u2, tau1, tau2)


# Dormand-Prince 5(4) (scipy's RK45 tableau)
_A = ((), (1 / 5,), (3 / 40, 9 / 40), (44 / 45, -56 / 15, 32 / 9),
      (19372 / 6561, -25360 / 2187, 64448 / 6561, -212 / 729),
      (9017 / 3168, -355 / 33, 46732 / 5247, 49 / 176, -5103 / 18656))
_B = (35 / 384, 0.0, 500 / 1113, 125 / 192, -2187 / 6784, 11 / 84)
_CC = (0.0, 1 / 5, 3 / 10, 4 / 5, 8 / 9, 1.0)
_E = (-71 / 57600, 0.0, 71 / 16695, -71 / 1920, 17253 / 339200, -22 / 525, 1 / 40)
_A_ARR = np.zeros((7, 7))
for _i, _row in enumerate(_A):
    _A_ARR[_i, :len(_row)] = _row
_B_ARR, _C_ARR, _E_ARR = np.array(_B), np.array(_CC), np.array(_E)


@numba.njit(nogil=True)
def dp5_floor(edges, rtol, atol, A, Bv, Cv, Ev, out):
    """A specialised DP5(4) of the paper loop with scipy's step control; keeps the peak of
    |u|, |tau|, max e/k, IAE of e, total variation of u at its accepted steps in ``out``;
    returns nfev."""
    y = np.empty(5)
    for i in range(5):
        y[i] = X0[i]
    K = np.empty((7, 5))
    yt = np.empty(5)
    yn = np.empty(5)
    nfev = 0
    d, sg = paper_rhs(0.0, y[0], y[1], y[2], y[3], y[4])
    nfev += 1
    for i in range(5):
        K[0, i] = d[i]
    e_prev, u1p, u2p = sg[0], sg[2], sg[3]
    out[:] = 0.0
    t = edges[0]
    h = 1e-3
    for seg in range(edges.shape[0] - 1):
        b = edges[seg + 1]
        while t < b:
            rejected = False
            while True:
                tn = min(t + h, b)
                hh = tn - t
                for s in range(1, 6):
                    for i in range(5):
                        acc = 0.0
                        for j in range(s):
                            acc += A[s, j] * K[j, i]
                        yt[i] = y[i] + hh * acc
                    d, _ = paper_rhs(t + Cv[s] * hh, yt[0], yt[1], yt[2], yt[3], yt[4])
                    for i in range(5):
                        K[s, i] = d[i]
                for i in range(5):
                    acc = 0.0
                    for j in range(6):
                        acc += Bv[j] * K[j, i]
                    yn[i] = y[i] + hh * acc
                d, sg = paper_rhs(tn, yn[0], yn[1], yn[2], yn[3], yn[4])
                for i in range(5):
                    K[6, i] = d[i]
                nfev += 6
                err = 0.0
                for i in range(5):
                    acc = 0.0
                    for j in range(7):
                        acc += Ev[j] * K[j, i]
                    sc = atol + max(abs(y[i]), abs(yn[i])) * rtol
                    err += (hh * acc / sc) ** 2
                err = math.sqrt(err / 5)
                if err < 1.0:  # NaN (outside an envelope) is rejected
                    fac = 10.0 if err == 0.0 else min(10.0, 0.9 * err ** -0.2)
                    if rejected:
                        fac = min(1.0, fac)
                    h = hh * fac
                    break
                h = hh * (max(0.2, 0.9 * err ** -0.2) if math.isfinite(err) else 0.2)
                rejected = True
                if h < 1e-12:
                    return -nfev  # collapsed (left an envelope): not a valid run
            dt = tn - t
            out[0] = max(out[0], abs(sg[2]), abs(sg[3]))
            out[1] = max(out[1], abs(sg[4]), abs(sg[5]))
            out[2] = max(out[2], sg[0] / sg[1])
            out[3] += 0.5 * dt * (sg[0] + e_prev)
            out[4] += abs(sg[2] - u1p) + abs(sg[3] - u2p)
            e_prev, u1p, u2p = sg[0], sg[2], sg[3]
            for i in range(5):
                y[i] = yn[i]
                K[0, i] = K[6, i]
            t = tn
    return nfev


def numbalsoda_contenders():
    """(name -> callable returning (states on the grid, nfev)) for numbalsoda, or {}."""
    try:
        import numbalsoda
    except ImportError:
        return {}
    from numba import cfunc, types, carray

    sig = types.void(types.double, types.CPointer(types.double), types.CPointer(types.double),
                     types.CPointer(types.double))

    @cfunc(sig)
    def rhs(t, u, du, p):
        d, _ = paper_rhs(t, u[0], u[1], u[2], u[3], u[4])
        for i in range(5):
            du[i] = d[i]
        data = carray(p, (1,))
        data[0] += 1.0

    addr = rhs.address
    grid = paper_scenario().output_times()

    def make(solver):
        def run():
            data = np.zeros(1)
            usol, ok = solver(addr, X0.copy(), grid, data=data, rtol=RTOL, atol=ATOL)
            return usol, int(data[0])
        return run

    return {"numbalsoda dop853 (cfunc, states on 1 ms grid)": make(numbalsoda.dop853),
            "numbalsoda lsoda (cfunc, states on 1 ms grid)": make(numbalsoda.lsoda)}


def _flat(data, prefix=""):
    out = {}
    if isinstance(data, dict):
        for key, value in data.items():
            out.update(_flat(value, f"{prefix}.{key}"))
    elif isinstance(data, list):
        for i, value in enumerate(data):
            out.update(_flat(value, f"{prefix}[{i}]"))
    elif isinstance(data, float):
        out[prefix] = data
    return out


def metric_error(summary, tight):
    a, b = _flat(tight), _flat(summary)
    errs = [abs(b[k] - v) / abs(v) for k, v in a.items()
            if "wall" not in k and "samples" not in k and abs(v) > 1e-6 and k in b]
    return max(errs)


def main(argv=None):
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--quick", action="store_true")
    args = ap.parse_args(argv)
    rounds = 3 if args.quick else 7
    scn = paper_scenario("mixed_gain")
    params = scn.encode()
    edges = np.array([0.0, 20.0, 40.0, 60.0])
    grid = scn.output_times()
    old_kernel = compiled.integrator_for(laws.closed_loop_rhs_into)

    def before():
        t, y, info = compiled.integrate(params, scn.initial.as_array(), edges, grid, rtol=RTOL, atol=ATOL,
                                        kernel=old_kernel)
        r = build_result(scn, t, y, status="success", message="", provenance={"nfev": int(info[compiled.I_NFEV])})
        return summarize(r), int(info[compiled.I_NFEV])

    floor_out = np.zeros(5)
    contenders = {
        "summary (run_summary, accepted steps: campaigns)":
            lambda: (s := compiled.run_summary(scn, rtol=RTOL, atol=ATOL, sample_dt=0), s["nfev"]),
        "summary (run_summary, 1 ms samples)":
            lambda: (s := compiled.run_summary(scn, rtol=RTOL, atol=ATOL), s["nfev"]),
        "summary (run_summary, 10 ms samples)":
            lambda: (s := compiled.run_summary(scn, rtol=RTOL, atol=ATOL, sample_dt=0.01), s["nfev"]),
        "simulate(engine='compiled'), 28 signals on 1 ms grid":
            lambda: (r := wmr_ftc.simulate(scn, engine="compiled"), r.provenance["nfev"]),
        "simulate + summarize (former campaign row)":
            lambda: (summarize(r := wmr_ftc.simulate(scn, engine="compiled")), r.provenance["nfev"]),
        "array-RHS kernel + numpy signals + summarize": before,
        "compiled kernel, states on 1 ms grid only":
            lambda: (o := compiled.integrate(params, scn.initial.as_array(), edges, grid, rtol=RTOL, atol=ATOL),
                     int(o[2][compiled.I_NFEV])),
        **numbalsoda_contenders(),
        "hand-written DP5(4) floor (metrics at accepted steps)":
            lambda: (None, dp5_floor(edges, RTOL, ATOL, _A_ARR, _B_ARR, _C_ARR, _E_ARR, floor_out)),
    }
    print("warming up (compiles what is not cached) ...", flush=True)
    last = {}
    for name, fn in contenders.items():
        start = time.perf_counter()
        last[name] = fn()
        print(f"  {name}: first call {time.perf_counter() - start:.1f} s", flush=True)
    assert last["hand-written DP5(4) floor (metrics at accepted steps)"][1] > 0, "the DP5 floor collapsed"
    times = {name: [] for name in contenders}
    load = [os.getloadavg()[0]]
    for _ in range(rounds):
        for name, fn in contenders.items():
            start = time.perf_counter()
            last[name] = fn()
            times[name].append(time.perf_counter() - start)
        load.append(os.getloadavg()[0])

    tight = wmr_ftc.simulate(scn, engine="compiled", rtol=1e-13, atol=1e-15)
    # the summaries' truth: the tight solution's metrics on a 0.1 ms grid (a 1 ms grid's own
    # sampling misses peaks and total variation by up to 4e-5)
    tight_sum = compiled.run_summary(scn, rtol=1e-13, atol=1e-15, sample_dt=1e-4)
    span = np.ptp(tight.states, axis=0)

    def accuracy(name, value):
        if isinstance(value, dict):
            return metric_error(value, tight_sum)
        if hasattr(value, "states"):
            return float(np.max(np.abs(value.states - tight.states) / span))
        if isinstance(value, tuple) and len(value) == 3 and isinstance(value[1], np.ndarray):  # integrate()
            return float(np.max(np.abs(value[1] - tight.states) / span))
        if isinstance(value, np.ndarray) and value.shape == tight.states.shape:
            return float(np.max(np.abs(value - tight.states) / span))
        return None

    rows = []
    for name in contenders:
        med = statistics.median(times[name])
        value, nfev = last[name]
        rows.append({"contender": name, "ms": med * 1e3, "nfev": nfev, "ns_per_eval": med / nfev * 1e9,
                     "runs_per_s_per_core": 1.0 / med, "accuracy": accuracy(name, value)})
    ref = {r["contender"]: r for r in rows}
    dop = ref.get("numbalsoda dop853 (cfunc, states on 1 ms grid)")
    # batch throughput on one and on both cores, the same 48 summary runs
    scns = [paper_scenario(law) for law in ("mixed_gain", "variable_gain", "fixed_gain")] * (4 if args.quick else 16)
    batch = {}
    for workers in (1, 2, 1, 2):
        start = time.perf_counter()
        wmr_ftc.simulate_batch(scns, workers=workers, summary=True)
        batch.setdefault(workers, []).append(len(scns) / (time.perf_counter() - start))
    batch = {w: max(v) for w, v in batch.items()}
    results = {
        "machine": {"python": sys.version.split()[0], "platform": platform.platform(), "cpus": os.cpu_count(),
                    "numba": numba.__version__, "numpy": np.__version__},
        "load_average_during": load, "rounds": rounds, "rows": rows,
        "batch_summary_runs_per_s": {"workers=1": batch[1], "workers=2": batch[2], "scaling": batch[2] / batch[1]},
        "ratios": {
            "summary_vs_numbalsoda_dop853":
                (dop["ms"] / ref["summary (run_summary, accepted steps: campaigns)"]["ms"]) if dop else None,
            "grid_summary_vs_numbalsoda_dop853":
                (dop["ms"] / ref["summary (run_summary, 1 ms samples)"]["ms"]) if dop else None,
            "simulate_vs_array_path": ref["simulate(engine='compiled'), 28 signals on 1 ms grid"]["ms"]
            / ref["array-RHS kernel + numpy signals + summarize"]["ms"],
            "summary_vs_array_path": ref["summary (run_summary, accepted steps: campaigns)"]["ms"]
            / ref["array-RHS kernel + numpy signals + summarize"]["ms"],
        },
    }
    (HERE / ("speed-quick.json" if args.quick else "speed.json")).write_text(json.dumps(results, indent=2))
    print(f"paper scenario, mixed_gain, 60 s, rtol {RTOL:g}, atol {ATOL:g}; {rounds} interleaved rounds, "
          f"load average {min(load):.1f}-{max(load):.1f}")
    print(f"{'contender':<66} {'ms':>8} {'RHS evals':>10} {'ns/eval':>8} {'runs/s':>7} {'accuracy':>9}")
    for r in rows:
        acc = "n/a" if r["accuracy"] is None else f"{r['accuracy']:.1e}"
        print(f"{r['contender']:<66} {r['ms']:>8.2f} {r['nfev']:>10d} {r['ns_per_eval']:>8.0f} "
              f"{r['runs_per_s_per_core']:>7.1f} {acc:>9}")
    b = results["batch_summary_runs_per_s"]
    print(f"simulate_batch(summary=True): {b['workers=1']:.1f} runs/s with 1 worker, {b['workers=2']:.1f} with 2 "
          f"({b['scaling']:.2f}x)")
    print("ratios:", {k: (None if v is None else round(v, 3)) for k, v in results["ratios"].items()})


if __name__ == "__main__":
    main()
