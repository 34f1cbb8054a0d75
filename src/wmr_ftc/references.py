"""Reference trajectories (x_d, y_d)(t) with analytic first derivatives (Assumption 2).

Evaluated by :func:`wmr_ftc.laws.reference`; these classes are the data.
"""

from __future__ import annotations

import math
from dataclasses import dataclass
from typing import Literal, Union

import numpy as np

from . import laws
from ._validate import finite, positive


class _Reference:
    def encode(self) -> np.ndarray:  # pragma: no cover - overridden
        raise NotImplementedError

    def __call__(self, t: float) -> tuple[float, float, float, float]:
        """(x_d, y_d, x_d_dot, y_d_dot) at t (m, m, m/s, m/s)."""
        params = np.zeros(laws.N_PARAMS)
        params[laws.REF0: laws.REF0 + laws.REF_SIZE] = self.encode()
        return tuple(float(v) for v in laws.reference(params, float(t)))  # type: ignore[return-value]


@dataclass(frozen=True)
class Circle(_Reference):
    """c + R (cos(omega t + phase), sin(omega t + phase)); the paper's: R = 5, omega = 0.1, phase = pi/4."""
    radius: float = 5.0
    omega: float = 0.1
    phase: float = math.pi / 4
    center_x: float = 0.0
    center_y: float = 0.0
    kind: Literal["circle"] = "circle"

    def __post_init__(self) -> None:
        positive("reference.radius", self.radius)
        for name in ("omega", "phase", "center_x", "center_y"):
            finite(f"reference.{name}", getattr(self, name))

    def encode(self) -> np.ndarray:
        return np.array([laws.REF_CIRCLE, self.center_x, self.center_y, self.radius, self.omega, self.phase, 0.0])


@dataclass(frozen=True)
class FigureEight(_Reference):
    """Lemniscate of Gerono: c + (a sin s, a sin s cos s), s = omega t + phase."""
    amplitude: float = 5.0
    omega: float = 0.1
    phase: float = 0.0
    center_x: float = 0.0
    center_y: float = 0.0
    kind: Literal["figure_eight"] = "figure_eight"

    def __post_init__(self) -> None:
        positive("reference.amplitude", self.amplitude)
        for name in ("omega", "phase", "center_x", "center_y"):
            finite(f"reference.{name}", getattr(self, name))

    def encode(self) -> np.ndarray:
        return np.array([laws.REF_FIGURE_EIGHT, self.center_x, self.center_y, self.amplitude, self.omega,
                         self.phase, 0.0])


@dataclass(frozen=True)
class Line(_Reference):
    """(x0 + vx t, y0 + vy t)."""
    x0: float = 0.0
    y0: float = 0.0
    vx: float = 0.5
    vy: float = 0.0
    kind: Literal["line"] = "line"

    def __post_init__(self) -> None:
        for name in ("x0", "y0", "vx", "vy"):
            finite(f"reference.{name}", getattr(self, name))

    def encode(self) -> np.ndarray:
        return np.array([laws.REF_LINE, self.x0, self.y0, self.vx, self.vy, 0.0, 0.0])


Reference = Union[Circle, FigureEight, Line]
