"""Controllers with a state (issue 27 item 2): a user law declares states with initial values
and units; every engine integrates them, results record them, and bad declarations are named."""

from __future__ import annotations

import dataclasses
import math
import subprocess
import sys
from pathlib import Path

import numpy as np
import pytest

import wmr_ftc
from wmr_ftc import laws, metrics, user_laws
from wmr_ftc.baselines.adaptive_ftc import THETA_MIN, adaptive_ftc, projected_rate
from wmr_ftc.baselines.kanayama import wheel_speed_commands
from wmr_ftc.controllers import Controller
from wmr_ftc.engines.compiled import run_summary
from wmr_ftc.engines.sampled import simulate_sampled
from wmr_ftc.errors import ConfigError
from wmr_ftc.presets import paper_scenario
from wmr_ftc.realtime import RealTimeController
from wmr_ftc.results import SimulationResult
from wmr_ftc.scenario import SampledData
from wmr_ftc.scenario_format import scenario_from_toml, scenario_to_toml

sys.path.insert(0, str(Path(__file__).resolve().parent))  # user_law_examples

CLOCKED = "user_law_examples:clocked_mixed"
ADAPTIVE = "wmr_ftc.baselines.adaptive_ftc:adaptive_ftc"
RTOL, ATOL = 1e-8, 1e-10


def scenario(law=CLOCKED, horizon=2.0, initial_state=None, gains=None):
    return dataclasses.replace(paper_scenario(horizon=horizon),
                               controller=Controller(law=law, gains=gains, initial_state=initial_state))


# ----------------------------------------------------------------------------- analytic values
@pytest.mark.parametrize("engine", ["compiled", "reference"])
def test_a_clock_state_reads_the_time_and_an_integral_state_the_area_under_e(engine):
    """d clock/dt = 1 from 0.5: clock(t) = 0.5 + t, integrated exactly by every Runge-Kutta
    step (a constant derivative), so to rounding: the sum of n_steps step lengths, each rounded
    (relative 2.2e-16), stays within 1e-12 of t. d area/dt = e: area(T) is the integral of e,
    which the trapezoid rule on the 1 ms output grid approximates with error at most
    T h^2 max|e''| / 12 (max|e''| bounded by the grid's own second differences, doubled
    for what they miss between samples), and the integration adds at most its step-control
    error n_steps (atol + rtol area) (the state has no feedback on itself: no error growth)."""
    r = wmr_ftc.simulate(scenario(), engine=engine)
    assert r.status == "success", r.message
    assert r.law_state_names == ("clock", "area") and r.law_state_units == ("s", "m s")
    np.testing.assert_allclose(r["clock"], 0.5 + r.t, rtol=0, atol=1e-12)
    h = float(np.diff(r.t).max())
    e2 = np.abs(np.diff(r["e"], 2)).max() / h**2
    n_steps = r.provenance.get("n_steps", r.provenance["nfev"])
    bound = r.t[-1] * h**2 * 2 * e2 / 12 + n_steps * (ATOL + RTOL * r["area"][-1])
    assert abs(r["area"][-1] - np.trapezoid(r["e"], r.t)) <= bound
    assert r["area"][0] == 0.0 and np.all(np.diff(r["area"]) > 0)


def test_the_initial_state_is_declared_or_given_by_name():
    r = wmr_ftc.simulate(scenario(horizon=0.1, initial_state={"clock": 3.0}), engine="compiled")
    assert r["clock"][0] == 3.0 and r["area"][0] == 0.0
    text = scenario_to_toml(scenario(initial_state={"clock": 3.0}))
    assert "[controller.initial_state]" in text
    assert scenario_from_toml(text) == scenario(initial_state={"clock": 3.0})


# ----------------------------------------------------------------------------- engines agree
def test_engines_agree_on_a_stateful_law():
    """The adaptive FTC baseline on the paper scenario (its estimates move: the start-up's speed
    error drives them up, leakage back): the compiled and the reference engine must agree within
    the global integration error of one run, estimated as its distance to a run at rtol 1e-12,
    on the plant's states and on the law's (as tests/test_user_laws.py derives for a memoryless
    law)."""
    scn = scenario(ADAPTIVE, horizon=3.0)
    ref = wmr_ftc.simulate(scn, engine="reference")
    comp = wmr_ftc.simulate(scn, engine="compiled")
    tight = wmr_ftc.simulate(scn, engine="compiled", rtol=1e-12, atol=1e-14)
    assert ref.status == comp.status == tight.status == "success", (ref.message, comp.message)
    both = [np.column_stack([r.states, r.law_states]) for r in (ref, comp, tight)]
    span = np.ptp(both[2], axis=0)
    assert np.ptp(tight["theta_hat1"]) > 0.1  # the estimate does move
    global_error = (np.abs(both[1] - both[2]).max(axis=0) / span).max()
    deviation = (np.abs(both[0] - both[1]).max(axis=0) / span).max()
    assert 0.0 < global_error < 1e-6
    assert deviation <= global_error, (deviation, global_error)


def test_the_summary_path_integrates_the_state_as_the_full_path():
    """run_summary on the scenario's grid samples the same states as simulate(compiled) (the same
    kernel, the same steps): its metrics equal summarize() of the full run to rounding (rel 1e-9,
    as tests/test_user_laws.py derives for user laws). A summary path that ignored the law's state
    would give the adaptive law other torques (u = theta_hat nu)."""
    scn = scenario(ADAPTIVE, horizon=3.0)
    full = metrics.summarize(wmr_ftc.simulate(scn, engine="compiled"))
    summ = run_summary(scn, rtol=RTOL, atol=ATOL)
    for key in ("iae_e", "ise_e", "final_e", "max_e_over_k", "min_controllability_margin"):
        assert summ[key] == pytest.approx(full[key], rel=1e-9), key
    for wf, ws in zip(full["windows"], summ["windows"]):
        for key in ("u_peak", "tau_peak", "u_rms", "u_tv_per_s", "u_energy"):
            if key in wf:
                assert ws[key] == pytest.approx(wf[key], rel=1e-9), key


# ----------------------------------------------------------------------------- sampled loop
def test_the_sampled_loop_advances_the_state_once_per_sample_by_the_held_rate():
    """xi_k = xi_k-1 + T dxi_k-1 (the module notes): the clock reads 0.5 + t_k at every sample
    t_k (to rounding, sums of T), held between samples; the area is the left Riemann sum T sum
    e(t_j) of the position error of the law's input, the measurement (here noise-free: the true
    e at the samples)."""
    scn = scenario(horizon=0.5)
    sd = SampledData(rate_hz=100.0)
    r = simulate_sampled(scn, sd)
    assert r.status == "success", r.message
    period = 0.01
    k = np.floor(r.t / period + 1e-9)
    k[-1] = k[-2]  # the last row holds the last sample's state
    np.testing.assert_allclose(r["clock"], 0.5 + k * period, rtol=0, atol=1e-12)
    at_samples = np.isclose(r.t / period, np.round(r.t / period), atol=1e-9)
    e_samples = r["e"][at_samples][:-1]  # e at t_0 .. t_(n-1)
    assert r["area"][-1] == pytest.approx(period * e_samples[:-1].sum(), rel=1e-12)


def test_the_realtime_controller_advances_its_state_by_the_time_between_samples():
    ctrl = RealTimeController(scenario())
    assert ctrl.law_state == {"clock": 0.5, "area": 0.0}
    pose, wheels = (4.1355, 3.9355, 0.7584), (0.0, 0.0)
    ctrl.step(0.0, pose, wheels)
    assert ctrl.law_state["clock"] == 0.5          # the first sample integrates nothing
    e0 = ctrl.diagnostics["e"]
    ctrl.step(0.02, pose, wheels)
    assert ctrl.law_state["clock"] == pytest.approx(0.52, abs=1e-15)
    assert ctrl.law_state["area"] == pytest.approx(0.02 * e0, rel=1e-15)
    ctrl.step(0.02, pose, wheels)                 # the same time again: nothing to integrate
    assert ctrl.law_state["clock"] == pytest.approx(0.52, abs=1e-15)
    ctrl.reset(0.0)
    assert ctrl.law_state == {"clock": 0.5, "area": 0.0}


# ----------------------------------------------------------------------------- results
@pytest.mark.parametrize("compact", [False, True])
def test_a_result_saves_and_loads_the_law_state(tmp_path, compact):
    r = wmr_ftc.simulate(scenario(horizon=0.2), engine="compiled")
    back = SimulationResult.load(r.save(tmp_path / "r.npz", compact=compact))
    assert back.law_state_names == r.law_state_names and back.law_state_units == r.law_state_units
    np.testing.assert_array_equal(back["area"], r["area"])
    np.testing.assert_allclose(back.signals, r.signals, rtol=0, atol=0)
    assert "clock" in back.names


# ----------------------------------------------------------------------------- the adaptive baseline
def test_adaptive_ftc_by_hand():
    """u_i = theta_hat_i k_v s_i and d theta_hat_i/dt = gamma s_i k_v s_i - sigma (theta_hat_i - 1),
    s_i = v_i_c - v_i (module notes), at one state, against the formulas written out here."""
    state = (4.0, 4.1, 0.6, 3.0, 2.0)
    ref = (4.2, 4.0, -0.35, 0.35, -0.02, -0.03)
    robot = (0.15, 0.75)
    g = (1.0, 4.0, 4.0, 5.0, 0.05, 0.1, 10.0)
    xi = (1.5, 9.99)
    v1c, v2c = wheel_speed_commands(state, ref, robot, 1.0, 4.0, 4.0)
    s1, s2 = v1c - 3.0, v2c - 2.0
    out = adaptive_ftc(0.0, state, ref, (1.0,) * 4, (0.0,) * 16, robot, g, xi)
    assert out[0] == pytest.approx(1.5 * 5.0 * s1, rel=1e-14)
    assert out[1] == pytest.approx(9.99 * 5.0 * s2, rel=1e-14)
    assert out[2] == pytest.approx(0.05 * 5.0 * s1 * s1 - 0.1 * 0.5, rel=1e-14)
    assert out[3] == pytest.approx(0.05 * 5.0 * s2 * s2 - 0.1 * 8.99, rel=1e-14)


@pytest.mark.parametrize("theta, rate, expected", [
    (10.0, 1.0, 0.0), (10.0, -1.0, -1.0), (THETA_MIN, -1.0, 0.0), (THETA_MIN, 1.0, 1.0), (5.0, -2.0, -2.0)])
def test_the_projection_stops_an_update_that_leaves_the_box(theta, rate, expected):
    assert projected_rate(theta, rate, 10.0) == expected


def test_adaptive_ftc_keeps_its_estimates_in_the_box_and_holds_the_paper_scenario():
    r = wmr_ftc.simulate(scenario(ADAPTIVE, horizon=10.0), engine="compiled")
    assert r.status == "success", r.message
    # the projection acts on the rate: an accepted step may pass a bound by its step's growth
    # at most, h gamma k_v s^2 with h <= 1 ms here: well below 1e-3
    for name in ("theta_hat1", "theta_hat2"):
        assert THETA_MIN - 1e-9 <= r[name].min() and r[name].max() <= 10.0 + 1e-3


# ----------------------------------------------------------------------------- bad input
@pytest.mark.parametrize("kwargs, match", [
    ({"states": {"a": 0.0}}, r"`control_law.units.a`: expected the state's unit, a string"),
    ({"states": {"a": 0.0}, "units": {"a": "1", "b": "m"}}, r"`control_law.units`: expected units of the "
                                                             r"declared states \['a'\] only, got \['b'\]"),
    ({"units": {"a": "1"}}, r"`control_law.units`: expected no units without states"),
    ({"states": {"a": math.nan}, "units": {"a": "1"}}, r"`control_law.states.a`: expected a finite number"),
    ({"states": {"e": 0.0}, "units": {"e": "1"}}, r"`control_law.states`: expected names other than the run's"),
    ({"states": {f"s{i}": 0.0 for i in range(9)}, "units": {f"s{i}": "1" for i in range(9)}},
     r"`control_law.states`: expected at most 8 states"),
])
def test_a_bad_state_declaration_is_refused_naming_it(kwargs, match):
    with pytest.raises(ConfigError, match=match):
        user_laws.control_law(**kwargs)


def test_a_law_whose_rates_do_not_match_its_states_is_refused():
    with pytest.raises(ConfigError, match=r"`controller.law`: the law user_law_examples:one_rate_for_two_states "
                                          r"returns 3 value\(s\) .* but declares 2 state\(s\) \(a, b\): "
                                          r"expected 4 floats"):
        Controller(law="user_law_examples:one_rate_for_two_states")


@pytest.mark.parametrize("initial, match", [
    ({"clok": 1.0}, r"`controller.initial_state.clok`: unknown state of user_law_examples:clocked_mixed \(it has "
                    r"clock, area\) \(did you mean `clock`\?\)"),
    ({"clock": math.inf}, r"`controller.initial_state.clock`: expected a finite number"),
    ([1.0, 2.0], r"`controller.initial_state`: expected a table"),
])
def test_a_bad_initial_state_is_refused_naming_it(initial, match):
    with pytest.raises(ConfigError, match=match):
        scenario(initial_state=initial)


def test_a_builtin_law_has_no_initial_state():
    with pytest.raises(ConfigError, match=r"`controller.initial_state`: expected no initial state for the "
                                          r"built-in law mixed_gain"):
        Controller(law="mixed_gain", initial_state={"x": 1.0})


def test_a_state_derivative_that_is_not_finite_at_the_start_is_refused():
    with pytest.raises(ConfigError, match=r"`controller.law`: expected a law whose u and state derivative are "
                                          r"finite .* \(the derivative of its state is not finite: dblow/dt = nan\)"):
        scenario("user_law_examples:nan_rate_at_start")


@pytest.mark.parametrize("engine", ["compiled", "reference"])
def test_a_state_that_turns_non_finite_ends_the_run_naming_the_law_and_the_state(engine):
    r = wmr_ftc.simulate(scenario("user_law_examples:state_fails_at_50ms", horizon=0.2), engine=engine)
    assert r.status == "integration_failure"
    assert "the state of the control law user_law_examples:state_fails_at_50ms turned non-finite" in r.message
    assert "fuse" in r.message
    assert r.t[-1] <= 0.05 + 1e-9


def test_the_cli_refuses_a_bad_initial_state_in_one_line(tmp_path):
    text = scenario_to_toml(scenario()).replace("[controller.initial_state]", "")
    text += "\n[controller.initial_state]\nclok = 1.0\n"
    path = tmp_path / "s.toml"
    path.write_text(text)
    env = {"PYTHONPATH": str(Path(__file__).resolve().parent)}
    proc = subprocess.run([sys.executable, "-m", "wmr_ftc.cli", "scenario", "check", str(path)],
                          capture_output=True, text=True, env={**__import__("os").environ, **env})
    assert proc.returncode == 2, proc.stderr
    assert proc.stderr.strip().count("\n") == 0 and "controller.initial_state.clok" in proc.stderr
    assert "Traceback" not in proc.stderr


def test_exports_carry_the_law_state_with_its_declared_units(tmp_path):
    pytest.importorskip("xarray")
    from wmr_ftc.export import to_xarray, write_mat
    from scipy.io import loadmat
    r = wmr_ftc.simulate(scenario(horizon=0.05), engine="compiled")
    ds = to_xarray(r)
    assert ds["area"].attrs["units"] == "m s" and ds["clock"].attrs["units"] == "s"
    np.testing.assert_array_equal(ds["area"].values, r["area"])
    mat = loadmat(write_mat(r, tmp_path / "r.mat"))
    np.testing.assert_array_equal(mat["clock"].ravel(), r["clock"])


def test_the_html_report_shows_the_law_state():
    pytest.importorskip("plotly")
    from wmr_ftc.html_report import run_figures
    r = wmr_ftc.simulate(scenario(horizon=0.05), engine="compiled")
    figs = run_figures(r)
    names = [trace.name for trace in figs["law-state"].data]
    assert names == ["clock (s)", "area (m s)"]
    np.testing.assert_array_equal(figs["law-state"].data[0].y, r["clock"])
    assert "law-state" not in run_figures(wmr_ftc.simulate(paper_scenario(horizon=0.05), engine="compiled"))
