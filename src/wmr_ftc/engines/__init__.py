"""Engines integrate the closed loop of :mod:`wmr_ftc.laws`; they decide how, never what.

``ENGINES`` maps a name to a callable ``run(scenario, *, rtol, atol, method) ->
SimulationResult``; :func:`wmr_ftc.simulate` accepts a name or such a callable.
"""

from __future__ import annotations

from typing import Callable

from ..results import SimulationResult
from ..scenario import Scenario
from . import reference

EngineRun = Callable[..., SimulationResult]


def _compiled_run(scenario: Scenario, **kwargs) -> SimulationResult:
    from . import compiled  # imported on first use: numba compiles nothing at import of wmr_ftc

    return compiled.run(scenario, **kwargs)


ENGINES: dict[str, EngineRun] = {"reference": reference.run, "compiled": _compiled_run}
