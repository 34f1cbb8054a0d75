"""The one entry point for a single run."""

from __future__ import annotations

import math

from ._io import available_memory_bytes
from .engines import ENGINES, EngineRun
from .errors import ConfigError, closest, SimulationError
from .results import SimulationResult
from .scenario import Scenario, check_tolerances

# peak memory of a run per output sample (t, 5 states, 28 signals kept, plus the engines'
# temporaries): measured 309 B (compiled) and 387 B (reference) on 20,000 samples
BYTES_PER_OUTPUT_SAMPLE = 400
# a run may use at most this fraction of the memory available when it starts
MEMORY_FRACTION = 0.8


def estimate_memory(scenario: Scenario) -> int:
    """Bytes a run of ``scenario`` needs at its peak (the output grid dominates)."""
    if scenario.sampled is not None:
        period = scenario.sampled.period
        substeps = max(1, math.ceil(period / scenario.sampled.max_step - 1e-9))
        rows = math.ceil(scenario.horizon / period - 1e-9) * substeps + 1
    else:
        rows = math.floor(scenario.horizon / scenario.solver.output_dt + 1e-9) + 2
    return int(rows * BYTES_PER_OUTPUT_SAMPLE)


def check_memory(scenario: Scenario) -> None:
    """Refuse, before it starts, a run that would need more than MEMORY_FRACTION of the
    memory available (ConfigError naming `horizon` and `solver.output_dt`)."""
    need = estimate_memory(scenario)
    available = available_memory_bytes()
    if available is not None and need > MEMORY_FRACTION * available:
        step = (f"`sampled.max_step` = {scenario.sampled.max_step:g} s" if scenario.sampled is not None
                else f"`solver.output_dt` = {scenario.solver.output_dt:g} s")
        raise ConfigError(f"`horizon`: a run of {scenario.horizon:g} s at {step} needs about "
                          f"{need / 1e9:.3g} GB, more than {MEMORY_FRACTION:.0%} of the {available / 1e9:.3g} GB "
                          f"of memory available; raise {step.split(' = ')[0]} or shorten `horizon`")


def simulate(scenario: Scenario, *, engine: str | EngineRun = "reference", rtol: float | None = None,
             atol: float | None = None, method: str | None = None, throw: bool = False) -> SimulationResult:
    """Simulate one scenario.

    Parameters
    ----------
    scenario : Scenario
    engine : ``"reference"`` (scipy solve_ivp), ``"compiled"`` (numba), or an engine callable.
        A scenario with a ``sampled`` section runs under sampled-data control
        (:func:`wmr_ftc.sampled.simulate_sampled`) whichever engine is named.
    rtol, atol : override ``scenario.solver.rtol`` / ``atol`` (defaults 1e-8, 1e-10; within
        [1e-14, 1e-3] and [1e-20, 1e-3], :func:`wmr_ftc.scenario.check_tolerances`).

    A run whose output would not fit in the memory available is refused before it starts
    (:func:`check_memory`, ConfigError).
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

        check_memory(scenario)
        return simulate_sampled(scenario, scenario.sampled, throw=throw)
    solver = scenario.solver
    rtol, atol = check_tolerances(solver.rtol if rtol is None else rtol, solver.atol if atol is None else atol, "")
    check_memory(scenario)
    result = run(scenario, rtol=rtol, atol=atol, method=solver.method if method is None else method)
    if throw and not result.success:
        raise SimulationError(f"{result.status}: {result.message}")
    return result
