"""Many scenarios at once, in parallel on the local cores.

The compiled engine's whole run (:func:`wmr_ftc.engines.compiled._kernel`, the signals
pass, and with ``summary=True`` the metrics accumulated inside the integrator by
:func:`wmr_ftc.engines.compiled.run_summary`) are numba functions compiled with
``nogil=True``, so plain threads run them truly in parallel; only the small Python glue
around each run (encoding, result assembly) takes the GIL. Every run is independent and
deterministic, so the numbers are bit-for-bit the same whatever ``workers`` is.
"""

from __future__ import annotations

import os
from concurrent.futures import ThreadPoolExecutor
from typing import Any, Iterable

from .engines import ENGINES, EngineRun
from .errors import ConfigError
from .results import SimulationResult
from .scenario import Scenario
from .simulate import simulate


def simulate_batch(scenarios: Iterable[Scenario], *, engine: str | EngineRun = "compiled",
                   workers: int | None = None, summary: bool = False, rtol: float | None = None,
                   atol: float | None = None, method: str | None = None,
                   whole_run: bool = False) -> list[SimulationResult] | list[dict[str, Any]]:
    """Simulate many scenarios in parallel threads; results in input order.

    Parameters
    ----------
    scenarios : iterable of Scenario
    engine : ``"compiled"`` (default; releases the GIL, so threads scale with cores),
        ``"reference"`` (runs, but holds the GIL: no speed-up) or an engine callable.
    workers : number of threads; ``None`` uses ``os.cpu_count()``, ``1`` runs in the
        calling thread.
    summary : return :func:`wmr_ftc.metrics.summarize` of each run (a JSON-ready dict)
        instead of the full :class:`SimulationResult`, so thousands of runs fit in memory.
        On the compiled engine the metrics are accumulated inside the integrator
        (:func:`wmr_ftc.engines.compiled.run_summary`: same keys, same samples, no signal
        arrays); a scenario with a ``sampled`` section, or another engine, is simulated in
        full and summarised.
    rtol, atol, method : as in :func:`wmr_ftc.simulate` (default: each scenario's solver).
    whole_run : with ``summary``, add ``"whole_run"`` to each summary: the window metrics
        of the whole run, ``window_metrics(result, 0, t_end, closed=True)``.

    Returns
    -------
    list
        One :class:`SimulationResult` (or summary dict) per scenario, in input order.
        A run that fails numerically is a result with its ``status``, never an exception.
    """
    items = list(scenarios)
    for i, scn in enumerate(items):
        if not isinstance(scn, Scenario):
            raise ConfigError(f"`scenarios[{i}]`: expected a wmr_ftc.Scenario, got {type(scn).__name__}")
    if workers is None:
        workers = os.cpu_count() or 1
    if isinstance(workers, bool) or not isinstance(workers, int) or workers < 1:
        raise ConfigError(f"`workers`: expected an integer >= 1 or None, got {workers!r}")
    summarize = window_metrics = None
    compiled_summary = None
    if summary:
        from .metrics import summarize, window_metrics

        if engine == "compiled" or engine is ENGINES["compiled"]:
            from .engines.compiled import run_summary as compiled_summary

    def one(scn: Scenario) -> Any:
        if compiled_summary is not None and scn.sampled is None:
            solver = scn.solver
            return compiled_summary(scn, rtol=solver.rtol if rtol is None else rtol,
                                    atol=solver.atol if atol is None else atol,
                                    method=solver.method if method is None else method, whole_run=whole_run)
        result = simulate(scn, engine=engine, rtol=rtol, atol=atol, method=method)
        if summarize is None:
            return result
        out = summarize(result)
        if whole_run:
            out["whole_run"] = window_metrics(result, 0.0, float(result.t[-1]) if len(result.t) else 0.0, closed=True)
        return out

    if not items:
        return []
    if workers == 1 or len(items) == 1:
        return [one(s) for s in items]
    # compile (or load from cache) in this thread first, so the workers start on machine code
    out = [one(items[0])]
    with ThreadPoolExecutor(max_workers=min(workers, len(items) - 1)) as pool:
        out.extend(pool.map(one, items[1:]))
    return out
