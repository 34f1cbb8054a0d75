"""Every named scenario (``paper``, ``figure-eight``, ``not-strongly-controllable``) and
:func:`load_scenario`, which takes a preset name or a scenario file.
"""

from __future__ import annotations

from pathlib import Path
from typing import Any, Callable

from . import controllers, disturbances, faults, references
from ._io import read_input_text
from .controllers import Controller, get_controller
from .errors import ConfigError, closest
from .faults import Ramp, Sinusoid, paper_faults
from .plant import RobotParams
from .scenario import Faults, InitialState, Scenario, Solver
from .scenario_format import scenario_from_text


def paper_scenario(controller: str | Controller = "mixed_gain", horizon: float = 60.0) -> Scenario:
    """Section 5 of Zhang & Chai: a circle, faults on both wheels from 20 s and 40 s.

    Circle of radius 5 at 0.1 rad/s, faults h1 (t >= 20 s) and h2 (t >= 40 s), k = 0.98 e^-0.3t + 0.02, k2 = 0.8 e^-0.3t + 0.1, k3 = k4 = 9.5 e^-0.3t + 0.5,
    lambda1 = lambda2 = 5, lambda3 = 10, x(0) = (4.1355, 3.9355, 0.7584, 0, 0).
    """
    ctrl = controllers.get_controller(controller)
    right, left = paper_faults()
    return Scenario(name="paper", horizon=horizon, faults=Faults(right=right, left=left),
                    controller=ctrl, initial=InitialState(), solver=Solver())


def figure_eight_scenario(controller: str | Controller = "mixed_gain", horizon: float = 60.0) -> Scenario:
    """A harder check: a figure-eight, a ramp fault on the right wheel, a sinusoidal disturbance."""
    ctrl = controllers.get_controller(controller)
    return Scenario(
        name="figure-eight", horizon=horizon,
        faults=Faults(right=faults.Ramp(onset=15.0, duration=10.0, level=0.35),
                      left=faults.Step(onset=35.0, level=0.5)),
        disturbance=disturbances.SinusoidDisturbance(amplitude_right=0.2, amplitude_left=-0.15, omega=0.7),
        reference=references.FigureEight(amplitude=5.0, omega=0.1, center_x=0.0, center_y=0.0),
        initial=InitialState(x=0.3, y=-0.4, theta=2.0), controller=ctrl)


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


def not_strongly_controllable_scenario(controller: str | Controller = "mixed_gain", horizon: float = 60.0) -> Scenario:
    """The paper's task on a low-yaw-inertia robot whose faulty plant loses strong
    controllability (BP + (BP)^T indefinite) for part of the run (Remark 1)."""
    return Scenario(name="not-strongly-controllable", horizon=horizon, robot=NSC_ROBOT, faults=nsc_faults(),
                    controller=get_controller(controller), initial=InitialState())


PRESETS: dict[str, Callable[..., Scenario]] = {
    "paper": paper_scenario,
    "figure-eight": figure_eight_scenario,
    "not-strongly-controllable": not_strongly_controllable_scenario,
}


def get_preset(name: str, **kwargs: Any) -> Scenario:
    """A preset scenario by name (see :data:`PRESETS`)."""
    if name not in PRESETS:
        raise ConfigError(f"`scenario`: expected one of {sorted(PRESETS)}, got {name!r}{closest(name, PRESETS)}")
    return PRESETS[name](**kwargs)


def load_scenario(path: str | Path) -> Scenario:
    """Load a scenario file (TOML, or JSON for a name ending in ``.json``), or a preset by
    name (``"paper"``)."""
    path_str = str(path)
    if path_str in PRESETS and not Path(path_str).exists():
        return get_preset(path_str)
    text = read_input_text(path, "scenario file")
    return scenario_from_text(text, source=path_str)


