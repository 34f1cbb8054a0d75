"""Replay one stored run of a campaign and check that it gives the stored row again."""

from __future__ import annotations

import math
from dataclasses import dataclass
from pathlib import Path
from typing import Any

from ..errors import ConfigError, elide
from ..simulation import simulate
from .spec import sample_run
from .store import RUNS_DIR, read_verified, chunk_name, resume_command, stored_spec
from .worker import STATUS_ERROR, error_message, not_simulated, scenario_or_row, result_row


# ----------------------------------------------------------------------------- replay
REPLAY_RTOL = 1e-3
REPLAY_ATOL = 1e-6
# metrics of the engine, not of the run
_REPLAY_SKIP = {"wall_time_s", "nfev", "engine", "message", "chunk"}
# ... and of the sampling: a store's rows sample the accepted steps, a replay its output grid
_REPLAY_SKIP_SUFFIX = "_samples"


@dataclass
class ReplayReport:
    run: int
    controller: str
    scenario: Any
    result: Any
    stored: dict[str, Any]
    replayed: dict[str, Any]
    mismatches: list[tuple[str, Any, Any]]
    compared: int

    @property
    def matches(self) -> bool:
        return not self.mismatches


def replay(out: str | Path, run: int, controller: str, *, engine: str = "reference",
           rtol: float = REPLAY_RTOL, atol: float = REPLAY_ATOL) -> ReplayReport:
    """Re-simulate one stored run as a single scenario and compare its metrics with the store's."""
    import pyarrow.compute as pc

    out = Path(out)
    spec = stored_spec(out)
    if controller not in spec.controller_names:
        raise ConfigError(f"`controller`: expected one of {', '.join(spec.controller_names)}, got {controller!r}")
    if isinstance(run, bool) or not isinstance(run, int) or not 0 <= run < spec.runs:
        raise ConfigError(f"`run`: no run {run!r} for controller {controller} in {out} (runs 0..{spec.runs - 1})")
    chunk = run // spec.chunk_size
    path = out / RUNS_DIR / chunk_name(chunk)
    if not path.exists():
        raise ConfigError(f"`run`: run {run} is not in {out} yet (its chunk {path.name} is missing); "
                          "resume the campaign")
    try:
        table = read_verified(path)
        table = table.filter(pc.and_(pc.equal(table["run"], run), pc.equal(table["controller"], controller)))
    except Exception as exc:  # noqa: BLE001 - any failure to read is damage
        raise ConfigError(f"`{elide(str(path))}`: unreadable chunk ({exc.__class__.__name__}: "
                          f"{elide(str(exc), 100)}); resume the campaign to quarantine and re-run it: "
                          f"{resume_command(out)}") from None
    if table.num_rows != 1:
        raise ConfigError(f"`run`: no run {run} for controller {controller} in {out} ({path.name} holds "
                          f"{table.num_rows} such rows)")
    stored = {k: v[0] for k, v in table.to_pydict().items()}
    values = sample_run(spec, run)
    replayed: dict[str, Any] = {"run": run, "controller": controller, "law": stored["law"], "chunk": chunk,
                                "grid_point": stored["grid_point"]}
    replayed.update({f"sample.{k}": v for k, v in values.items()})
    scenario = scenario_or_row(spec, run, values, controller, replayed)
    result = None
    if scenario is not None:
        try:
            result = simulate(scenario, engine=engine)
        except Exception as exc:  # noqa: BLE001 - recorded as the campaign records it
            not_simulated(replayed, STATUS_ERROR, error_message(exc))
        else:
            replayed.update(result_row(result))
    mismatches = []
    compared = 0
    for key, old in stored.items():
        if key in _REPLAY_SKIP or key.endswith(_REPLAY_SKIP_SUFFIX):
            continue
        new = replayed.get(key)
        compared += 1
        if not _close(old, new, key, rtol, atol):
            mismatches.append((key, old, new))
    return ReplayReport(run, controller, scenario, result, stored, replayed, mismatches, compared)


def _close(old: Any, new: Any, key: str, rtol: float, atol: float) -> bool:
    if isinstance(old, float) and isinstance(new, (int, float)) and not isinstance(new, bool):
        if math.isnan(old) and math.isnan(new):
            return True
        if key.endswith("violation_time"):
            return abs(old - new) <= max(1e-3, rtol * abs(old))
        return math.isclose(old, new, rel_tol=rtol, abs_tol=atol)
    if old is None and isinstance(new, float) and math.isnan(new):
        return True
    return old == new
