"""Extended-precision decision of a barrier stall: the closed loop integrated in mpmath.

A float64 run that stalls next to an envelope (status ``barrier_stall``, see
:mod:`wmr_ftc.engines._outcome`) cannot tell an approach to within its resolution from a
crossing. :func:`decide` integrates the same closed loop — plant (1), actuators (2), the
laws (4)–(24) — in multiple precision (mpmath, ``dps`` >= 40 digits) with an adaptive
extrapolation method of high order and tolerances far below float64, and reports per
constraint the smallest margin ``1 - |z_i| / k_i`` reached, whether it changed sign, and the
peak |u| and |tau| on the way.

The equations are not written a second time. The functions of :mod:`wmr_ftc.laws` are
numba dispatchers compiled from plain Python (``.py_func``) that use only arithmetic,
``abs`` and the ``math`` module; :func:`generic_laws` rebinds those same code objects to a
namespace in which ``math`` is mpmath (and every law calls the rebound versions of the
others), so that they compute in mpf at the working precision. ``tests/test_precision.py``
checks that the rebound laws at float precision equal the compiled ones.

Method. Near a barrier the loop gain grows like 1/margin^2 (u ~ lambda3 |phi|^2 rho with
rho = k / (k^2 - z^2), eq (21)), so the closed loop there is stiff beyond any explicit
method: measured, explicit Gragg–Bulirsch–Stoer extrapolation in mpmath needs steps of
1e-20 s at margin 1e-11 and makes no progress (a change of the time variable does not
help: the number of explicit steps is the integral of the stiffness over physical time).
The integrator is therefore the linearly implicit Euler extrapolation method (Deuflhard;
SEULEX in Hairer & Wanner, *Solving ODEs II*, IV.9): on the autonomous system
(t, x)' = (1, f(t, x)) with the Jacobian J by central differences in mpmath (the
difference step shrunk until it stays inside the envelopes and converges), each of the
step numbers n_j = j, j = 1..``columns``, solves (I - h J) Δ = h F n_j times, and the
results are extrapolated in h by Aitken–Neville (order ``columns``; its coefficients are
exact rationals, so the order holds at any precision). The error estimate is the
difference of the last two extrapolants in every component (t included). A step whose
evaluations leave an envelope (the laws give NaN there, as in float64) or whose error
estimate exceeds the tolerance is rejected and shortened. Fault breakpoints are step end
points.

A crossing is decided when an accepted state lies on or outside an envelope (the margin
changes sign between two accepted states), or when, after a rejected step at a margin
below ``BRACKET_MARGIN``, the continuation y + h f over h = ``BRACKET_STEP`` = 1e-27 s lies
outside (the state leaves faster than any time float64 can resolve: the rule of the
float64 engines, at a resolution eleven orders finer), or when the step collapses (below
``10^-(dps - 10)`` of t) with the margin still falling at that precision's resolution; otherwise the integration passes the critical moment and the run
is decided *held* over the window.

mpmath is a test/dev dependency (the ``test`` extra), imported only when this module is used.
"""

from __future__ import annotations

import math
import types
from dataclasses import dataclass, field
from typing import Any, Callable, Sequence

from . import laws
from .errors import UnsupportedByEngine
from .scenario import Scenario
from .user_laws import is_user_law

DEFAULT_DPS = 50            # decimal digits of the working precision
DEFAULT_TOL = 1e-32         # relative tolerance of a step (atol = tol as well, in state units)
DEFAULT_COLUMNS = 12        # extrapolation columns: order 12
SAFETY = 0.8                # step-size control (as scipy's SAFETY, on the conservative side)
MIN_FACTOR, MAX_FACTOR = 0.2, 4.0
REJECT_FACTOR = 0.25        # shrink after a step that left an envelope (NaN evaluations)
COLLAPSE_DIGITS = 10        # a step below 10^-(dps - COLLAPSE_DIGITS) max(1, |t|) has collapsed
BRACKET_MARGIN = 1e-6       # below this margin a rejected step tests the continuation over BRACKET_STEP
BRACKET_STEP = 1e-27        # s: far below float64's resolution of t (1e-16 t), above 40 digits' (1e-30 t)


def _import_mpmath():
    try:
        import mpmath
    except ImportError:  # pragma: no cover - mpmath ships with the test extra
        raise ImportError("wmr_ftc.precision needs mpmath (pip install \"wmr-ftc[test]\" or pip install "
                          "\"mpmath>=1.3\")") from None
    return mpmath


def mp_math(mp: Any) -> types.SimpleNamespace:
    """A stand-in for the ``math`` module that computes with ``mp`` (an mpmath context).

    ``log`` of a non-positive number is NaN (-inf at 0), as in the compiled laws
    (numba's ``error_model="numpy"``), not the complex value mpmath would return.
    """
    def log(x):
        if x > 0:
            return mp.log(x)
        return -mp.inf if x == 0 else mp.nan

    def sqrt(x):
        return mp.sqrt(x) if x >= 0 else mp.nan

    def asin(x):
        return mp.asin(x) if -1 <= x <= 1 else mp.nan

    def copysign(a, b):
        return abs(a) if b >= 0 else -abs(a)  # mpf has no signed zero

    return types.SimpleNamespace(
        sqrt=sqrt, exp=mp.exp, log=log, sin=mp.sin, cos=mp.cos, atan2=mp.atan2, asin=asin, hypot=mp.hypot,
        floor=mp.floor, copysign=copysign, isfinite=mp.isfinite, pi=mp.pi, nan=mp.nan, inf=mp.inf)


def generic_laws(math_module: Any = math) -> types.SimpleNamespace:
    """Every function of :mod:`wmr_ftc.laws`, from its own Python source (``py_func``), with
    ``math`` replaced by ``math_module`` (for example :func:`mp_math`).

    The functions call one another through the returned namespace, never the compiled
    versions. Pass ``params`` as a sequence of numbers of the target type and ``out`` as a
    list (``np.empty`` is only used by the allocating wrappers, which are left out).
    """
    scope: dict[str, Any] = dict(vars(laws))
    scope["math"] = math_module
    funcs: dict[str, Callable] = {}
    for name, obj in vars(laws).items():
        py = getattr(obj, "py_func", None)
        if py is not None and getattr(py, "__module__", None) == laws.__name__:
            funcs[name] = types.FunctionType(py.__code__, scope, name, py.__defaults__, py.__closure__)
    # the one array operation of the laws: the disturbance terms as a (2, N, 3) view of params;
    # the same indexing on a plain sequence of numbers
    funcs["terms_view"] = _sequence_terms_view
    scope.update(funcs)
    return types.SimpleNamespace(**funcs)


def _sequence_terms_view(params: Sequence[Any]) -> list[list[list[Any]]]:
    """:func:`wmr_ftc.laws.terms_view` for a sequence: ``[w][n][c]`` is
    ``params[DIST_TERMS0 + (w N_DIST_TERMS + n) 3 + c]``."""
    j, n = laws.DIST_TERMS0, laws.N_DIST_TERMS
    return [[[params[j + (w * n + i) * 3 + c] for c in range(3)] for i in range(n)] for w in range(2)]


@dataclass(frozen=True)
class Decision:
    """The extended-precision verdict on one scenario over ``[t0, t1]``.

    Attributes
    ----------
    name : the scenario's name; window : (t0, t1) integrated, s; t_end : s, where it stopped.
    crossed : True if a margin changed sign (a counterexample to Theorem 1).
    min_margin : per constraint (order ``laws.CONSTRAINT_NAMES``), the smallest margin at an accepted state.
    min_margin_time : s, when each was reached.
    u_peak, tau_peak : largest |u_i|, |tau_i| over the accepted states, N·m; u_peak_time : s.
    steps, rejected, rhs_evaluations : counts; min_step : smallest accepted step, s.
    dps, tol : working precision (digits) and tolerance; message : a one-line account.
    trace : (t, margins, |u|) at every accepted state, for figures (floats).
    """

    name: str
    window: tuple[float, float]
    t_end: float
    crossed: bool
    completed: bool
    min_margin: tuple[float, float, float, float]
    min_margin_time: tuple[float, float, float, float]
    u_peak: float
    u_peak_time: float
    tau_peak: float
    steps: int
    rejected: int
    rhs_evaluations: int
    min_step: float
    dps: int
    tol: float
    message: str
    trace: list[tuple[float, tuple[float, ...], float]] = field(default_factory=list, repr=False)

    @property
    def constraint(self) -> str:
        """The constraint that came closest."""
        i = min(range(4), key=lambda j: self.min_margin[j])
        return laws.CONSTRAINT_NAMES[i]

    def row(self) -> dict[str, Any]:
        """The decision as JSON-ready data (no trace)."""
        return {"name": self.name, "window": list(self.window), "t_end": self.t_end, "crossed": self.crossed,
                "completed": self.completed, "constraint": self.constraint,
                "min_margin": dict(zip(laws.CONSTRAINT_NAMES, self.min_margin)),
                "min_margin_time": dict(zip(laws.CONSTRAINT_NAMES, self.min_margin_time)),
                "u_peak": self.u_peak, "u_peak_time": self.u_peak_time, "tau_peak": self.tau_peak,
                "steps": self.steps, "rejected": self.rejected, "rhs_evaluations": self.rhs_evaluations,
                "min_step": self.min_step, "dps": self.dps, "tol": self.tol, "message": self.message}


class _Loop:
    """The closed loop of one scenario in mpmath, as the autonomous system (t, x)' = (1, f)."""

    def __init__(self, scenario: Scenario, mp: Any) -> None:
        self.mp = mp
        self.L = generic_laws(mp_math(mp))
        self.params = [mp.mpf(float(p)) for p in scenario.encode()]
        self.nfev = 0

    def signals(self, t, y):
        """The 23 signals of laws.control_law (eqs (4)-(24)) at state y."""
        return self.L.control_law(self.params, t, y[0], y[1], y[2], y[3], y[4])

    def margins(self, t, y):
        return self.L.constraint_margins(self.params, t, y)

    def rhs(self, Y) -> list | None:
        """(1, f(t, x)), or None where a law is undefined (on or outside an envelope)."""
        self.nfev += 1
        out = [None] * 5
        try:
            self.L.closed_loop_rhs_into(self.params, Y[0], Y[1:], out)  # (1), (2), (4)-(24)
        except (ZeroDivisionError, ValueError, OverflowError):
            return None
        if not all(self.mp.isfinite(v) for v in out):
            return None
        return [self.mp.mpf(1)] + out

    def jacobian(self, Y, eps, floor) -> list | None:
        """dF/dY by central differences. Near a barrier the loop is so nonlinear (the gain
        grows like 1/margin^2) that a fixed difference step leaves the envelope or samples
        the curvature: the step starts at eps max(1, |Y_j|) and shrinks by 1e-3 (down to
        ``floor``) until both samples are inside and the difference agrees with the one at
        a thousandth of the step to 1e-8."""
        cols = []
        for j in range(len(Y)):
            h = eps * max(1, abs(Y[j]))
            prev = None
            col = None
            while h > floor * max(1, abs(Y[j])):
                up, down = list(Y), list(Y)
                up[j] += h
                down[j] -= h
                fu, fd = self.rhs(up), self.rhs(down)
                h /= 1000
                if fu is None or fd is None:
                    continue
                here = [(fu[i] - fd[i]) / (2 * h * 1000) for i in range(len(Y))]
                if prev is not None and all(abs(here[i] - prev[i]) <= 1e-8 * (abs(here[i]) + 1e-30)
                                            for i in range(len(Y))):
                    col = prev
                    break
                prev = here
            if col is None:
                col = prev
            if col is None:
                return None
            cols.append(col)
        return [[cols[j][i] for j in range(len(Y))] for i in range(len(Y))]

    def torques(self, t, s):
        tau1, _ = self.L.actuator_torque(self.params, 0, t, s[21])
        tau2, _ = self.L.actuator_torque(self.params, 1, t, s[22])
        return tau1, tau2


def _lu(a: list) -> tuple[list, list]:
    """LU factors with partial pivoting of a small dense matrix (lists of mpf)."""
    n = len(a)
    a = [row[:] for row in a]
    piv = list(range(n))
    for k in range(n):
        p = max(range(k, n), key=lambda i: abs(a[i][k]))
        a[k], a[p] = a[p], a[k]
        piv[k], piv[p] = piv[p], piv[k]
        for i in range(k + 1, n):
            a[i][k] /= a[k][k]
            for j in range(k + 1, n):
                a[i][j] -= a[i][k] * a[k][j]
    return a, piv


def _solve(lu: tuple[list, list], b: list) -> list:
    a, piv = lu
    n = len(a)
    x = [b[piv[i]] for i in range(n)]
    for i in range(n):
        for j in range(i):
            x[i] -= a[i][j] * x[j]
    for i in reversed(range(n)):
        for j in range(i + 1, n):
            x[i] -= a[i][j] * x[j]
        x[i] /= a[i][i]
    return x


def _step(loop: _Loop, Y, F0, J, H, columns: int):
    """One linearly implicit Euler extrapolation step of size H: (Y_new, err_vector) or None."""
    n_dim = len(Y)
    rows: list[list[list]] = []
    for j in range(1, columns + 1):
        h = H / j
        lu = _lu([[(1 if i == k else 0) - h * J[i][k] for k in range(n_dim)] for i in range(n_dim)])
        z, f = list(Y), F0
        for m in range(j):
            if m:
                f = loop.rhs(z)
                if f is None:
                    return None
            delta = _solve(lu, [h * v for v in f])
            z = [z[i] + delta[i] for i in range(n_dim)]
        row = [z]
        for k in range(1, j):
            ratio = loop.mp.mpf(j) / (j - k) - 1
            prev, here = rows[-1][k - 1], row[k - 1]
            row.append([here[i] + (here[i] - prev[i]) / ratio for i in range(n_dim)])
        rows.append(row)
    best, second = rows[-1][-1], rows[-1][-2]
    return best, [best[i] - second[i] for i in range(n_dim)]


def decide(scenario: Scenario, t0: float = 0.0, t1: float | None = None, *, y0: Sequence[float] | None = None,
           dps: int = DEFAULT_DPS, tol: float = DEFAULT_TOL, columns: int = DEFAULT_COLUMNS,
           max_steps: int = 100_000, h0: float = 1e-4,
           progress: Callable[[str], None] | None = None) -> Decision:
    """Integrate ``scenario``'s closed loop in multiple precision over ``[t0, t1]`` and decide
    whether an envelope is crossed (see the module docstring for the method and the rule).

    Parameters
    ----------
    scenario : Scenario — its encoded parameters are used exactly (float64 values as mpf).
    t0, t1 : s; ``t1`` defaults to the horizon. Fault breakpoints inside the window are
        landed on exactly.
    y0 : the state at ``t0`` (default: the scenario's initial state; t0 must then be 0).
    dps : decimal digits (>= 40); tol : relative and absolute tolerance of a step (< 1e-20).
    columns : extrapolation columns (the order); max_steps : budget of accepted + rejected steps; h0 : first trial step (s).

    Returns
    -------
    Decision
    """
    if dps < 40:
        raise ValueError(f"`dps`: expected at least 40 decimal digits, got {dps}")
    if not 0 < tol < 1e-20:
        raise ValueError(f"`tol`: expected a tolerance far below float64's, in (0, 1e-20), got {tol:g}")
    if y0 is None and t0 != 0.0:
        raise ValueError(f"`y0`: needed when the window starts at t0 = {t0:g} s, not 0")
    if is_user_law(scenario.controller.law):
        raise UnsupportedByEngine(f"`controller.law`: extended precision evaluates the built-in laws only (their "
                                  f"Python source in mpmath), got the user law {scenario.controller.law!r}")
    mpmath = _import_mpmath()
    old_dps = mpmath.mp.dps
    mpmath.mp.dps = dps
    try:
        return _integrate(scenario, t0, scenario.horizon if t1 is None else t1,
                          scenario.initial.as_array() if y0 is None else y0, mpmath.mp, dps, tol, columns,
                          max_steps, h0, progress)
    finally:
        mpmath.mp.dps = old_dps


class _Tracker:
    """Smallest margins, peaks and the trace over the accepted states."""

    def __init__(self, loop: _Loop, t, y) -> None:
        self.loop = loop
        self.min_m = [math.inf] * 4
        self.min_t = [0.0] * 4
        self.u_peak = self.tau_peak = 0.0
        self.u_time = 0.0
        self.trace: list[tuple[float, tuple[float, ...], float]] = []
        self.last = self.add(t, y)

    def add(self, t, y):
        margins = self.loop.margins(t, y)
        s = self.loop.signals(t, y)
        tau = self.loop.torques(t, s)
        ft = float(t)
        for i in range(4):
            if float(margins[i]) < self.min_m[i]:
                self.min_m[i], self.min_t[i] = float(margins[i]), ft
        up = float(max(abs(s[21]), abs(s[22])))
        if up > self.u_peak:
            self.u_peak, self.u_time = up, ft
        self.tau_peak = max(self.tau_peak, float(max(abs(tau[0]), abs(tau[1]))))
        self.trace.append((ft, tuple(float(m) for m in margins), up))
        return margins


def _integrate(scenario, t0, t1, y0, mp, dps, tol, columns, max_steps, h0, progress) -> Decision:
    loop = _Loop(scenario, mp)
    t_stop = mp.mpf(float(t1))
    Y = [mp.mpf(float(t0))] + [mp.mpf(float(v)) for v in y0]
    margins = loop.margins(Y[0], Y[1:])
    if min(margins) <= 0:
        raise ValueError(f"`y0`: the state at t = {t0:g} s is outside an envelope (margins "
                         f"{[float(m) for m in margins]})")
    track = _Tracker(loop, Y[0], Y[1:])
    F0 = loop.rhs(Y)
    if F0 is None:
        raise ValueError(f"`y0`: the closed loop is not finite at t = {t0:g} s")
    stops = sorted(mp.mpf(float(b)) for b in scenario.breakpoints() if t0 < b < t1) + [t_stop]
    tol_mp = mp.mpf(tol)
    exponent = mp.mpf(1) / columns
    eps = mp.mpf(10) ** (-(2 * dps) // 5)  # central differences: truncation eps^2, rounding 10^-dps / eps
    jac_floor = mp.mpf(10) ** (12 - dps)
    land = mp.mpf(10) ** (COLLAPSE_DIGITS - dps)
    H = mp.mpf(h0)
    steps = rejected = 0
    min_step = math.inf
    crossed = completed = False
    message = ""
    prev_min = min(margins)
    J = None
    last_rejected = 0
    while True:
        t = Y[0]
        target = next((b for b in stops if b > t + land * max(1, abs(t))), None)
        if target is None:
            completed = True
            message = f"integrated to t = {float(t):.9g} s; every margin stayed positive"
            break
        if steps >= max_steps:
            message = f"step budget of {max_steps} steps exhausted at t = {float(t):.12g} s"
            break
        if rejected > last_rejected and min(margins) < BRACKET_MARGIN:
            # after a rejection near an envelope: does the state leave within BRACKET_STEP?
            after = loop.margins(t + BRACKET_STEP, [Y[i + 1] + BRACKET_STEP * F0[i + 1] for i in range(5)])
            if min(after) <= 0:
                crossed = True
                i = min(range(4), key=lambda j: after[j])
                message = (f"the margin of {laws.CONSTRAINT_NAMES[i]} changes sign within {BRACKET_STEP:g} s of "
                           f"t = {float(t):.15g} s (margin {float(margins[i]):.3e} -> {float(after[i]):.3e})")
                break
        last_rejected = rejected
        if progress is not None and steps % 200 == 0:
            progress(f"step {steps}: t = {float(t):.15g} s, margin {float(min(margins)):.3e}, "
                     f"h = {float(H):.2e} s, peak |u| {track.u_peak:.3e}")
        step, landing = H, False
        if t + H * 1.2 >= target:  # land on the breakpoint or the end
            step, landing = target - t, True
        steps += 1
        if J is None:
            J = loop.jacobian(Y, eps, jac_floor)
        trial = None if J is None else _step(loop, Y, F0, J, step, columns)
        if trial is None:
            rejected += 1
            H = step * REJECT_FACTOR
            if H < land * max(1, abs(t)):
                crossed = min(margins) < prev_min
                message = (f"the step collapsed at t = {float(t):.15g} s, margin {float(min(margins)):.3e}"
                           + (" and falling: a crossing to within the working precision" if crossed else ""))
                break
            continue
        Y_new, err_vec = trial
        err = mp.sqrt(sum((err_vec[i] / (tol_mp + tol_mp * max(abs(Y[i]), abs(Y_new[i])))) ** 2
                          for i in range(6)) / 6)
        if not mp.isfinite(err) or err > 1:
            rejected += 1
            H = step * (MIN_FACTOR if not mp.isfinite(err) else max(MIN_FACTOR, SAFETY * err ** (-exponent)))
            if H < land * max(1, abs(t)):
                message = f"the step collapsed at t = {float(t):.15g} s (error control), margin {float(min(margins)):.3e}"
                break
            continue
        new_margins = loop.margins(Y_new[0], Y_new[1:])
        if min(new_margins) <= 0:  # an accepted state outside: the margin changed sign
            crossed = True
            track.add(Y_new[0], Y_new[1:])
            Y = Y_new
            i = min(range(4), key=lambda j: new_margins[j])
            message = f"the margin of {laws.CONSTRAINT_NAMES[i]} changed sign at t = {float(Y[0]):.12g} s"
            break
        F_new = loop.rhs(Y_new)
        if F_new is None:
            rejected += 1
            H = step * REJECT_FACTOR
            continue
        min_step = min(min_step, float(Y_new[0] - Y[0]))
        prev_min = min(margins)
        if landing:
            Y_new[0] = target  # t advances by exactly the step (dt/dt = 1)
        Y, F0, margins, J = Y_new, F_new, new_margins, None
        track.add(Y[0], Y[1:])
        factor = MAX_FACTOR if err == 0 else min(MAX_FACTOR, max(MIN_FACTOR, SAFETY * err ** (-exponent)))
        H = max(H, step * factor) if landing else step * factor
    return Decision(name=scenario.name, window=(float(t0), float(t1)), t_end=float(Y[0]), crossed=crossed,
                    completed=completed, min_margin=tuple(track.min_m),  # type: ignore[arg-type]
                    min_margin_time=tuple(track.min_t), u_peak=track.u_peak,  # type: ignore[arg-type]
                    u_peak_time=track.u_time, tau_peak=track.tau_peak, steps=steps, rejected=rejected,
                    rhs_evaluations=loop.nfev, min_step=min_step, dps=dps, tol=tol, message=message,
                    trace=track.trace)
