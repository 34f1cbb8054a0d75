"""Campaign and stress figures a reader of a control paper expects: histograms in a grid
with log axes for long-tailed metrics and a legend on each panel, heat maps with full
colour-bar labels and units, the rate plot covering the failures; scipy's statistics."""

from __future__ import annotations

import numpy as np
import pytest

pytest.importorskip("pyarrow")
import pyarrow as pa  # noqa: E402

from wmr_ftc.campaign.analysis import HIST_METRICS, store_columns, bootstrap_median_ci, wilson_interval
from wmr_ftc.campaign.figures import heatmap_figure, histogram_figure, long_tailed


def synthetic(n: int = 40) -> dict:
    rng = np.random.default_rng(3)
    rows = []
    for run in range(n):
        for ctrl in ("mixed_gain", "fixed_gain"):
            rows.append({"run": run, "controller": ctrl, "status": "success", "grid_point": run % 6,
                         "u_peak": float(rng.lognormal(0.0, 2.0)),        # long-tailed
                         "tau_peak": float(rng.lognormal(0.5, 1.5)), "u_rms": float(rng.uniform(1, 2)),
                         "u_tv_per_s": float(rng.uniform(10, 20)), "envelope_margin": float(rng.uniform(0.1, 0.9)),
                         "sample.faults.right.level": [0.2, 0.5, 0.9][run % 6 // 2],
                         "sample.initial.theta": [0.7, 0.8][run % 2]})
    return store_columns(pa.Table.from_pylist(rows))


def test_histograms_grid_log_axes_and_legends():
    cols = synthetic()
    fig = histogram_figure(cols, ["mixed_gain", "fixed_gain"])
    visible = [ax for ax in fig.axes if ax.get_visible()]
    assert len(visible) == len(HIST_METRICS) == 5
    positions = {(round(ax.get_position().x0, 3), round(ax.get_position().y0, 3)) for ax in visible}
    assert len({y for _, y in positions}) == 2                     # a grid of two rows, not one strip
    w, h = fig.get_size_inches()
    assert w / h < 3
    for ax, (column, _label, _unit) in zip(visible, HIST_METRICS):
        assert [t.get_text() for t in ax.get_legend().get_texts()] == ["mixed_gain", "fixed_gain"]
        expected = "log" if long_tailed(cols[column]) else "linear"
        assert ax.get_xscale() == expected
    assert visible[0].get_xscale() == "log" and visible[2].get_xscale() == "linear"   # u_peak, u_rms


def test_long_tailed():
    assert long_tailed(np.array([1.0, 1.1, 0.9, 50.0]))
    assert not long_tailed(np.array([1.0, 2.0, 3.0]))
    assert not long_tailed(np.array([-1.0, 1.0, 100.0]))               # not positive


def test_heat_map_labels_have_units_and_fit(tmp_path):
    from wmr_ftc.campaign.spec import spec_from_toml

    spec = spec_from_toml("""
[campaign]
base = "paper"
controllers = ["mixed_gain", "fixed_gain"]
[overrides]
"faults.right" = { kind = "step", onset = 1.0, level = 0.5 }
[sample."faults.right.level"]
dist = "grid"
values = [0.2, 0.5, 0.9]
[sample."initial.theta"]
dist = "grid"
values = [0.7, 0.8]
""")
    cols = synthetic(6)
    label = "envelope margin 1 − max ratio (worst at the point)"
    fig = heatmap_figure(cols, ["mixed_gain", "fixed_gain"], spec, "envelope_margin", label, "min")
    fig.savefig(tmp_path / "h.pdf")
    from matplotlib.backends.backend_agg import FigureCanvasAgg

    canvas = FigureCanvasAgg(fig)
    canvas.draw()
    heat_axes = [ax for ax in fig.axes if ax.images]
    for ax in heat_axes:
        assert ax.get_xlabel() == "faults.right.level" and ax.get_ylabel() == "initial.theta (rad)"
    colorbar = [ax for ax in fig.axes if not ax.images][0]
    text = colorbar.get_ylabel()
    assert text.replace("\n", " ") == label                         # the whole label, wrapped
    box = colorbar.yaxis.label.get_window_extent(canvas.get_renderer())
    frame = fig.bbox
    assert frame.x0 <= box.x0 and box.x1 <= frame.x1 and frame.y0 <= box.y0 and box.y1 <= frame.y1
    assert (tmp_path / "h.pdf").read_bytes()[:4] == b"%PDF"


def test_scipy_statistics_match_the_formulas():
    """Wilson: the closed form; bootstrap: reproducible, inside the data, containing the median."""
    import math

    from scipy.stats import norm

    for k, n in ((0, 7), (3, 7), (7, 7), (250, 1000)):
        z = norm.ppf(0.975)
        p = k / n
        c = (p + z * z / (2 * n)) / (1 + z * z / n)
        h = z * math.sqrt(p * (1 - p) / n + z * z / (4 * n * n)) / (1 + z * z / n)
        lo, hi = wilson_interval(k, n)
        assert lo == pytest.approx(max(0.0, c - h), abs=1e-12) and hi == pytest.approx(min(1.0, c + h), abs=1e-12)
    assert all(math.isnan(x) for x in wilson_interval(0, 0))
    d = np.random.default_rng(0).normal(1.0, 2.0, 200)
    a, b = bootstrap_median_ci(d)
    assert d.min() < a < np.median(d) < b < d.max() and (a, b) == bootstrap_median_ci(d)
    assert bootstrap_median_ci(np.array([2.5])) == (2.5, 2.5)
    assert all(math.isnan(x) for x in bootstrap_median_ci(np.array([])))
