"""Robot parameters and the plant of eq (1) in wheel-velocity coordinates.

Default parameters are those of Fukao, Nakagawa & Adachi (IEEE T-RA 16(5), 2000): the
paper's Section 5 cites a model ([19]) whose values it does not print.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from . import laws
from ._validate import non_negative, positive
from .errors import field_error


@dataclass(frozen=True)
class RobotParams:
    """Physical parameters of a differential-drive WMR (SI units).

    Parameters
    ----------
    b : half axle length, m.            d : centre of mass ahead of the axle, m.
    r : wheel radius, m.                m_c : platform mass, kg.   m_w : wheel mass, kg.
    I_c : platform yaw inertia about the centre of mass, kg·m².
    I_w : wheel spin inertia, kg·m².    I_m : wheel inertia about a diameter, kg·m².
    friction_right, friction_left : viscous wheel friction, N·m·s/rad (default 0).
    """

    b: float = 0.75
    d: float = 0.3
    r: float = 0.15
    m_c: float = 30.0
    m_w: float = 1.0
    I_c: float = 15.625
    I_w: float = 0.005
    I_m: float = 0.0025
    friction_right: float = 0.0
    friction_left: float = 0.0

    def __post_init__(self) -> None:
        for name in ("b", "r", "m_c", "I_w"):
            positive(f"robot.{name}", getattr(self, name))
        for name in ("d", "m_w", "I_c", "I_m", "friction_right", "friction_left"):
            non_negative(f"robot.{name}", getattr(self, name))
        try:  # finite inputs can still overflow (e.g. r = 1e308): reject, never crash
            matrix = self.mass_matrix()
            ok = bool(np.isfinite(matrix).all() and np.isfinite(np.linalg.inv(matrix)).all())
        except (OverflowError, ZeroDivisionError, np.linalg.LinAlgError):
            ok = False
        if not ok:
            raise field_error("robot", "parameters whose mass matrix M and its inverse are finite",
                              {k: getattr(self, k) for k in ("b", "r", "m_c", "I_c")},
                              hint="a value is out of any physical range")

    @property
    def mass(self) -> float:
        """m = m_c + 2 m_w, kg."""
        return self.m_c + 2.0 * self.m_w

    @property
    def yaw_inertia(self) -> float:
        """I = m_c d² + 2 m_w b² + I_c + 2 I_m, kg·m²."""
        return self.m_c * self.d**2 + 2.0 * self.m_w * self.b**2 + self.I_c + 2.0 * self.I_m

    def mass_matrix(self) -> np.ndarray:
        """M, shape (2, 2), kg·m², in wheel-velocity coordinates (symmetric positive definite)."""
        c = self.r**2 / (4.0 * self.b**2)
        mb2 = self.mass * self.b**2
        inertia = self.yaw_inertia
        diag = c * (mb2 + inertia) + self.I_w
        off = c * (mb2 - inertia)
        return np.array([[diag, off], [off, diag]])

    def coriolis_coefficient(self) -> float:
        """c in C(theta_dot) = [[0, c theta_dot], [-c theta_dot, 0]], c = r² m_c d / (2 b)."""
        return self.r**2 / (2.0 * self.b) * self.m_c * self.d

    def input_matrix(self) -> np.ndarray:
        """B = M^-1 of eq (1), shape (2, 2), 1/(kg·m²)."""
        return np.linalg.inv(self.mass_matrix())

    def encode(self) -> np.ndarray:
        """The plant block of the flat parameter vector (layout in :mod:`wmr_ftc.laws`)."""
        b_matrix = self.input_matrix()
        return np.array([self.r, self.b, b_matrix[0, 0], b_matrix[0, 1], b_matrix[1, 0], b_matrix[1, 1],
                         self.coriolis_coefficient(), self.friction_right, self.friction_left])


def drift(robot: RobotParams, theta: float, v: np.ndarray) -> np.ndarray:
    """A(theta, v) of eq (1), shape (2,), rad/s²: the wheel acceleration with zero torque."""
    params = _plant_only(robot)
    return np.array(laws.wheel_dynamics(params, theta, v[0], v[1], 0.0, 0.0, 0.0, 0.0))


def input_matrix(robot: RobotParams, theta: float = 0.0, v: np.ndarray | None = None) -> np.ndarray:
    """B(theta, v) of eq (1); constant for this model (theta and v are accepted for the API)."""
    return robot.input_matrix()


def controllability_matrix(b_matrix: np.ndarray, p: np.ndarray) -> np.ndarray:
    """BP + (BP)^T of Remark 1, shape (2, 2)."""
    bp = np.asarray(b_matrix, dtype=float) @ np.diag(np.asarray(p, dtype=float))
    return bp + bp.T


def strong_controllability_margin(b_matrix: np.ndarray, p: np.ndarray) -> float:
    """Smallest eigenvalue of BP + (BP)^T (Remark 1): > 0 iff strongly controllable."""
    b = np.asarray(b_matrix, dtype=float)
    return float(laws.strong_controllability_margin(b[0, 0], b[0, 1], b[1, 0], b[1, 1], float(p[0]), float(p[1])))


def _plant_only(robot: RobotParams) -> np.ndarray:
    params = np.zeros(laws.N_PARAMS)
    params[: laws.PLANT_SIZE] = robot.encode()
    return params
