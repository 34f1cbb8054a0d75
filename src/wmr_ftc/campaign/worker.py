"""The worker side of a campaign: one chunk of runs -> rows (and trajectories) of the store."""

from __future__ import annotations

import math
import time
from dataclasses import dataclass
from typing import Any, Mapping, Sequence

import numpy as np

from ..errors import ConfigError, InfeasibleInitialState
from ..metrics import summarize, window_metrics
from ..scenario import Scenario
from ..simulation import simulate, simulate_batch
from .spec import CampaignSpec, grid_index, run_scenario, sample_run


# scenarios per call of the batch API inside a chunk (bounds a worker's memory: a 60 s
# result at 1 ms output is ~16 MB)
SUB_BATCH = 8
STATUS_INFEASIBLE = "infeasible"    # the sampled initial state violates (7), (12) or (19)
STATUS_INVALID = "invalid"          # the sampled values make no valid scenario
STATUS_ERROR = "error"              # the engine raised (a bug): recorded, never a crash
TRAJECTORY_SIGNALS = ("x", "y", "theta", "v1", "v2", "e", "u1", "u2", "tau1", "tau2")


# ----------------------------------------------------------------------------- execution (worker side)
def _simulate_sub_batch(scenarios: Sequence[Any], engine: str, summary: bool = False) -> list[Any]:
    """Results (with ``summary``: summaries with the whole-run window, see
    :func:`wmr_ftc.simulate_batch`) in input order through the batch API (in-process: the
    campaign's parallelism is Dask's). Should the batch raise, its runs are re-run one by one
    (in full) and each exception becomes that run's entry: a crashed run is data, never a
    crashed campaign."""
    try:
        return list(simulate_batch(scenarios, engine=engine, workers=1, summary=summary, whole_run=summary))
    except Exception:  # noqa: BLE001 - find the run(s) that raised
        out: list[Any] = []
        for scn in scenarios:
            try:
                out.append(simulate(scn, engine=engine))
            except Exception as exc:  # noqa: BLE001
                out.append(exc)
        return out


def flatten_summary(summary: Mapping[str, Any]) -> dict[str, Any]:
    """metrics.summarize's nested dict as flat columns: windows become ``w{j}_...``,
    per-wheel pairs ``..._right`` / ``..._left``."""
    out: dict[str, Any] = {}

    def put(name: str, value: Any) -> None:
        if isinstance(value, (list, tuple)) and len(value) == 2:
            out[f"{name}_right"], out[f"{name}_left"] = value
        else:
            out[name] = value

    for key, value in summary.items():
        if key == "windows":
            for j, window in enumerate(value):
                for wkey, wvalue in window.items():
                    put(f"w{j}_{wkey}", wvalue)
        else:
            put(key, value)
    return out


def _combined(result: Any) -> dict[str, Any]:
    """Whole-run metrics over both wheels: the quantities the paired comparison uses."""
    if len(result.t) < 2:
        return {}
    return _combined_window(window_metrics(result, 0.0, float(result.t[-1]), closed=True))


def _combined_window(w: Mapping[str, Any]) -> dict[str, Any]:
    """:func:`_combined` from the whole run's window metrics (``{}`` without two samples)."""
    if w["u_peak"][0] is None:
        return {}
    out = {}
    for key in ("u_peak", "tau_peak", "u_rms", "u_tv_per_s", "u_energy"):
        out[f"all_{key}_right"], out[f"all_{key}_left"] = w[key]
    out["u_peak"] = max(w["u_peak"])
    out["tau_peak"] = max(w["tau_peak"])
    out["u_rms"] = math.sqrt((w["u_rms"][0] ** 2 + w["u_rms"][1] ** 2) / 2.0)
    out["u_tv_per_s"] = w["u_tv_per_s"][0] + w["u_tv_per_s"][1]
    out["u_energy"] = w["u_energy"][0] + w["u_energy"][1]
    return out


def result_row(result: Any) -> dict[str, Any]:
    """Every metric of one result as flat columns (the store's metric columns), including
    :func:`wmr_ftc.metrics.envelope_margin` (``envelope_margin``) and ``held``; a summary
    of :func:`wmr_ftc.simulate_batch` (``summary=True, whole_run=True``) gives the same row."""
    if isinstance(result, Mapping):
        summary = dict(result)
        whole = summary.pop("whole_run")
        row = flatten_summary(summary)
        row.update(_combined_window(whole))
    else:
        row = flatten_summary(summarize(result))
        row.update(_combined(result))
    row["held"] = row["status"] == "success"
    return row


def not_simulated(row: dict[str, Any], status: str, message: str) -> dict[str, Any]:
    """A row of a run that has no result (infeasible, invalid, the engine raised)."""
    row.update(status=status, message=message, envelope_margin=None, held=False)
    return row


@dataclass
class ChunkResult:
    chunk: int
    table: Any            # pyarrow.Table, one row per (run, controller)
    trajectories: Any     # pyarrow.Table or None
    wall_s: float


def scenario_or_row(spec: CampaignSpec, run: int, values: Mapping[str, Any], controller: str,
                     row: dict[str, Any]) -> Scenario | None:
    """The run's validated scenario (``row["status"] = None``: to be simulated), or None with
    ``row`` marked infeasible or invalid."""
    try:
        scenario = run_scenario(spec, run, controller, values)
    except InfeasibleInitialState as exc:
        not_simulated(row, STATUS_INFEASIBLE, str(exc))
        return None
    except ConfigError as exc:
        not_simulated(row, STATUS_INVALID, str(exc))
        return None
    row["status"] = None
    return scenario


def error_message(exc: BaseException) -> str:
    return f"{type(exc).__name__}: {exc}"


def run_chunk(spec: CampaignSpec, chunk: int) -> ChunkResult:
    """Simulate every (run, controller) of one chunk and return its rows (never raises for
    a run: infeasible, invalid and failed runs are rows with their status)."""
    import pyarrow as pa

    started = time.perf_counter()
    cases: list[dict[str, Any]] = []
    scenarios: list[Any] = []
    for run in spec.chunk_runs(chunk):
        values = sample_run(spec, run)
        point = grid_index(spec, run)
        for ctrl in spec.controllers:
            row: dict[str, Any] = {"run": run, "controller": ctrl.name, "law": ctrl.law, "chunk": chunk,
                                   "grid_point": run % spec.grid_points if point else -1}
            row.update({f"sample.{k}": v for k, v in values.items()})
            scenario = scenario_or_row(spec, run, values, ctrl.name, row)
            if scenario is not None:
                scenarios.append(scenario)
            cases.append(row)
    traj_rows: list[dict[str, Any]] = []
    to_run = [row for row in cases if row["status"] is None]   # in the order of `scenarios`
    # sub-batches: a full result holds every signal at 1 ms; summarise and drop it soon
    # without trajectories, the summary path: the metrics accumulated inside the integrator
    summary = spec.trajectory_dt <= 0
    for start in range(0, len(scenarios), SUB_BATCH):
        batch = _simulate_sub_batch(scenarios[start:start + SUB_BATCH], spec.engine, summary)
        for scn_row, result in zip(to_run[start:start + SUB_BATCH], batch, strict=True):
            if isinstance(result, Exception):
                not_simulated(scn_row, STATUS_ERROR, error_message(result))
                continue
            scn_row.update(result_row(result))
            if spec.trajectory_dt > 0 and len(result.t):
                traj_rows.append(_trajectory(result, scn_row["run"], scn_row["controller"], spec.trajectory_dt))
    table = _table(cases)
    traj = None
    if traj_rows:
        traj = pa.concat_tables([pa.table(t) for t in traj_rows])
    return ChunkResult(chunk, table, traj, time.perf_counter() - started)


def _trajectory(result: Any, run: int, controller: str, dt: float) -> dict[str, Any]:
    t = result.t
    step = max(1, int(round(dt / result.scenario.solver.output_dt)))
    idx = np.arange(0, len(t), step)
    if idx[-1] != len(t) - 1:
        idx = np.append(idx, len(t) - 1)
    out: dict[str, Any] = {"run": np.full(len(idx), run, dtype=np.int64),
                           "controller": [controller] * len(idx), "t": t[idx]}
    for name in TRAJECTORY_SIGNALS:
        out[name] = result[name][idx]
    return out


_STRING_COLUMNS = {"controller", "law", "status", "message", "violated_constraint", "direction", "engine"}


def _table(rows: list[dict[str, Any]]) -> Any:
    import pyarrow as pa

    names: list[str] = []
    for row in rows:
        for key in row:
            if key not in names:
                names.append(key)
    columns = {}
    for name in names:
        values = [row.get(name) for row in rows]
        if name in _STRING_COLUMNS:
            columns[name] = pa.array(values, type=pa.string())
        elif all(v is None for v in values):
            columns[name] = pa.array(values, type=pa.float64())
        else:
            columns[name] = pa.array(values)
    return pa.table(columns)
