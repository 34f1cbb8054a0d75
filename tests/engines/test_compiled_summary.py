"""The compiled summary path against summarize() of a full run; the full path's compiled
signals; the RHS free of reference counting.

Why the agreement tolerance is tight: ``compiled.run_summary`` runs the same kernel as
``compiled.run`` (same steps, same dense output at the same grid times) and evaluates the
same ``laws`` functions at each sample, so both paths see bit-identical samples on any
CPU; they differ only in the order of the floating-point sums (the trapezoid and
total-variation sums are accumulated sample by sample here, by numpy's pairwise
summation in summarize()). Over n = 60,001 samples the running sum's rounding error is
at most n * eps ~ 60,001 * 1.1e-16 ~ 7e-12 of the sum of |terms| (measured: 1.5e-14), so
1e-10 relative holds on every CPU; maxima, minima, peaks and counts are exact.
"""

from __future__ import annotations

import os
import subprocess
import sys
import textwrap

import numpy as np
import pytest

import wmr_ftc
from wmr_ftc import laws
from wmr_ftc.engines import compiled
from wmr_ftc.metrics import summarize, window_metrics
from wmr_ftc.presets import figure_eight_scenario, paper_scenario

SUM_RTOL = 1e-10   # see the module docstring
DEFAULT = {"rtol": 1e-8, "atol": 1e-10}


def _flat(data, prefix=""):
    out = {}
    if isinstance(data, dict):
        for key, value in data.items():
            out.update(_flat(value, f"{prefix}.{key}"))
    elif isinstance(data, list):
        for i, value in enumerate(data):
            out.update(_flat(value, f"{prefix}[{i}]"))
    else:
        out[prefix] = data
    return out


def _assert_same_summary(full: dict, fast: dict) -> None:
    a, b = _flat(full), _flat(fast)
    assert list(a) == list(b)  # exactly the keys, in the same order
    for key, value in a.items():
        if key == ".wall_time_s":
            continue
        other = b[key]
        if isinstance(value, float) and value is not None:
            assert other == pytest.approx(value, rel=SUM_RTOL, abs=1e-300), key
        else:
            assert other == value, key


SCENARIOS = {
    "paper-mixed_gain": lambda: paper_scenario("mixed_gain"),
    "paper-variable_gain": lambda: paper_scenario("variable_gain"),
    "paper-fixed_gain": lambda: paper_scenario("fixed_gain"),
    "figure-eight-disturbance-ramp": figure_eight_scenario,
    "violating-printed-sign": lambda: paper_scenario("variable_gain_printed"),
    "fault-onsets-between-grid-times": lambda: _off_grid_onsets(),
}


def _off_grid_onsets():
    """The paper scenario with its fault onsets between two grid times (as a campaign samples
    them): the trapezoid piece across each window edge belongs to no window."""
    import dataclasses

    scn = paper_scenario("variable_gain", horizon=30.0)
    right = dataclasses.replace(scn.faults.right, onset=7.0123456)
    left = dataclasses.replace(scn.faults.left, onset=19.9876543)
    return dataclasses.replace(scn, faults=dataclasses.replace(scn.faults, right=right, left=left))


@pytest.mark.parametrize("name", list(SCENARIOS))
def test_summary_path_equals_summarize_of_the_full_run(name):
    scn = SCENARIOS[name]()
    full = summarize(wmr_ftc.simulate(scn, engine="compiled"))
    fast = compiled.run_summary(scn, **DEFAULT)
    _assert_same_summary(full, fast)
    if name.startswith("violating"):
        assert fast["status"] in ("envelope_violation", "internal_barrier") and fast["violated_constraint"] is not None
        assert fast["windows"][1]["u_peak"] == [None, None] and fast["envelope_margin"] == 0.0
    else:
        assert fast["status"] == "success" and len(fast["windows"]) == 3


def test_figure_eight_has_what_the_agreement_test_needs():
    scn = figure_eight_scenario()
    assert isinstance(scn.faults.right, wmr_ftc.faults.Ramp) and scn.disturbance.kind == "sinusoid"


def test_batch_summary_and_whole_run_window():
    scns = [_off_grid_onsets(), paper_scenario("variable_gain_printed", horizon=2.0)]
    sums = wmr_ftc.simulate_batch(scns, workers=2, summary=True, whole_run=True, summary_sampling="grid")
    for scn, s in zip(scns, sums):
        result = wmr_ftc.simulate(scn, engine="compiled")
        whole = s.pop("whole_run")
        _assert_same_summary(summarize(result), s)
        _assert_same_summary(window_metrics(result, 0.0, float(result.t[-1]), closed=True), whole)
    # the reference engine's summaries take the full path, with the same keys
    ref = wmr_ftc.simulate_batch(scns[:1], engine="reference", workers=1, summary=True, whole_run=True)[0]
    assert list(ref) == list(sums[0]) + ["whole_run"]
    # the default sampling is the accepted steps' (tested below)
    batch = wmr_ftc.simulate_batch(scns[:1], workers=1, summary=True)[0]
    alone = compiled.run_summary(scns[0], **DEFAULT, sample_dt=0)
    assert batch.pop("wall_time_s") > 0 and alone.pop("wall_time_s") > 0 and batch == alone
    with pytest.raises(wmr_ftc.ConfigError, match=r"`summary_sampling`: expected one of steps, grid, got 'every'"):
        wmr_ftc.simulate_batch(scns, summary=True, summary_sampling="every")


# ------------------------------------------------------------------ the accepted-step path
FINE_DT = 1e-4
TIGHT = {"rtol": 1e-11, "atol": 1e-13}
# relative: a rtol 1e-8 run's states are within 1.6e-6 of their range of a rtol 1e-13
# solution (the paper scenario, benchmarks/speed.json), so no metric computed from them is
# determined to better than ~1e-6 of itself
INTEGRATION_ACCURACY = 1e-6


def _numbers(summary: dict) -> dict:
    return {k: v for k, v in _flat(summary).items() if isinstance(v, (int, float)) and not isinstance(v, bool)
            and not k.endswith((".wall_time_s", ".samples", ".nfev"))}


@pytest.mark.parametrize("name", [n for n in SCENARIOS if not n.startswith("violating")])
def test_accepted_step_summary_is_as_accurate_as_the_integration(name):
    """The accepted-step path against the truth, approximated by the grid path on a 0.1 ms
    grid (same kernel, same steps: the sampling never changes the step control).

    Why the bound: peaks, trapezoid integrals and total variation on a grid err
    quadratically in its spacing, so the 0.1 ms grid's own sampling error is 1 % of the
    1 ms grid's, and |steps - fine| <= 1.02 |grid - fine| says the accepted-step path is at
    least as close to the truth as the 1 ms grid that summarize() reads. Where the 1 ms grid
    happens to sample a metric exactly (a peak on a grid time, where the 0.1 ms grid
    misses the same neighbouring true peak as the 1 ms grid), the accepted-step path may
    still differ by the integration's own error: the larger of INTEGRATION_ACCURACY and the
    change of the fine-grid metric from rtol 1e-8 to 1e-11 (measured: up to 5e-6 on the
    paper runs, 2e-2 on a near-zero total variation of the fixed-gain law). No sampling
    is more accurate than the states it samples."""
    scn = SCENARIOS[name]()
    fine = _numbers(compiled.run_summary(scn, **DEFAULT, sample_dt=FINE_DT))
    tight = _numbers(compiled.run_summary(scn, **TIGHT, sample_dt=FINE_DT))
    grid = _numbers(compiled.run_summary(scn, **DEFAULT))
    steps_summary = compiled.run_summary(scn, **DEFAULT, sample_dt=0)
    steps = _numbers(steps_summary)
    assert list(steps) == list(fine)
    for key, truth in fine.items():
        bound = 1.02 * abs(grid[key] - truth) + max(abs(tight[key] - truth), INTEGRATION_ACCURACY * abs(truth))
        assert abs(steps[key] - truth) <= bound, (key, steps[key], truth, grid[key], tight[key])
    grid_summary = compiled.run_summary(scn, **DEFAULT)
    for key in ("status", "message", "violation_time", "violated_constraint", "direction", "engine", "t_end"):
        assert steps_summary[key] == grid_summary[key], key
    assert steps_summary["status"] == "success" and steps_summary["t_end"] == scn.horizon
    # four samples a step (steps of 5-15 ms at rtol 1e-8), fewer than the 1 ms grid's
    assert sum(w["samples"] for w in steps_summary["windows"]) < sum(w["samples"] for w in grid_summary["windows"])


def test_accepted_step_summary_of_a_violating_run_covers_it_to_the_last_accepted_state():
    """The run's outcome is the integrator's (the same steps), so status, constraint, time and
    message are those of the grid path; the accepted-step samples reach the last accepted
    state, which the grid path's samples (1 ms apart) stop short of."""
    scn = paper_scenario("variable_gain_printed")
    grid = compiled.run_summary(scn, **DEFAULT)
    steps = compiled.run_summary(scn, **DEFAULT, sample_dt=0)
    for key in ("status", "message", "violation_time", "violated_constraint", "envelope_margin"):
        assert steps[key] == grid[key], key
    assert steps["status"] == "internal_barrier"
    assert grid["t_end"] < steps["t_end"] <= steps["violation_time"]
    assert grid["max_z3_over_k3"] < steps["max_z3_over_k3"] < 1.0  # closer to the violated envelope
    assert steps["windows"][1]["u_peak"] == [None, None]


def test_accepted_step_whole_run_adds_up_its_windows():
    scn = _off_grid_onsets()
    s = compiled.run_summary(scn, **DEFAULT, sample_dt=0, whole_run=True)
    whole, wins = s["whole_run"], s["windows"]
    assert whole["samples"] == sum(w["samples"] for w in wins)
    for i in range(2):
        assert whole["u_peak"][i] == max(w["u_peak"][i] for w in wins)
        assert whole["tau_peak"][i] == max(w["tau_peak"][i] for w in wins)
        # no panel crosses a window edge (edges are integration breakpoints): the integrals add up
        assert whole["u_energy"][i] == pytest.approx(sum(w["u_energy"][i] for w in wins), rel=1e-12)
        assert whole["u_tv_per_s"][i] * scn.horizon == pytest.approx(
            sum(w["u_tv_per_s"][i] * (w["t_end"] - w["t_start"]) for w in wins), rel=1e-12)


def test_coarser_summary_grid_samples_what_a_coarser_output_grid_holds():
    import dataclasses

    scn = paper_scenario("mixed_gain", horizon=10.0)
    coarse = dataclasses.replace(scn, solver=dataclasses.replace(scn.solver, output_dt=0.01))
    _assert_same_summary(summarize(wmr_ftc.simulate(coarse, engine="compiled")),
                         compiled.run_summary(scn, **DEFAULT, sample_dt=0.01))


# ------------------------------------------------------------------ the full path
def test_compiled_signals_are_the_laws_signals():
    """The signals pass on the model tuples gives bit for bit what the array functions of
    laws give (the same equations, only the parameters' container differs)."""
    scn = figure_eight_scenario()
    r = wmr_ftc.simulate(scn, engine="compiled")
    np.testing.assert_array_equal(r.signals, laws.closed_loop_signals(scn.encode(), r.t, r.states))


def test_output_at_accepted_steps():
    scn = paper_scenario("mixed_gain", horizon=45.0)
    grid = wmr_ftc.simulate(scn, engine="compiled")
    steps = compiled.run(scn, **DEFAULT, output_dt=0)
    assert steps.success and steps.provenance["nfev"] < grid.provenance["nfev"]  # no dense-output stages
    assert len(steps.t) == steps.provenance["n_steps"] + 1 and np.all(np.diff(steps.t) > 0)
    assert steps.t[0] == 0.0 and steps.t[-1] == 45.0
    # the segment ends are accepted steps and grid points: the same states, bit for bit
    for t in (20.0, 40.0, 45.0):
        np.testing.assert_array_equal(steps.states[steps.t == t], grid.states[grid.t == t])
    assert np.isfinite(steps.signals).all()


def test_output_buffer_grows_when_the_steps_do_not_fit(monkeypatch):
    scn = paper_scenario("mixed_gain", horizon=5.0)
    big = compiled.run(scn, **DEFAULT, output_dt=0)
    monkeypatch.setattr(compiled, "STEPS_CAPACITY", 7)
    small = compiled.run(scn, **DEFAULT, output_dt=0)
    np.testing.assert_array_equal(big.t, small.t)
    np.testing.assert_array_equal(big.states, small.states)


# ------------------------------------------------------------------ no reference counting
_NRT_PROBE = textwrap.dedent("""
    import re
    import numba
    import numpy as np
    from wmr_ftc import laws
    from wmr_ftc.presets import figure_eight_scenario

    def nrt_calls(dispatcher):
        (sig,) = dispatcher.signatures
        return len(re.findall(r"call [^\\n]*@NRT_(?:incref|decref)", dispatcher.inspect_llvm(sig)))

    m, terms = laws.model(figure_eight_scenario().encode())
    laws.closed_loop_derivative(m, terms, 1.0, 0.1, 0.2, 0.3, 0.4, 0.5, laws.NO_LAW_STATE)
    laws.signals_of(m, terms, 1.0, 0.1, 0.2, 0.3, 0.4, 0.5, laws.NO_LAW_STATE)

    @numba.njit(no_cpython_wrapper=True)
    def leaf(p, i):
        return p[i] * 2.0

    @numba.njit
    def control(p):  # passes an array to a non-inlined function: reference counted
        return leaf(p, 0) + leaf(p, 1)

    control(np.ones(2))
    print(nrt_calls(laws.closed_loop_derivative), nrt_calls(laws.signals_of), nrt_calls(control))
""")


def test_closed_loop_on_the_model_has_no_reference_counting(tmp_path):
    """The RHS and the signals the compiled kernel calls in its loop compile without a
    single NRT incref/decref (numba's reference counting of arrays), measured in numba's
    LLVM IR; the probe itself sees them in a function that passes an array around.
    A fresh process with an empty cache: cached code cannot be inspected."""
    env = dict(os.environ, WMR_FTC_CACHE_DIR=str(tmp_path), NUMBA_DISABLE_JIT="0")
    out = subprocess.run([sys.executable, "-c", _NRT_PROBE], capture_output=True, text=True, env=env, timeout=600)
    assert out.returncode == 0, out.stderr
    rhs, signals, control = (int(v) for v in out.stdout.split())
    assert control > 0, "the probe no longer sees reference counting"
    assert rhs == 0 and signals == 0, (rhs, signals)


def test_accepted_step_summary_on_rk45_samples_its_own_dense_output():
    """RK45's 4th-order dense output (Q) instead of DOP853's (F): the metrics agree with the
    DOP853 run on a 0.1 ms grid to RK45's own accuracy. RK45 at rtol 1e-8 ends 1.7e-5 of each
    state's range from a rtol 1e-13 solution (benchmarks/README.md, "Method choice"); the
    controller's gains amplify that into u and its variation, so 1e-4 of each metric."""
    scn = paper_scenario("mixed_gain", horizon=30.0)
    steps = _numbers(compiled.run_summary(scn, **DEFAULT, method="RK45", sample_dt=0))
    fine = _numbers(compiled.run_summary(scn, **DEFAULT, sample_dt=FINE_DT))
    for key, truth in fine.items():
        assert steps[key] == pytest.approx(truth, rel=1e-4, abs=1e-12), key
