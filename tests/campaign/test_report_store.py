"""Campaign reports of a real store (wmr_ftc.campaign.report): statistics, report.md, sweeps
and heat maps."""

from __future__ import annotations

import numpy as np
import pytest


pytest.importorskip("distributed")
pytest.importorskip("pyarrow")

from wmr_ftc.campaign import store as campaign_store  # noqa: E402
from wmr_ftc.campaign.spec import sample_run, spec_from_toml
from wmr_ftc.campaign.store import read_store
from wmr_ftc.campaign.analysis import store_columns, analyse, bootstrap_median_ci, wilson_interval
from wmr_ftc.campaign.figures import heatmap_figure, heatmap_grid, sweep_line_figure
from wmr_ftc.campaign.report import write_report
from wmr_ftc.cli import main  # noqa: E402


def test_statistics():
    lo, hi = wilson_interval(10, 10)
    assert hi == 1.0 and lo == pytest.approx(0.7225, abs=1e-4)
    lo, hi = wilson_interval(5, 10)
    assert (lo, hi) == (pytest.approx(0.2366, abs=1e-4), pytest.approx(0.7634, abs=1e-4))
    d = np.arange(-5.0, 30.0)
    a, b = bootstrap_median_ci(d)
    assert a < np.median(d) < b and (a, b) == bootstrap_median_ci(d)


def test_report_writes_markdown_and_figures(baseline):
    out, _ = baseline
    report = write_report(out)
    text = (out / "report.md").read_text()
    for heading in ("## Envelopes held", "## Paired differences", "## Worst runs", "## Figures"):
        assert heading in text
    assert "wmr-ftc campaign replay" in text and r"peak \|u\|" in text
    assert [f.name for f in report.figures] == ["histograms.png"]
    # the numbers are the store's
    table = read_store(out).to_pylist()
    by = {(r["run"], r["controller"]): r for r in table}
    for h in report.held:
        mine = [r for r in table if r["controller"] == h.controller]
        assert h.held == sum(r["status"] == "success" for r in mine) and h.started == len(mine) == 6
        assert f"| {h.controller} | {h.held} / {h.started} |" in text
        margins = [r["envelope_margin"] for r in mine]
        assert h.min_margin == pytest.approx(min(margins)) and h.median_margin == pytest.approx(np.median(margins))
    assert len(report.paired) == 4
    for p in report.paired:
        both = [r for r in range(6) if by[(r, p.a)]["status"] == by[(r, p.b)]["status"] == "success"]
        d = [by[(r, p.a)][p.metric] - by[(r, p.b)][p.metric] for r in both]
        assert p.n == len(both) and (p.n == 0 or p.median_diff == pytest.approx(np.median(d)))
    for name, worst in report.worst.items():
        margins = sorted((by[(r, name)]["status"] == "success", by[(r, name)]["envelope_margin"]) for r in range(6))
        assert [(w["status"] == "success", w["margin"]) for w in worst] == margins[:5]


def test_sweep_report_has_heat_maps(tmp_path):
    """An uneven numeric grid x a boolean grid, end to end through the command line."""
    spec_path = tmp_path / "sweep.toml"
    spec_path.write_text("""
[campaign]
base = "paper"
controllers = ["mixed_gain", "fixed_gain"]
chunk_size = 4
trajectory_dt = 0.5
[overrides]
horizon = 4.0
"faults.right" = { kind = "step", onset = 1.0, level = 0.5 }
[sample."faults.right.level"]
dist = "grid"
values = [0.1, 0.5, 1.0]
[sample."faults.allow_beyond_assumptions"]
dist = "grid"
values = [false, true]
""")
    out = tmp_path / "s"
    assert main(["campaign", "run", str(spec_path), "--out", str(out), "--workers", "1", "--quiet"]) == 0
    assert main(["campaign", "report", str(out)]) == 0
    names = {p.name for p in out.iterdir()}
    assert {"report.md", "histograms.png", "heatmap_margin.png", "heatmap_tau_peak.png", "trajectories"} <= names
    import pyarrow.parquet as pq

    traj = pq.read_table(out / "trajectories" / "chunk-000000.parquet")
    assert set(traj["controller"].to_pylist()) == {"mixed_gain", "fixed_gain"}
    assert np.allclose(np.unique(traj["t"].to_numpy()), np.arange(0.0, 4.01, 0.5))
    assert analyse(out).held[0].started == 6
    # each cell holds the run at its grid values
    spec = campaign_store.stored_spec(out)
    cols = store_columns(read_store(out))
    grid, _ = heatmap_grid(cols, spec, "fixed_gain", "tau_peak", "max")
    for level_i, level in enumerate((0.1, 0.5, 1.0)):
        for allow_j, allow in enumerate((False, True)):
            at = ((cols["controller"] == "fixed_gain") & (cols["sample.faults.right.level"] == level)
                  & (cols["sample.faults.allow_beyond_assumptions"] == allow))
            assert at.sum() == 1 and grid[level_i, allow_j] == cols["tau_peak"][at][0]


GRID_SPEC = """
[campaign]
base = "paper"
controllers = ["mixed_gain", "variable_gain"]
repeats = 2
[sample."faults.right.offset"]
dist = "grid"
values = [0.15, 0.2, 0.8]
[sample."solver.method"]
dist = "grid"
values = ["auto", "RK45", "LSODA", "BDF"]
"""


def synthetic_columns(spec, value_of) -> dict:
    """Store columns of ``spec`` (every run and controller) with made-up metrics:
    ``value_of(controller, samples)`` is the envelope margin, its negative the peak torque."""
    rows = []
    for run in range(spec.runs):
        samples = sample_run(spec, run)
        for ctrl in spec.controller_names:
            v = value_of(ctrl, samples) + 0.01 * (run // spec.grid_points)   # the repeats differ
            rows.append({"run": run, "controller": ctrl, "grid_point": run % spec.grid_points,
                         "status": "envelope_violation" if v < 0 else "success", "envelope_margin": v,
                         "tau_peak": -v, **{f"sample.{k}": x for k, x in samples.items()}})
    import pyarrow as pa

    return store_columns(pa.Table.from_pylist(rows))


def test_heat_map_cells_sit_at_their_grid_values_uneven_and_strings():
    spec = spec_from_toml(GRID_SPEC)
    offsets, methods = [0.15, 0.2, 0.8], ["auto", "RK45", "LSODA", "BDF"]

    def value_of(ctrl, samples):
        return 10 * samples["faults.right.offset"] + methods.index(samples["solver.method"]) \
            - (9.0 if ctrl == "variable_gain" and samples["solver.method"] == "BDF" else 0.0)

    cols = synthetic_columns(spec, value_of)
    for ctrl in spec.controller_names:
        grid, violated = heatmap_grid(cols, spec, ctrl, "envelope_margin", "min")
        expected = np.array([[value_of(ctrl, {"faults.right.offset": o, "solver.method": m}) for m in methods]
                             for o in offsets])
        assert np.allclose(grid, expected)             # min over the repeats: the first
        assert (violated == (expected < 0)).all()
        worst_tau, _ = heatmap_grid(cols, spec, ctrl, "tau_peak", "max")
        assert np.allclose(worst_tau, -expected)
    fig = heatmap_figure(cols, spec.controller_names, spec, "envelope_margin", "margin", "min")
    for ax, ctrl in zip(fig.axes, spec.controller_names):
        image = ax.images[0]
        # cell (i, j) is drawn centred on index position (i, j), labelled with the grid values
        assert image.get_extent() == [-0.5, 2.5, -0.5, 3.5]
        assert np.allclose(np.asarray(image.get_array()), heatmap_grid(cols, spec, ctrl, "envelope_margin",
                                                                       "min")[0].T)
        assert list(ax.get_xticks()) == [0, 1, 2] and [t.get_text() for t in ax.get_xticklabels()] == \
            ["0.15", "0.2", "0.8"]
        assert list(ax.get_yticks()) == [0, 1, 2, 3] and [t.get_text() for t in ax.get_yticklabels()] == methods
        marks = sorted((float(line.get_xdata()[0]), float(line.get_ydata()[0])) for line in ax.lines)
        assert marks == ([(0.0, 3.0), (1.0, 3.0)] if ctrl == "variable_gain" else [])   # offsets 0.15, 0.2 x BDF


def test_sweep_line_of_a_string_grid():
    spec = spec_from_toml(GRID_SPEC.replace('[sample."faults.right.offset"]\ndist = "grid"\n'
                                            'values = [0.15, 0.2, 0.8]\n', ""))
    methods = ["auto", "RK45", "LSODA", "BDF"]
    cols = synthetic_columns(spec, lambda ctrl, s: methods.index(s["solver.method"]) + (ctrl == "mixed_gain"))
    fig = sweep_line_figure(cols, spec.controller_names, spec)
    margin_ax, tau_ax = fig.axes
    for ax, sign in ((margin_ax, 1), (tau_ax, -1)):
        assert [t.get_text() for t in ax.get_xticklabels()] == methods
        for line, ctrl in zip(ax.lines, spec.controller_names):
            assert list(line.get_xdata()) == [0, 1, 2, 3]
            # min margin and max peak torque over the repeats: the first repeat's
            assert np.allclose(line.get_ydata(), [sign * (i + (ctrl == "mixed_gain")) for i in range(4)])
