"""Analysis of a campaign store: ``wmr-ftc campaign report DIR`` writes ``DIR/report.md``
and its figures beside it.

* for each controller, the fraction of runs whose envelopes held (status ``success``),
  over the runs that could start (infeasible and invalid samples are counted apart),
  with a Wilson score interval;
* paired differences between every two controllers on the runs both completed, for the
  whole-run peak |u|, peak |tau| (max over the wheels), RMS of u (over both wheels) and
  total variation of u per second (sum of the wheels): the median difference with a
  seeded percentile-bootstrap interval, and the Wilcoxon signed-rank test;
* the worst runs (violations first, then the smallest envelope margin,
  :func:`wmr_ftc.metrics.envelope_margin`),
  each with the command that replays it;
* histograms of those metrics per controller and, for a grid sweep, heat maps of the
  envelope margin and of the peak torque over the first two grid keys (cells at index
  positions labelled with the grid values: uneven grids and categories alike).

Figures are drawn on :class:`matplotlib.figure.Figure` objects (Agg), never through pyplot.
"""

from __future__ import annotations

import math
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any, Sequence

import numpy as np

from ..results import BARRIER_STALL
from ..scenario_reference import key_label
from .store import check_store, read_manifest, read_store, stored_spec
from .worker import STATUS_INFEASIBLE, STATUS_INVALID

CONFIDENCE = 0.95
BOOTSTRAP_RESAMPLES = 2000
BOOTSTRAP_SEED = 20240611
_BOOTSTRAP_BLOCK = 200           # resamples per block (bounds the memory of large campaigns)
HIST_BINS = 30
HIST_COLUMNS = 3                 # panels per row of the histogram grid
LONG_TAIL_RATIO = 10.0           # max / median above which a positive metric is drawn on log axes
COLORBAR_WRAP = 28               # characters per line of a colour-bar label
FIGURE_DPI = 110
NOT_STARTED = (STATUS_INFEASIBLE, STATUS_INVALID)

# (column, label, unit) of the paired comparison and the histograms
PAIRED_METRICS = (
    ("u_peak", "peak |u|", "N·m"),
    ("tau_peak", "peak |τ|", "N·m"),
    ("u_rms", "RMS u", "N·m"),
    ("u_tv_per_s", "total variation of u", "N·m/s"),
)
HIST_METRICS = PAIRED_METRICS + (("envelope_margin", "envelope margin 1 − max ratio", ""),)


# ----------------------------------------------------------------------------- statistics
def wilson_interval(successes: int, n: int, confidence: float = CONFIDENCE) -> tuple[float, float]:
    """Wilson score interval of a binomial proportion (nan, nan for n = 0): scipy's
    ``binomtest(successes, n).proportion_ci(method="wilson")``."""
    if n <= 0:
        return (math.nan, math.nan)
    from scipy.stats import binomtest

    ci = binomtest(int(successes), int(n)).proportion_ci(confidence_level=confidence, method="wilson")
    return (float(ci.low), float(ci.high))


def bootstrap_median_ci(d: np.ndarray, *, resamples: int = BOOTSTRAP_RESAMPLES, seed: int = BOOTSTRAP_SEED,
                        confidence: float = CONFIDENCE) -> tuple[float, float]:
    """Percentile-bootstrap interval of the median of ``d`` (seeded: reproducible):
    :func:`scipy.stats.bootstrap` with ``method="percentile"``, resampled in blocks of
    ``_BOOTSTRAP_BLOCK`` (bounds the memory of large campaigns)."""
    import inspect

    from scipy.stats import bootstrap

    d = np.asarray(d, dtype=float)
    if len(d) == 0:
        return (math.nan, math.nan)
    if len(d) == 1 or np.all(d == d[0]):
        return (float(d[0]), float(d[0]))      # one value: every resample's median is that value
    rng = np.random.default_rng(seed)
    seeding = {"rng": rng} if "rng" in inspect.signature(bootstrap).parameters else {"random_state": rng}
    res = bootstrap((d,), np.median, n_resamples=resamples, batch=_BOOTSTRAP_BLOCK, method="percentile",
                    confidence_level=confidence, vectorized=True, axis=-1, **seeding)
    ci = res.confidence_interval
    return (float(ci.low), float(ci.high))


def wilcoxon_p(d: np.ndarray) -> float:
    """Two-sided Wilcoxon signed-rank p-value of the paired differences (nan if undefined)."""
    from scipy.stats import wilcoxon

    d = np.asarray(d, dtype=float)
    if len(d) < 2 or np.all(d == 0):
        return math.nan
    try:
        return float(wilcoxon(d).pvalue)
    except ValueError:
        return math.nan


# ----------------------------------------------------------------------------- analysis
@dataclass
class HeldFraction:
    controller: str
    held: int
    started: int
    not_started: int
    interval: tuple[float, float]
    min_margin: float
    median_margin: float

    @property
    def fraction(self) -> float:
        return self.held / self.started if self.started else math.nan


@dataclass
class PairedDifference:
    a: str
    b: str
    metric: str
    n: int
    median_a: float
    median_b: float
    median_diff: float
    interval: tuple[float, float]
    p_value: float
    a_smaller: float     # fraction of pairs with a < b


@dataclass
class CampaignReport:
    path: Path
    figures: list[Path]
    held: list[HeldFraction]
    paired: list[PairedDifference]
    worst: dict[str, list[dict[str, Any]]]
    headline: str
    status_counts: dict[str, dict[str, int]] = field(default_factory=dict)
    unverified: list[tuple[Path, str]] = field(default_factory=list)   # chunks left out: failed verification


def _columns(table: Any) -> dict[str, np.ndarray]:
    out = {}
    for name in table.column_names:
        values = table[name].to_pylist()
        if values and all(v is None or isinstance(v, (int, float)) and not isinstance(v, bool) for v in values):
            out[name] = np.array([np.nan if v is None else v for v in values], dtype=float)
        else:
            out[name] = np.array(values, dtype=object)
    n = table.num_rows
    for name in [m for m, _, _ in HIST_METRICS] + ["violation_time"]:
        out.setdefault(name, np.full(n, np.nan))   # absent when no run produced samples
    out.setdefault("violated_constraint", np.full(n, None, dtype=object))
    return out


def analyse(out: str | Path, *, worst: int = 5) -> CampaignReport:
    """Compute the report's numbers (no files written)."""
    out = Path(out)
    return _analyse(out, stored_spec(out), _columns(read_store(out)), worst)


def _analyse(out: Path, spec: Any, cols: dict[str, np.ndarray], worst: int) -> CampaignReport:
    controllers = list(spec.controller_names)
    status = cols["status"]
    ctrl = cols["controller"]
    runs = cols["run"].astype(int)

    held_rows: list[HeldFraction] = []
    counts: dict[str, dict[str, int]] = {}
    for name in controllers:
        mine = ctrl == name
        counts[name] = {s: int(np.sum(status[mine] == s)) for s in sorted(set(status[mine]))}
        started = mine & ~np.isin(status, NOT_STARTED)
        held = int(np.sum(started & (status == "success")))
        margins = cols.get("envelope_margin", np.full(len(status), np.nan))[started]
        margins = margins[np.isfinite(margins)]
        held_rows.append(HeldFraction(name, held, int(started.sum()), int(mine.sum() - started.sum()),
                                      wilson_interval(held, int(started.sum())),
                                      float(margins.min()) if len(margins) else math.nan,
                                      float(np.median(margins)) if len(margins) else math.nan))

    # per controller, the success rows by run index
    def metric_by_run(name: str, column: str) -> dict[int, float]:
        if column not in cols:
            return {}
        mask = (ctrl == name) & (status == "success")
        return {int(r): float(v) for r, v in zip(runs[mask], cols[column][mask]) if np.isfinite(v)}

    paired: list[PairedDifference] = []
    for i, a in enumerate(controllers):
        for b in controllers[i + 1:]:
            for column, _label, _unit in PAIRED_METRICS:
                va, vb = metric_by_run(a, column), metric_by_run(b, column)
                common = sorted(set(va) & set(vb))
                xa = np.array([va[r] for r in common])
                xb = np.array([vb[r] for r in common])
                d = xa - xb
                paired.append(PairedDifference(
                    a, b, column, len(common),
                    float(np.median(xa)) if len(d) else math.nan, float(np.median(xb)) if len(d) else math.nan,
                    float(np.median(d)) if len(d) else math.nan, bootstrap_median_ci(d), wilcoxon_p(d),
                    float(np.mean(d < 0)) if len(d) else math.nan))

    worst_rows: dict[str, list[dict[str, Any]]] = {}
    sample_cols = [c for c in cols if c.startswith("sample.")]
    for name in controllers:
        idx = np.flatnonzero((ctrl == name) & ~np.isin(status, NOT_STARTED))
        margin = cols.get("envelope_margin", np.full(len(status), np.nan))
        key = [(status[i] == "success", margin[i] if np.isfinite(margin[i]) else -math.inf, runs[i]) for i in idx]
        order = [idx[j] for j in sorted(range(len(idx)), key=lambda j: key[j])][:worst]
        worst_rows[name] = [{
            "run": int(runs[i]), "status": status[i], "margin": float(margin[i]),
            "violated_constraint": _text(cols.get("violated_constraint", [None] * len(status))[i]),
            "violation_time": float(cols["violation_time"][i]) if "violation_time" in cols else math.nan,
            "tau_peak": float(cols["tau_peak"][i]) if "tau_peak" in cols else math.nan,
            "samples": {c[len("sample."):]: cols[c][i] for c in sample_cols},
            "command": f"wmr-ftc campaign replay {out} --run {int(runs[i])} --controller {name}",
        } for i in order]

    parts = [f"{h.controller} {h.held}/{h.started} held ({_pct(h.fraction)}, {int(CONFIDENCE * 100)}% CI "
             f"{_pct(h.interval[0])}–{_pct(h.interval[1])})" for h in held_rows]
    headline = f"{spec.name}: {spec.runs} runs; " + "; ".join(parts)
    stalls = {name: c.get(BARRIER_STALL, 0) for name, c in counts.items() if c.get(BARRIER_STALL, 0)}
    if stalls:  # not held, and not violations either: undecided in float64
        headline += "; barrier stalls (undecided, not violations): " + ", ".join(f"{k} {v}" for k, v in stalls.items())
    return CampaignReport(out / "report.md", [], held_rows, paired, worst_rows, headline, counts)


def _text(x: Any) -> str | None:
    return x if isinstance(x, str) else None


def _md(text: str) -> str:
    """Escape a table cell's pipes."""
    return text.replace("|", "\\|")


def _pct(x: float) -> str:
    return "—" if not math.isfinite(x) else f"{100 * x:.1f} %"


def _g(x: Any, digits: int = 4) -> str:
    if x is None:
        return "—"
    if isinstance(x, (float, np.floating)):
        return "—" if not math.isfinite(x) else f"{x:.{digits}g}"
    return str(x)


# ----------------------------------------------------------------------------- figures
def _save(fig: Any, path: Path) -> Path:
    """``path`` (PNG, linked from report.md) and the same figure as PDF beside it (for papers)."""
    fig.savefig(path, dpi=FIGURE_DPI)
    fig.savefig(path.with_suffix(".pdf"))
    return path


def long_tailed(values: np.ndarray) -> bool:
    """Positive values spanning more than a decade above their median: draw on log axes."""
    values = np.asarray(values, dtype=float)
    values = values[np.isfinite(values)]
    return bool(len(values) > 1 and np.all(values > 0)
                and float(values.max()) > LONG_TAIL_RATIO * float(np.median(values)))


def histogram_figure(cols: dict[str, np.ndarray], controllers: Sequence[str]) -> Any:
    """A grid of panels (:data:`HIST_COLUMNS` across), one per metric, one step histogram
    per controller (completed runs), a legend in every panel; long-tailed metrics
    (:func:`long_tailed`) on a log x axis with logarithmic bins, counts on a log y axis."""
    from matplotlib.figure import Figure

    metrics = [m for m in HIST_METRICS if m[0] in cols]
    ncols = min(HIST_COLUMNS, max(len(metrics), 1))
    nrows = max(1, math.ceil(len(metrics) / ncols))
    fig = Figure(figsize=(4.6 * ncols, 3.3 * nrows), layout="constrained")
    axes = list(fig.subplots(nrows, ncols, squeeze=False).ravel())
    ok = cols["status"] == "success"
    for ax, (column, label, unit) in zip(axes, metrics):
        values = cols[column][ok & np.isfinite(cols[column])]
        ax.set_xlabel(f"{label} ({unit})" if unit else label)
        ax.set_ylabel("runs")
        ax.grid(True, which="both", alpha=0.3)
        if not len(values):
            ax.text(0.5, 0.5, "no completed run", transform=ax.transAxes, ha="center", va="center")
            continue
        lo, hi = float(values.min()), float(values.max())
        log = long_tailed(values)
        if log:
            bins = np.geomspace(lo, hi if hi > lo else lo * 10.0, HIST_BINS + 1)
            ax.set_xscale("log")
            ax.set_yscale("log")
        else:
            bins = np.linspace(lo, hi if hi > lo else lo + 1.0, HIST_BINS + 1)
        for name in controllers:
            v = cols[column][ok & (cols["controller"] == name)]
            ax.hist(v[np.isfinite(v)], bins=bins, histtype="step", linewidth=1.5, label=name)
        ax.legend(fontsize="small")
    for ax in axes[len(metrics):]:
        ax.set_visible(False)
    fig.suptitle("completed runs (status success); log axes where a metric is long-tailed")
    return fig


def grid_values(spec: Any) -> list[tuple[Any, ...]]:
    """The values of each grid key, in grid order (numbers, strings or booleans)."""
    return [tuple(d.params["values"]) for _, d in spec.samples if d.dist == "grid"]


def heatmap_grid(cols: dict[str, np.ndarray], spec: Any, controller: str, column: str,
                 worst: str) -> tuple[np.ndarray, np.ndarray]:
    """Cell [i, j] of the first two grid keys (value i of the first key, j of the second):
    the runs there aggregated by ``worst`` (``min`` or ``max``, over the further grid keys
    and the repeats too), and whether one of them left an envelope. NaN: no value."""
    shape = spec.grid_shape
    points = cols["grid_point"].astype(int)
    agg = np.nanmin if worst == "min" else np.nanmax
    grid = np.full(shape[:2], np.nan)
    violated = np.zeros(shape[:2], dtype=bool)
    rows = np.flatnonzero((cols["controller"] == controller) & (points >= 0))
    ii, jj = np.unravel_index(points[rows], shape)[:2]
    for i, j in set(zip(ii.tolist(), jj.tolist())):
        sel = rows[(ii == i) & (jj == j)]
        v = cols[column][sel]
        v = v[np.isfinite(v)]
        if len(v):
            grid[i, j] = agg(v)
        violated[i, j] = bool(np.any(cols["status"][sel] == "envelope_violation"))
    return grid, violated


def _index_ticks(ax: Any, axis: str, values: Sequence[Any]) -> None:
    """Cells sit at index positions 0..n-1; the grid values are their tick labels (uneven
    spacing and categories alike)."""
    setter = ax.set_xticks if axis == "x" else ax.set_yticks
    setter(range(len(values)), labels=[_g(v) for v in values])


def heatmap_figure(cols: dict[str, np.ndarray], controllers: Sequence[str], spec: Any, column: str,
                   label: str, worst: str) -> Any:
    """A heat map over the first two grid keys per controller (:func:`heatmap_grid`); x
    marks a point with a violation."""
    from matplotlib.figure import Figure

    keys = spec.grid_keys[:2]
    xv, yv = grid_values(spec)[:2]
    fig = Figure(figsize=(4.4 * len(controllers) + 1.0, 4.0), layout="constrained")
    axes = fig.subplots(1, len(controllers), squeeze=False)[0]
    grids = [heatmap_grid(cols, spec, name, column, worst) for name in controllers]
    finite = np.concatenate([g[np.isfinite(g)] for g, _ in grids]) if grids else np.empty(0)
    vmin, vmax = (float(finite.min()), float(finite.max())) if len(finite) else (0.0, 1.0)
    image = None
    for ax, name, (grid, violated) in zip(axes, controllers, grids):
        image = ax.imshow(grid.T, origin="lower", aspect="auto", cmap="viridis", vmin=vmin, vmax=vmax,
                          extent=(-0.5, len(xv) - 0.5, -0.5, len(yv) - 0.5))
        for i, j in zip(*np.nonzero(violated)):
            ax.plot(i, j, "x", color="red", markersize=6)
        _index_ticks(ax, "x", xv)
        _index_ticks(ax, "y", yv)
        ax.tick_params(axis="x", labelrotation=45)
        ax.set_title(name)
        ax.set_xlabel(key_label(keys[0]))
        ax.set_ylabel(key_label(keys[1]))
    if image is not None:
        import textwrap

        # wrapped so that a long label fits the height of the colour bar
        fig.colorbar(image, ax=list(axes), label="\n".join(textwrap.wrap(label, COLORBAR_WRAP)))
    return fig


def sweep_line_figure(cols: dict[str, np.ndarray], controllers: Sequence[str], spec: Any) -> Any:
    """For a one-key grid: envelope margin and peak torque at each grid value (index
    positions, the values as tick labels)."""
    from matplotlib.figure import Figure

    key = spec.grid_keys[0]
    values = grid_values(spec)[0]
    fig = Figure(figsize=(9, 3.4), layout="constrained")
    axes = fig.subplots(1, 2)
    points = cols["grid_point"].astype(int)
    for ax, (column, label, agg) in zip(axes, (("envelope_margin", "min envelope margin", np.nanmin),
                                               ("tau_peak", "max peak |τ| (N·m)", np.nanmax))):
        for name in controllers:
            mine = cols["controller"] == name
            ys = []
            for i in range(len(values)):
                v = cols[column][mine & (points == i)]
                ys.append(agg(v) if np.any(np.isfinite(v)) else np.nan)
            ax.plot(range(len(values)), ys, marker="o", label=name)
        _index_ticks(ax, "x", values)
        ax.set_xlabel(key_label(key))
        ax.set_ylabel(label)
    axes[0].legend(fontsize="small")
    return fig


# ----------------------------------------------------------------------------- report.md
def write_report(out: str | Path, *, worst: int = 5) -> CampaignReport:
    """Analyse the store ``out`` and write ``out/report.md`` with its PNG figures."""
    import warnings

    out = Path(out)
    spec = stored_spec(out)
    manifest = read_manifest(out)
    check = check_store(out, spec, manifest, deep=True)   # sha256 and page checksums of every chunk
    cols = _columns(read_store(out, exclude=[p for p, _ in check.bad]))
    report = _analyse(out, spec, cols, worst)
    report.unverified = check.bad
    if check.bad:
        report.headline += f" ({len(check.bad)} chunks failed verification and are left out)"
    controllers = list(spec.controller_names)
    figures: list[Path] = []
    with warnings.catch_warnings():
        warnings.simplefilter("ignore", RuntimeWarning)  # all-NaN cells of a sweep
        figures.append(_save(histogram_figure(cols, controllers), out / "histograms.png"))
        if len(spec.grid_keys) >= 2:
            figures.append(_save(heatmap_figure(cols, controllers, spec, "envelope_margin",
                                                "envelope margin 1 − max ratio (worst at the point)", "min"),
                                 out / "heatmap_margin.png"))
            figures.append(_save(heatmap_figure(cols, controllers, spec, "tau_peak",
                                                "peak |τ| (N·m, worst at the point)", "max"),
                                 out / "heatmap_tau_peak.png"))
        elif len(spec.grid_keys) == 1:
            figures.append(_save(sweep_line_figure(cols, controllers, spec), out / "sweep.png"))
    report.figures = figures

    lines = [f"# Campaign report: {spec.name}", ""]
    complete = manifest.get("complete")
    stored_runs = len(set(cols["run"].astype(int).tolist()))
    lines += [
        f"- runs: {spec.runs} ({stored_runs} stored{'' if complete else ', INCOMPLETE: resume the campaign'}), "
        f"controllers: {', '.join(controllers)}, master seed {spec.seed}",
        f"- base scenario: `{spec.base_source}`, engine `{spec.engine}`, spec hash `{manifest.get('spec_hash', '')[:16]}`",
        f"- package version {manifest.get('package_version')}, started {manifest.get('start_time')}, "
        f"ended {manifest.get('end_time')}",
    ]
    if spec.samples:
        lines.append("- sampled: " + "; ".join(f"`{k}` {_describe(d)}" for k, d in spec.samples))
    lines += _integrity_lines(check, manifest)
    lines += ["", "## Envelopes held", "",
              f"Fraction of the runs that could start whose envelopes held for the whole horizon "
              f"(status `success`), with the {int(CONFIDENCE * 100)} % Wilson interval. Samples whose initial "
              "state violates (7), (12) or (19) are counted as not started.", "",
              "| controller | held / started | fraction | 95 % CI | not started | min margin | median margin |",
              "|---|---|---|---|---|---|---|"]
    for h in report.held:
        lines.append(f"| {h.controller} | {h.held} / {h.started} | {_pct(h.fraction)} | {_pct(h.interval[0])} – "
                     f"{_pct(h.interval[1])} | {h.not_started} | {_g(h.min_margin)} | {_g(h.median_margin)} |")
    lines += ["", "Outcomes (`barrier_stall`: the step size collapsed next to an envelope with no state outside it, "
              "undecided in float64 and counted apart from `envelope_violation`, a bracketed crossing):", "",
              "| controller | " + " | ".join(_all_statuses(report)) + " |",
              "|---|" + "---|" * len(_all_statuses(report))]
    for name in controllers:
        lines.append(f"| {name} | " + " | ".join(str(report.status_counts[name].get(s, 0))
                                                  for s in _all_statuses(report)) + " |")
    lines += ["", "## Paired differences", "",
              "Same sampled scenario for every controller; runs that both controllers completed. "
              f"Median of (A − B) with a {int(CONFIDENCE * 100)} % percentile-bootstrap interval "
              f"({BOOTSTRAP_RESAMPLES} resamples, seed {BOOTSTRAP_SEED}) and the two-sided Wilcoxon signed-rank "
              "p-value; 'A < B' is the fraction of runs where A's value is the smaller.", "",
              "| A | B | metric | n | median A | median B | median A − B | 95 % CI | Wilcoxon p | A < B |",
              "|---|---|---|---|---|---|---|---|---|---|"]
    labels = {c: _md(f"{label} ({unit})") for c, label, unit in PAIRED_METRICS}
    for p in report.paired:
        lines.append(f"| {p.a} | {p.b} | {labels[p.metric]} | {p.n} | {_g(p.median_a)} | {_g(p.median_b)} | "
                     f"{_g(p.median_diff)} | [{_g(p.interval[0])}, {_g(p.interval[1])}] | {_g(p.p_value, 3)} | "
                     f"{_pct(p.a_smaller)} |")
    lines += ["", "## Worst runs", "",
              "Violations first, then the smallest envelope margin. Replay one as a single scenario with its command "
              "(reference engine; add `--scenario-out run.toml` for a scenario file).", ""]
    for name in controllers:
        lines += [f"### {name}", "", "| run | status | margin | violated | at (s) | peak τ | sampled | replay |",
                  "|---|---|---|---|---|---|---|---|"]
        for w in report.worst[name]:
            sampled = ", ".join(f"{k} = {_g(v)}" for k, v in w["samples"].items())
            lines.append(f"| {w['run']} | {w['status']} | {_g(w['margin'])} | {_md(w['violated_constraint'] or '—')} | "
                         f"{_g(w['violation_time'])} | {_g(w['tau_peak'])} | {sampled} | `{w['command']}` |")
        lines.append("")
    lines += ["## Figures", ""]
    for fig in figures:
        lines += [f"![{fig.stem}]({fig.name})", ""]
    report.path.write_text("\n".join(lines), encoding="utf-8")
    return report


def _integrity_lines(check: Any, manifest: dict[str, Any]) -> list[str]:
    """The store's verification: chunks verified, left out, quarantined earlier."""
    lines = [f"- store: {len(check.good)} chunks verified (sha256 recorded in the manifest, Parquet page "
             "checksums)" + (f", {len(check.adopted)} of them without a recorded checksum (verified by "
                             "content)" if check.adopted else "")]
    for path, reason in check.bad:
        lines.append(f"- **left out, failed verification**: `runs/{path.name}`: {_md(reason)}; resume the "
                     "campaign to quarantine and re-run it")
    quarantined = manifest.get("quarantined", [])
    if quarantined:
        lines.append(f"- quarantined earlier and re-run: {len(quarantined)} files, e.g. " + "; ".join(
            f"`{q.get('file')}` → `{q.get('moved_to')}` ({_md(str(q.get('reason')))})" for q in quarantined[:3]))
    return lines


def _all_statuses(report: CampaignReport) -> list[str]:
    return sorted({s for counts in report.status_counts.values() for s in counts})


def _describe(dist: Any) -> str:
    p = dist.params
    if dist.dist in ("uniform", "log_uniform"):
        return f"{dist.dist.replace('_', '-')}[{_g(p['low'])}, {_g(p['high'])}]"
    if dist.dist == "normal":
        return f"normal({_g(p['mean'])}, {_g(p['std'])}) in [{_g(p['low'])}, {_g(p['high'])}]"
    if dist.dist == "grid":
        v = p["values"]
        return f"grid of {len(v)} ({_g(v[0])} … {_g(v[-1])})"
    if dist.dist == "choice":
        return f"choice of {list(p['values'])}"
    return dist.dist
