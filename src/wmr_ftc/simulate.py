"""The one entry point for a single run."""

from __future__ import annotations

from .engines import ENGINES, EngineRun
from .errors import ConfigError, closest, SimulationError
from .results import SimulationResult
from .scenario import Scenario


def simulate(scenario: Scenario, *, engine: str | EngineRun = "reference", rtol: float | None = None,
             atol: float | None = None, method: str | None = None, throw: bool = False) -> SimulationResult:
    """Simulate one scenario.

    Parameters
    ----------
    scenario : Scenario
    engine : ``"reference"`` (scipy solve_ivp), ``"compiled"`` (numba), or an engine callable.
        A scenario with a ``sampled`` section runs under sampled-data control
        (:func:`wmr_ftc.sampled.simulate_sampled`) whichever engine is named.
    rtol, atol : override ``scenario.solver.rtol`` / ``atol`` (defaults 1e-8, 1e-10).
    method : override ``scenario.solver.method`` (engine-specific).
    throw : raise :class:`~wmr_ftc.errors.SimulationError` if the run did not succeed,
        instead of returning the result with its ``status``.
    """
    if not isinstance(scenario, Scenario):
        raise ConfigError(f"`scenario`: expected a wmr_ftc.Scenario, got {type(scenario).__name__}")
    run = ENGINES.get(engine) if isinstance(engine, str) else engine
    if run is None:
        raise ConfigError(f"`engine`: expected one of {sorted(ENGINES)} or an engine callable, got {engine!r}"
                          + closest(engine, ENGINES))
    if scenario.sampled is not None:
        # sampled-data control has one integrator of its own (exact ZOH intervals, RK4
        # sub-steps): the same for either engine name
        from .sampled import simulate_sampled

        return simulate_sampled(scenario, scenario.sampled, throw=throw)
    solver = scenario.solver
    result = run(scenario, rtol=solver.rtol if rtol is None else rtol, atol=solver.atol if atol is None else atol,
                 method=solver.method if method is None else method)
    if throw and not result.success:
        raise SimulationError(f"{result.status}: {result.message}")
    return result
