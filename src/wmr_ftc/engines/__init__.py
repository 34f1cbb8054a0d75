"""Engines integrate the closed loop of :mod:`wmr_ftc.laws`; they decide how, never what.

``ENGINES`` maps a name to a callable ``run(scenario, *, rtol, atol, method) ->
SimulationResult``; :func:`wmr_ftc.simulate` accepts a name or such a callable.
"""

from __future__ import annotations

from typing import Callable

from ..results import SimulationResult
from . import compiled, reference

EngineRun = Callable[..., SimulationResult]

# numba compiles lazily (wmr_ftc._jit): importing the compiled engine compiles nothing
ENGINES: dict[str, EngineRun] = {"reference": reference.run, "compiled": compiled.run}
