"""wmr-ftc: fault-tolerant prescribed-performance trajectory tracking of differentially
driven wheeled mobile robots (Zhang & Chai's mixed-gain decoupled PPC and its rivals).

The public names below are imported on first use (PEP 562 ``__getattr__``): ``import
wmr_ftc`` itself imports nothing heavy, so that the ``wmr-ftc`` command (:mod:`wmr_ftc.cli`)
runs its own code, and handles Ctrl-C, before numba, scipy and numpy are loaded.
``from wmr_ftc import simulate`` and ``wmr_ftc.simulate`` work as with eager imports.
"""

from __future__ import annotations

import importlib
from typing import TYPE_CHECKING, Any

from ._version import package_version

if TYPE_CHECKING:  # the same names for type checkers and the API docs; at run time, _EXPORTS
    from .controllers import COMPARED, Controller, get_controller
    from .disturbances import BandLimitedNoise, ConstantDisturbance, NoDisturbance, SinusoidDisturbance
    from .envelopes import Envelope, Envelopes
    from .errors import (CampaignInterrupted, ConfigError, EnvironmentFailure, InfeasibleInitialState,
                         SimulationError, UnsupportedByEngine)
    from .faults import Bias, Constant, Dropout, Healthy, Ramp, Sinusoid, Step, Stuck, paper_faults
    from .plant import RobotParams
    from .presets import load_scenario, paper_scenario
    from .realtime import RealTimeController
    from .references import Circle, FigureEight, Line
    from .results import SimulationResult
    from .scenario import Faults, InitialState, SampledData, Scenario, Solver
    from .scenario_format import scenario_from_toml, scenario_to_toml
    from .simulation import simulate, simulate_batch

# the module of each public name (tests/test_package.py checks it against the block above)
_EXPORTS = {
    **dict.fromkeys(("COMPARED", "Controller", "get_controller"), "controllers"),
    **dict.fromkeys(("BandLimitedNoise", "ConstantDisturbance", "NoDisturbance", "SinusoidDisturbance"),
                    "disturbances"),
    **dict.fromkeys(("Envelope", "Envelopes"), "envelopes"),
    **dict.fromkeys(("CampaignInterrupted", "ConfigError", "EnvironmentFailure", "InfeasibleInitialState",
                     "SimulationError", "UnsupportedByEngine"), "errors"),
    **dict.fromkeys(("Bias", "Constant", "Dropout", "Healthy", "Ramp", "Sinusoid", "Step", "Stuck", "paper_faults"),
                    "faults"),
    "RobotParams": "plant",
    **dict.fromkeys(("load_scenario", "paper_scenario"), "presets"),
    "RealTimeController": "realtime",
    **dict.fromkeys(("Circle", "FigureEight", "Line"), "references"),
    "SimulationResult": "results",
    **dict.fromkeys(("Faults", "InitialState", "SampledData", "Scenario", "Solver"), "scenario"),
    **dict.fromkeys(("scenario_from_toml", "scenario_to_toml"), "scenario_format"),
    **dict.fromkeys(("simulate", "simulate_batch"), "simulation"),
}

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


def __getattr__(name: str) -> Any:
    """A public name, imported from its module on first use and then kept here."""
    if name == "__version__":  # the installed metadata: read on first use too
        globals()[name] = value = package_version()
        return value
    module = _EXPORTS.get(name)
    if module is None:
        raise AttributeError(f"module {__name__!r} has no attribute {name!r}")
    value = getattr(importlib.import_module(f".{module}", __name__), name)
    globals()[name] = value
    return value


def __dir__() -> list[str]:
    return sorted({*globals(), *__all__, "__version__"})
