"""Figures of a run: the paper's Figs. 2–13 and two that the paper does not show.

Every ``plot_*`` function is a pure function of one :class:`~wmr_ftc.results.SimulationResult`
(or a ``{name: result}`` mapping for the comparisons) that draws on the given axes, or on a
new :class:`matplotlib.figure.Figure` when none is given, and returns the figure.
Figures are built with ``matplotlib.figure.Figure`` directly, never through ``pyplot``:
no global state, no GUI backend, nothing is ever shown. matplotlib is imported only
inside the functions, so ``import wmr_ftc`` stays light.

:func:`paper_figures` writes the whole set for the paper scenario (``fig02`` … ``fig13``
plus the extras); :func:`result_figures` writes the same kinds of figure for one run.

Units: positions and the position error in m, heading in rad, wheel speeds and the
intermediate errors z3, z4 (eqs 16–17) in rad/s, the designed input u and the actuator
output tau in N·m; z2 (eq 9), p (eq 2) and the controllability margin are dimensionless.
"""

from __future__ import annotations

from collections.abc import Mapping, Sequence
from pathlib import Path
from typing import TYPE_CHECKING, Any

import numpy as np

from .results import SimulationResult

if TYPE_CHECKING:  # pragma: no cover
    from matplotlib.axes import Axes
    from matplotlib.figure import Figure


__all__ = [
    "PAPER_CAPTIONS",
    "paper_figures",
    "plot_actuator",
    "plot_auxiliary",
    "plot_control_overlay",
    "plot_controllability_margin",
    "plot_heading_and_speeds",
    "plot_intermediate_errors",
    "plot_path",
    "plot_position_error",
    "result_figures",
    "running_peak",
]

# The captions of Section 5, by figure number.
PAPER_CAPTIONS: dict[int, str] = {
    2: "The WMR path.",
    3: "The position error.",
    4: "The auxiliary variable.",
    5: "The intermediate errors.",
    6: "The WMR heading and the angular velocities.",
    7: "The input and output of the actuator.",
    8: "The input and output of the actuator.",
    9: "The position error by the comparative controller.",
    10: "The auxiliary variable by the comparative controller.",
    11: "The intermediate errors by the comparative controller.",
    12: "The input and output of the actuator by the comparative controller.",
    13: "The input and output of the actuator by the comparative controller.",
}

# Law names as they read in a legend.
LAW_LABELS: dict[str, str] = {
    "mixed_gain": "mixed gain, law (23)",
    "variable_gain": "variable gain, law (24)",
    "fixed_gain": "fixed gain (conventional PPC)",
}

_WHEEL_NAMES = {1: "right", 2: "left"}

# Style: one look for every figure, close to a journal's single-column figure.
_STYLE: dict[str, Any] = {
    "font.size": 9.0,
    "axes.titlesize": 9.5,
    "axes.labelsize": 9.0,
    "legend.fontsize": 8.0,
    "xtick.labelsize": 8.0,
    "ytick.labelsize": 8.0,
    "axes.grid": True,
    "grid.alpha": 0.3,
    "grid.linewidth": 0.5,
    "lines.linewidth": 1.2,
    "legend.framealpha": 0.9,
    "axes.prop_cycle": None,  # set lazily (needs cycler from matplotlib)
}
_FIGSIZE = (6.0, 3.6)
_ACTUATOR_FIGSIZE = (6.0, 3.9)
PEAK_WINDOW_S = 0.5  # window of the running peak in plot_control_overlay
INSET_WINDOW_S = (40.0, 42.0)  # zoomed inset of plot_actuator: where (23) oscillates at about 3 Hz
ENVELOPE_HEADROOM = 1.08       # y-limits of the envelope plots: the largest envelope value times this
_VIOLATION = {"color": "#b42318", "linewidth": 1.2, "linestyle": "-"}
# the constraint (laws.CONSTRAINT_NAMES) each plotted signal belongs to
_CONSTRAINT_OF = {"e": "0 < e < k (6)", "z2": "|z2| < k2 (11)", "z3": "|z3| < k3 (18)", "z4": "|z4| < k4 (18)"}
_ENVELOPE = {"color": "0.35", "linestyle": "--", "linewidth": 1.0}
_ONSET = {"color": "tab:gray", "linestyle": ":", "linewidth": 0.8}
_COLORS = ("tab:blue", "tab:red", "tab:green", "tab:orange", "tab:purple", "tab:brown")


def _rc() -> dict[str, Any]:
    from cycler import cycler

    return {**_STYLE, "axes.prop_cycle": cycler(color=list(_COLORS))}


def _figure(figsize: tuple[float, float] = _FIGSIZE, nrows: int = 1, sharex: bool = True):
    """A new stand-alone figure (no pyplot) with ``nrows`` stacked axes."""
    import matplotlib as mpl
    from matplotlib.figure import Figure

    with mpl.rc_context(_rc()):
        fig = Figure(figsize=figsize, layout="constrained")
        axes = fig.subplots(nrows, 1, sharex=sharex, squeeze=False)[:, 0]
    return fig, list(axes)


def _fig_ax(ax: Axes | None, figsize: tuple[float, float] = _FIGSIZE):
    """The given axes and their figure, or a new one-axes figure."""
    if ax is not None:
        return ax.figure, ax
    fig, axes = _figure(figsize)
    return fig, axes[0]


def _styled(func):
    """Run a plotting function under the package's rc style (fonts, grid, colours)."""
    import functools

    @functools.wraps(func)
    def wrapper(*args, **kwargs):
        import matplotlib as mpl

        with mpl.rc_context(_rc()):
            return func(*args, **kwargs)

    return wrapper


def _law(result: SimulationResult) -> str:
    return result.scenario.controller.law


def _law_label(name: str) -> str:
    return LAW_LABELS.get(name, name)   # a name of the user's, exactly as written (underscores kept)


def _default_title(what: str, result: SimulationResult) -> str:
    return f"{what} ({_law_label(_law(result))})"


def _mark_onsets(ax: Axes, result: SimulationResult, label: bool = False) -> None:
    """Thin vertical lines at the fault onsets (the scenario's breakpoints) within the run."""
    t_end = float(result.t[-1]) if len(result.t) else 0.0
    onsets = [b for b in result.scenario.breakpoints() if b <= t_end]
    for i, b in enumerate(onsets):
        ax.axvline(b, **_ONSET, label="fault onset" if (label and i == 0) else None, zorder=0.5)


def _mark_violation(ax: Axes, result: SimulationResult, signal: str) -> None:
    """At an envelope violation: a vertical line at its time and, on the axes of the violated
    signal, a marker at the last accepted sample labelled with the constraint and the time."""
    if result.violation_time is None or not len(result.t):
        return
    tv = float(result.violation_time)
    ax.axvline(tv, **_VIOLATION, zorder=0.7)
    if result.violated_constraint == _CONSTRAINT_OF.get(signal):
        y = float(result[signal][-1])
        ax.plot([float(result.t[-1])], [y], marker="X", color=_VIOLATION["color"], markersize=9,
                linestyle="none", label=f"violation: {result.violated_constraint} at t = {tv:.4g} s", zorder=5)


def _legend_below(ax: Axes, ncols: int = 4) -> None:
    """The legend under the axes, where it can cover neither a signal nor an envelope."""
    ax.legend(loc="upper center", bbox_to_anchor=(0.5, -0.2), ncols=ncols, fontsize=7.5, frameon=False)


def _finish_time_axis(ax: Axes, result: SimulationResult) -> None:
    if len(result.t):
        ax.set_xlim(float(result.t[0]), float(result.t[-1]))
    ax.set_xlabel("time t (s)")


def _as_results(results: SimulationResult | Mapping[str, SimulationResult]) -> dict[str, SimulationResult]:
    if isinstance(results, SimulationResult):
        return {_law(results): results}
    return dict(results)


# ----------------------------------------------------------------------------- Fig. 2
@_styled
def plot_path(result: SimulationResult, ax: Axes | None = None, *, title: str | None = None) -> Figure:
    """Robot path (x, y) with the reference (x_d, y_d); start points marked (Fig. 2)."""
    fig, ax = _fig_ax(ax, (4.8, 4.4))
    x, y, xd, yd = result["x"], result["y"], result["x_d"], result["y_d"]
    ax.plot(xd, yd, color="tab:red", linestyle="--", linewidth=1.2, label=r"reference $(x_d, y_d)$")
    ax.plot(x, y, color="tab:blue", linewidth=1.2, label=r"WMR $(x, y)$")
    if len(x):
        ax.plot([x[0]], [y[0]], marker="o", color="tab:blue", markersize=5, linestyle="none",
                label="WMR start")
        ax.plot([xd[0]], [yd[0]], marker="s", color="tab:red", markersize=5, linestyle="none",
                markerfacecolor="none", label="reference start")
        ax.plot([x[-1]], [y[-1]], marker=">", color="tab:blue", markersize=5, linestyle="none",
                label=f"WMR at t = {result.t[-1]:g} s")
    ax.set_aspect("equal", adjustable="datalim")
    ax.set_xlabel("x (m)")
    ax.set_ylabel("y (m)")
    ax.legend(loc="best")
    ax.set_title(title if title is not None else _default_title("WMR path", result))
    return fig


# ----------------------------------------------------------------------------- Figs. 3, 9
@_styled
def plot_position_error(result: SimulationResult, ax: Axes | None = None, *,
                        title: str | None = None) -> Figure:
    """Position error e(t) (eq 5) with its envelope k(t) (eq 6) (Figs. 3, 9)."""
    fig, ax = _fig_ax(ax)
    t = result.t
    ax.plot(t, result["e"], color="tab:blue", label=r"$e(t)$")
    ax.plot(t, result["k"], **_ENVELOPE, label=r"$k(t)$")
    _mark_onsets(ax, result, label=True)
    _mark_violation(ax, result, "e")
    ax.set_yscale("log")
    ax.set_ylabel("position error (m)")
    _finish_time_axis(ax, result)
    if len(t):
        positive = result["e"][result["e"] > 0]
        lo = min(float(positive.min()) if positive.size else float(result["k"].min()), float(result["k"].min()))
        ax.set_ylim(lo / 2.0, float(result["k"].max()) * ENVELOPE_HEADROOM)
    _legend_below(ax)
    ax.set_title(title if title is not None else _default_title("Position error", result))
    return fig


# ----------------------------------------------------------------------------- Figs. 4, 10
@_styled
def plot_auxiliary(result: SimulationResult, ax: Axes | None = None, *, title: str | None = None) -> Figure:
    """Auxiliary variable z2(t) (eq 9) with ±k2(t) (eq 11) (Figs. 4, 10)."""
    fig, ax = _fig_ax(ax)
    t, k2 = result.t, result["k2"]
    ax.plot(t, result["z2"], color="tab:blue", label=r"$z_2(t)$")
    ax.plot(t, k2, **_ENVELOPE, label=r"$\pm k_2(t)$")
    ax.plot(t, -k2, **_ENVELOPE)
    ax.axhline(0.0, color="black", linewidth=0.5, zorder=0.6)
    _mark_onsets(ax, result, label=True)
    _mark_violation(ax, result, "z2")
    ax.set_ylabel(r"auxiliary variable $z_2$ (–)")
    _finish_time_axis(ax, result)
    if len(t):
        top = float(k2.max()) * ENVELOPE_HEADROOM
        ax.set_ylim(-top, top)
    _legend_below(ax)
    ax.set_title(title if title is not None else _default_title("Auxiliary variable", result))
    return fig


# ----------------------------------------------------------------------------- Figs. 5, 11
@_styled
def plot_intermediate_errors(result: SimulationResult, ax: Axes | Sequence[Axes] | None = None, *,
                             title: str | None = None) -> Figure:
    """Intermediate errors z3, z4 (eqs 16–17) with ±k3, ±k4 (eq 18) (Figs. 5, 11).

    ``ax`` None: a new figure with two stacked axes (z3 above, z4 below); one Axes: both on
    it; a pair of Axes: one each.
    """
    if ax is None:
        fig, axes = _figure((6.0, 4.6), nrows=2)
    elif isinstance(ax, Sequence):
        axes = list(ax)
        if len(axes) != 2:
            raise ValueError(f"plot_intermediate_errors: expected 2 axes, got {len(axes)}")
        fig = axes[0].figure
    else:
        fig, axes = ax.figure, [ax, ax]
    t = result.t
    shared = axes[0] is axes[1]
    for i, (a, z, k, color) in enumerate(((axes[0], "z3", "k3", "tab:blue"), (axes[1], "z4", "k4", "tab:red"))):
        n = z[1]
        env = dict(_ENVELOPE, color=color) if shared else _ENVELOPE
        a.plot(t, result[z], color=color, label=rf"$z_{n}(t)$")
        a.plot(t, result[k], **env, label=rf"$\pm k_{n}(t)$")
        a.plot(t, -result[k], **env)
        _mark_violation(a, result, z)
        if i == 0 or not shared:
            a.axhline(0.0, color="black", linewidth=0.5, zorder=0.6)
            _mark_onsets(a, result, label=(i == 0))
            a.set_ylabel(r"$z_3, z_4$ (rad/s)" if shared else rf"$z_{n}$ (rad/s)")
    for a in ([axes[0]] if shared else axes):
        # the envelopes stay inside the frame (k3(0) = k4(0) = 10 while the errors stay within
        # a few rad/s): the frame holds the largest envelope value and every error
        names = ["z3", "z4"] if shared else (["z3"] if a is axes[0] else ["z4"])
        envs = [result["k" + z[1]] for z in names]
        top = max([float(k.max()) for k in envs if k.size] + [0.0]) * ENVELOPE_HEADROOM
        _frame_data(a, [result[z] for z in names] + envs + [-k for k in envs], margin=0.0)
        lo, hi = a.get_ylim()
        a.set_ylim(min(lo, -top), max(hi, top))
        _finish_time_axis(a, result)
        _legend_below(a, ncols=4 if shared else 3)
    if not shared:
        axes[0].set_xlabel("")
    axes[0].set_title(title if title is not None else _default_title("Intermediate errors", result))
    return fig


def _frame_data(ax: Axes, series: Sequence[np.ndarray], margin: float = 0.25) -> None:
    """y-limits that hold ``series`` with a relative margin (other lines may be clipped)."""
    series = [np.asarray(s, dtype=float) for s in series if np.size(s)]
    if not series:
        return
    lo = min(float(s.min()) for s in series)
    hi = max(float(s.max()) for s in series)
    span = max(hi - lo, 1e-12)
    ax.set_ylim(lo - margin * span, hi + margin * span)


# ----------------------------------------------------------------------------- Fig. 6
@_styled
def plot_heading_and_speeds(result: SimulationResult, axes: Sequence[Axes] | None = None, *,
                            title: str | None = None) -> Figure:
    """Heading theta(t) and the wheel angular velocities v1 (right), v2 (left) (Fig. 6).

    ``axes``: None for a new two-row figure, or a pair of Axes (heading, speeds).
    """
    if axes is None:
        fig, axes = _figure((6.0, 4.6), nrows=2)
    else:
        axes = list(axes)
        if len(axes) != 2:
            raise ValueError(f"plot_heading_and_speeds: expected 2 axes, got {len(axes)}")
        fig = axes[0].figure
    t = result.t
    a0, a1 = axes
    a0.plot(t, result["theta"], color="tab:blue", label=r"$\theta(t)$")
    _mark_onsets(a0, result, label=True)
    a0.set_ylabel(r"heading $\theta$ (rad)")
    a0.legend(loc="lower right")
    a1.plot(t, result["v1"], color="tab:blue", label=r"$v_1(t)$ (right wheel)")
    a1.plot(t, result["v2"], color="tab:red", label=r"$v_2(t)$ (left wheel)")
    _mark_onsets(a1, result)
    a1.set_ylabel("wheel speed (rad/s)")
    a1.legend(loc="lower right", ncols=2)
    for a in axes:
        _finish_time_axis(a, result)
    a0.set_xlabel("")
    a0.set_title(title if title is not None else _default_title("Heading and wheel angular velocities", result))
    return fig


# ----------------------------------------------------------------------------- Figs. 7, 8, 12, 13
@_styled
def plot_actuator(result: SimulationResult, wheel: int, ax: Axes | None = None, *,
                  title: str | None = None, inset: tuple[float, float] | None = INSET_WINDOW_S) -> Figure:
    """Designed input u_i and actuator output tau_i = p_i u_i (eq 2) of wheel ``wheel``
    (1 right, 2 left), with the effectiveness p_i on a secondary axis (Figs. 7, 8, 12, 13).
    Fault onsets are marked with thin vertical lines.

    ``inset`` (s, s): a zoomed inset of u_i and tau_i on that window (default [40, 42] s,
    where law (23) oscillates at about 3 Hz after the second fault), drawn when the run
    covers it; None for none.
    """
    if wheel not in (1, 2):
        raise ValueError(f"wheel must be 1 (right) or 2 (left), got {wheel!r}")
    fig, ax = _fig_ax(ax, _ACTUATOR_FIGSIZE)
    t = result.t
    lines = ax.plot(t, result[f"u{wheel}"], color="tab:blue", linewidth=1.0,
                    label=rf"designed input $u_{wheel}$")
    lines += ax.plot(t, result[f"tau{wheel}"], color="tab:red", linewidth=1.0,
                     label=rf"actuator output $\tau_{wheel}$")
    ax.axhline(0.0, color="black", linewidth=0.5, zorder=0.6)
    _mark_onsets(ax, result)
    ax.set_ylabel("torque (N·m)")
    _finish_time_axis(ax, result)
    ax2 = ax.twinx()
    ax2.grid(False)
    lines += ax2.plot(t, result[f"p{wheel}"], color="tab:green", linestyle="--", linewidth=1.2,
                      label=rf"effectiveness $p_{wheel}$ (right axis)")
    ax2.set_ylim(0.0, 1.1)
    ax2.set_ylabel(rf"effectiveness $p_{wheel}$ (–)", color="tab:green")
    ax2.tick_params(axis="y", colors="tab:green")
    if inset is not None and len(t) and float(t[-1]) >= inset[1] and inset[0] < inset[1]:
        _zoom_inset(ax, result, wheel, inset)
    # Below the axes: inside, any corner hides the oscillation of the faulty phases.
    ax.legend(lines, [str(ln.get_label()) for ln in lines], loc="upper center",
              bbox_to_anchor=(0.5, -0.17), ncols=3, fontsize=7.5, frameon=False)
    what = f"Actuator of wheel {wheel} ({_WHEEL_NAMES[wheel]})"
    ax.set_title(title if title is not None else _default_title(what, result))
    return fig


def _zoom_inset(ax: Axes, result: SimulationResult, wheel: int, window: tuple[float, float]) -> Axes:
    """An inset of u_i, tau_i on ``window`` in the upper middle of ``ax``, its frame marked."""
    t = result.t
    sel = (t >= window[0]) & (t <= window[1])
    inset = ax.inset_axes((0.36, 0.60, 0.30, 0.36), zorder=6)
    inset.set_label("zoom inset")
    inset.plot(t[sel], result[f"u{wheel}"][sel], color="tab:blue", linewidth=0.9)
    inset.plot(t[sel], result[f"tau{wheel}"][sel], color="tab:red", linewidth=0.9)
    inset.set_xlim(*window)
    inset.set_title(f"zoom {window[0]:g}–{window[1]:g} s", fontsize=7, pad=2)
    inset.tick_params(labelsize=6.5)
    inset.grid(True, alpha=0.3)
    ax.indicate_inset_zoom(inset, edgecolor="0.3", alpha=0.8)
    return inset


# ----------------------------------------------------------------------------- extras
@_styled
def plot_control_overlay(results: SimulationResult | Mapping[str, SimulationResult], wheel: int,
                         ax: Axes | None = None, *, title: str | None = None,
                         peak_window: float = PEAK_WINDOW_S) -> Figure:
    """|u_i| of several runs (usually the laws) on shared, logarithmic axes.

    Each run gets two lines: |u_i(t)| itself, thin and faint, and its running peak over
    ``peak_window`` seconds (centred), bold. The designed inputs oscillate through zero
    at a few hertz, so |u_i| alone fills a band; the running peak is the amplitude that
    the eye compares. A log scale is needed because the amplitudes span decades
    (N·m at start-up, 10⁻² N·m once settled, again N·m after the faults).
    """
    if wheel not in (1, 2):
        raise ValueError(f"wheel must be 1 (right) or 2 (left), got {wheel!r}")
    results = _as_results(results)
    if not results:
        raise ValueError("plot_control_overlay: no results given")
    fig, ax = _fig_ax(ax, (6.0, 3.9))
    bottom = np.inf
    for i, (name, r) in enumerate(results.items()):
        color = _COLORS[i % len(_COLORS)]
        mag = np.abs(r[f"u{wheel}"])
        peak = running_peak(r.t, mag, peak_window)
        ax.plot(r.t, mag, color=color, linewidth=0.4, alpha=0.18)
        ax.plot(r.t, peak, color=color, linewidth=1.4, label=_law_label(name))
        if peak.size:
            bottom = min(bottom, float(peak.min()))
    first = next(iter(results.values()))
    _mark_onsets(ax, first, label=True)
    ax.set_yscale("log")
    if np.isfinite(bottom) and bottom > 0:
        ax.set_ylim(bottom=bottom / 3.0)
    ax.set_ylabel(rf"$|u_{wheel}|$ (N·m)")
    ends = [float(r.t[-1]) for r in results.values() if len(r.t)]
    ax.set_xlim(0.0, max(ends) if ends else 1.0)
    ax.set_xlabel("time t (s)")
    ax.legend(loc="upper center", bbox_to_anchor=(0.5, -0.17), ncols=2,
              fontsize=7.5, frameon=False,
              title=rf"bold: peak of $|u_{wheel}|$ over {peak_window:g} s; faint: $|u_{wheel}(t)|$",
              title_fontsize=7.5)
    ax.set_title(title if title is not None
                 else f"Designed input of wheel {wheel} ({_WHEEL_NAMES[wheel]}): the laws compared")
    return fig


def running_peak(t: np.ndarray, values: np.ndarray, window: float) -> np.ndarray:
    """max of ``values`` over the centred window [t - window/2, t + window/2] (uniform grid
    assumed for the window length in samples; the ends use the part that exists)."""
    values = np.asarray(values, dtype=float)
    n = values.size
    if n < 2 or window <= 0:
        return values.copy()
    dt = float(np.median(np.diff(t)))
    half = max(int(round(0.5 * window / dt)), 0) if dt > 0 else 0
    if half == 0:
        return values.copy()
    from scipy.ndimage import maximum_filter1d

    return maximum_filter1d(values, size=2 * half + 1, mode="nearest")


@_styled
def plot_controllability_margin(results: SimulationResult | Mapping[str, SimulationResult],
                                ax: Axes | None = None, *, title: str | None = None) -> Figure:
    """Smallest eigenvalue of BP + (BP)ᵀ over time (Remark 1) with the zero line.

    Positive: the faulty plant is strongly controllable. The margin depends only on the
    plant and the faults, so runs of different laws under the same faults coincide.
    """
    results = _as_results(results)
    if not results:
        raise ValueError("plot_controllability_margin: no results given")
    fig, ax = _fig_ax(ax, (6.0, 3.9))
    # Runs whose margins coincide (same plant and faults, any law) share one line.
    groups: list[tuple[SimulationResult, list[str]]] = []
    for name, r in results.items():
        for rep, names in groups:
            if rep.t.shape == r.t.shape and np.array_equal(rep.t, r.t) and np.allclose(
                    rep["controllability_margin"], r["controllability_margin"], rtol=1e-9, atol=1e-12):
                names.append(name)
                break
        else:
            groups.append((r, [name]))
    styles = ("-", "--", ":", "-.")
    for i, (r, names) in enumerate(groups):
        which = (", ".join(_law_label(n) for n in names) if len(names) < 2
                 else "all laws (" + ", ".join(names) + "; identical)")
        ax.plot(r.t, r["controllability_margin"], color=_COLORS[i % len(_COLORS)],
                linestyle=styles[i % len(styles)], linewidth=1.3,
                label=rf"$\lambda_{{\min}}(BP + (BP)^T)$: {which}")
    ax.axhline(0.0, color="black", linewidth=0.9, label="zero (loss of strong controllability)")
    first = next(iter(results.values()))
    _mark_onsets(ax, first, label=True)
    lo, hi = ax.get_ylim()
    ax.set_ylim(min(lo, -0.05 * (hi - lo)), hi)
    ax.set_ylabel(r"$\lambda_{\min}(BP + (BP)^T)$ (–)")
    _finish_time_axis(ax, first)
    ax.legend(loc="upper center", bbox_to_anchor=(0.5, -0.17), ncols=1, fontsize=7.5, frameon=False)
    ax.set_title(title if title is not None else "Strong-controllability margin (Remark 1)")
    return fig


# ----------------------------------------------------------------------------- writing files
def _save(fig: Figure, out_dir: Path, stem: str, formats: Sequence[str]) -> list[Path]:
    paths = []
    for fmt in formats:
        path = out_dir / f"{stem}.{fmt}"
        fig.savefig(path, dpi=150 if fmt == "png" else None)
        paths.append(path)
    fig.clear()  # free the artists now; the figure itself has no pyplot reference
    return paths


def _paper_title(number: int, law: str | None = None) -> str:
    """``Fig. N. caption``, and the law on a second line (every figure names its law)."""
    return f"Fig. {number}. {PAPER_CAPTIONS[number]}" + (f"\n{_law_label(law)}" if law else "")


def paper_figures(results: Mapping[str, SimulationResult], out_dir: str | Path,
                  formats: Sequence[str] = ("png", "pdf")) -> list[Path]:
    """Write the paper's Figs. 2–13 and the extra figures into ``out_dir`` (created).

    Figs. 2–8 come from ``results["mixed_gain"]`` (2 path, 3 e, 4 z2, 5 z3/z4,
    6 heading/speeds, 7 and 8 actuators of wheels 1 and 2), Figs. 9–13 from
    ``results["variable_gain"]`` (9 e, 10 z2, 11 z3/z4, 12 and 13 actuators), as
    ``figNN.<fmt>`` for each format. Extras, over every result given:
    ``control_overlay_u1``, ``control_overlay_u2`` and ``controllability_margin``.
    A law missing from ``results`` skips its figures. Returns the paths written.
    """
    out = Path(out_dir)
    out.mkdir(parents=True, exist_ok=True)
    formats = tuple(formats)
    written: list[Path] = []
    plans: list[tuple[int, str, Any]] = [
        (2, "mixed_gain", plot_path),
        (3, "mixed_gain", plot_position_error),
        (4, "mixed_gain", plot_auxiliary),
        (5, "mixed_gain", plot_intermediate_errors),
        (6, "mixed_gain", plot_heading_and_speeds),
        (7, "mixed_gain", lambda r, title: plot_actuator(r, 1, title=title)),
        (8, "mixed_gain", lambda r, title: plot_actuator(r, 2, title=title)),
        (9, "variable_gain", plot_position_error),
        (10, "variable_gain", plot_auxiliary),
        (11, "variable_gain", plot_intermediate_errors),
        (12, "variable_gain", lambda r, title: plot_actuator(r, 1, title=title)),
        (13, "variable_gain", lambda r, title: plot_actuator(r, 2, title=title)),
    ]
    wheel_note = {7: "wheel 1 (right), ", 8: "wheel 2 (left), ", 12: "wheel 1 (right), ", 13: "wheel 2 (left), "}
    for number, law, plot in plans:
        if law not in results:
            continue
        title = _paper_title(number) + "\n" + wheel_note.get(number, "") + _law_label(_law(results[law]))
        fig = plot(results[law], title=title)
        written += _save(fig, out, f"fig{number:02d}", formats)
    if results:
        for wheel in (1, 2):
            written += _save(plot_control_overlay(results, wheel), out, f"control_overlay_u{wheel}", formats)
        written += _save(plot_controllability_margin(results), out, "controllability_margin", formats)
    return written


# the figures of the PPC structure's internal barriers (z2 (11), z3 / z4 (18))
PPC_FIGURES = ("auxiliary", "intermediate_errors")


def result_figures(result: SimulationResult, out_dir: str | Path,
                   formats: Sequence[str] = ("png",)) -> list[Path]:
    """Write the figures of one run into ``out_dir`` (created): ``path``,
    ``position_error``, ``auxiliary``, ``intermediate_errors``, ``heading_and_speeds``,
    ``actuator_1``, ``actuator_2``, ``controllability_margin`` (a whole controller's: not
    :data:`PPC_FIGURES`). Returns the paths."""
    out = Path(out_dir)
    out.mkdir(parents=True, exist_ok=True)
    formats = tuple(formats)
    written: list[Path] = []
    for stem, fig in (
        ("path", lambda: plot_path(result)),
        ("position_error", lambda: plot_position_error(result)),
        ("auxiliary", lambda: plot_auxiliary(result)),
        ("intermediate_errors", lambda: plot_intermediate_errors(result)),
        ("heading_and_speeds", lambda: plot_heading_and_speeds(result)),
        ("actuator_1", lambda: plot_actuator(result, 1)),
        ("actuator_2", lambda: plot_actuator(result, 2)),
        ("controllability_margin", lambda: plot_controllability_margin(result)),
    ):
        if result.whole_controller and stem in PPC_FIGURES:
            continue  # the PPC structure's internals: a whole controller's run shows none
        written += _save(fig(), out, stem, formats)
    return written
