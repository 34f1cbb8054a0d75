"""wmr-ftc: fault-tolerant prescribed-performance trajectory tracking of differentially
driven wheeled mobile robots (Zhang & Chai's mixed-gain decoupled PPC and its rivals)."""

from __future__ import annotations

from ._version import package_version
from .controllers import COMPARED, Controller, get_controller
from .disturbances import BandLimitedNoise, ConstantDisturbance, NoDisturbance, SinusoidDisturbance
from .envelopes import Envelope, Envelopes
from .errors import (CampaignInterrupted, ConfigError, EnvironmentFailure, InfeasibleInitialState, SimulationError,
                     UnsupportedByEngine)
from .faults import Bias, Constant, Dropout, Healthy, Ramp, Sinusoid, Step, Stuck, paper_faults
from .plant import RobotParams
from .presets import load_scenario, paper_scenario
from .realtime import RealTimeController
from .references import Circle, FigureEight, Line
from .results import SimulationResult
from .scenario import Faults, InitialState, SampledData, Scenario, Solver
from .scenario_format import scenario_from_toml, scenario_to_toml
from .simulation import simulate, simulate_batch

__version__ = package_version()

__all__ = [
    "COMPARED", "Controller", "get_controller",
    "BandLimitedNoise", "ConstantDisturbance", "NoDisturbance", "SinusoidDisturbance",
    "Envelope", "Envelopes",
    "CampaignInterrupted", "ConfigError", "EnvironmentFailure", "InfeasibleInitialState", "SimulationError",
    "UnsupportedByEngine",
    "Bias", "Constant", "Dropout", "Healthy", "Ramp", "Sinusoid", "Step", "Stuck", "paper_faults",
    "RobotParams", "RealTimeController", "Circle", "FigureEight", "Line",
    "SimulationResult", "Faults", "InitialState", "SampledData", "Scenario", "Solver",
    "load_scenario", "paper_scenario", "scenario_from_toml", "scenario_to_toml", "simulate", "simulate_batch",
]
