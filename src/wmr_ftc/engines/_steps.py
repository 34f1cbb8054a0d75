"""One adaptive Runge–Kutta step of the compiled engine: propose, stages, error norm, accept or
reject, the next step size and the dense-output coefficients, as scipy's ``RungeKutta.step``
(``scipy/integrate/_ivp/rk.py``) takes it. Branch-free helpers inlined into
:func:`wmr_ftc.engines.compiled._kernel` (see the note there on reference counting); the closed
loop itself is evaluated by the kernel, never here, so these helpers never raise.
"""

from __future__ import annotations

import functools
import math

import numpy as np

from .. import laws
from .._jit import jit
from . import _outcome as _stop
from ._summary import N_DENSE_F, N_DENSE_Q

# scipy's step-size control constants (scipy/integrate/_ivp/rk.py)
SAFETY = 0.9
MIN_FACTOR = 0.2
MAX_FACTOR = 10.0
# a step smaller than this many spacings of floating-point numbers at t has collapsed (the
# outcome rule's own unit, which brackets the crossing from there)
MIN_STEP_ULPS = _stop.MIN_STEP_ULPS
# fixed steps: a remainder below this fraction of the step is merged into the last step
FIXED_SNAP = 1e-9

# the kernel's stop codes: the engines' one code (_outcome.Stop) as plain ints, which numba
# compiles as constants (classified by wmr_ftc.engines.compiled._outcome)
_OK, _COLLAPSE, _BUDGET = int(_stop.Stop.COMPLETED), int(_stop.Stop.COLLAPSE), int(_stop.Stop.BUDGET)
_BAD_START, _FIXED_NONFINITE = int(_stop.Stop.BAD_START), int(_stop.Stop.FIXED_NONFINITE)
_SAMPLE_NONFINITE, _OUT_FULL = int(_stop.Stop.SAMPLE_NONFINITE), int(_stop.Stop.OUT_FULL)
# DOP853's error norm: the weight of the 3rd-order estimate against the 5th-order one
# (scipy's DOP853._estimate_error_norm: err5 / sqrt(err5^2 + 0.01 err3^2))
DOP853_E3_WEIGHT = 0.01


@functools.partial(jit, inline=True)
def _smallest_step(t, h_abs):  # pragma: no cover - compiled (inlined)
    """(h_abs raised to the smallest step at t, the smallest step): MIN_STEP_ULPS spacings of
    floats at t; a step below it has collapsed."""
    min_step = MIN_STEP_ULPS * abs(np.nextafter(t, np.inf) - t)
    return (min_step if h_abs < min_step else h_abs), min_step


@functools.partial(jit, inline=True)
def _propose(t, b, h_abs, attempts, min_step, max_steps, fixed_h):  # pragma: no cover - compiled (inlined)
    """The next attempt from t: (status, t_new, h), at most to b (a fixed step's remainder
    below FIXED_SNAP of it is merged); status _BUDGET when the attempts reach max_steps,
    _COLLAPSE when h_abs is below the smallest step."""
    if attempts >= max_steps:
        return _BUDGET, t, 0.0
    if h_abs < min_step:
        return _COLLAPSE, t, 0.0
    t_new = t + h_abs
    if t_new > b or (fixed_h > 0.0 and b - t_new < FIXED_SNAP * fixed_h):
        t_new = b
    return _OK, t_new, t_new - t


@functools.partial(jit, inline=True)
def _first_stage(work):  # pragma: no cover - compiled (inlined)
    """Stage 0 of a step, f(t, y), into K[0]."""
    y, y_new, f, ytmp, K, F, Q = work
    for i in range(f.shape[0]):
        K[0, i] = f[i]


@functools.partial(jit, inline=True)
def _stage_state(s, h, work, A):  # pragma: no cover - compiled (inlined)
    """The state of stage s of a step of length h into work's ytmp: y + h sum_j A[s, j] K[j]."""
    y, y_new, f, ytmp, K, F, Q = work
    for i in range(y.shape[0]):
        sa = 0.0
        for j in range(s):
            sa += A[s, j] * K[j, i]
        ytmp[i] = y[i] + h * sa


@functools.partial(jit, inline=True)
def _store_stage(K, s, d):  # pragma: no cover - compiled (inlined)
    """Stage s, the closed loop's derivative ``d`` (the plant's five entries, unpacked: see
    _summary._store; then the law state's, as far as K has columns), into K."""
    K[s, 0], K[s, 1], K[s, 2], K[s, 3], K[s, 4], dxi = d
    laws.store_law_rate(K, s, dxi)


@functools.partial(jit, inline=True)
def _end_state(work):  # pragma: no cover - compiled (inlined)
    """The new state y_new: the last stage's state (first same as last)."""
    y, y_new, f, ytmp, K, F, Q = work
    for i in range(y_new.shape[0]):
        y_new[i] = ytmp[i]


@functools.partial(jit, inline=True)
def _finite_stages(K, n_stages):  # pragma: no cover - compiled (inlined)
    """Whether the stages 1 .. n_stages are finite (a state outside an envelope makes the
    closed loop NaN)."""
    ok = True
    for s in range(1, n_stages + 1):
        for i in range(K.shape[1]):
            if not math.isfinite(K[s, i]):
                ok = False
    return ok


@functools.partial(jit, inline=True)
def _error_norm(dop, h, y, y_new, K, E, E3, E5, rtol, atol):  # pragma: no cover - compiled (inlined)
    """scipy's error norm of the step of length h, with the scale atol + rtol max(|y|, |y_new|):
    DOP853's 5th-order estimate corrected by its 3rd-order one (DOP853._estimate_error_norm),
    else the RMS of h sum_j E[j] K[j] (RungeKutta._estimate_error_norm). The sums of both run
    for either method (the other's weights are zeros, see _Tableau): the arrays are used
    whatever the method. (The arrays, not the work tuple: LLVM moves this evaluation into
    the branch that needs it, where a tuple's reference counting would stay.)"""
    n = y.shape[0]
    e5 = 0.0
    e3 = 0.0
    acc2 = 0.0
    for i in range(n):
        sc = atol + max(abs(y[i]), abs(y_new[i])) * rtol
        a5 = 0.0
        a3 = 0.0
        ae = 0.0
        for j in range(E.shape[0]):
            a5 += E5[j] * K[j, i]
            a3 += E3[j] * K[j, i]
            ae += E[j] * K[j, i]
        e5 += (a5 / sc) ** 2
        e3 += (a3 / sc) ** 2
        acc2 += (h * ae / sc) ** 2
    if not dop:
        return math.sqrt(acc2 / n)
    if e5 == 0.0 and e3 == 0.0:
        return 0.0
    return h * e5 / math.sqrt((e5 + DOP853_E3_WEIGHT * e3) * n)


@functools.partial(jit, inline=True)
def _judge(ok, err, h_abs, rejected, n_rej, fixed_h, err_exp):  # pragma: no cover - compiled (inlined)
    """Accept or reject an attempt: a fixed step (fixed_h > 0) is accepted if its stages are
    finite (``ok``; else _FIXED_NONFINITE); else scipy's rule on the error norm ``err`` (inf for
    non-finite stages). Returns (status, accepted, rejected, the next h_abs, n_rej)."""
    status = _OK
    accepted = False
    if fixed_h > 0.0:
        if ok:
            accepted = True
            h_abs = fixed_h
        else:
            status = _FIXED_NONFINITE
    else:
        h_abs, accepted = _next_step_size(err, h_abs, rejected, err_exp)
        if not accepted:
            rejected = True
            n_rej += 1
    return status, accepted, rejected, h_abs, n_rej


@functools.partial(jit, inline=True)
def _next_step_size(err, h_abs, rejected, err_exp):  # pragma: no cover - compiled (inlined)
    """scipy's step-size rule: (the next proposed step, whether this one is accepted).
    Accepted (err < 1): grown by SAFETY err^err_exp, at most MAX_FACTOR (not at all right
    after a rejection); rejected: shrunk by the same, at least MIN_FACTOR (a non-finite
    error: by MIN_FACTOR)."""
    accepted = err < 1.0
    if accepted:
        if err == 0.0:
            factor = MAX_FACTOR
        else:
            factor = min(MAX_FACTOR, SAFETY * err ** err_exp)
        if rejected:
            factor = min(1.0, factor)
    elif math.isfinite(err):
        factor = max(MIN_FACTOR, SAFETY * err ** err_exp)
    else:
        factor = MIN_FACTOR
    return h_abs * factor, accepted


@functools.partial(jit, inline=True)
def _dense_dop(h, y, y_new, K, F, D, n_stages):  # pragma: no cover - compiled (inlined)
    """DOP853's 7th-order dense output of the accepted step of length h into F, from every
    stage K including its three extra ones (scipy's DOP853._dense_output_impl; K[n_stages] is
    f at the new state)."""
    for i in range(y.shape[0]):
        dy = y_new[i] - y[i]
        F[0, i] = dy
        F[1, i] = h * K[0, i] - dy
        F[2, i] = 2.0 * dy - h * (K[n_stages, i] + K[0, i])
        for r in range(D.shape[0]):
            sa = 0.0
            for j in range(K.shape[0]):
                sa += D[r, j] * K[j, i]
            F[3 + r, i] = h * sa


@functools.partial(jit, inline=True)
def _dense_rk(K, Q, P):  # pragma: no cover - compiled (inlined)
    """RK45's 4th-order dense output of the accepted step into Q: Q = K^T P (stages K)."""
    for i in range(Q.shape[0]):
        for r in range(N_DENSE_Q):
            sa = 0.0
            for j in range(P.shape[0]):
                sa += K[j, i] * P[j, r]
            Q[i, r] = sa


@functools.partial(jit, inline=True)
def _step_to(t_new, work, n_stages):  # pragma: no cover - compiled (inlined)
    """Move the state to the accepted step's end (y = y_new, f = its last stage); returns t_new."""
    y, y_new, f, ytmp, K, F, Q = work
    for i in range(y.shape[0]):
        y[i] = y_new[i]
        f[i] = K[n_stages, i]
    return t_new


@functools.partial(jit, inline=True)
def _remember(t, h, dense, before):  # pragma: no cover - compiled (inlined)
    """Copy the dense output of the step [t, t + h] into the arrays of ``before``; returns its (t, h)."""
    y, F, Q = dense
    yp, Fp, Qp = before
    for i in range(y.shape[0]):
        yp[i] = y[i]
        for r in range(N_DENSE_F):
            Fp[r, i] = F[r, i]
        for r in range(N_DENSE_Q):
            Qp[i, r] = Q[i, r]
    return t, h
