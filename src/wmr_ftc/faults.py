"""Actuator effectiveness profiles p_i(t) of eq (2), one per wheel, and Assumption 1.

Each profile is frozen data that encodes itself into the per-wheel actuator block of the
flat parameter vector; its value is computed by :func:`wmr_ftc.laws.effectiveness`, the
one implementation every engine uses. ``breakpoints()`` lists the times where p jumps or
its derivative does, so the engines integrate up to them, never across.
"""

from __future__ import annotations

import math
from dataclasses import dataclass
from typing import Literal, Union

import numpy as np

from . import laws
from ._validate import finite, in_range, non_negative, positive
from .errors import field_error

# Assumption 1 is checked on this grid (per second) in addition to the analytic bound.
_ASSUMPTION_GRID_PER_S = 200


@dataclass(frozen=True)
class Assumption1Report:
    """How a profile stands against Assumption 1: p_min <= p(t) <= 1, |p_dot| < p_bar.

    ``p_min`` and ``p_dot_max`` are over [0, horizon] (``p_dot_max`` between the
    breakpoints); ``jumps`` are the times of discontinuities of p, where p_dot is a Dirac
    impulse (the paper's own profiles have one at the fault onset).
    """

    p_min: float
    p_max: float
    p_dot_max: float
    jumps: tuple[float, ...]

    @property
    def holds(self) -> bool:
        """True when 0 < p_min and p_max <= 1 (p_dot bounded between the jumps)."""
        return self.p_min > 0.0 and self.p_max <= 1.0 + 1e-12


class _Profile:
    """Shared behaviour: evaluation through laws.effectiveness, Assumption 1 check."""

    def encode(self) -> np.ndarray:  # pragma: no cover - overridden
        raise NotImplementedError

    def breakpoints(self) -> tuple[float, ...]:
        return ()

    def _params(self) -> np.ndarray:
        params = np.zeros(laws.N_PARAMS)
        params[laws.FAULT0: laws.FAULT0 + laws.FAULT_WIDTH] = self.encode()
        return params

    def value(self, t: float) -> float:
        """p(t) (dimensionless)."""
        return float(laws.effectiveness(self._params(), 0, float(t)))

    def values(self, t: np.ndarray) -> np.ndarray:
        params = self._params()
        return np.array([laws.effectiveness(params, 0, float(ti)) for ti in np.asarray(t, dtype=float)])

    def assumption1(self, horizon: float) -> Assumption1Report:
        """Measure p_min, p_max and the bound of |p_dot| over [0, horizon] (Assumption 1)."""
        params = self._params()
        grid = np.linspace(0.0, horizon, max(2, int(horizon * _ASSUMPTION_GRID_PER_S) + 1))
        grid = np.union1d(grid, [b for b in self.breakpoints() if 0.0 <= b <= horizon])
        p = np.array([laws.effectiveness(params, 0, float(t)) for t in grid])
        rate = np.array([abs(laws.effectiveness_rate(params, 0, float(t))) for t in grid])
        jumps = tuple(b for b in self.breakpoints()
                      if 0.0 <= b <= horizon
                      and abs(laws.effectiveness(params, 0, b) - laws.effectiveness(params, 0, b - 1e-9)) > 1e-6)
        return Assumption1Report(float(p.min()), float(p.max()), float(rate.max()), jumps)


def _row(onset: float = 0.0, pre: float = 1.0, level: float = 1.0, amplitude: float = 0.0,
         omega: float = 0.0, phase: float = 0.0, ramp: float = 0.0, bias: float = 0.0,
         drop_period: float = 0.0, drop_fraction: float = 0.0) -> np.ndarray:
    row = np.zeros(laws.FAULT_WIDTH)
    row[laws.F_ONSET] = onset
    row[laws.F_PRE] = pre
    row[laws.F_LEVEL] = level
    row[laws.F_AMP] = amplitude
    row[laws.F_OMEGA] = omega
    row[laws.F_PHASE] = phase
    row[laws.F_RAMP] = ramp
    row[laws.F_BIAS] = bias
    row[laws.F_TAU_MAX] = math.inf
    row[laws.F_DROP_PERIOD] = drop_period
    row[laws.F_DROP_FRACTION] = drop_fraction
    return row


@dataclass(frozen=True)
class Healthy(_Profile):
    """p(t) = 1: a healthy actuator."""
    kind: Literal["healthy"] = "healthy"

    def encode(self) -> np.ndarray:
        return _row()


@dataclass(frozen=True)
class Constant(_Profile):
    """p(t) = level for all t."""
    level: float = 1.0
    kind: Literal["constant"] = "constant"

    def __post_init__(self) -> None:
        finite("level", self.level)

    def encode(self) -> np.ndarray:
        return _row(onset=0.0, pre=self.level, level=self.level)


@dataclass(frozen=True)
class Step(_Profile):
    """Abrupt partial loss: p = before for t < onset, then level."""
    onset: float = 0.0
    level: float = 1.0
    before: float = 1.0
    kind: Literal["step"] = "step"

    def __post_init__(self) -> None:
        non_negative("onset", self.onset)
        finite("level", self.level)
        finite("before", self.before)

    def encode(self) -> np.ndarray:
        return _row(onset=self.onset, pre=self.before, level=self.level)

    def breakpoints(self) -> tuple[float, ...]:
        return (self.onset,)


@dataclass(frozen=True)
class Ramp(_Profile):
    """Gradual loss: p goes linearly from ``before`` to ``level`` over [onset, onset + duration]."""
    onset: float = 0.0
    duration: float = 1.0
    level: float = 1.0
    before: float = 1.0
    kind: Literal["ramp"] = "ramp"

    def __post_init__(self) -> None:
        non_negative("onset", self.onset)
        positive("duration", self.duration)
        finite("level", self.level)
        finite("before", self.before)

    def encode(self) -> np.ndarray:
        return _row(onset=self.onset, pre=self.before, level=self.level, ramp=self.duration)

    def breakpoints(self) -> tuple[float, ...]:
        return (self.onset, self.onset + self.duration)


@dataclass(frozen=True)
class Sinusoid(_Profile):
    """p = before for t < onset, then offset + amplitude sin(omega t + phase).

    The paper's Section 5 profiles are ``Sinusoid(onset=20, offset=0.3, amplitude=0.1,
    omega=1)`` (right wheel) and ``Sinusoid(onset=40, offset=0.4, amplitude=0.1,
    omega=0.5, phase=-pi/2)`` (left wheel: 0.4 - 0.1 cos(0.5 t)).
    """
    offset: float = 1.0
    amplitude: float = 0.0
    omega: float = 1.0
    phase: float = 0.0
    onset: float = 0.0
    before: float = 1.0
    kind: Literal["sinusoid"] = "sinusoid"

    def __post_init__(self) -> None:
        for name in ("offset", "amplitude", "omega", "phase", "before"):
            finite(name, getattr(self, name))
        non_negative("onset", self.onset)

    def encode(self) -> np.ndarray:
        return _row(onset=self.onset, pre=self.before, level=self.offset, amplitude=self.amplitude,
                    omega=self.omega, phase=self.phase)

    def breakpoints(self) -> tuple[float, ...]:
        return (self.onset,) if self.onset > 0.0 else ()


@dataclass(frozen=True)
class Stuck(_Profile):
    """Beyond Assumption 1: after onset the wheel ignores u and delivers a constant torque."""
    onset: float = 0.0
    torque: float = 0.0
    kind: Literal["stuck"] = "stuck"

    def __post_init__(self) -> None:
        non_negative("onset", self.onset)
        finite("torque", self.torque)

    def encode(self) -> np.ndarray:
        return _row(onset=self.onset, level=0.0, bias=self.torque)

    def breakpoints(self) -> tuple[float, ...]:
        return (self.onset,)


@dataclass(frozen=True)
class Bias(_Profile):
    """Beyond the paper's fault model: after onset tau = level u + torque (additive bias)."""
    onset: float = 0.0
    torque: float = 0.0
    level: float = 1.0
    kind: Literal["bias"] = "bias"

    def __post_init__(self) -> None:
        non_negative("onset", self.onset)
        finite("torque", self.torque)
        finite("level", self.level)

    def encode(self) -> np.ndarray:
        return _row(onset=self.onset, level=self.level, bias=self.torque)

    def breakpoints(self) -> tuple[float, ...]:
        return (self.onset,)


@dataclass(frozen=True)
class Dropout(_Profile):
    """Beyond Assumption 1: after onset, p = 0 for the last ``fraction`` of every ``period``."""
    onset: float = 0.0
    period: float = 1.0
    fraction: float = 0.5
    level: float = 1.0
    kind: Literal["dropout"] = "dropout"

    def __post_init__(self) -> None:
        non_negative("onset", self.onset)
        positive("period", self.period)
        in_range("fraction", self.fraction, 0.0, 1.0)
        finite("level", self.level)

    def encode(self) -> np.ndarray:
        return _row(onset=self.onset, level=self.level, drop_period=self.period, drop_fraction=self.fraction)

    def breakpoints(self, horizon: float = 0.0) -> tuple[float, ...]:
        points = [self.onset]
        if horizon > self.onset:
            n = int(math.ceil((horizon - self.onset) / self.period))
            for i in range(n + 1):
                start = self.onset + i * self.period
                points += [start, start + (1.0 - self.fraction) * self.period]
        return tuple(sorted(set(p for p in points if p <= max(horizon, self.onset))))


FaultProfile = Union[Healthy, Constant, Step, Ramp, Sinusoid, Stuck, Bias, Dropout]
FAULT_KINDS: dict[str, type] = {cls.__dataclass_fields__["kind"].default: cls  # type: ignore[attr-defined]
                                for cls in (Healthy, Constant, Step, Ramp, Sinusoid, Stuck, Bias, Dropout)}


def profile_breakpoints(profile: FaultProfile, horizon: float) -> tuple[float, ...]:
    """Breakpoints of a profile within (0, horizon)."""
    points = profile.breakpoints(horizon) if isinstance(profile, Dropout) else profile.breakpoints()
    return tuple(p for p in points if 0.0 < p < horizon)


def fault_start(profile: FaultProfile) -> float | None:
    """When the actuator first departs from healthy (p = 1, no bias): 0 for a profile that is
    faulty from the start (``before`` != 1, a constant level != 1), its onset otherwise, None
    for a healthy actuator. Studies use it to refuse a horizon that ends before any fault."""
    if isinstance(profile, Healthy):
        return None
    if isinstance(profile, Constant):
        return None if profile.level == 1.0 else 0.0
    if getattr(profile, "before", 1.0) != 1.0:
        return 0.0
    return float(profile.onset)


def first_fault_start(*profiles: FaultProfile) -> float | None:
    """The earliest :func:`fault_start` of the given profiles (None when all are healthy)."""
    starts = [s for s in (fault_start(p) for p in profiles) if s is not None]
    return min(starts) if starts else None


def paper_faults() -> tuple[Sinusoid, Sinusoid]:
    """The actuator faults h1, h2 of Section 5 (right wheel, left wheel)."""
    return (Sinusoid(onset=20.0, offset=0.3, amplitude=0.1, omega=1.0),
            Sinusoid(onset=40.0, offset=0.4, amplitude=0.1, omega=0.5, phase=-math.pi / 2))


def check_level(field: str, profile: FaultProfile) -> None:
    """Raise unless the profile stays in (0, 1] (the paper's PLOE fault model, eq 2)."""
    if isinstance(profile, (Stuck, Bias, Dropout)):
        return
    levels = {"level": getattr(profile, "level", None), "before": getattr(profile, "before", None)}
    if isinstance(profile, Sinusoid):
        levels = {"offset - |amplitude|": profile.offset - abs(profile.amplitude),
                  "offset + |amplitude|": profile.offset + abs(profile.amplitude),
                  "before": profile.before}
    for name, value in levels.items():
        if value is not None and not (0.0 < value <= 1.0):
            raise field_error(f"{field}.{name}" if " " not in name else field, "p in (0, 1] (Assumption 1)",
                              value, hint=f"{name} = {value}; set `faults.allow_beyond_assumptions = true` "
                                          "to simulate faults outside the paper's model")
