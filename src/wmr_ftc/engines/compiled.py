"""Compiled engine: an adaptive embedded Runge–Kutta integrator in numba over :mod:`wmr_ftc.laws`.

The whole run — every segment between the fault breakpoints, the step-size control, the
dense output on the output grid and the envelope checks — is one numba function
(:func:`_kernel`, ``cache=True``, ``nogil=True``) that calls
:func:`wmr_ftc.laws.closed_loop_rhs_into` directly (a state outside an envelope makes
it NaN, which rejects the step; :func:`wmr_ftc.laws.constraint_margins` names the
envelope afterwards): the closed loop (eqs (1), (2), (4)–(24)) is written once, in :mod:`wmr_ftc.laws`,
and this module only decides *how* to integrate it.

Methods
-------
``"DOP853"``
    Dormand–Prince 8(5,3) with its 7th-order dense output (3 extra stages, evaluated only
    for steps that contain output times), as in :class:`scipy.integrate.DOP853`.
``"RK45"``
    Dormand–Prince 5(4) with its free 4th-order dense output, as :class:`scipy.integrate.RK45`.
``"auto"`` (default)
    :data:`DEFAULT_METHOD`, the faster of the two at rtol 1e-8 on the paper scenario
    (measured by ``benchmarks/run.py``: DOP853 needs about a tenth of the RHS evaluations
    of RK45 there, see ``benchmarks/README.md``).

Step control is scipy's (``scipy/integrate/_ivp/rk.py``): the same Butcher tableaux (read
from scipy), the same initial-step selection (Hairer, Nørsett & Wanner, II.4), the same
error norms (RMS of ``err / (atol + rtol max(|y|, |y_new|))``; DOP853's combined 5th/3rd
order norm), the same SAFETY, MIN_FACTOR and MAX_FACTOR, and the same smallest step
(10 ulp of t), so the two engines take nearly the same steps and agree to the tolerance.

Envelopes. A state outside an envelope makes the RHS NaN. A step whose stages (including
the first-same-as-last stage at the new state) are not all finite is rejected and shrunk
by MIN_FACTOR, so every accepted step ends strictly inside every envelope. A genuine
approach to an envelope shows as a collapse of the step size, and so would a crossing; the
kernel returns its stop code and the last accepted state, and the engines' one rule,
:func:`wmr_ftc.engines._outcome.decide`, names it (``barrier_stall`` within
:data:`wmr_ftc.engines._outcome.STALL_MARGIN` of an envelope, ``integration_failure``
farther away, ``envelope_violation`` for an accepted state outside). A dense-output sample
that strays outside an envelope between two accepted steps is caught by
:func:`wmr_ftc.results.build_result` (non-finite signals), which then reports the violation.
"""

from __future__ import annotations

import math
import time
import types
from typing import Any, Callable

import numba
import numpy as np
from scipy.integrate._ivp import dop853_coefficients as _dop
from scipy.integrate._ivp.rk import RK45 as _RK45

from .. import laws
from .._jit import jit
from ..errors import UnsupportedByEngine
from ..results import SUCCESS, SimulationResult, build_result
from ..scenario import Scenario
from . import _outcome as _stop

DEFAULT_METHOD = "DOP853"
METHODS = ("RK45", "DOP853")

# scipy's step-size control constants (scipy/integrate/_ivp/rk.py)
SAFETY = 0.9
MIN_FACTOR = 0.2
MAX_FACTOR = 10.0
# a step smaller than this many spacings of floating-point numbers at t has collapsed
MIN_STEP_ULPS = 10.0
# fixed steps: a remainder below this fraction of the step is merged into the last step
FIXED_SNAP = 1e-9

# kernel status codes (mapped to results.STATUSES by run())
_OK, _COLLAPSE, _BUDGET, _BAD_START, _FIXED_NONFINITE = 0, 1, 2, 3, 4
# layout of the kernel's info vector
(I_STATUS, I_NOUT, I_T_END, I_NFEV, I_NACC, I_NREJ, I_SEG_A, I_SEG_B, I_H) = range(9)
N_INFO = 9


class _Tableau:
    """A Butcher tableau in the kernel's layout (square A over every stage incl. extras)."""

    def __init__(self, name: str) -> None:
        self.name = name
        if name == "RK45":
            ns = _RK45.n_stages  # 6, plus the FSAL stage
            self.dop = False
            self.error_order = _RK45.error_estimator_order  # 4
            a = np.zeros((ns + 1, ns + 1))
            a[:ns, :ns - 1] = _RK45.A
            c = np.zeros(ns + 1)
            c[:ns] = _RK45.C
            c[ns] = 1.0
            self.A, self.C, self.B = a, c, np.array(_RK45.B, dtype=float)
            self.E = np.array(_RK45.E, dtype=float)
            self.E3 = np.zeros(ns + 1)
            self.E5 = np.zeros(ns + 1)
            self.D = np.zeros((4, ns + 1))
            self.P = np.array(_RK45.P, dtype=float)  # (7, 4)
        elif name == "DOP853":
            ns = _dop.N_STAGES  # 12, plus FSAL, plus 3 dense-output stages
            self.dop = True
            self.error_order = 7
            self.A = np.array(_dop.A, dtype=float)          # (16, 16)
            self.C = np.array(_dop.C, dtype=float)          # (16,)
            self.B = np.array(_dop.B, dtype=float)          # (12,)
            self.E = np.zeros(ns + 1)
            self.E3 = np.array(_dop.E3, dtype=float)        # (13,)
            self.E5 = np.array(_dop.E5, dtype=float)
            self.D = np.array(_dop.D, dtype=float)          # (4, 16)
            self.P = np.zeros((ns + 1, 4))
        else:  # pragma: no cover - guarded by _resolve_method
            raise ValueError(name)
        for arr in (self.A, self.C, self.B, self.E, self.E3, self.E5, self.D, self.P):
            arr.flags.writeable = False

    def args(self) -> tuple:
        return (self.dop, self.error_order, self.A, self.B, self.C, self.E, self.E3, self.E5, self.D, self.P)


TABLEAUX = {name: _Tableau(name) for name in METHODS}


@jit
def _kernel(params, y0, edges, grid, rtol, atol, fixed_h, max_steps,
            dop, error_order, A, B, C, E, E3, E5, D, P, t_out, y_out, info):  # pragma: no cover - compiled
    """Integrate the closed loop over ``edges[0] .. edges[-1]``, segment by segment.

    Parameters
    ----------
    params : ndarray, shape (laws.N_PARAMS,) — the encoded scenario.
    y0 : ndarray, shape (5,) — the initial state.
    edges : ndarray — 0, the breakpoints, the horizon (s).
    grid : ndarray — output times (s), sorted, in [edges[0], edges[-1]].
    rtol, atol : tolerances; fixed_h : > 0 for fixed steps of that size (no error control).
    max_steps : budget of attempted steps (accepted + rejected).
    dop, error_order, A, B, C, E, E3, E5, D, P : the tableau (see :class:`_Tableau`).
    t_out, y_out : output buffers, shapes (len(grid) + 1,), (len(grid) + 1, 5).
    info : ndarray, shape (N_INFO,) — status, outputs written, end time, counters.
    """
    n = y0.shape[0]
    n_stages = B.shape[0]
    err_exp = -1.0 / (error_order + 1.0)
    K = np.empty((A.shape[0], n))
    y = y0.copy()
    y_new = np.empty(n)
    ytmp = np.empty(n)
    f = np.empty(n)
    F = np.empty((7, n))
    Q = np.empty((n, 4))
    n_grid = grid.shape[0]
    gi = 0
    n_out = 0
    nfev = 0
    n_acc = 0
    n_rej = 0
    status = _OK
    t = edges[0]
    h_abs = 0.0
    n_seg = edges.shape[0] - 1
    seg_a = edges[0]
    seg_b = edges[-1]
    for seg in range(n_seg):
        a = edges[seg]
        b = edges[seg + 1]
        seg_a = a
        seg_b = b
        last = seg == n_seg - 1
        t = a
        while gi < n_grid and grid[gi] < a:  # never in a sorted grid starting at 0
            gi += 1
        while gi < n_grid and grid[gi] == a:
            t_out[n_out] = a
            for i in range(n):
                y_out[n_out, i] = y[i]
            n_out += 1
            gi += 1
        laws.closed_loop_rhs_into(params, t, y, f)
        nfev += 1
        ok = True
        for i in range(n):
            if not math.isfinite(f[i]):
                ok = False
        if not ok:
            status = _BAD_START
            break
        # ---- initial step (scipy's select_initial_step)
        if fixed_h > 0.0:
            h_abs = fixed_h
        else:
            d0 = 0.0
            d1 = 0.0
            for i in range(n):
                sc = atol + abs(y[i]) * rtol
                d0 += (y[i] / sc) ** 2
                d1 += (f[i] / sc) ** 2
            d0 = math.sqrt(d0 / n)
            d1 = math.sqrt(d1 / n)
            if d0 < 1e-5 or d1 < 1e-5:
                h0 = 1e-6
            else:
                h0 = 0.01 * d0 / d1
            h0 = min(h0, b - a)
            for i in range(n):
                ytmp[i] = y[i] + h0 * f[i]
            laws.closed_loop_rhs_into(params, t + h0, ytmp, K[1])
            nfev += 1
            d2 = 0.0
            for i in range(n):
                sc = atol + abs(y[i]) * rtol
                d2 += ((K[1, i] - f[i]) / sc) ** 2
            d2 = math.sqrt(d2 / n) / h0
            if not math.isfinite(d2):
                h_abs = h0
            else:
                if d1 <= 1e-15 and d2 <= 1e-15:
                    h1 = max(1e-6, h0 * 1e-3)
                else:
                    h1 = (0.01 / max(d1, d2)) ** (1.0 / (error_order + 1.0))
                h_abs = min(100.0 * h0, h1, b - a)
        # ---- steps
        while t < b:
            min_step = MIN_STEP_ULPS * abs(np.nextafter(t, np.inf) - t)
            if h_abs < min_step:
                h_abs = min_step
            accepted = False
            rejected = False
            t_new = t
            h = 0.0
            while not accepted:
                if n_acc + n_rej >= max_steps:
                    status = _BUDGET
                    break
                if h_abs < min_step:
                    status = _COLLAPSE
                    break
                t_new = t + h_abs
                if t_new > b or (fixed_h > 0.0 and b - t_new < FIXED_SNAP * fixed_h):
                    t_new = b
                h = t_new - t
                h_abs = h
                for i in range(n):
                    K[0, i] = f[i]
                for s in range(1, n_stages):
                    for i in range(n):
                        acc = 0.0
                        for j in range(s):
                            acc += A[s, j] * K[j, i]
                        ytmp[i] = y[i] + h * acc
                    laws.closed_loop_rhs_into(params, t + C[s] * h, ytmp, K[s])
                for i in range(n):
                    acc = 0.0
                    for j in range(n_stages):
                        acc += B[j] * K[j, i]
                    y_new[i] = y[i] + h * acc
                laws.closed_loop_rhs_into(params, t_new, y_new, K[n_stages])
                nfev += n_stages
                ok = True
                for s in range(1, n_stages + 1):
                    for i in range(n):
                        if not math.isfinite(K[s, i]):
                            ok = False
                if fixed_h > 0.0:
                    if not ok:
                        status = _FIXED_NONFINITE
                        break
                    accepted = True
                    h_abs = fixed_h
                    continue
                if not ok:
                    err = math.inf
                elif dop:
                    e5 = 0.0
                    e3 = 0.0
                    for i in range(n):
                        sc = atol + max(abs(y[i]), abs(y_new[i])) * rtol
                        a5 = 0.0
                        a3 = 0.0
                        for j in range(n_stages + 1):
                            a5 += E5[j] * K[j, i]
                            a3 += E3[j] * K[j, i]
                        e5 += (a5 / sc) ** 2
                        e3 += (a3 / sc) ** 2
                    if e5 == 0.0 and e3 == 0.0:
                        err = 0.0
                    else:
                        err = h * e5 / math.sqrt((e5 + 0.01 * e3) * n)
                else:
                    acc2 = 0.0
                    for i in range(n):
                        sc = atol + max(abs(y[i]), abs(y_new[i])) * rtol
                        ae = 0.0
                        for j in range(n_stages + 1):
                            ae += E[j] * K[j, i]
                        acc2 += (h * ae / sc) ** 2
                    err = math.sqrt(acc2 / n)
                if err < 1.0:
                    if err == 0.0:
                        factor = MAX_FACTOR
                    else:
                        factor = min(MAX_FACTOR, SAFETY * err ** err_exp)
                    if rejected:
                        factor = min(1.0, factor)
                    h_abs *= factor
                    accepted = True
                else:
                    if math.isfinite(err):
                        h_abs *= max(MIN_FACTOR, SAFETY * err ** err_exp)
                    else:
                        h_abs *= MIN_FACTOR
                    rejected = True
                    n_rej += 1
            if status != _OK:
                break
            n_acc += 1
            # ---- dense output on the grid points in (t, t_new] of this segment
            if gi < n_grid and grid[gi] <= t_new and (last or grid[gi] < b):
                if dop:
                    for s in range(n_stages + 1, A.shape[0]):
                        for i in range(n):
                            acc = 0.0
                            for j in range(s):
                                acc += A[s, j] * K[j, i]
                            ytmp[i] = y[i] + h * acc
                        laws.closed_loop_rhs_into(params, t + C[s] * h, ytmp, K[s])
                    nfev += A.shape[0] - n_stages - 1
                    for i in range(n):
                        dy = y_new[i] - y[i]
                        F[0, i] = dy
                        F[1, i] = h * K[0, i] - dy
                        F[2, i] = 2.0 * dy - h * (K[n_stages, i] + K[0, i])
                        for r in range(4):
                            acc = 0.0
                            for j in range(A.shape[0]):
                                acc += D[r, j] * K[j, i]
                            F[3 + r, i] = h * acc
                else:
                    for i in range(n):
                        for r in range(4):
                            acc = 0.0
                            for j in range(n_stages + 1):
                                acc += K[j, i] * P[j, r]
                            Q[i, r] = acc
                while gi < n_grid and grid[gi] <= t_new and (last or grid[gi] < b):
                    tg = grid[gi]
                    x = (tg - t) / h
                    t_out[n_out] = tg
                    if dop:
                        for i in range(n):
                            v = 0.0
                            for r in range(7):
                                v += F[6 - r, i]
                                if r % 2 == 0:
                                    v *= x
                                else:
                                    v *= 1.0 - x
                            y_out[n_out, i] = y[i] + v
                    else:
                        for i in range(n):
                            xp = x
                            v = 0.0
                            for r in range(4):
                                v += Q[i, r] * xp
                                xp *= x
                            y_out[n_out, i] = y[i] + h * v
                    n_out += 1
                    gi += 1
            for i in range(n):
                y[i] = y_new[i]
                f[i] = K[n_stages, i]
            t = t_new
        if status != _OK:
            break
    if status == _OK and n_out > 0 and t_out[n_out - 1] < edges[-1]:
        t_out[n_out] = edges[-1]
        for i in range(n):
            y_out[n_out, i] = y[i]
        n_out += 1
    info[I_STATUS] = status
    info[I_NOUT] = n_out
    info[I_T_END] = t
    info[I_NFEV] = nfev
    info[I_NACC] = n_acc
    info[I_NREJ] = n_rej
    info[I_SEG_A] = seg_a
    info[I_SEG_B] = seg_b
    info[I_H] = h_abs
    for i in range(n):
        y_out[y_out.shape[0] - 1, i] = y[i]  # the last accepted state, always


def encode_for_engine(scenario: Scenario) -> np.ndarray:
    """The scenario as the compiled engine's flat parameter vector (``Scenario.encode()``).

    Raises
    ------
    UnsupportedByEngine
        If a part of the scenario cannot be encoded as data (for example an arbitrary
        Python callable), with a message suggesting ``engine="reference"``.
    """
    try:
        params = scenario.encode()
    except Exception as exc:  # a future field that only Python can evaluate
        raise UnsupportedByEngine(
            f"`scenario`: the compiled engine needs the whole scenario as data, but it could not be "
            f"encoded ({type(exc).__name__}: {exc}); run it with engine=\"reference\"") from None
    for name in ("reference", "disturbance"):
        part = getattr(scenario, name, None)
        if not callable(getattr(part, "encode", None)):  # e.g. a bare Python function of t
            raise UnsupportedByEngine(
                f"`scenario.{name}`: {type(part).__name__} is not encodable data (no `encode()`), so the "
                "compiled engine cannot represent it; run it with engine=\"reference\"")
    params = np.ascontiguousarray(params, dtype=np.float64)
    if params.shape != (laws.N_PARAMS,) or np.isnan(params).any():
        raise UnsupportedByEngine(f"`scenario`: encoded parameters have shape {params.shape}, expected "
                                  f"({laws.N_PARAMS},); run it with engine=\"reference\"")
    return params


def _resolve_method(method: str | None) -> _Tableau:
    name = DEFAULT_METHOD if method in (None, "auto") else method
    if name not in TABLEAUX:
        raise UnsupportedByEngine(
            f"`solver.method`: the compiled engine implements auto, {', '.join(METHODS)}; got {method!r} "
            "(use one of those, or engine=\"reference\" for scipy's other methods)")
    return TABLEAUX[name]


def integrate(params: np.ndarray, y0: np.ndarray, edges: np.ndarray, grid: np.ndarray, *, rtol: float,
              atol: float, method: str | None = None, max_steps: int = 2_000_000, fixed_step: float = 0.0,
              kernel: Callable | None = None) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """The raw integrator: integrate and sample on ``grid``, no result assembly.

    Parameters
    ----------
    params : ndarray, shape (N,) — passed to the RHS unchanged.
    y0 : ndarray, shape (5,); edges : ndarray — segment end points (start, breakpoints, end), s.
    grid : ndarray — sorted output times in [edges[0], edges[-1]], s.
    rtol, atol : tolerances (ignored with ``fixed_step``); method : ``"RK45"``, ``"DOP853"``, ``"auto"``.
    max_steps : budget of attempted steps; fixed_step : > 0 for fixed steps (convergence tests).
    kernel : a kernel from :func:`integrator_for` (another RHS); default the closed loop.

    Returns
    -------
    t : ndarray, shape (m,); y : ndarray, shape (m, 5); info : ndarray, shape (N_INFO,).
    """
    tab = _resolve_method(method)
    grid = np.ascontiguousarray(grid, dtype=np.float64)
    t_out = np.empty(grid.shape[0] + 1)
    y_out = np.empty((grid.shape[0] + 2, y0.shape[0]))
    info = np.zeros(N_INFO)
    (kernel or _kernel)(params, np.ascontiguousarray(y0, dtype=np.float64), np.ascontiguousarray(edges, dtype=np.float64),
                        grid, float(rtol), float(atol), float(fixed_step), int(max_steps), *tab.args(),
                        t_out, y_out, info)
    m = int(info[I_NOUT])
    last = y_out[-1].copy()
    return t_out[:m].copy(), y_out[:m].copy(), np.append(info, last)


def integrator_for(rhs: Callable) -> Callable:
    """The same integrator kernel (same bytecode) over another RHS, for tests.

    ``rhs(params, t, y, out)`` must be a numba function; it replaces
    ``laws.closed_loop_rhs_into``. The returned kernel is compiled on first use (not
    cached on disk; kept per process).
    """
    if rhs in _CUSTOM_KERNELS:
        return _CUSTOM_KERNELS[rhs]
    fake = types.ModuleType("laws_substitute")
    fake.closed_loop_rhs_into = rhs  # type: ignore[attr-defined]
    py = _kernel.py_func
    scope = dict(py.__globals__)
    scope["laws"] = fake
    fn = types.FunctionType(py.__code__, scope, "_kernel_for_" + getattr(rhs, "__name__", "rhs"),
                            py.__defaults__, py.__closure__)
    kernel = numba.njit(error_model="numpy", nogil=True)(fn)
    _CUSTOM_KERNELS[rhs] = kernel
    return kernel


_CUSTOM_KERNELS: dict[tuple, Callable] = {}


_REASONS = {_OK: _stop.STOP_COMPLETED, _COLLAPSE: _stop.STOP_COLLAPSE, _BUDGET: _stop.STOP_BUDGET,
            _BAD_START: _stop.STOP_BAD_START, _FIXED_NONFINITE: _stop.STOP_FIXED_NONFINITE}


def _outcome(scenario: Scenario, params: np.ndarray, info: np.ndarray, y_last: np.ndarray, method: str,
             rtol: float) -> _stop.Outcome:
    """The kernel's stop code, classified by the engines' one rule (:func:`wmr_ftc.engines._outcome.decide`)."""
    return _stop.decide(params, _REASONS[int(info[I_STATUS])], float(info[I_T_END]), y_last, engine="compiled",
                        method=method, rtol=rtol, max_steps=scenario.solver.max_steps,
                        segment=(float(info[I_SEG_A]), float(info[I_SEG_B])))


def run(scenario: Scenario, *, rtol: float, atol: float, method: str | None = None) -> SimulationResult:
    """Integrate ``scenario`` with the compiled integrator; same contract as the reference engine.

    Parameters
    ----------
    scenario : Scenario
    rtol, atol : tolerances of the step-size control (recorded in the provenance).
    method : ``"auto"`` (= :data:`DEFAULT_METHOD`), ``"DOP853"`` or ``"RK45"``.

    Returns
    -------
    SimulationResult
        Never raises for a numerical failure; the outcome is in ``status``. Provenance:
        engine, method, rtol, atol, nfev, n_steps (accepted), n_rejected, wall_time_s
        (integration only), breakpoints.

    Raises
    ------
    UnsupportedByEngine
        For a method other than auto/DOP853/RK45 or a scenario that is not pure data.
    """
    params = encode_for_engine(scenario)
    tab = _resolve_method(method)
    edges = np.array([0.0, *scenario.breakpoints(), float(scenario.horizon)])
    grid = scenario.output_times()
    started = time.perf_counter()
    t, y, info = integrate(params, scenario.initial.as_array(), edges, grid, rtol=rtol, atol=atol,
                           method=tab.name, max_steps=scenario.solver.max_steps)
    wall = time.perf_counter() - started
    y_last = info[N_INFO:]
    outcome = _outcome(scenario, params, info, y_last, tab.name, rtol)
    status, message = outcome.status, outcome.message
    violation_time, violated = outcome.violation_time, outcome.violated_constraint
    if status != SUCCESS:
        keep = t < float(info[I_T_END])  # the state on the envelope itself is not data
        t, y = t[keep], y[keep]
    provenance: dict[str, Any] = {"engine": "compiled", "method": tab.name, "rtol": rtol, "atol": atol,
                                  "nfev": int(info[I_NFEV]), "n_steps": int(info[I_NACC]),
                                  "n_rejected": int(info[I_NREJ]), "wall_time_s": wall,
                                  "breakpoints": [float(b) for b in edges[1:-1]], **outcome.provenance()}
    return build_result(scenario, t, y, status=status, message=message, provenance=provenance,
                        violation_time=violation_time, violated_constraint=violated)
