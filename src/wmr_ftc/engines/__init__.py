"""Engines integrate the closed loop of :mod:`wmr_ftc.laws`; they decide how, never what.

``ENGINES`` maps a name to an :class:`Engine`; :func:`wmr_ftc.simulate` accepts a name or any
callable that keeps the contract below (scipy's ``METHODS`` registry, which also takes a class).
"""

from __future__ import annotations

from typing import Protocol

from ..results import SimulationResult
from ..scenario import Scenario
from . import compiled, reference


class Engine(Protocol):
    """The contract of an engine: ``run(scenario, *, rtol, atol, method) -> SimulationResult``.

    1. **It receives** a validated :class:`~wmr_ftc.Scenario` with no ``sampled`` section (the
       sampled-data loop has one integrator of its own, :mod:`wmr_ftc.engines.sampled`), and
       ``rtol``, ``atol`` already checked by the caller (:func:`wmr_ftc.simulate` and
       :func:`wmr_ftc.simulate_batch` check them once, with
       :func:`wmr_ftc.scenario.check_tolerances`); ``method`` is engine-specific, ``None`` or
       ``"auto"`` meaning the engine's default.
    2. **It integrates the mathematics of** :mod:`wmr_ftc.laws` **and nothing else**: the
       closed-loop right-hand side, the margins and the signals are those functions (a user
       law through :func:`wmr_ftc.user_laws.law_slot`). An engine never writes an equation.
       The state it integrates is :func:`wmr_ftc.user_laws.initial_vector`'s, the plant's five
       entries then a law's own state (if it has one), with one error control over all of
       them; a policy (:func:`wmr_ftc.user_laws.policy`) is the sampled loop's alone and a
       continuous engine refuses it (``law_slot`` raises ``UnsupportedByEngine``).
    3. **Known discontinuities are breakpoints**: it integrates each segment between
       ``0``, ``scenario.breakpoints()`` and ``scenario.horizon`` on its own, restarting the
       step control at each edge.
    4. **It stops** at the horizon, at the first sign change of a constraint margin
       (:func:`wmr_ftc.laws.constraint_margins`, eqs (6), (11), (18)), when the step size
       collapses, or when ``scenario.solver.max_steps`` is spent; it names why with a
       :class:`wmr_ftc.engines._outcome.Stop` code and hands that with the last accepted state
       to :func:`wmr_ftc.engines._outcome.decide`, the one rule that sets the status. Two
       engines therefore classify the same run the same way.
    5. **It returns** a :class:`~wmr_ftc.results.SimulationResult` built by
       :func:`wmr_ftc.results.build_result` on ``scenario.output_times()`` up to where the run
       ended, with ``status`` one of :class:`~wmr_ftc.results.Status`, a message, the
       violation time and constraint where one was crossed, and a provenance naming the engine,
       the method, ``rtol``, ``atol`` and the evaluation and step counts.
    6. **It never** raises for a numerical failure (that is a status: an exception is only for
       a scenario or method the engine cannot run, :class:`~wmr_ftc.errors.UnsupportedByEngine`),
       never returns a NaN or inf as data (the samples past the last finite one are cut), never
       mutates the scenario, and keeps no state between calls: the same arguments give the same
       numbers bit for bit, in any thread.
    """

    def __call__(self, scenario: Scenario, *, rtol: float, atol: float,
                 method: str | None = None) -> SimulationResult: ...


# numba compiles lazily (wmr_ftc._jit): importing the compiled engine compiles nothing
ENGINES: dict[str, Engine] = {"reference": reference.run, "compiled": compiled.run}
