"""The bounded-actuator decisions of a barrier stall: where the torque cannot keep the plant inside.

With |tau_i| <= tau_max finite (eq (2)), a step-size collapse next to a barrier is not undecided
in general: the torque that could turn the state round is bounded. :func:`wmr_ftc.engines._outcome.decide`
asks two questions here, after its bracket rule, for a collapse within ``STALL_MARGIN`` of an
envelope:

- :func:`saturated_exit`: both actuators saturated at the last accepted state, so the closed loop
  *is* the plant (1) under those constant torques; does that plant leave an envelope?
- :func:`bounded_torque_exit`: does the plant leave one under every corner of the box
  |tau_i| <= tau_max (hence under any torque in it)?

Either verdict must carry the plant on past the envelope far enough to stand above rounding
(``SATURATED_DEPTH``, ``RESOLVED_SPACINGS``). Both follow the plant with scipy's DOP853 on a smooth
right-hand side with no law in it (defined on both sides of every envelope).
"""

from __future__ import annotations

import math
from typing import Any

import numpy as np
from scipy.integrate import solve_ivp

from .. import laws
from ..user_laws import state_tuple

# A collapse with both actuators saturated (|tau_i| = tau_max, eq (2)) is followed on the plant
# (1) under those constant torques (see _saturated_exit): over at most this span (s), at this
# tolerance, testing inside/saturated at this many points per accepted step.
SATURATED_SPAN = 1e-3
SATURATED_RTOL, SATURATED_ATOL = 1e-12, 1e-14
SATURATED_SAMPLES = 64
# ... giving up past this many evaluations of the plant per search (measured: the kept cases at
# 20-100 N·m need 51 at the median, 170 at most; under 1e20 N·m the plant turns so fast that
# 1e-6 s takes millions, and there the box rule's premise fails anyway)
SATURATED_EVALUATIONS = 20_000
# ... and a verdict stands only where the plant goes on to at least this far past the envelope
# (normalised margin), or as far as the margin was inside at the start if that is more: a
# start state off by that much would still cross. Margins are computed to ~1e-15 in float64.
SATURATED_DEPTH = 1e-12
# ... and is still that far past after at least this many spacings of floats at t: over a
# shorter span the pose moves by less than its own rounding, and a margin steep in it (through
# the commands alpha of (14)-(15) near a barrier) changes by rounding noise.
RESOLVED_SPACINGS = 1000.0
# The bounded-torque argument (_bounded_torque_exit) holds to leading order in the span: it is
# used over at most this long (s); the kept cases are decided within 7e-15 ... 1.1e-13 s.
BOUNDED_SPAN = 1e-6


def _inside(params: np.ndarray, t: float, y: np.ndarray) -> bool:
    """Whether the state lies strictly inside every envelope (a NaN margin is outside; plain
    Python, NUMBA_DISABLE_JIT, raises where numba gives NaN)."""
    try:
        if not np.all(np.isfinite(y)):
            return False
        return bool(np.all(np.array(laws.constraint_margins(params, t, np.ascontiguousarray(y, dtype=np.float64))) > 0.0))
    except (ValueError, ZeroDivisionError):
        return False


def _saturated_torques(params: np.ndarray, t: float, y: np.ndarray, law: Any = None) -> tuple[float, float] | None:
    """The delivered torques (tau1, tau2) of eq (2) at (t, y) where both actuators are at a
    finite limit there (|tau_i| = tau_max, exactly: the clamp assigns it), else None."""
    s = laws.control_law_with(law, params, t, y[0], y[1], y[2], y[3], y[4], state_tuple(law, y))
    taus = []
    for wheel in (0, 1):
        tau, _ = laws.actuator_torque(params, wheel, t, s[laws.S_U1 + wheel])
        tau_max = params[laws.FAULT0 + laws.FAULT_WIDTH * wheel + laws.F_TAU_MAX]
        if not (math.isfinite(tau_max) and abs(tau) == tau_max):  # NaN: not saturated
            return None
        taus.append(float(tau))
    return taus[0], taus[1]


class _TooLong(Exception):
    """The plant under constant torques took more than SATURATED_EVALUATIONS evaluations."""


def _follow(params: np.ndarray, tau: tuple[float, float], t0: float, t1: float, y0: np.ndarray,
            dense: bool = False, budget: list[int] | None = None) -> Any:
    """solve_ivp of the plant under ``tau`` from (t0, y0) to t1 (DOP853, SATURATED_RTOL), or None
    where it fails, spends ``budget`` (evaluations left, shared by the calls given the same list;
    default SATURATED_EVALUATIONS) or leaves the finite numbers."""
    rhs, left = _torque_plant(params, tau), [SATURATED_EVALUATIONS] if budget is None else budget

    def counted(s: float, x: np.ndarray) -> np.ndarray:
        left[0] -= 1
        if left[0] < 0:
            raise _TooLong
        return rhs(s, x)

    try:
        with np.errstate(all="ignore"):  # an overflow is a failure here, not a warning
            sol = solve_ivp(counted, (t0, t1), np.asarray(y0, dtype=float), method="DOP853", rtol=SATURATED_RTOL,
                            atol=SATURATED_ATOL, dense_output=dense)
    except _TooLong:
        return None
    return sol if sol.status == 0 and np.all(np.isfinite(sol.y)) else None


def _torque_plant(params: np.ndarray, tau: tuple[float, float]):
    """The right-hand side of the plant (1) under the constant delivered torques ``tau``:
    smooth, and defined on both sides of every envelope (no law in it)."""
    def plant(s: float, x: np.ndarray) -> np.ndarray:
        xdot, ydot, thetadot = laws.kinematics(params, x[2], x[3], x[4])
        v1dot, v2dot = laws.wheel_dynamics(params, x[2], x[3], x[4], tau[0], tau[1],
                                           laws.disturbance_torque(params, 0, s), laws.disturbance_torque(params, 1, s))
        return np.array([xdot, ydot, thetadot, v1dot, v2dot])
    return plant


def _torque_plant_state(params: np.ndarray, t: float, y: np.ndarray, tau: tuple[float, float],
                        t1: float) -> np.ndarray:
    """The state at ``t1`` of the plant under the constant torques ``tau`` from (t, y) (NaN where
    :func:`_follow` gives none)."""
    sol = _follow(params, tau, t, t1, y)
    return np.full(5, np.nan) if sol is None else sol.y[:, -1]


def _first_exit(params: np.ndarray, t: float, y: np.ndarray, tau: tuple[float, float], t_stop: float,
                test) -> tuple[Any, float, float, float] | None:
    """Follow the plant under ``tau`` from (t, y) towards ``t_stop`` and bisect the first of its
    samples (SATURATED_SAMPLES per step) where ``test(s, x)`` is False: (the dense solution of
    the stretch where it lies, the last sample before it that passed, and the bracket (a, b) of
    the change, b - a a few spacings of floats), or None. ``test`` returns True (go on), False
    (found) or None (undefined there: the samples before it are searched more finely, three
    levels deep, and None is returned where that finds nothing). The plant is followed in
    stretches growing 8-fold from RESOLVED_SPACINGS spacings of t, so that an exit costs the
    steps up to it (under large torques the plant turns fast, and the whole span would take
    millions of steps)."""
    def scan(sol, a: float, b: float, level: int) -> tuple[float, float] | bool:
        """The first bracket (passed, failed) among the samples of [a, b]; True: all passed;
        False: gave up. A sample where ``test`` gives up is looked at more finely before it."""
        last = a
        for s in np.linspace(a, b, SATURATED_SAMPLES + 1)[1:]:
            ok = test(float(s), sol.sol(s))
            if ok is None:
                finer = scan(sol, last, float(s), level + 1) if level < 3 else False
                return finer if finer is not True else False
            if not ok:
                return last, float(s)
            last = float(s)
        return True

    start, state, budget = t, np.asarray(y, dtype=float), [SATURATED_EVALUATIONS]
    stretch = 4.0 * RESOLVED_SPACINGS * abs(np.spacing(t))
    while start < t_stop:
        end = min(t_stop, start + stretch)
        sol = _follow(params, tau, start, end, state, dense=True, budget=budget)
        if sol is None:
            return None
        for a, b in zip(sol.t[:-1], sol.t[1:]):
            bracket = scan(sol, float(a), float(b), 0)
            if bracket is False:
                return None
            if bracket is not True:
                found = _bisect(sol, test, *bracket)
                return None if found is None else (sol, bracket[0], *found)
        start, state, stretch = end, sol.y[:, -1], 8.0 * stretch
    return None


def _bisect(sol: Any, test, a: float, b: float) -> tuple[float, float] | None:
    """Narrow (a, b), ``test`` True at a and False at b along the dense solution ``sol``, to a
    few spacings of floats; None where ``test`` gives up on the way."""
    while b - a > 4.0 * abs(np.spacing(b)):
        mid = 0.5 * (a + b)
        ok = test(mid, sol.sol(mid))
        if ok is None:
            return None
        a, b = (mid, b) if ok else (a, mid)
    return a, b


def saturated_exit(params: np.ndarray, t: float, y: np.ndarray, law: Any = None,
                    t_limit: float | None = None) -> tuple[float, int, tuple[float, float]] | None:
    """Where a collapsed run whose actuators are both saturated leaves its envelopes:
    (time of the crossing, index of the constraint, the torques), or None.

    At the last accepted state (t, y) both delivered torques are at their limits, tau_i =
    ±tau_max (eq 2). While the commands stay past the limits with the same signs, the closed
    loop *is* the plant (1) under those constant torques, whatever the law asks, and that
    plant, unlike the closed loop, is smooth and defined on both sides of every envelope. So
    the plant is integrated (DOP853 at SATURATED_RTOL) up to SATURATED_SPAN past t (or
    ``t_limit``, the segment's end: no fault breakpoint on the way), its first sample outside
    an envelope is bisected to the crossing, and every state tested before it (SATURATED_SAMPLES
    per step, the bisection's points, and as many again between the last sample and the
    crossing) must lie inside with the same saturated torques. None where a torque leaves its
    limit first, or the state stays inside over the span.
    """
    tau = _saturated_torques(params, t, y, law)
    t_stop = t + SATURATED_SPAN if t_limit is None else min(t + SATURATED_SPAN, t_limit)
    if tau is None or not t_stop > t:
        return None

    def inside_saturated(s: float, x: np.ndarray) -> bool | None:
        """True: inside and saturated alike; False: outside; None: inside, a torque released."""
        if not _inside(params, s, x):
            return False
        return True if _saturated_torques(params, s, x, law) == tau else None

    found = _first_exit(params, t, y, tau, t_stop, inside_saturated)
    if found is None:
        return None
    sol, lo, a, b = found
    for _ in range(8):  # finer samples between the last one and the crossing: an earlier exit?
        earlier = None
        for s in np.linspace(lo, a, SATURATED_SAMPLES + 2)[1:-1]:
            ok = inside_saturated(float(s), sol.sol(s))
            if ok is None:
                return None
            if not ok:
                earlier = float(s)
                break
        if earlier is None:
            break
        narrowed = _bisect(sol, inside_saturated, lo, earlier)
        if narrowed is None:
            return None
        a, b = narrowed
    else:
        return None
    inside, after = (np.asarray(laws.constraint_margins(params, s, sol.sol(s))) for s in (a, b))
    left = [i for i in range(4) if after[i] <= 0.0] or [i for i in range(4) if not np.isfinite(after[i])]
    j = min(left or range(4), key=lambda i: inside[i])  # the envelope left at b (NaN: past another's barrier)
    if _depth_time(params, t, y, tau, t_stop, j) is None:
        return None
    return b, j, tau


def _margin(params: np.ndarray, j: int, t: float, x: np.ndarray) -> float:
    """Margin ``j`` (order of laws.CONSTRAINT_NAMES) at a state on either side of its envelope:
    those of (6) and (11) from the pose alone; those of (18) need the commands alpha1, alpha2,
    so the pose inside (6) and (11) (NaN otherwise, and where plain Python raises)."""
    if j < 2:
        return laws.pose_margins(params, t, x[0], x[1], x[2])[j]
    try:
        return laws.constraint_margins(params, t, np.ascontiguousarray(x))[j]
    except (ValueError, ZeroDivisionError):
        return math.nan


def _depth(params: np.ndarray, j: int, t: float, y: np.ndarray) -> float:
    """How far past envelope ``j`` a verdict asks the plant to go: SATURATED_DEPTH, or the margin
    at the start if that is more."""
    return max(SATURATED_DEPTH, _margin(params, j, t, y))


def _depth_time(params: np.ndarray, t: float, y: np.ndarray, tau: tuple[float, float], t_stop: float,
                j: int) -> float | None:
    """The first time the plant under the constant torques ``tau`` from (t, y) is
    max(SATURATED_DEPTH, margin at the start) past envelope ``j``, or RESOLVED_SPACINGS
    spacings of t after t if that is later and the plant is still that far past then; None
    where it is not (by ``t_stop``), or the margin is undefined on the way."""
    depth = _depth(params, j, t, y)

    def short_of(s: float, x: np.ndarray) -> bool | None:
        m = _margin(params, j, s, x)
        return None if not math.isfinite(m) else m > -depth

    found = _first_exit(params, t, y, tau, t_stop, short_of)
    if found is None:
        return None
    reached, floor = found[3], t + RESOLVED_SPACINGS * abs(np.spacing(t))
    if reached >= floor:
        return reached  # past the depth there, on the solution that found it
    if floor > t_stop or short_of(floor, _torque_plant_state(params, t, y, tau, floor)) is not False:
        return None
    return floor


def bounded_torque_exit(params: np.ndarray, t: float, y: np.ndarray,
                         t_limit: float | None = None) -> tuple[float, int] | None:
    """A time by which a collapsed run with bounded actuators (|tau_i| <= tau_max, finite,
    eq (2)) must have left an envelope, whatever the law commands: (time, index of the
    constraint), or None.

    The torque enters each margin through the wheel accelerations only: the margins of (6)
    and (11) depend on the pose, whose velocity depends on the wheel speeds (relative degree
    two), those of (18) on the wheel speeds themselves (relative degree one). Over a short
    span h a margin is therefore, to leading order in h, affine in a (weighted) mean of the
    delivered torque over the span, which lies in the box |tau_i| <= tau_max like the torque
    itself. So if the plant under each of the box's four corners (constant torques, followed
    as in :func:`saturated_exit`) is outside the same envelope at t + h, so is every plant
    whose torque stays in the box, the closed loop's included (unless it left another one
    first). t + h is the latest time a corner takes to get SATURATED_DEPTH (or its start
    margin) past the envelope, at most BOUNDED_SPAN, and every corner must still be past it
    then. The premise is checked there: the margin must be affine in the torque to within half
    that depth (the plant under zero torque at the corners' mean, opposite corners summing
    alike). Measured: at tau_max = 1e18 N·m, where the unsaturated theorem1-near-barrier-2
    holds (its peak torque 1.8e15 N·m), the corners fling the robot about and all four leave
    the envelope of (6): without this check that was called a crossing.
    """
    tau_max = [float(params[laws.FAULT0 + laws.FAULT_WIDTH * w + laws.F_TAU_MAX]) for w in (0, 1)]
    t_stop = t + BOUNDED_SPAN if t_limit is None else min(t + BOUNDED_SPAN, t_limit)
    if not (math.isfinite(tau_max[0]) and math.isfinite(tau_max[1]) and t_stop > t):
        return None
    corners = [(s1 * tau_max[0], s2 * tau_max[1]) for s1 in (1.0, -1.0) for s2 in (1.0, -1.0)]
    decided = []
    for j in range(4):
        times = [_depth_time(params, t, y, tau, t_stop, j) for tau in corners]
        if any(time is None for time in times):
            continue
        t_deep = max(times)
        m_pp, m_pm, m_mp, m_mm, m_0 = (_margin(params, j, t_deep, _torque_plant_state(params, t, y, tau, t_deep))
                                       for tau in (*corners, (0.0, 0.0)))
        # affine in the torque? (the centre is the corners' mean; opposite corners sum alike)
        nonlinear = max(abs(m_0 - (m_pp + m_pm + m_mp + m_mm) / 4.0), abs(m_pp + m_mm - m_pm - m_mp) / 2.0)
        if max(m_pp, m_pm, m_mp, m_mm) <= 0.0 and nonlinear <= _depth(params, j, t, y) / 2.0:  # NaN fails
            decided.append((t_deep, j))
    return min(decided) if decided else None
