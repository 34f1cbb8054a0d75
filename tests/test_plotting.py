"""Figures: every plot function draws the result's own arrays, and paper_figures writes the set."""

from __future__ import annotations

import numpy as np
import pytest

import wmr_ftc
from wmr_ftc import plotting

matplotlib = pytest.importorskip("matplotlib")
from matplotlib.figure import Figure  # noqa: E402

LAWS = ("mixed_gain", "variable_gain", "fixed_gain")


@pytest.fixture(scope="module")
def results() -> dict[str, wmr_ftc.SimulationResult]:
    return {law: wmr_ftc.simulate(wmr_ftc.paper_scenario(law, horizon=5.0)) for law in LAWS}


@pytest.fixture(scope="module")
def result(results):
    return results["mixed_gain"]


@pytest.fixture(scope="module")
def faulted():
    """Past the first fault onset (20 s), so that onset markers appear."""
    return wmr_ftc.simulate(wmr_ftc.paper_scenario("mixed_gain", horizon=21.0))


def line(ax, label: str):
    found = [ln for ln in ax.get_lines() if ln.get_label() == label]
    assert len(found) == 1, f"{label!r} among {[ln.get_label() for ln in ax.get_lines()]}"
    return found[0]


def unlabelled(ax):
    return [ln for ln in ax.get_lines() if str(ln.get_label()).startswith("_")]


def legend_texts(ax) -> list[str]:
    legend = ax.get_legend()
    assert legend is not None
    return [t.get_text() for t in legend.get_texts()]


def vertical_lines_at(ax, x: float) -> int:
    return sum(1 for ln in ax.get_lines()
               if len(ln.get_xdata()) == 2 and np.allclose(ln.get_xdata(), [x, x])
               and list(ln.get_ydata()) == [0, 1])


def test_plot_path_draws_robot_and_reference(result):
    fig = plotting.plot_path(result)
    assert isinstance(fig, Figure)
    (ax,) = fig.axes
    robot = line(ax, r"WMR $(x, y)$")
    np.testing.assert_array_equal(robot.get_xdata(), result["x"])
    np.testing.assert_array_equal(robot.get_ydata(), result["y"])
    ref = line(ax, r"reference $(x_d, y_d)$")
    np.testing.assert_array_equal(ref.get_xdata(), result["x_d"])
    np.testing.assert_array_equal(ref.get_ydata(), result["y_d"])
    start = line(ax, "WMR start")
    assert list(start.get_xdata()) == [result["x"][0]] and list(start.get_ydata()) == [result["y"][0]]
    assert list(line(ax, "reference start").get_xdata()) == [result["x_d"][0]]
    assert len(legend_texts(ax)) == 5
    assert ax.get_xlabel() == "x (m)" and ax.get_ylabel() == "y (m)"


def test_plot_position_error(result):
    fig = plotting.plot_position_error(result)
    (ax,) = fig.axes
    e, k = line(ax, "$e(t)$"), line(ax, "$k(t)$")
    np.testing.assert_array_equal(e.get_xdata(), result.t)
    np.testing.assert_array_equal(e.get_ydata(), result["e"])
    np.testing.assert_array_equal(k.get_ydata(), result["k"])
    assert ax.get_yscale() == "log"
    assert "(m)" in ax.get_ylabel() and "(s)" in ax.get_xlabel()
    assert legend_texts(ax) == ["$e(t)$", "$k(t)$"]  # no fault within 5 s, so no onset entry


def test_plot_auxiliary(result):
    fig = plotting.plot_auxiliary(result)
    (ax,) = fig.axes
    np.testing.assert_array_equal(line(ax, "$z_2(t)$").get_ydata(), result["z2"])
    np.testing.assert_array_equal(line(ax, r"$\pm k_2(t)$").get_ydata(), result["k2"])
    lower = [ln for ln in unlabelled(ax) if len(ln.get_ydata()) == len(result.t)]
    assert len(lower) == 1
    np.testing.assert_array_equal(lower[0].get_ydata(), -result["k2"])


def test_plot_intermediate_errors_two_axes(result):
    fig = plotting.plot_intermediate_errors(result)
    top, bottom = fig.axes
    np.testing.assert_array_equal(line(top, "$z_3(t)$").get_ydata(), result["z3"])
    np.testing.assert_array_equal(line(top, r"$\pm k_3(t)$").get_ydata(), result["k3"])
    np.testing.assert_array_equal(line(bottom, "$z_4(t)$").get_ydata(), result["z4"])
    np.testing.assert_array_equal(line(bottom, r"$\pm k_4(t)$").get_ydata(), result["k4"])
    # the frame holds the errors (the envelopes may leave it at the start)
    for ax, z in ((top, result["z3"]), (bottom, result["z4"])):
        lo, hi = ax.get_ylim()
        assert lo < z.min() and z.max() < hi
        assert "rad/s" in ax.get_ylabel()


def test_plot_intermediate_errors_on_one_given_axes(result):
    fig = Figure()
    ax = fig.add_subplot()
    assert plotting.plot_intermediate_errors(result, ax) is fig
    series = [ln for ln in ax.get_lines() if len(ln.get_ydata()) == len(result.t)]
    assert len(series) == 6  # z3, +k3, -k3, z4, +k4, -k4
    np.testing.assert_array_equal(line(ax, "$z_4(t)$").get_ydata(), result["z4"])
    with pytest.raises(ValueError, match="2 axes"):
        plotting.plot_intermediate_errors(result, [ax])


def test_plot_heading_and_speeds(result):
    fig = plotting.plot_heading_and_speeds(result)
    heading, speeds = fig.axes
    np.testing.assert_array_equal(line(heading, r"$\theta(t)$").get_ydata(), result["theta"])
    np.testing.assert_array_equal(line(speeds, "$v_1(t)$ (right wheel)").get_ydata(), result["v1"])
    np.testing.assert_array_equal(line(speeds, "$v_2(t)$ (left wheel)").get_ydata(), result["v2"])
    assert "rad" in heading.get_ylabel() and "rad/s" in speeds.get_ylabel()


@pytest.mark.parametrize("wheel", [1, 2])
def test_plot_actuator(result, wheel):
    fig = plotting.plot_actuator(result, wheel)
    ax, twin = fig.axes
    np.testing.assert_array_equal(line(ax, f"designed input $u_{wheel}$").get_ydata(), result[f"u{wheel}"])
    np.testing.assert_array_equal(line(ax, rf"actuator output $\tau_{wheel}$").get_ydata(), result[f"tau{wheel}"])
    np.testing.assert_array_equal(line(twin, f"effectiveness $p_{wheel}$ (right axis)").get_ydata(),
                                  result[f"p{wheel}"])
    assert len(legend_texts(ax)) == 3
    assert "N·m" in ax.get_ylabel()
    assert twin.get_ylim() == (0.0, 1.1)


def test_plot_actuator_marks_fault_onsets(faulted):
    assert faulted.scenario.breakpoints() == (20.0,)
    ax = plotting.plot_actuator(faulted, 1).axes[0]
    assert vertical_lines_at(ax, 20.0) == 1
    assert vertical_lines_at(ax, 40.0) == 0  # beyond the run
    # after the onset tau1 = p1 u1 differs from u1, and each curve is its own signal
    fig = plotting.plot_actuator(faulted, 1)
    ax, twin = fig.axes
    u = line(ax, "designed input $u_1$").get_ydata()
    tau = line(ax, r"actuator output $\tau_1$").get_ydata()
    p = line(twin, "effectiveness $p_1$ (right axis)").get_ydata()
    np.testing.assert_array_equal(u, faulted["u1"])
    np.testing.assert_array_equal(tau, faulted["tau1"])
    np.testing.assert_array_equal(p, faulted["p1"])
    t = faulted.t
    assert p[t < 20].min() == 1.0 and p[t > 20.001].max() < 0.5
    late = t > 20.001
    np.testing.assert_allclose(tau[late], p[late] * u[late], rtol=1e-12, atol=1e-15)
    assert np.abs(tau[late] - u[late]).max() > 0.1


def test_plot_actuator_rejects_bad_wheel(result):
    with pytest.raises(ValueError, match="wheel"):
        plotting.plot_actuator(result, 3)


@pytest.mark.parametrize("wheel", [1, 2])
def test_plot_control_overlay(results, wheel):
    fig = plotting.plot_control_overlay(results, wheel)
    (ax,) = fig.axes
    assert ax.get_yscale() == "log"
    texts = legend_texts(ax)
    assert len(texts) == len(results)  # no fault within 5 s
    for law, r in results.items():
        mag = np.abs(r[f"u{wheel}"])
        peak = line(ax, plotting.LAW_LABELS[law]).get_ydata()
        assert np.all(peak >= mag) and peak.max() == mag.max()
        faint = [ln for ln in unlabelled(ax) if len(ln.get_ydata()) == len(mag)
                 and np.array_equal(ln.get_ydata(), mag)]
        assert len(faint) == 1


def test_running_peak():
    t = np.arange(11) * 0.1
    v = np.zeros(11)
    v[5] = 2.0
    peak = plotting.running_peak(t, v, 0.4)  # +-0.2 s: samples 3..7
    np.testing.assert_array_equal(peak, [0, 0, 0, 2, 2, 2, 2, 2, 0, 0, 0])
    np.testing.assert_array_equal(plotting.running_peak(t, v, 0.0), v)


def test_plot_controllability_margin(results, result):
    fig = plotting.plot_controllability_margin(results)
    (ax,) = fig.axes
    data = [ln for ln in ax.get_lines() if len(ln.get_ydata()) == len(result.t)]
    assert len(data) == 1  # same plant and faults: the three laws' margins coincide
    np.testing.assert_array_equal(data[0].get_ydata(), result["controllability_margin"])
    zero = [ln for ln in ax.get_lines() if str(ln.get_label()).startswith("zero")]
    assert len(zero) == 1 and list(zero[0].get_ydata()) == [0, 0]
    assert ax.get_ylim()[0] < 0.0  # the zero line is in view
    single = plotting.plot_controllability_margin(result).axes[0]
    assert len([ln for ln in single.get_lines() if len(ln.get_ydata()) == len(result.t)]) == 1


def test_plots_draw_on_given_axes(result):
    fig = Figure()
    ax = fig.add_subplot()
    assert plotting.plot_position_error(result, ax) is fig
    assert plotting.plot_path(result, ax=fig.add_subplot(2, 1, 2)) is fig


def test_paper_figures_writes_every_file(results, tmp_path):
    out = tmp_path / "figures"
    written = plotting.paper_figures(results, out)
    stems = [f"fig{n:02d}" for n in range(2, 14)] + [
        "control_overlay_u1", "control_overlay_u2", "controllability_margin"]
    expected = {out / f"{s}.{fmt}" for s in stems for fmt in ("png", "pdf")}
    assert set(written) == expected and len(written) == len(expected) == 30
    assert {p for p in out.iterdir()} == expected
    for p in expected:
        head = p.read_bytes()[:8]
        assert head.startswith(b"\x89PNG") if p.suffix == ".png" else head.startswith(b"%PDF")
        assert p.stat().st_size > 5_000


def test_paper_figures_formats_and_titles(results, tmp_path, monkeypatch):
    titles: list[str] = []
    real_save = plotting._save

    def spy(fig, out_dir, stem, formats):
        titles.append(fig.axes[0].get_title())
        return real_save(fig, out_dir, stem, formats)

    monkeypatch.setattr(plotting, "_save", spy)
    written = plotting.paper_figures({"variable_gain": results["variable_gain"]}, tmp_path, formats=("png",))
    names = sorted(p.name for p in written)
    assert names == sorted([f"fig{n:02d}.png" for n in range(9, 14)] + [
        "control_overlay_u1.png", "control_overlay_u2.png", "controllability_margin.png"])
    assert titles[0] == "Fig. 9. The position error by the comparative controller.\nvariable gain, law (24)"
    assert titles[3] == ("Fig. 12. The input and output of the actuator by the comparative controller.\n"
                         "wheel 1 (right), variable gain, law (24)")


# --------------------------------------------------------------------------- what a reader expects
def test_every_paper_figure_names_its_law(results, tmp_path, monkeypatch):
    titles: dict[str, str] = {}

    def spy(fig, out_dir, stem, formats):       # titles only: the files are tested above
        titles[stem] = fig.axes[0].get_title()
        return []

    monkeypatch.setattr(plotting, "_save", spy)
    plotting.paper_figures(results, tmp_path, formats=("pdf",))
    for n in range(2, 14):
        law = "mixed gain, law (23)" if n <= 8 else "variable gain, law (24)"
        assert titles[f"fig{n:02d}"].startswith(f"Fig. {n}. ") and titles[f"fig{n:02d}"].endswith(law)


@pytest.fixture(scope="module")
def past_42():
    """The paper run to 42.5 s: the inset window [40, 42] s is covered."""
    return wmr_ftc.simulate(wmr_ftc.paper_scenario("mixed_gain", horizon=42.5), engine="compiled")


def test_actuator_has_a_zoomed_inset_on_40_42(past_42, result):
    fig = plotting.plot_actuator(past_42, 1)
    ax = fig.axes[0]
    insets = [a for a in ax.child_axes if a.get_label() == "zoom inset"]
    assert len(insets) == 1
    inset = insets[0]
    assert inset.get_xlim() == (40.0, 42.0) and "40–42 s" in inset.get_title()
    t = past_42.t
    sel = (t >= 40.0) & (t <= 42.0)
    u, tau = (ln.get_ydata() for ln in inset.get_lines()[:2])
    np.testing.assert_array_equal(u, past_42["u1"][sel])
    np.testing.assert_array_equal(tau, past_42["tau1"][sel])
    assert ax.get_xlim() == (0.0, 42.5)
    # a 5-s run does not reach the window: no inset; inset=None: none either
    assert not plotting.plot_actuator(result, 1).axes[0].child_axes
    assert not plotting.plot_actuator(past_42, 1, inset=None).axes[0].child_axes


@pytest.mark.parametrize("law", ["mixed_gain", "variable_gain"])
def test_envelopes_stay_inside_the_axes(results, law):
    r = results[law]
    top, bottom = plotting.plot_intermediate_errors(r).axes
    for ax, k in ((top, r["k3"]), (bottom, r["k4"])):
        lo, hi = ax.get_ylim()
        assert hi >= k.max() and lo <= -k.max()
    (ax,) = plotting.plot_auxiliary(r).axes
    lo, hi = ax.get_ylim()
    assert hi >= r["k2"].max() and lo <= -r["k2"].max()
    (ax,) = plotting.plot_position_error(r).axes
    lo, hi = ax.get_ylim()
    assert hi >= r["k"].max() and lo <= r["e"][r["e"] > 0].min()
    # the legend sits below the axes, never over the envelopes
    assert ax.get_legend().get_bbox_to_anchor().y0 < ax.get_window_extent().y0


def test_violation_marker_and_label():
    """The printed sign of (24) leaves |z3| < k3 at t = 0.347 s."""
    r = wmr_ftc.simulate(wmr_ftc.paper_scenario("variable_gain_printed", horizon=1.0))
    assert r.status == "internal_barrier" and r.violated_constraint == "|z3| < k3 (18)"
    top, bottom = plotting.plot_intermediate_errors(r).axes
    marks = [ln for ln in top.get_lines() if str(ln.get_label()).startswith("violation")]
    assert len(marks) == 1
    assert list(marks[0].get_xdata()) == [r.t[-1]] and list(marks[0].get_ydata()) == [r["z3"][-1]]
    assert f"at t = {r.violation_time:.4g} s" in marks[0].get_label()
    assert any(t.startswith("violation: |z3| < k3 (18)") for t in legend_texts(top))
    # the other panels show the time of the violation, without a marker
    assert not [ln for ln in bottom.get_lines() if str(ln.get_label()).startswith("violation")]
    assert vertical_lines_at(bottom, r.violation_time) == 1
    assert vertical_lines_at(plotting.plot_position_error(r).axes[0], r.violation_time) == 1


# --------------------------------------------------------------------------- nothing cut, names kept
def _drawn_figures(monkeypatch, make) -> dict[str, Figure]:
    """The figures ``make()`` would save, by stem (plotting._save spied on; nothing written)."""
    figures: dict[str, Figure] = {}

    def spy(fig, out_dir, stem, formats):
        figures[stem] = fig
        return []

    monkeypatch.setattr(plotting, "_save", spy)
    make()
    return figures


def _outside(fig: Figure) -> list[str]:
    """The artists drawn outside ``fig``'s canvas (a title or a legend the saved file would cut).

    The figure is drawn (Agg, its own dpi) and every text and legend's window extent is
    compared with the canvas, with a tolerance of one device pixel: text extents are rounded
    to whole pixels when drawn, and constrained layout keeps a pad of 3 pt (about 4 px at
    100 dpi) inside the edge, so anything honestly placed is at least that far in."""
    from matplotlib.backends.backend_agg import FigureCanvasAgg

    canvas = FigureCanvasAgg(fig)
    canvas.draw()
    renderer = canvas.get_renderer()
    width, height = canvas.get_width_height()
    tol = 1.0   # px
    artists = [*fig.texts, *fig.legends]
    for ax in fig.axes:
        artists += [ax.title, ax._left_title, ax._right_title, ax.xaxis.label, ax.yaxis.label]
        if ax.get_legend() is not None:
            artists.append(ax.get_legend())
    out = []
    for artist in artists:
        if not artist.get_visible() or (hasattr(artist, "get_text") and not artist.get_text()):
            continue
        box = artist.get_window_extent(renderer)
        if box.x0 < -tol or box.y0 < -tol or box.x1 > width + tol or box.y1 > height + tol:
            label = artist.get_text() if hasattr(artist, "get_text") else type(artist).__name__
            out.append(f"{label!r}: {box.bounds} outside (0, 0, {width}, {height})")
    tight = fig.get_tightbbox(renderer)        # inches: everything drawn, the legends included
    w_in, h_in = fig.get_size_inches()
    if tight.x0 < -tol / fig.dpi or tight.y0 < -tol / fig.dpi or tight.x1 > w_in + tol / fig.dpi \
            or tight.y1 > h_in + tol / fig.dpi:
        out.append(f"tight bbox {tight.bounds} outside the {w_in} x {h_in} in figure")
    return out


def test_no_figure_cuts_its_title_or_legend(results, result, faulted, tmp_path, monkeypatch):
    figures = _drawn_figures(monkeypatch, lambda: plotting.paper_figures(results, tmp_path))
    figures |= {f"run_{k}": v for k, v in
                _drawn_figures(monkeypatch, lambda: plotting.result_figures(faulted, tmp_path)).items()}
    assert len(figures) == 15 + 8
    cut = {stem: where for stem, fig in figures.items() if (where := _outside(fig))}
    assert cut == {}
    # the check sees a cut: a title wider than its figure, a legend placed past its right edge
    wide = Figure(figsize=(3.0, 2.0))
    ax = wide.add_subplot()
    ax.set_title("a title far too long for a figure three inches wide, " * 2)
    ax.plot([0, 1], label="a line")
    ax.legend(loc="center left", bbox_to_anchor=(1.3, 0.5))
    found = _outside(wide)
    assert any(f.startswith("'a title far") for f in found) and any(f.startswith("'Legend'") or "Legend" in f
                                                                      for f in found)


def test_a_law_name_is_shown_exactly(result, tmp_path, monkeypatch):
    """A user law's name keeps its underscores in titles and legends (no "pd ppc")."""
    from dataclasses import replace

    from wmr_ftc import user_laws
    from user_law_examples import mixed_copy  # noqa: E402 - tests/ is on sys.path (conftest)

    name = "my_lab.pd_ppc_v2"
    user_laws.register_law(name, mixed_copy)
    try:
        named = replace(result, scenario=replace(result.scenario, controller=wmr_ftc.Controller(law=name)))
        assert plotting._law_label(name) == name and plotting._law_label("mixed_gain") == "mixed gain, law (23)"
        assert plotting.plot_position_error(named).axes[0].get_title().endswith(f"({name})")
        figures = _drawn_figures(monkeypatch, lambda: plotting.result_figures(named, tmp_path))
        for stem, fig in figures.items():
            shown = [fig.axes[0].get_title(), *(t.get_text() for t in fig.texts),
                     *(legend_texts(fig.axes[0]) if fig.axes[0].get_legend() else [])]
            assert any(name in text for text in shown), (stem, shown)
            assert not any(name.replace("_", " ") in text for text in shown), (stem, shown)
    finally:
        user_laws.unregister_law(name)
