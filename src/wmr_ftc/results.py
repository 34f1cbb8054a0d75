"""SimulationResult: the time series of one run, its status and its provenance.

Saved as ``.npz`` (``numpy.savez_compressed``, loaded with ``allow_pickle=False``): no
extra dependency, exact float64 round-trip, safe to open (never pickled), and the
scenario travels inside as its TOML text so the run can be replayed bit for bit.
"""

from __future__ import annotations

import json
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import numpy as np

from . import laws
from .errors import ConfigError
from .scenario import Scenario

STATE_NAMES = ("x", "y", "theta", "v1", "v2")

# Status values: a numerical outcome is data, not an exception.
SUCCESS = "success"
ENVELOPE_VIOLATION = "envelope_violation"
STEP_BUDGET = "step_budget"
INTEGRATION_FAILURE = "integration_failure"
# the step size collapsed next to an envelope without any accepted state crossing it: undecided
# in float64 (see wmr_ftc.engines._outcome); not a violation
BARRIER_STALL = "barrier_stall"
STATUSES = (SUCCESS, ENVELOPE_VIOLATION, BARRIER_STALL, STEP_BUDGET, INTEGRATION_FAILURE)


def package_version() -> str:
    from importlib.metadata import PackageNotFoundError, version

    try:
        return version("wmr-ftc")
    except PackageNotFoundError:  # pragma: no cover - running from a source tree
        return "0+unknown"


@dataclass(frozen=True)
class SimulationResult:
    """One simulated run.

    Attributes
    ----------
    t : ndarray, shape (n,), s — the output grid (up to the end of the run).
    states : ndarray, shape (n, 5) — x, y (m), theta (rad), v1, v2 (rad/s).
    signals : ndarray, shape (n, len(laws.SIGNAL_NAMES)) — every controller signal
        (eqs 4–24), p, tau and the strong-controllability margin (Remark 1).
    status : one of ``success``, ``envelope_violation``, ``barrier_stall``, ``step_budget``,
        ``integration_failure`` (the rule: :mod:`wmr_ftc.engines._outcome`).
    message : human-readable account of the outcome.
    violation_time : s, or None; violated_constraint : one of ``laws.CONSTRAINT_NAMES`` or None.
    scenario : the scenario simulated; provenance : engine, tolerances, RHS evaluations,
        steps, wall time, package version.

    ``result["e"]``, ``result["u1"]``, ``result["x"]`` … return one column by name.
    """

    t: np.ndarray
    states: np.ndarray
    signals: np.ndarray
    status: str
    message: str
    scenario: Scenario
    provenance: dict[str, Any] = field(default_factory=dict)
    violation_time: float | None = None
    violated_constraint: str | None = None

    @property
    def success(self) -> bool:
        return self.status == SUCCESS

    @property
    def names(self) -> tuple[str, ...]:
        return STATE_NAMES + laws.SIGNAL_NAMES

    def __getitem__(self, name: str) -> np.ndarray:
        if name in STATE_NAMES:
            return self.states[:, STATE_NAMES.index(name)]
        if name in laws.SIGNAL_NAMES:
            return self.signals[:, laws.SIGNAL_NAMES.index(name)]
        raise KeyError(f"`{name}`: no such signal; expected one of {', '.join(self.names)}")

    def save(self, path: str | Path) -> Path:
        """Write the result to ``path`` (.npz)."""
        from .scenarios import scenario_to_toml

        meta = {"status": self.status, "message": self.message, "violation_time": self.violation_time,
                "violated_constraint": self.violated_constraint, "provenance": self.provenance,
                "signal_names": list(laws.SIGNAL_NAMES), "state_names": list(STATE_NAMES)}
        path = Path(path)
        with open(path, "wb") as fh:
            np.savez_compressed(fh, t=self.t, states=self.states, signals=self.signals,
                                meta=np.array(json.dumps(meta)), scenario=np.array(scenario_to_toml(self.scenario)))
        return path

    @classmethod
    def load(cls, path: str | Path) -> "SimulationResult":
        """Read a result written by :meth:`save`."""
        from .scenarios import scenario_from_toml

        try:
            data = np.load(Path(path), allow_pickle=False)
        except (OSError, ValueError) as exc:
            raise ConfigError(f"`{path}`: cannot read a result file ({exc})") from None
        with data:
            if not {"t", "states", "signals", "meta", "scenario"} <= set(data.files):
                raise ConfigError(f"`{path}`: not a wmr-ftc result (expected t, states, signals, meta, scenario; "
                                  f"got {sorted(data.files)})")
            meta = json.loads(str(data["meta"]))
            if tuple(meta["signal_names"]) != laws.SIGNAL_NAMES:
                raise ConfigError(f"`{path}`: written by a version with other signals ({meta['signal_names']})")
            return cls(t=data["t"], states=data["states"], signals=data["signals"], status=meta["status"],
                       message=meta["message"], scenario=scenario_from_toml(str(data["scenario"])),
                       provenance=meta["provenance"], violation_time=meta["violation_time"],
                       violated_constraint=meta["violated_constraint"])


def build_result(scenario: Scenario, t: np.ndarray, states: np.ndarray, *, status: str, message: str,
                 provenance: dict[str, Any], violation_time: float | None = None,
                 violated_constraint: str | None = None) -> SimulationResult:
    """Assemble a result from an engine's output grid: computes every signal with
    :func:`laws.closed_loop_signals` and keeps only the prefix where all are finite,
    so no NaN or inf is ever returned as data (a non-finite sample can only be a state
    on or past an envelope, which then is reported as the violation)."""
    t = np.ascontiguousarray(t, dtype=float)
    states = np.ascontiguousarray(states, dtype=float)
    signals = laws.closed_loop_signals(scenario.encode(), t, states) if len(t) else np.empty((0, laws.N_SIGNALS))
    finite = np.isfinite(signals).all(axis=1) & np.isfinite(states).all(axis=1)
    if not finite.all():
        first_bad = int(np.argmin(finite))
        if status == SUCCESS:
            margins = laws.constraint_margins(scenario.encode(), t[first_bad], states[first_bad])
            status = ENVELOPE_VIOLATION
            violation_time = float(t[first_bad])
            violated_constraint = laws.CONSTRAINT_NAMES[int(np.nanargmin(margins))]
            message = violation_message(violated_constraint, violation_time)
        t, states, signals = t[:first_bad], states[:first_bad], signals[:first_bad]
    provenance = {"package_version": package_version(), **provenance}
    return SimulationResult(t=t, states=states, signals=signals, status=status, message=message,
                            scenario=scenario, provenance=provenance, violation_time=violation_time,
                            violated_constraint=violated_constraint)


def violation_message(constraint: str, time: float) -> str:
    return f"envelope {constraint} violated at t = {time:.6g} s"
