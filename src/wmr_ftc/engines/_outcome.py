"""The one stop rule of every engine: what it means when the integrator ends a run.

An engine says *why* it stopped (one of the ``STOP_*`` reasons below) and hands over the
last accepted state; :func:`decide` turns that into the result's status, message,
violation time and constraint. The reference (scipy) and the compiled (numba) engine
both call it, so the two classify the same run the same way.

The statuses (:mod:`wmr_ftc.results`):

``envelope_violation``
    A crossing: the normalised margin ``1 - |z_i| / k_i`` of a constraint (eqs (6), (11),
    (18); :func:`wmr_ftc.laws.constraint_margins`) changes sign between two accepted
    states, which is what the event location brackets (reason :data:`STOP_EVENT`), or an
    accepted state lies outside an envelope (implicit methods, breakpoints), or — where
    the explicit methods stop because every step into the envelope's outside is rejected —
    the margin changes sign between the last accepted state and its continuation
    ``y + h f(t, y)`` over :data:`BRACKET_STEPS` smallest steps (h = BRACKET_STEPS x 10
    spacings of floating-point numbers at t): the state leaves the envelope faster than
    any step float64 can take. Measured: the printed sign of (24) goes from margin 1.5e-5
    to -1.4e-5 within 10 smallest steps; the near-barrier stalls of
    ``examples/scenarios/theorem1-near-barrier*`` change their margin by less than 10 %
    over 1000 smallest steps, so the rule separates the two by a factor of 100 or more.
    With bounded actuators (``faults.tau_max`` finite) a collapse is also a crossing where
    the torque cannot stop it: both actuators saturated at the last accepted state and the
    plant (1) under those constant torques (which the closed loop then *is*) leaving an
    envelope (:func:`_saturated_exit`), or the plant leaving one under every corner of the box
    |tau_i| <= tau_max, hence under any torque in it (:func:`_bounded_torque_exit`, an upper
    bound on the time: "at the latest"). Either must carry the plant on past the envelope,
    far enough to stand above rounding (SATURATED_DEPTH, RESOLVED_SPACINGS).
``barrier_stall``
    The step size collapsed (below 10 spacings of floating-point numbers at t; scipy's
    "Required step size is less than spacing between numbers") while the last accepted
    state lies inside every envelope but within :data:`STALL_MARGIN` of one. No accepted
    state and no event left the envelope. Near the logarithmic barriers (13), (20) the
    restoring term grows only like ln(1/margin) while the coupling gain rho of (21) grows
    like 1/margin, so the loop stiffens without bound and a float64 integrator can
    approach an envelope to within its resolution without crossing it: the run is
    undecided in double precision (with unbounded actuators, Theorem 1's setting, always;
    with bounded ones where neither rule above decides it). ``provenance["barrier_stall"]``
    records the smallest margin reached (the margin of the last accepted state), its
    constraint, the time and the peak |u| there; :mod:`wmr_ftc.precision` decides such a case
    in extended precision.
``step_budget``
    The budget of steps ran out (the smallest margin is stated in the message).
``integration_failure``
    The step size collapsed far from every envelope, or a fixed step produced a non-finite
    state.
"""

from __future__ import annotations

import math
from dataclasses import dataclass, field
from typing import Any

import numpy as np
from scipy.integrate import solve_ivp

from .. import laws
from ..results import BARRIER_STALL, ENVELOPE_VIOLATION, INTEGRATION_FAILURE, STEP_BUDGET, SUCCESS, violation_message
from ..user_laws import nonfinite_message

# A step-size collapse with the last accepted state closer than this (normalised margin)
# to an envelope is a stall at that envelope's barrier; farther away it is an integration
# failure. The stalls measured on the kept scenarios end at margins 1e-6 ... 1e-11.
STALL_MARGIN = 1e-2
# smallest step of both engines' step control: this many spacings of floating-point numbers at t
MIN_STEP_ULPS = 10.0
# a collapse is a crossing if the margin's linear continuation changes sign within this many smallest steps
BRACKET_STEPS = 10.0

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

# why an engine stopped
# the message of every run that completed with every envelope held (engines add their setting)
HELD_MESSAGE = "the run completed; every envelope held"
STOP_COMPLETED = "completed"            # the horizon was reached
STOP_EVENT = "event"                    # an event located a sign change of a margin between accepted states
STOP_BUDGET = "budget"                  # the step budget ran out
STOP_COLLAPSE = "collapse"              # the step size collapsed (explicit methods: NaN stages rejected)
STOP_NONFINITE_ACCEPTED = "nonfinite"   # an implicit method accepted a non-finite state
STOP_BAD_START = "bad_start"            # the closed loop is not finite at a segment's start
STOP_FIXED_NONFINITE = "fixed_nonfinite"  # a fixed step produced a non-finite state
REASONS = (STOP_COMPLETED, STOP_EVENT, STOP_BUDGET, STOP_COLLAPSE, STOP_NONFINITE_ACCEPTED, STOP_BAD_START,
           STOP_FIXED_NONFINITE)


@dataclass(frozen=True)
class Outcome:
    """What a stopped run means: the fields an engine passes to ``build_result``, and for a
    barrier stall its record (``stall``: constraint, time, margin, u_peak, rtol)."""

    status: str
    message: str
    violation_time: float | None = None
    violated_constraint: str | None = None
    stall: dict[str, Any] | None = field(default=None)

    def provenance(self) -> dict[str, Any]:
        """The entries this outcome adds to a result's provenance."""
        return {"barrier_stall": self.stall} if self.stall is not None else {}


def _margins(params: np.ndarray, t: float, y: np.ndarray | None) -> np.ndarray:
    if y is None or not np.all(np.isfinite(y)):
        return np.full(4, np.nan)
    return np.array(laws.constraint_margins(params, t, np.ascontiguousarray(y, dtype=np.float64)))


def _nearest(margins: np.ndarray) -> int:
    return int(np.nanargmin(margins)) if np.isfinite(margins).any() else 0


def _u_peak(params: np.ndarray, t: float, y: np.ndarray, law: Any = None) -> float:
    s = laws.control_law_with(law, params, t, y[0], y[1], y[2], y[3], y[4])
    return float(max(abs(s[21]), abs(s[22])))


def _bracket(params: np.ndarray, t: float, y: np.ndarray, i: int, m0: float,
             law: Any = None) -> tuple[float, float] | None:
    """(time of the sign change, margin after) if margin ``i`` crosses zero along
    y + h f(t, y) within BRACKET_STEPS smallest steps, else None."""
    f = laws.closed_loop_rhs_with(law, params, t, np.ascontiguousarray(y))
    if not np.all(np.isfinite(f)):
        return None
    h = BRACKET_STEPS * MIN_STEP_ULPS * abs(np.nextafter(t, np.inf) - t)
    m1 = float(laws.constraint_margins(params, t + h, y + h * f)[i])
    if not m1 <= 0.0:
        return None
    return t + h * m0 / (m0 - m1), m1


def _inside(params: np.ndarray, t: float, y: np.ndarray) -> bool:
    """Whether the state lies strictly inside every envelope (a NaN margin is outside; plain
    Python, NUMBA_DISABLE_JIT, raises where numba gives NaN)."""
    try:
        return bool(np.all(_margins(params, t, y) > 0.0))
    except (ValueError, ZeroDivisionError):
        return False


def _saturated_torques(params: np.ndarray, t: float, y: np.ndarray, law: Any = None) -> tuple[float, float] | None:
    """The delivered torques (tau1, tau2) of eq (2) at (t, y) where both actuators are at a
    finite limit there (|tau_i| = tau_max, exactly: the clamp assigns it), else None."""
    s = laws.control_law_with(law, params, t, y[0], y[1], y[2], y[3], y[4])
    taus = []
    for wheel in (0, 1):
        tau, _ = laws.actuator_torque(params, wheel, t, s[21 + wheel])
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


def _saturated_exit(params: np.ndarray, t: float, y: np.ndarray, law: Any = None,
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


def _bounded_torque_exit(params: np.ndarray, t: float, y: np.ndarray,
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
    as in :func:`_saturated_exit`) is outside the same envelope at t + h, so is every plant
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


def sample_outside(params: np.ndarray, t: float, y: np.ndarray) -> Outcome:
    """A dense-output sample at ``t`` whose state ``y`` lies on or past an envelope (its
    signals are not finite) between two accepted states inside: the violation that
    :func:`wmr_ftc.results.build_result` reports for that sample of a full run, with the
    same message (the compiled summary path finds it inside the kernel)."""
    name = laws.CONSTRAINT_NAMES[_nearest(_margins(params, t, y))]
    return Outcome(ENVELOPE_VIOLATION, violation_message(name, t), float(t), name)


def _law_failure(params: np.ndarray, law: Any, t: float, y: np.ndarray | None) -> tuple[float, tuple] | None:
    """(time, u) where the user law ``law`` gives a non-finite u with every PPC signal finite,
    at the last accepted state or along its continuation y + h f over up to 1e6 smallest
    steps (where the failed steps went), else None."""
    if law is None or y is None or not np.all(np.isfinite(y)):
        return None
    y = np.ascontiguousarray(y, dtype=float)
    f = laws.closed_loop_rhs_with(law, params, t, y)
    unit = MIN_STEP_ULPS * abs(np.nextafter(t, np.inf) - t)
    for steps in (0.0, 1.0, 1e1, 1e2, 1e3, 1e4, 1e5, 1e6):
        h = steps * unit
        yh = y + h * f if np.all(np.isfinite(f)) else y
        s = laws.control_law_with(law, params, t + h, yh[0], yh[1], yh[2], yh[3], yh[4])
        if all(np.isfinite(s[:21])) and not (np.isfinite(s[21]) and np.isfinite(s[22])):
            return t + h, (float(s[21]), float(s[22]))
    return None


def _solver(engine: str, method: str, rtol: float) -> str:
    return f"{engine} {method}, rtol {rtol:g}"


def decide(params: np.ndarray, reason: str, t_end: float, y_last: np.ndarray | None, *, engine: str,
           method: str, rtol: float, detail: str = "", t_event: float | None = None, event: int | None = None,
           y_next: np.ndarray | None = None, max_steps: int | None = None,
           segment: tuple[float, float] | None = None, law: Any = None, law_name: str = "") -> Outcome:
    """Classify the end of a run (the rule is in the module docstring).

    Parameters
    ----------
    params : ndarray, shape (laws.N_PARAMS,) — the encoded scenario.
    reason : one of :data:`REASONS`.
    t_end : s, the time of the last accepted state ``y_last`` (shape (5,)).
    engine, method, rtol : named in the message (a verdict depends on the tolerance).
    detail : the integrator's own account (scipy's message, the budget in RHS evaluations).
    t_event, event : for :data:`STOP_EVENT`, the located time and the index of the margin.
    y_next : for :data:`STOP_NONFINITE_ACCEPTED`, the accepted state after ``y_last``.
    max_steps, segment : for :data:`STOP_BUDGET`, the budget and the segment [a, b] (s);
        for :data:`STOP_COLLAPSE` the bounded-actuator rules follow the plant no further
        than b (the next fault breakpoint).
    law, law_name : a user law's slot (:func:`wmr_ftc.user_laws.law_slot`; None: built-in)
        and its name: a stop caused by its non-finite output (with every envelope held) is
        an ``integration_failure`` whose message names the law.
    """
    if reason not in REASONS:  # pragma: no cover - an engine's bug
        raise ValueError(f"`reason`: expected one of {REASONS}, got {reason!r}")
    solver = _solver(engine, method, rtol)
    if reason == STOP_COMPLETED:
        return Outcome(SUCCESS, HELD_MESSAGE)
    if reason == STOP_EVENT:
        name = laws.CONSTRAINT_NAMES[int(event or 0)]
        t = float(t_end if t_event is None else t_event)
        return Outcome(ENVELOPE_VIOLATION, violation_message(name, t) + f" (the margin changed sign between two "
                       f"accepted steps, located by the event; {solver})", t, name)
    margins = _margins(params, t_end, y_last)
    i = _nearest(margins)
    if law is not None and reason in (STOP_COLLAPSE, STOP_BAD_START, STOP_FIXED_NONFINITE,
                                      STOP_NONFINITE_ACCEPTED) and np.all(margins > 0.0):
        failure = _law_failure(params, law, t_end, y_last)
        if failure is not None:
            return Outcome(INTEGRATION_FAILURE, nonfinite_message(law_name, *failure) + f" ({solver})")
    name = laws.CONSTRAINT_NAMES[i]
    if reason == STOP_BUDGET:
        a, b = segment if segment is not None else (float("nan"), float("nan"))
        note = f" ({detail})" if detail else ""
        return Outcome(STEP_BUDGET, f"step budget of {max_steps} steps{note} exceeded in [{a:g}, {b:g}] s (at "
                       f"t = {t_end:.6g} s, smallest margin {margins[i]:.2e}, {name}; {solver}); raise "
                       "`solver.max_steps` or loosen the tolerances")
    if reason == STOP_NONFINITE_ACCEPTED:
        after = _margins(params, t_end, y_next)
        if np.isfinite(after).any() and np.nanmin(after) <= 0.0:
            j = _nearest(after)
            return Outcome(ENVELOPE_VIOLATION, violation_message(laws.CONSTRAINT_NAMES[j], t_end)
                           + f" (an accepted step left the envelope: margin {margins[j]:.2e} -> {after[j]:.2e}; "
                           f"{solver})", t_end, laws.CONSTRAINT_NAMES[j])
        detail = detail or "an accepted step to a non-finite state"
    if not np.isfinite(margins[i]) or margins[i] <= 0.0:
        # an accepted state on or outside an envelope: the sign change is between accepted states
        how = "at a breakpoint" if reason == STOP_BAD_START else "at an accepted state"
        return Outcome(ENVELOPE_VIOLATION, violation_message(name, t_end) + f" (the state left the envelope {how}: "
                       f"margin {margins[i]:.2e}; {solver})", t_end, name)
    if reason == STOP_FIXED_NONFINITE:
        return Outcome(INTEGRATION_FAILURE, f"{engine} {method} fixed step produced a non-finite state at "
                       f"t = {t_end:.6g} s (smallest margin {margins[i]:.2e})")
    if reason == STOP_BAD_START:
        return Outcome(INTEGRATION_FAILURE, f"{engine} {method}: the closed loop is not finite at the start of a "
                       f"segment, t = {t_end:.6g} s, inside every envelope (smallest margin {margins[i]:.2e})")
    if margins[i] < STALL_MARGIN and reason == STOP_COLLAPSE:
        crossing = _bracket(params, t_end, np.asarray(y_last, dtype=float), i, margins[i], law)
        if crossing is not None:
            t_cross, after = crossing
            return Outcome(ENVELOPE_VIOLATION, violation_message(name, t_cross) + f" (the margin goes from "
                           f"{margins[i]:.2e} at the last accepted state to {after:.2e} within "
                           f"{BRACKET_STEPS:g} smallest steps; {solver})", t_cross, name)
        saturated = _saturated_exit(params, t_end, np.asarray(y_last, dtype=float), law,
                                    None if segment is None else segment[1])
        if saturated is not None:
            t_cross, j, tau = saturated
            crossed = laws.CONSTRAINT_NAMES[j]
            return Outcome(ENVELOPE_VIOLATION, violation_message(crossed, t_cross) + f" (both actuators saturated "
                           f"at the last accepted state, t = {t_end:.6g} s, smallest margin {margins[i]:.2e} "
                           f"({name}): the torques "
                           f"are ({tau[0]:g}, {tau[1]:g}) N·m whatever the law asks, and the plant (1) under them "
                           f"leaves the envelope {t_cross - t_end:.2e} s later, both still saturated; {solver})",
                           t_cross, crossed)
        bounded = _bounded_torque_exit(params, t_end, np.asarray(y_last, dtype=float),
                                       None if segment is None else segment[1])
        if bounded is not None:
            t_cross, j = bounded
            crossed = laws.CONSTRAINT_NAMES[j]
            return Outcome(ENVELOPE_VIOLATION, violation_message(crossed, t_cross) + f" at the latest (the "
                           f"actuators are bounded, |tau_i| <= tau_max; from the last accepted state, t = "
                           f"{t_end:.6g} s, smallest margin {margins[i]:.2e} ({name}), the plant (1) leaves this "
                           f"envelope within {t_cross - t_end:.2e} s under any torque in that box; {solver})",
                           t_cross, crossed)
    if margins[i] < STALL_MARGIN:
        u_peak = _u_peak(params, t_end, np.asarray(y_last, dtype=float), law)
        stall = {"constraint": name, "time": float(t_end), "margin": float(margins[i]), "u_peak": u_peak,
                 "rtol": float(rtol), "margins": [float(m) for m in margins]}
        why = f": {detail}" if detail else ""
        return Outcome(BARRIER_STALL, f"stalled at the barrier of {name} at t = {t_end:.6g} s: the step size "
                       f"collapsed{why}, with the last accepted state inside every envelope at margin "
                       f"{margins[i]:.2e} and |u| = {u_peak:.3g} N·m there ({solver}); no accepted state or event "
                       "crossed the envelope, so float64 cannot tell an approach from a crossing (decide it with "
                       "wmr_ftc.precision)", stall=stall)
    why = detail or "the step size collapsed"
    return Outcome(INTEGRATION_FAILURE, f"{engine} {method} failed at t = {t_end:.6g} s: {why} (smallest margin "
                   f"{margins[i]:.2e}, far from every envelope)")
