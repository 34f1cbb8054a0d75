"""Faults beyond Theorem 1's assumptions and the breakdown search: per law and fault family,
the most severe level that still keeps every envelope (bisection), as a table and a figure.
"""

from __future__ import annotations

import dataclasses
import math
from dataclasses import dataclass
from typing import Any, Callable, Iterable, Sequence

from ..controllers import COMPARED
from ..errors import ConfigError
from ..faults import Bias, Dropout, Sinusoid, Step, Stuck, first_fault_start, paper_faults
from ..presets import paper_scenario
from ..results import SimulationResult, Status
from ..scenario import Faults, Scenario, Solver
from .theorem import simulate_many


# ------------------------------------------------------------------ faults beyond the assumptions
def beyond_assumption_faults() -> dict[str, Faults]:
    """One instance of each fault class outside Theorem 1's hypotheses, on the paper's timeline
    (the right wheel fails at t = 20 s unless stated)."""
    right, left = paper_faults()
    return {
        "total_loss": Faults(right=Step(onset=20.0, level=0.0), allow_beyond_assumptions=True),
        "stuck": Faults(right=Stuck(onset=20.0, torque=0.5), allow_beyond_assumptions=True),
        "bias": Faults(right=Bias(onset=20.0, torque=2.0, level=1.0), left=left, allow_beyond_assumptions=True),
        "dropout": Faults(right=Dropout(onset=20.0, period=1.0, fraction=0.3), allow_beyond_assumptions=True),
        "saturation": Faults(right=right, left=left, tau_max=1.0),
        "reversed": Faults(right=Step(onset=20.0, level=-1.0), allow_beyond_assumptions=True),
        "fast_varying": Faults(right=Sinusoid(onset=20.0, offset=0.5, amplitude=0.4, omega=50.0), left=left),
    }


# ------------------------------------------------------------------ breakdown analysis
@dataclass(frozen=True)
class Family:
    """A fault family with a scalar severity: ``faults(level, onset, base)`` builds the faults
    from the severity, the onset (s) and the scenario's own faults ``base``; ``mild`` is a
    level survived, ``severe`` the most severe level searched; ``log`` bisects in log scale;
    ``unit`` is the level's unit; ``needs_onset`` is False for a family that acts from t = 0
    (the saturation acts on the scenario's own faults)."""

    name: str
    description: str
    faults: Callable[[float, float, Faults], Faults]
    mild: float
    severe: float
    log: bool = False
    unit: str = ""
    needs_onset: bool = True

    def midpoint(self, a: float, b: float) -> float:
        return math.sqrt(a * b) if self.log else 0.5 * (a + b)


FAMILIES: dict[str, Family] = {f.name: f for f in (
    Family("p_one_wheel", "smallest constant p on the right wheel from the onset (left healthy)",
           lambda p, t0, base: Faults(right=Step(onset=t0, level=p), allow_beyond_assumptions=True), 1.0, -1.0),
    Family("p_both_wheels", "smallest constant p on both wheels from the onset",
           lambda p, t0, base: Faults(right=Step(onset=t0, level=p), left=Step(onset=t0, level=p),
                                      allow_beyond_assumptions=True), 1.0, -1.0),
    Family("bias", "largest additive torque bias on the right wheel from the onset (p = 1)",
           lambda b, t0, base: Faults(right=Bias(onset=t0, torque=b), allow_beyond_assumptions=True),
           0.01, 1e4, True, "N·m"),
    Family("stuck", "largest constant torque of a stuck right wheel from the onset",
           lambda b, t0, base: Faults(right=Stuck(onset=t0, torque=b), allow_beyond_assumptions=True),
           1e-4, 1e3, True, "N·m"),
    Family("tau_max", "smallest saturation |tau| <= tau_max with the scenario's own faults",
           lambda m, t0, base: dataclasses.replace(base, tau_max=m), 1e3, 1e-3, True, "N·m", needs_onset=False),
    Family("p_dot", "largest frequency of p = 0.5 + 0.4 sin(w t) on the right wheel from the onset "
           "(left wheel: the scenario's)",
           lambda w, t0, base: Faults(right=Sinusoid(onset=t0, offset=0.5, amplitude=0.4, omega=w), left=base.left,
                                      allow_beyond_assumptions=base.allow_beyond_assumptions),
           0.1, 1e3, True, "rad/s"),
    Family("dropout", "longest dropout fraction of each 1 s period on the right wheel from the onset",
           lambda f, t0, base: Faults(right=Dropout(onset=t0, period=1.0, fraction=f), allow_beyond_assumptions=True),
           0.0, 1.0),
)}
# a family's fault must act for at least this long before the horizon for the search to mean anything
MIN_FAULTY_TIME = 1.0  # s

BREAKDOWN_SOLVER = Solver(rtol=1e-8, atol=1e-10, output_dt=0.01, max_steps=300_000)


@dataclass
class Search:
    """State of one bisection: ``ok`` the most severe level survived, ``bad`` the mildest failed."""

    controller: str
    family: Family
    ok: float
    bad: float | None
    status_bad: str = ""
    message_bad: str = ""
    runs: int = 0
    status_ok: str = Status.SUCCESS

    @property
    def gap(self) -> float:
        if self.bad is None:
            return 0.0
        if self.family.log:
            return abs(math.log(self.bad / self.ok)) if self.ok > 0 and self.bad > 0 else math.inf
        return abs(self.bad - self.ok)


def breakdown_scenario(base: Scenario, controller: str, faults: Faults) -> Scenario:
    """``base`` under ``controller`` (the scenario's own controller where it is its law; another
    law with its lambda gains and none of a user law's own) with ``faults``, on the breakdown solver."""
    ctrl = base.controller if controller == base.controller.law else \
        dataclasses.replace(base.controller, law=controller, gains=None, initial_state=None, policy_file=None)
    return dataclasses.replace(base, name=f"breakdown-{base.name}", faults=faults, solver=BREAKDOWN_SOLVER,
                               controller=ctrl)


def breakdown_onset(scenario: Scenario, onset: float | None = None) -> float:
    """The onset of the searched faults: ``onset``, else the scenario's first fault, else a
    third of the horizon; :class:`ConfigError` unless it leaves MIN_FAULTY_TIME of faulty run."""
    if onset is None:
        start = first_fault_start(scenario.faults.right, scenario.faults.left)
        onset = start if start is not None and start > 0.0 else scenario.horizon / 3.0
    if not 0.0 <= onset <= scenario.horizon - MIN_FAULTY_TIME:
        raise ConfigError(f"`--onset`: expected a fault onset in [0, horizon - {MIN_FAULTY_TIME:g} s] = "
                          f"[0, {scenario.horizon - MIN_FAULTY_TIME:g}] s, got {onset:g} s (a fault that "
                          "starts at or after the horizon cannot break anything; raise --horizon)")
    return float(onset)


def breakdown(controllers: Iterable[str] = COMPARED, families: Iterable[str] | None = None, *,
              iterations: int = 10, horizon: float | None = None, scenario: Scenario | None = None,
              onset: float | None = None, engine: str | None = None, workers: int | None = None,
              progress: Callable[[str], None] | None = None) -> list[Search]:
    """Bisect, for every controller and fault family, the most severe level survived on
    ``scenario`` (default: the paper's, 60 s), its faults replaced by the family's from
    ``onset`` (:func:`breakdown_onset`; 20 s on the paper scenario). All searches advance
    together, one batch of simulations per iteration. A run counts as survived only with
    status ``success``; a step-budget exhaustion counts as not survived (its status is recorded)."""
    base = paper_scenario() if scenario is None else scenario
    if horizon is not None:
        base = dataclasses.replace(base, horizon=float(horizon))
    t0 = breakdown_onset(base, onset)
    fams = [FAMILIES[f] for f in (families or FAMILIES)]
    searches = [Search(c, f, ok=f.mild, bad=f.severe) for c in controllers for f in fams]

    def run(levels: list[tuple[Search, float]]) -> list[SimulationResult]:
        scns = [breakdown_scenario(base, s.controller, s.family.faults(level, t0, base.faults)) for s, level in levels]
        return simulate_many(scns, engine=engine, workers=workers)

    # the end points: the mild level must survive, the severe one may
    ends = [(s, s.family.mild) for s in searches] + [(s, s.family.severe) for s in searches]
    results = run(ends)
    n = len(searches)
    for i, s in enumerate(searches):
        s.runs += 2
        mild, severe = results[i], results[n + i]
        if not mild.success:
            s.bad, s.ok, s.status_ok = s.family.mild, math.nan, mild.status
            s.status_bad, s.message_bad = mild.status, mild.message
        elif severe.success:
            s.ok, s.bad = s.family.severe, None
        else:
            s.status_bad, s.message_bad = severe.status, severe.message
    for it in range(iterations):
        active = [s for s in searches if s.bad is not None and not math.isnan(s.ok)]
        if not active:
            break
        mids = [(s, s.family.midpoint(s.ok, s.bad)) for s in active]  # type: ignore[arg-type]
        if progress:
            progress(f"iteration {it + 1}/{iterations}: {len(mids)} runs")
        for (s, level), r in zip(mids, run(mids)):
            s.runs += 1
            if r.success:
                s.ok = level
            else:
                s.bad, s.status_bad, s.message_bad = level, r.status, r.message
    return searches


def breakdown_table(searches: Sequence[Search]) -> list[dict[str, Any]]:
    """One row per (controller, family) search, JSON-ready."""
    rows = []
    for s in searches:
        rows.append({"controller": s.controller, "family": s.family.name, "description": s.family.description,
                     "unit": s.family.unit, "survived": None if math.isnan(s.ok) else s.ok,
                     "failed": s.bad, "failure_status": s.status_bad or None,
                     "failure_message": s.message_bad or None, "runs": s.runs,
                     "survives_whole_range": s.bad is None})
    return rows


def breakdown_markdown(rows: Sequence[dict[str, Any]]) -> str:
    controllers = list(dict.fromkeys(r["controller"] for r in rows))
    families = list(dict.fromkeys(r["family"] for r in rows))
    cell = {(r["controller"], r["family"]): r for r in rows}

    def fmt(r: dict[str, Any] | None) -> str:
        if r is None:
            return "–"
        if r["survived"] is None:
            return f"fails at mild {r['failed']:.4g}"
        if r["survives_whole_range"]:
            return f"≥ {r['survived']:.4g} (whole range)"
        return f"{r['survived']:.4g} (fails {r['failed']:.4g}: {r['failure_status']})"

    desc = {r["family"]: (r["description"], r["unit"]) for r in rows}
    lines = ["| family | " + " | ".join(controllers) + " |", "|---|" + "---|" * len(controllers)]
    for f in families:
        unit = f" ({desc[f][1]})" if desc[f][1] else ""
        lines.append(f"| {f}{unit} | " + " | ".join(fmt(cell.get((c, f))) for c in controllers) + " |")
    lines.append("")
    lines += [f"- `{f}`: {desc[f][0]}" for f in families]
    return "\n".join(lines) + "\n"


def breakdown_figure(rows: Sequence[dict[str, Any]]):
    """One panel per family: the most severe level survived by each controller (bars) and the
    mildest level failed (markers)."""
    from matplotlib.figure import Figure

    families = list(dict.fromkeys(r["family"] for r in rows))
    controllers = list(dict.fromkeys(r["controller"] for r in rows))
    ncols = min(4, len(families))
    nrows = int(math.ceil(len(families) / ncols))
    fig = Figure(figsize=(3.2 * ncols, 2.8 * nrows))
    axes = fig.subplots(nrows, ncols, squeeze=False)
    for ax, fam in zip(axes.flat, families):
        f = FAMILIES[fam]
        for i, c in enumerate(controllers):
            r = next((r for r in rows if r["family"] == fam and r["controller"] == c), None)
            if r is None:
                continue
            if r["survived"] is not None:
                ax.bar(i, r["survived"], color=f"C{i}", alpha=0.8)
            if r["failed"] is not None:
                ax.plot([i], [r["failed"]], "kx")
        ax.set_xticks(range(len(controllers)), [c.replace("_", "\n") for c in controllers], fontsize=7)
        if f.log:
            ax.set_yscale("log")
        ax.set_title(fam + (f" ({f.unit})" if f.unit else ""), fontsize=9)
    for ax in list(axes.flat)[len(families):]:
        ax.set_visible(False)
    fig.suptitle("most severe level survived (bar), mildest failed (x)", fontsize=10)
    fig.tight_layout()
    return fig
