"""Stress tests of Theorem 1: random admissible scenarios, faults beyond the assumptions,
breakdown search, and the ``not-strongly-controllable`` preset.

Admissible scenarios
--------------------
Theorem 1 of Zhang & Chai promises ``|z_i(t)| < k_i(t)``, i = 1..4, for all t, under
Assumption 1 (``p_min <= p_i(t) <= 1``, ``|p_dot_i| < p_bar``), Assumption 2 (bounded
reference velocity) and the initial conditions (7), (12), (19). :func:`build_admissible`
draws one such scenario from a *source of randomness* (a seeded :class:`numpy.random.Generator`
through :class:`NumpySource`, or hypothesis' ``draw`` through :class:`HypothesisSource`),
so the same generator serves the property test (:func:`admissible_scenarios`, a
hypothesis strategy) and the long command (:func:`sample_admissible`, seeded numpy).

The initial state is *constructed* to satisfy the conditions, never filtered:

* (7): the position error is ``e(0) = k(0) * U(E0_FRACTION)`` along a random bearing beta,
  so ``0 < e(0) < k(0)``;
* (12): with ``(e_x, e_y) = e (cos beta, sin beta)``, eqs (9)-(10) give
  ``z2 = sin(theta - beta)``, ``s2 = cos(theta - beta)``; the heading is
  ``theta = beta + psi`` (forward, ``s2 > 0``) or ``beta + pi - psi`` (reverse) with
  ``sin psi = k2(0) * U(Z2_FRACTION)``, so ``|z2(0)| < k2(0)``;
* (19): the wheel speeds are solved from the intermediate laws: with v = 0, eqs (16)-(17)
  give ``z3 = (alpha1 + alpha2) / 2``, ``z4 = (alpha1 - alpha2) / 2`` (computed by
  :func:`wmr_ftc.laws.control_law`, the one implementation), and
  ``v1 = z3|_{v=0} - zeta3``, ``v2 = z4|_{v=0} - zeta4`` with ``zeta_i = k_i(0) * U(space.z34_fraction)``.

The mathematics is only in :mod:`wmr_ftc.laws`; this module builds data and runs it.
"""

from __future__ import annotations

import dataclasses
import math
from dataclasses import dataclass
from typing import Any, Callable, Iterable, Protocol, Sequence

import numpy as np

from . import laws
from .controllers import COMPARED, Controller, get_controller
from .disturbances import BandLimitedNoise, ConstantDisturbance, NoDisturbance, SinusoidDisturbance
from .envelopes import Envelope, Envelopes
from .errors import ConfigError
from .faults import (Bias, Constant, Dropout, Healthy, Ramp, Sinusoid, Step, Stuck, first_fault_start,
                     paper_faults)
from .plant import RobotParams
from .references import Circle, FigureEight
from .results import BARRIER_STALL, ENVELOPE_VIOLATION, INTEGRATION_FAILURE, STEP_BUDGET, SUCCESS, SimulationResult
from .scenario import Faults, InitialState, Scenario, Solver, encode_law_blocks

# ------------------------------------------------------------------ the admissible space
P_MIN = 0.1                 # Assumption 1: lower bound of every p_i(t)
P_DOT_MAX = 2.0             # Assumption 1: bound of |p_dot| between onsets, 1/s
OMEGA_P_MAX = 5.0           # fastest sinusoidal effectiveness variation, rad/s
DIST_MAX = 1.0              # bound of the disturbance torque per wheel, N·m
CENTER_MAX = 5.0            # |reference centre coordinate|, m
E0_FRACTION = (0.05, 0.95)  # e(0) / k(0)
Z2_FRACTION = (-0.9, 0.9)   # z2(0) / k2(0)


@dataclass(frozen=True)
class Space:
    """Ranges of one admissible space (every member satisfies Theorem 1's hypotheses).

    ``WIDE`` is the whole space the long command samples. ``CI`` is the fast profile of the
    test suite: the same fault, disturbance, reference and envelope ranges, but an outer loop
    with authority (wheel radius r >= 0.1 m, lambda1 >= 3) and initial wheel-speed errors
    |z3,4(0)| <= 0.5 k3,4(0). The WIDE space's low-authority corner (small r lambda1, large
    initial wheel-speed errors) is where the explicit integrators stiffen (step budget) and
    where the kept near-barrier cases of ``examples/scenarios/theorem1-near-barrier-*.toml`` live.
    """

    name: str
    r: tuple[float, float]
    lambda1: tuple[float, float]
    z34_fraction: tuple[float, float]
    b: tuple[float, float] = (0.15, 1.0)
    d: tuple[float, float] = (0.0, 0.4)
    m_c: tuple[float, float] = (5.0, 100.0)
    m_w: tuple[float, float] = (0.2, 5.0)
    gyration: tuple[float, float] = (0.2, 1.0)      # I_c = m_c (gyration * b)^2
    friction: tuple[float, float] = (0.0, 0.05)
    lambda2: tuple[float, float] = (1.0, 10.0)
    lambda3: tuple[float, float] = (1.0, 20.0)
    ref_speed: tuple[float, float] = (0.05, 1.5)    # m/s (Assumption 2)
    ref_size: tuple[float, float] = (1.0, 10.0)     # circle radius / figure-eight amplitude, m
    # envelopes: k0 range, k_inf range (fraction of k0 for k, k2; absolute for k3, k4), mu range
    env_k: tuple = ((0.3, 3.0), (0.01, 0.2), (0.05, 1.0))
    env_k2: tuple = ((0.4, 0.95), (0.1, 0.5), (0.05, 1.0))
    env_k34: tuple = ((2.0, 20.0), (0.2, 2.0), (0.05, 1.0))
    horizon: tuple[float, float] = (8.0, 15.0)


WIDE = Space("wide", r=(0.05, 0.3), lambda1=(1.0, 10.0), z34_fraction=(-0.9, 0.9), horizon=(20.0, 40.0))
CI = Space("ci", r=(0.1, 0.3), lambda1=(3.0, 10.0), z34_fraction=(-0.5, 0.5))
SPACES = {s.name: s for s in (WIDE, CI)}

# Solver settings of the property runs and the tighter re-check of any violation.
PROPERTY_SOLVER = Solver(rtol=1e-7, atol=1e-9, output_dt=0.01, max_steps=20_000)
TIGHT_RTOL, TIGHT_ATOL = 1e-10, 1e-12


# ------------------------------------------------------------------ sources of randomness
class Source(Protocol):
    """Where the generator's random numbers come from."""

    def uniform(self, low: float, high: float) -> float: ...
    def choice(self, options: Sequence[Any]) -> Any: ...
    def integer(self, low: int, high: int) -> int: ...


class NumpySource:
    """Random numbers from a seeded :class:`numpy.random.Generator`."""

    def __init__(self, rng: np.random.Generator | int) -> None:
        self.rng = rng if isinstance(rng, np.random.Generator) else np.random.default_rng(rng)

    def uniform(self, low: float, high: float) -> float:
        return float(self.rng.uniform(low, high))

    def choice(self, options: Sequence[Any]) -> Any:
        return options[int(self.rng.integers(len(options)))]

    def integer(self, low: int, high: int) -> int:
        return int(self.rng.integers(low, high + 1))


class HypothesisSource:
    """Random numbers from hypothesis' ``draw`` (so that hypothesis can shrink them)."""

    def __init__(self, draw: Callable[[Any], Any]) -> None:
        from hypothesis import strategies as st

        self.draw = draw
        self.st = st

    def uniform(self, low: float, high: float) -> float:
        return float(self.draw(self.st.floats(low, high, allow_nan=False, allow_infinity=False)))

    def choice(self, options: Sequence[Any]) -> Any:
        return self.draw(self.st.sampled_from(list(options)))

    def integer(self, low: int, high: int) -> int:
        return int(self.draw(self.st.integers(low, high)))


# ------------------------------------------------------------------ generators
def random_robot(src: Source, space: Space = WIDE) -> RobotParams:
    """Physically consistent robot parameters: I_c from a radius of gyration, wheel inertias
    from a uniform disc (I_w = m_w r^2 / 2, I_m = m_w r^2 / 4)."""
    b = src.uniform(*space.b)
    r = src.uniform(*space.r)
    m_c = src.uniform(*space.m_c)
    m_w = src.uniform(*space.m_w)
    gyration = src.uniform(*space.gyration)
    return RobotParams(b=b, d=src.uniform(*space.d), r=r, m_c=m_c, m_w=m_w, I_c=m_c * (gyration * b) ** 2,
                       I_w=0.5 * m_w * r * r, I_m=0.25 * m_w * r * r,
                       friction_right=src.uniform(*space.friction), friction_left=src.uniform(*space.friction))


def random_level(src: Source) -> float:
    return src.uniform(P_MIN, 1.0)


def random_profile(src: Source, horizon: float):
    """An effectiveness profile satisfying Assumption 1: levels in [P_MIN, 1], |p_dot| <= P_DOT_MAX
    between onsets (a step at an onset is a jump, like the paper's own profiles)."""
    kind = src.choice(("healthy", "constant", "step", "ramp", "sinusoid"))
    onset = src.uniform(0.0, horizon)
    if kind == "healthy":
        return Healthy()
    if kind == "constant":
        return Constant(level=random_level(src))
    if kind == "step":
        return Step(onset=onset, level=random_level(src), before=src.choice((1.0, random_level(src))))
    if kind == "ramp":
        before, level = src.choice((1.0, random_level(src))), random_level(src)
        duration = max(abs(level - before) / P_DOT_MAX, src.uniform(0.1, 0.5 * horizon))
        return Ramp(onset=onset, duration=duration, level=level, before=before)
    lo, hi = sorted((random_level(src), random_level(src)))
    amplitude = 0.5 * (hi - lo) * src.choice((1.0, -1.0))
    omega_max = OMEGA_P_MAX if amplitude == 0.0 else min(OMEGA_P_MAX, P_DOT_MAX / abs(amplitude))
    return Sinusoid(offset=0.5 * (lo + hi), amplitude=amplitude, omega=src.uniform(0.0, omega_max),
                    phase=src.uniform(0.0, 2 * math.pi), onset=src.choice((0.0, onset)),
                    before=src.choice((1.0, random_level(src))))


def random_disturbance(src: Source):
    """A bounded disturbance torque, |tau_d,i| <= DIST_MAX (N·m)."""
    kind = src.choice(("none", "constant", "sinusoid", "noise"))
    if kind == "none":
        return NoDisturbance()
    if kind == "constant":
        return ConstantDisturbance(right=src.uniform(-DIST_MAX, DIST_MAX), left=src.uniform(-DIST_MAX, DIST_MAX))
    if kind == "sinusoid":
        return SinusoidDisturbance(amplitude_right=src.uniform(-DIST_MAX, DIST_MAX),
                                   amplitude_left=src.uniform(-DIST_MAX, DIST_MAX), omega=src.uniform(0.05, 5.0),
                                   phase_right=src.uniform(0.0, 2 * math.pi), phase_left=src.uniform(0.0, 2 * math.pi))
    terms = src.integer(1, 16)
    # bounded by std sqrt(2 terms) (see BandLimitedNoise)
    return BandLimitedNoise(std=src.uniform(0.0, DIST_MAX / math.sqrt(2 * terms)), cutoff=src.uniform(0.5, 10.0),
                            terms=terms, seed=src.integer(0, 2**31 - 1))


def random_reference(src: Source, space: Space = WIDE):
    """A circle or figure-eight of random size, speed (bounded: Assumption 2) and placement."""
    size = src.uniform(*space.ref_size)
    speed = src.uniform(*space.ref_speed)
    sign = src.choice((1.0, -1.0))
    cx, cy = src.uniform(-CENTER_MAX, CENTER_MAX), src.uniform(-CENTER_MAX, CENTER_MAX)
    phase = src.uniform(0.0, 2 * math.pi)
    if src.choice(("circle", "figure_eight")) == "circle":
        return Circle(radius=size, omega=sign * speed / size, phase=phase, center_x=cx, center_y=cy)
    # the lemniscate's speed is at most a omega sqrt(2)
    return FigureEight(amplitude=size, omega=sign * speed / (size * math.sqrt(2.0)), phase=phase,
                       center_x=cx, center_y=cy)


def random_envelopes(src: Source, space: Space = WIDE) -> Envelopes:
    def env(key: str, absolute_inf: bool) -> Envelope:
        (k0a, k0b), (ia, ib), (ma, mb) = getattr(space, "env_" + key)
        k0 = src.uniform(k0a, k0b)
        k_inf = src.uniform(ia, ib) if absolute_inf else k0 * src.uniform(ia, ib)
        return Envelope(k0=k0, k_inf=min(k_inf, 0.5 * k0), mu=src.uniform(ma, mb))

    return Envelopes(k=env("k", False), k2=env("k2", False), k3=env("k34", True), k4=env("k34", True))


def random_controller(src: Source, law: str = "mixed_gain", space: Space = WIDE) -> Controller:
    return Controller(law=law, **{name: src.uniform(*getattr(space, name))  # type: ignore[arg-type]
                                  for name in ("lambda1", "lambda2", "lambda3")})


def admissible_initial_state(src: Source, reference, envelopes: Envelopes, controller: Controller,
                              space: Space = WIDE) -> InitialState:
    """An initial state satisfying (7), (12) and (19) by construction (see the module docstring)."""
    xd, yd, _, _ = reference(0.0)
    k0 = envelopes.k.k0
    e0 = k0 * src.uniform(*E0_FRACTION)
    beta = src.uniform(-math.pi, math.pi)
    psi = math.asin(envelopes.k2.k0 * src.uniform(*Z2_FRACTION))
    forward = src.choice((True, False))
    theta = beta + psi if forward else beta + math.pi - psi
    theta = math.atan2(math.sin(theta), math.cos(theta))
    x, y = xd - e0 * math.cos(beta), yd - e0 * math.sin(beta)
    params = np.zeros(laws.N_PARAMS)
    encode_law_blocks(params, reference, envelopes, controller, 1.0 if forward else -1.0)
    s = laws.control_law(params, 0.0, x, y, theta, 0.0, 0.0)
    z3_at_rest, z4_at_rest = s[13], s[14]
    v1 = z3_at_rest - envelopes.k3.k0 * src.uniform(*space.z34_fraction)
    v2 = z4_at_rest - envelopes.k4.k0 * src.uniform(*space.z34_fraction)
    return InitialState(x=x, y=y, theta=theta, v1=float(v1), v2=float(v2))


def build_admissible(src: Source, *, space: Space | str = CI, horizon: float | None = None,
                     law: str = "mixed_gain", solver: Solver | None = None, name: str = "admissible") -> Scenario:
    """One random scenario inside the hypotheses of Theorem 1 (Assumptions 1-2, (7), (12), (19))."""
    space = SPACES[space] if isinstance(space, str) else space
    t_end = src.uniform(*space.horizon) if horizon is None else float(horizon)
    reference = random_reference(src, space)
    envelopes = random_envelopes(src, space)
    controller = random_controller(src, law, space)
    return Scenario(
        name=name, horizon=t_end, robot=random_robot(src, space),
        faults=Faults(right=random_profile(src, t_end), left=random_profile(src, t_end)),
        disturbance=random_disturbance(src), reference=reference, envelopes=envelopes, controller=controller,
        initial=admissible_initial_state(src, reference, envelopes, controller, space),
        solver=PROPERTY_SOLVER if solver is None else solver)


def sample_admissible(seed: int, n: int, *, start: int = 0, **kwargs: Any) -> list[Scenario]:
    """Admissible cases ``start`` … ``start + n - 1`` of the seed: case i has its own stream
    ``SeedSequence(seed, spawn_key=(i,))``, so it is the same however the cases are batched."""
    return [build_admissible(NumpySource(np.random.default_rng(np.random.SeedSequence(seed, spawn_key=(i,)))),
                             name=f"admissible-{seed}-{i}", **kwargs) for i in range(start, start + n)]


def admissible_scenarios(**kwargs: Any):
    """Hypothesis strategy of admissible scenarios (keyword arguments as :func:`build_admissible`)."""
    from hypothesis import strategies as st

    @st.composite
    def strategy(draw):
        return build_admissible(HypothesisSource(draw), **kwargs)

    return strategy()


def admissible_batches(size: int, **kwargs: Any):
    """Hypothesis strategy of lists of ``size`` admissible scenarios (one batched simulation each)."""
    from hypothesis import strategies as st

    return st.lists(admissible_scenarios(**kwargs), min_size=size, max_size=size)


# ------------------------------------------------------------------ running many scenarios
DEFAULT_ENGINE = "compiled"


def simulate_many(scenarios: Sequence[Scenario], *, engine: str | None = None, workers: int | None = None,
                  rtol: float | None = None, atol: float | None = None) -> list[SimulationResult]:
    """:func:`wmr_ftc.simulate_batch` on the compiled engine unless another is named."""
    from .batch import simulate_batch

    return list(simulate_batch(list(scenarios), engine=engine or DEFAULT_ENGINE, workers=workers,
                               rtol=rtol, atol=atol))


# Verdicts of one property case (``CaseOutcome.verdict``), in the order they are reported.
HELD = "held"
BROKEN = "broken"                  # an envelope crossed, at rtol 1e-7 and again at TIGHT_RTOL
ARTEFACT = "artefact"              # crossed at rtol 1e-7 only: a numerical artefact
STALLED = "barrier_stall"          # the step size collapsed at a barrier: undecided in float64
UNDECIDED_BUDGET = "step_budget"   # the step budget ran out: undecided
FAILED = "integration_failure"     # the integrator failed away from every envelope
VERDICTS = (HELD, BROKEN, ARTEFACT, STALLED, UNDECIDED_BUDGET, FAILED)
VERDICT_LABELS = {
    HELD: "held",
    BROKEN: f"broken (crossing confirmed at rtol {TIGHT_RTOL:g})",
    ARTEFACT: "broken at rtol 1e-7 only (numerical artefact)",
    STALLED: "barrier stall (undecided in float64)",
    UNDECIDED_BUDGET: "inconclusive (step budget)",
    FAILED: "integration failure",
}


@dataclass(frozen=True)
class CaseOutcome:
    """One property case: the run, and for a violation its re-check at a tighter tolerance."""

    scenario: Scenario
    status: str
    message: str
    violated_constraint: str | None
    violation_time: float | None
    max_ratios: tuple[float, float, float, float]
    tight_status: str | None = None
    stall: dict[str, Any] | None = None

    @property
    def holds(self) -> bool:
        return self.status == SUCCESS and max(self.max_ratios) < 1.0

    @property
    def inconclusive(self) -> bool:
        """Neither held nor broken: the step budget ran out or the step size stalled at a
        barrier (float64 cannot tell an approach to within its resolution from a crossing)."""
        return self.verdict in (UNDECIDED_BUDGET, STALLED)

    @property
    def stalled(self) -> bool:
        return self.verdict == STALLED

    @property
    def finding(self) -> bool:
        """A crossing that the tighter tolerance confirms: a counterexample to Theorem 1. A step
        budget or a barrier stall, at either tolerance, is never one."""
        return self.verdict == BROKEN

    @property
    def verdict(self) -> str:
        """One of :data:`VERDICTS`."""
        if self.holds:
            return HELD
        if self.status == STEP_BUDGET:
            return UNDECIDED_BUDGET
        if self.status == BARRIER_STALL:
            return STALLED
        if self.status == INTEGRATION_FAILURE:
            return FAILED
        # a crossing at the property tolerance: the tight re-check decides
        if self.tight_status == ENVELOPE_VIOLATION:
            return BROKEN
        if self.tight_status == SUCCESS:
            return ARTEFACT
        return {BARRIER_STALL: STALLED, STEP_BUDGET: UNDECIDED_BUDGET}.get(self.tight_status or "", FAILED)


def _ratios(result: SimulationResult) -> tuple[float, float, float, float]:
    if not len(result.t):
        return (math.nan,) * 4  # type: ignore[return-value]
    return tuple(float(np.max(np.abs(result[a]) / result[b]))  # type: ignore[return-value]
                 for a, b in (("e", "k"), ("z2", "k2"), ("z3", "k3"), ("z4", "k4")))


def with_tau_max(scenario: Scenario, tau_max: float) -> Scenario:
    """``scenario`` with its actuators saturated at |tau_i| <= ``tau_max`` (N·m, eq (2) with
    :func:`wmr_ftc.laws.actuator_torque`'s saturation)."""
    return dataclasses.replace(scenario, faults=dataclasses.replace(scenario.faults, tau_max=float(tau_max)))


def check_theorem(scenarios: Sequence[Scenario], *, engine: str | None = None,
                  workers: int | None = None) -> list[CaseOutcome]:
    """Run every scenario; re-run each one that crosses an envelope at rtol 1e-10, atol 1e-12.
    A step budget or a barrier stall is undecided, not a crossing: it is not re-run."""
    results = simulate_many(scenarios, engine=engine, workers=workers)
    outcomes = [CaseOutcome(r.scenario if r.scenario is not None else s, r.status, r.message, r.violated_constraint,
                            r.violation_time, _ratios(r), stall=r.provenance.get("barrier_stall"))
                for s, r in zip(scenarios, results)]
    bad = [i for i, o in enumerate(outcomes) if not o.holds and o.status in (ENVELOPE_VIOLATION, SUCCESS)]
    if bad:
        tight = simulate_many([scenarios[i] for i in bad], engine=engine, workers=workers,
                              rtol=TIGHT_RTOL, atol=TIGHT_ATOL)
        for i, r in zip(bad, tight):
            status = r.status if r.status != SUCCESS or max(_ratios(r)) < 1.0 else ENVELOPE_VIOLATION
            outcomes[i] = dataclasses.replace(outcomes[i], tight_status=status)
    return outcomes


# ------------------------------------------------------------------ faults beyond the assumptions
def beyond_assumption_faults() -> dict[str, Faults]:
    """One instance of each fault class outside Theorem 1's hypotheses, on the paper's timeline
    (the right wheel fails at t = 20 s unless stated)."""
    right, left = paper_faults()
    return {
        "total_loss": Faults(right=Step(onset=20.0, level=0.0), allow_beyond_assumptions=True),
        "stuck": Faults(right=Stuck(onset=20.0, torque=0.5), allow_beyond_assumptions=True),
        "bias": Faults(right=Bias(onset=20.0, torque=2.0, level=1.0), left=left, allow_beyond_assumptions=True),
        "dropout": Faults(right=Dropout(onset=20.0, period=1.0, fraction=0.3), allow_beyond_assumptions=True),
        "saturation": Faults(right=right, left=left, tau_max=1.0),
        "reversed": Faults(right=Step(onset=20.0, level=-1.0), allow_beyond_assumptions=True),
        "fast_varying": Faults(right=Sinusoid(onset=20.0, offset=0.5, amplitude=0.4, omega=50.0), left=left),
    }


# ------------------------------------------------------------------ breakdown analysis
@dataclass(frozen=True)
class Family:
    """A fault family with a scalar severity: ``faults(level, onset, base)`` builds the faults
    from the severity, the onset (s) and the scenario's own faults ``base``; ``mild`` is a
    level survived, ``severe`` the most severe level searched; ``log`` bisects in log scale;
    ``unit`` is the level's unit; ``needs_onset`` is False for a family that acts from t = 0
    (the saturation acts on the scenario's own faults)."""

    name: str
    description: str
    faults: Callable[[float, float, Faults], Faults]
    mild: float
    severe: float
    log: bool = False
    unit: str = ""
    needs_onset: bool = True

    def midpoint(self, a: float, b: float) -> float:
        return math.sqrt(a * b) if self.log else 0.5 * (a + b)


FAMILIES: dict[str, Family] = {f.name: f for f in (
    Family("p_one_wheel", "smallest constant p on the right wheel from the onset (left healthy)",
           lambda p, t0, base: Faults(right=Step(onset=t0, level=p), allow_beyond_assumptions=True), 1.0, -1.0),
    Family("p_both_wheels", "smallest constant p on both wheels from the onset",
           lambda p, t0, base: Faults(right=Step(onset=t0, level=p), left=Step(onset=t0, level=p),
                                      allow_beyond_assumptions=True), 1.0, -1.0),
    Family("bias", "largest additive torque bias on the right wheel from the onset (p = 1)",
           lambda b, t0, base: Faults(right=Bias(onset=t0, torque=b), allow_beyond_assumptions=True),
           0.01, 1e4, True, "N·m"),
    Family("stuck", "largest constant torque of a stuck right wheel from the onset",
           lambda b, t0, base: Faults(right=Stuck(onset=t0, torque=b), allow_beyond_assumptions=True),
           1e-4, 1e3, True, "N·m"),
    Family("tau_max", "smallest saturation |tau| <= tau_max with the scenario's own faults",
           lambda m, t0, base: dataclasses.replace(base, tau_max=m), 1e3, 1e-3, True, "N·m", needs_onset=False),
    Family("p_dot", "largest frequency of p = 0.5 + 0.4 sin(w t) on the right wheel from the onset "
           "(left wheel: the scenario's)",
           lambda w, t0, base: Faults(right=Sinusoid(onset=t0, offset=0.5, amplitude=0.4, omega=w), left=base.left,
                                      allow_beyond_assumptions=base.allow_beyond_assumptions),
           0.1, 1e3, True, "rad/s"),
    Family("dropout", "longest dropout fraction of each 1 s period on the right wheel from the onset",
           lambda f, t0, base: Faults(right=Dropout(onset=t0, period=1.0, fraction=f), allow_beyond_assumptions=True),
           0.0, 1.0),
)}
# a family's fault must act for at least this long before the horizon for the search to mean anything
MIN_FAULTY_TIME = 1.0  # s

BREAKDOWN_SOLVER = Solver(rtol=1e-8, atol=1e-10, output_dt=0.01, max_steps=300_000)


@dataclass
class Search:
    """State of one bisection: ``ok`` the most severe level survived, ``bad`` the mildest failed."""

    controller: str
    family: Family
    ok: float
    bad: float | None
    status_bad: str = ""
    message_bad: str = ""
    runs: int = 0
    status_ok: str = SUCCESS

    @property
    def gap(self) -> float:
        if self.bad is None:
            return 0.0
        if self.family.log:
            return abs(math.log(self.bad / self.ok)) if self.ok > 0 and self.bad > 0 else math.inf
        return abs(self.bad - self.ok)


def breakdown_scenario(base: Scenario, controller: str, faults: Faults) -> Scenario:
    """``base`` under ``controller`` (its gains kept) with ``faults``, on the breakdown solver."""
    return dataclasses.replace(base, name=f"breakdown-{base.name}", faults=faults, solver=BREAKDOWN_SOLVER,
                               controller=dataclasses.replace(base.controller, law=controller))


def breakdown_onset(scenario: Scenario, onset: float | None = None) -> float:
    """The onset of the searched faults: ``onset``, else the scenario's first fault, else a
    third of the horizon; :class:`ConfigError` unless it leaves MIN_FAULTY_TIME of faulty run."""
    if onset is None:
        start = first_fault_start(scenario.faults.right, scenario.faults.left)
        onset = start if start is not None and start > 0.0 else scenario.horizon / 3.0
    if not 0.0 <= onset <= scenario.horizon - MIN_FAULTY_TIME:
        raise ConfigError(f"`--onset`: expected a fault onset in [0, horizon - {MIN_FAULTY_TIME:g} s] = "
                          f"[0, {scenario.horizon - MIN_FAULTY_TIME:g}] s, got {onset:g} s (a fault that "
                          "starts at or after the horizon cannot break anything; raise --horizon)")
    return float(onset)


def breakdown(controllers: Iterable[str] = COMPARED, families: Iterable[str] | None = None, *,
              iterations: int = 10, horizon: float | None = None, scenario: Scenario | None = None,
              onset: float | None = None, engine: str | None = None, workers: int | None = None,
              progress: Callable[[str], None] | None = None) -> list[Search]:
    """Bisect, for every controller and fault family, the most severe level survived on
    ``scenario`` (default: the paper's, 60 s), its faults replaced by the family's from
    ``onset`` (:func:`breakdown_onset`; 20 s on the paper scenario). All searches advance
    together, one batch of simulations per iteration. A run counts as survived only with
    status ``success``; a step-budget exhaustion counts as not survived (its status is recorded)."""
    from .scenarios import paper_scenario

    base = paper_scenario() if scenario is None else scenario
    if horizon is not None:
        base = dataclasses.replace(base, horizon=float(horizon))
    t0 = breakdown_onset(base, onset)
    fams = [FAMILIES[f] for f in (families or FAMILIES)]
    searches = [Search(c, f, ok=f.mild, bad=f.severe) for c in controllers for f in fams]

    def run(levels: list[tuple[Search, float]]) -> list[SimulationResult]:
        scns = [breakdown_scenario(base, s.controller, s.family.faults(level, t0, base.faults)) for s, level in levels]
        return simulate_many(scns, engine=engine, workers=workers)

    # the end points: the mild level must survive, the severe one may
    ends = [(s, s.family.mild) for s in searches] + [(s, s.family.severe) for s in searches]
    results = run(ends)
    n = len(searches)
    for i, s in enumerate(searches):
        s.runs += 2
        mild, severe = results[i], results[n + i]
        if not mild.success:
            s.bad, s.ok, s.status_ok = s.family.mild, math.nan, mild.status
            s.status_bad, s.message_bad = mild.status, mild.message
        elif severe.success:
            s.ok, s.bad = s.family.severe, None
        else:
            s.status_bad, s.message_bad = severe.status, severe.message
    for it in range(iterations):
        active = [s for s in searches if s.bad is not None and not math.isnan(s.ok)]
        if not active:
            break
        mids = [(s, s.family.midpoint(s.ok, s.bad)) for s in active]  # type: ignore[arg-type]
        if progress:
            progress(f"iteration {it + 1}/{iterations}: {len(mids)} runs")
        for (s, level), r in zip(mids, run(mids)):
            s.runs += 1
            if r.success:
                s.ok = level
            else:
                s.bad, s.status_bad, s.message_bad = level, r.status, r.message
    return searches


def breakdown_table(searches: Sequence[Search]) -> list[dict[str, Any]]:
    """One row per (controller, family) search, JSON-ready."""
    rows = []
    for s in searches:
        rows.append({"controller": s.controller, "family": s.family.name, "description": s.family.description,
                     "unit": s.family.unit, "survived": None if math.isnan(s.ok) else s.ok,
                     "failed": s.bad, "failure_status": s.status_bad or None,
                     "failure_message": s.message_bad or None, "runs": s.runs,
                     "survives_whole_range": s.bad is None})
    return rows


def breakdown_markdown(rows: Sequence[dict[str, Any]]) -> str:
    controllers = list(dict.fromkeys(r["controller"] for r in rows))
    families = list(dict.fromkeys(r["family"] for r in rows))
    cell = {(r["controller"], r["family"]): r for r in rows}

    def fmt(r: dict[str, Any] | None) -> str:
        if r is None:
            return "–"
        if r["survived"] is None:
            return f"fails at mild {r['failed']:.4g}"
        if r["survives_whole_range"]:
            return f"≥ {r['survived']:.4g} (whole range)"
        return f"{r['survived']:.4g} (fails {r['failed']:.4g}: {r['failure_status']})"

    desc = {r["family"]: (r["description"], r["unit"]) for r in rows}
    lines = ["| family | " + " | ".join(controllers) + " |", "|---|" + "---|" * len(controllers)]
    for f in families:
        unit = f" ({desc[f][1]})" if desc[f][1] else ""
        lines.append(f"| {f}{unit} | " + " | ".join(fmt(cell.get((c, f))) for c in controllers) + " |")
    lines.append("")
    lines += [f"- `{f}`: {desc[f][0]}" for f in families]
    return "\n".join(lines) + "\n"


def breakdown_figure(rows: Sequence[dict[str, Any]]):
    """One panel per family: the most severe level survived by each controller (bars) and the
    mildest level failed (markers)."""
    from matplotlib.figure import Figure

    families = list(dict.fromkeys(r["family"] for r in rows))
    controllers = list(dict.fromkeys(r["controller"] for r in rows))
    ncols = min(4, len(families))
    nrows = int(math.ceil(len(families) / ncols))
    fig = Figure(figsize=(3.2 * ncols, 2.8 * nrows))
    axes = fig.subplots(nrows, ncols, squeeze=False)
    for ax, fam in zip(axes.flat, families):
        f = FAMILIES[fam]
        for i, c in enumerate(controllers):
            r = next((r for r in rows if r["family"] == fam and r["controller"] == c), None)
            if r is None:
                continue
            if r["survived"] is not None:
                ax.bar(i, r["survived"], color=f"C{i}", alpha=0.8)
            if r["failed"] is not None:
                ax.plot([i], [r["failed"]], "kx")
        ax.set_xticks(range(len(controllers)), [c.replace("_", "\n") for c in controllers], fontsize=7)
        if f.log:
            ax.set_yscale("log")
        ax.set_title(fam + (f" ({f.unit})" if f.unit else ""), fontsize=9)
    for ax in list(axes.flat)[len(families):]:
        ax.set_visible(False)
    fig.suptitle("most severe level survived (bar), mildest failed (x)", fontsize=10)
    fig.tight_layout()
    return fig


# ------------------------------------------------------------------ losing strong controllability
# A compact platform with its mass near the axle centre: a radius of gyration of 0.15 m on a
# 0.75 m half axle, the centre of mass 5 cm ahead of it, light wheels. Then
# I = m_c d^2 + 2 m_w b^2 + I_c + 2 I_m is far below m b^2, the off-diagonal term of M,
# c (m b^2 - I), is 70 % of the diagonal one, and BP + (BP)^T (B = M^-1) is indefinite as
# soon as p_2 / p_1 drops below about 0.2.
NSC_ROBOT = RobotParams(b=0.75, d=0.05, r=0.15, m_c=30.0, m_w=0.5, I_c=30.0 * 0.15**2, I_w=0.5 * 0.5 * 0.15**2,
                        I_m=0.25 * 0.5 * 0.15**2)


def nsc_faults() -> Faults:
    """Left wheel: 0.15 + 0.1 sin(0.5 t) from t = 20 s (p_2 in [0.05, 0.25]); right wheel: a ramp
    to 0.8 over [30, 35] s. Inside Assumption 1 (p_min = 0.05, |p_dot| <= 0.05 between onsets)."""
    return Faults(right=Ramp(onset=30.0, duration=5.0, level=0.8),
                  left=Sinusoid(onset=20.0, offset=0.15, amplitude=0.1, omega=0.5))


def not_strongly_controllable(controller: str | Controller = "mixed_gain", horizon: float = 60.0) -> Scenario:
    """The paper's task on a low-yaw-inertia robot whose faulty plant loses strong
    controllability (BP + (BP)^T indefinite) for part of the run (Remark 1)."""
    return Scenario(name="not-strongly-controllable", horizon=horizon, robot=NSC_ROBOT, faults=nsc_faults(),
                    controller=get_controller(controller), initial=InitialState())


def compare_controllers(preset: Callable[..., Scenario], controllers: Iterable[str] = COMPARED, *,
                        engine: str | None = None, horizon: float = 60.0) -> dict[str, dict[str, Any]]:
    """Summaries of one preset under each controller (the strong-controllability comparison)."""
    from .metrics import summarize

    names = list(controllers)
    results = simulate_many([preset(c, horizon=horizon) for c in names], engine=engine)
    out = {}
    for name, r in zip(names, results):
        m = summarize(r)
        out[name] = {
            "status": m["status"], "message": m["message"], "t_end": m["t_end"],
            "fraction_not_strongly_controllable": m["fraction_not_strongly_controllable"],
            "min_controllability_margin": m["min_controllability_margin"],
            "max_ratios": [m["max_e_over_k"], m["max_z2_over_k2"], m["max_z3_over_k3"], m["max_z4_over_k4"]],
            "u_peak": [float(np.max(np.abs(r["u1"]))), float(np.max(np.abs(r["u2"])))] if len(r.t) else None,
            "tau_peak": [float(np.max(np.abs(r["tau1"]))), float(np.max(np.abs(r["tau2"])))] if len(r.t) else None,
        }
    return out

