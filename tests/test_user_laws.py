"""User-defined control laws (wmr_ftc.user_laws): every engine, the batch API, campaigns,
the sampled loop and the real-time controller run them; bad laws are named clearly."""

from __future__ import annotations

import dataclasses
import importlib.util
import math
import sys
from pathlib import Path

import numpy as np
import pytest

import wmr_ftc
from wmr_ftc import laws, metrics, user_laws
from wmr_ftc.baselines.kanayama import kanayama
from wmr_ftc.controllers import Controller
from wmr_ftc.envelopes import Envelope, Envelopes
from wmr_ftc.errors import ConfigError, UnsupportedByEngine
from wmr_ftc.realtime import RealTimeController
from wmr_ftc.engines.sampled import simulate_sampled
from wmr_ftc.scenario import InitialState, SampledData
from wmr_ftc.presets import paper_scenario
from wmr_ftc.scenario_format import scenario_from_toml, scenario_to_toml

sys.path.insert(0, str(Path(__file__).resolve().parent))  # user_law_examples (also under --import-mode=importlib)

KANAYAMA = "wmr_ftc.baselines.kanayama:kanayama"
COPY = "user_law_examples:mixed_copy"


def with_law(scn, law, gains=None):
    return dataclasses.replace(scn, controller=dataclasses.replace(scn.controller, law=law, gains=gains))


def tracking_scenario(horizon=3.0):
    """The paper's robot, reference and faults, started 0.3 m behind the target on the
    reference's tangent at the reference speed, with envelopes wide enough for a non-PPC
    law over a few seconds (Kanayama's law keeps every envelope here until t = 3.19 s)."""
    ph = math.pi / 4
    init = InitialState(x=5 * math.cos(ph) + 0.3 * math.sin(ph), y=5 * math.sin(ph) - 0.3 * math.cos(ph),
                        theta=ph + math.pi / 2, v1=0.5 / 0.15, v2=0.5 / 0.15)
    env = Envelopes(k=Envelope(k0=1.0, k_inf=0.3, mu=0.3), k2=Envelope(k0=0.9, k_inf=0.5, mu=0.3),
                    k3=Envelope(k0=50.0, k_inf=20.0, mu=0.3), k4=Envelope(k0=50.0, k_inf=20.0, mu=0.3))
    return dataclasses.replace(paper_scenario(horizon=horizon), envelopes=env, initial=init,
                               controller=Controller(law=KANAYAMA))


# ----------------------------------------------------------------------------- the mathematics
def test_kanayama_on_the_reference_commands_the_reference_wheel_speeds():
    """On the reference posture (x_e = y_e = theta_e = 0) Kanayama's law gives v = v_r,
    w = w_r; the paper's circle (R = 5 m, w = 0.1 rad/s) has v_r = 0.5 m/s, w_r = 0.1 rad/s,
    so with r = 0.15 m, b = 0.75 m the wheel commands are (0.5 +- 0.075) / 0.15 rad/s and
    u_i = k_v (command_i - v_i)."""
    ph = math.pi / 4
    t = 0.0
    ref = (5 * math.cos(ph), 5 * math.sin(ph), -0.5 * math.sin(ph), 0.5 * math.cos(ph),
           -0.05 * math.cos(ph), -0.05 * math.sin(ph))
    state = (ref[0], ref[1], ph + math.pi / 2, 1.0, 2.0)
    gains = (1.0, 4.0, 4.0, 5.0)
    u1, u2 = kanayama(t, state, ref, (1.0,) * 4, (0.0,) * 16, (0.15, 0.75), gains)
    assert u1 == pytest.approx(5.0 * (0.575 / 0.15 - 1.0), rel=1e-12)
    assert u2 == pytest.approx(5.0 * (0.425 / 0.15 - 2.0), rel=1e-12)
    # the compiled law inside the PPC structure (reference and its derivatives from the scenario)
    scn = with_law(paper_scenario(), KANAYAMA)
    slot = user_laws.law_slot(scn.controller)
    s = laws.control_law_with(slot, scn.encode(), t, state[0] + 0.1, state[1], state[2], 1.0, 2.0, laws.NO_LAW_STATE)
    expect = kanayama(t, (state[0] + 0.1, *state[1:]), ref, (1.0,) * 4, (0.0,) * 16, (0.15, 0.75), gains)
    assert (s[21], s[22]) == pytest.approx(expect, rel=1e-12)
    builtin = laws.control_law(scn.encode(), t, state[0] + 0.1, state[1], state[2], 1.0, 2.0)
    assert s[:21] == builtin[:21]  # the PPC signals are the scenario's, the same arithmetic


def test_reference_acceleration_is_the_derivative_of_the_velocity():
    for ref in (wmr_ftc.Circle(), wmr_ftc.FigureEight(), wmr_ftc.Line()):
        block = ref.encode()
        h = 1e-6
        for t in (0.0, 1.3, 7.0):
            _, _, vx0, vy0 = laws.reference_of(block, t - h)
            _, _, vx1, vy1 = laws.reference_of(block, t + h)
            ax, ay = laws.reference_acceleration_of(block, t)
            # central difference: error ~ h^2 |v'''| / 6 <= 1e-12 here, rounding ~ eps |v| / h ~ 1e-10
            assert ax == pytest.approx((vx1 - vx0) / (2 * h), abs=1e-8)
            assert ay == pytest.approx((vy1 - vy0) / (2 * h), abs=1e-8)


@pytest.mark.parametrize("engine", ["compiled", "reference"])
def test_a_user_law_with_mixed_gains_formula_gives_the_builtin_result(engine):
    """The same arithmetic as eq (23), compiled separately: the same run, bit for bit."""
    base = paper_scenario(horizon=10.0)
    builtin = wmr_ftc.simulate(base, engine=engine)
    user = wmr_ftc.simulate(with_law(base, COPY, {"lambda3": base.controller.lambda3}), engine=engine)
    assert builtin.status == user.status == "success"
    np.testing.assert_array_equal(user.t, builtin.t)
    np.testing.assert_array_equal(user.states, builtin.states)
    np.testing.assert_array_equal(user.signals, builtin.signals)


def test_the_builtin_laws_in_the_law_signature_are_the_engines_laws():
    scn = paper_scenario()
    y = scn.initial.as_array()
    for name, fn in (("mixed_gain", laws.mixed_gain_law), ("variable_gain", laws.variable_gain_law),
                     ("fixed_gain", laws.fixed_gain_law)):
        params = with_law(scn, name).encode()
        s = laws.control_law(params, 0.3, *y)
        ppc = tuple(s[i] for i in (2, 3, 4, 6, 7, 8, 10, 11, 12, 13, 14, 17, 18, 19, 20)) + (1.0,)
        u = fn(0.3, tuple(y), (0.0,) * 6, (s[5], s[9], s[15], s[16]), ppc, (0.15, 0.75), (10.0,))
        assert u == pytest.approx((s[21], s[22]), rel=1e-14), name


# ----------------------------------------------------------------------------- engines agree
def test_engines_agree_on_a_user_law():
    """Tolerance from the numerics: the deviation between the engines must stay below the
    global integration error of one run at the default tolerance, estimated as that run's
    distance to a run at rtol 1e-12 (measured 2.1e-8 of each state's range; the engines
    themselves take the same steps and agree to 1.2e-13). A law evaluated differently by
    the two engines would move the states by O(1e-3) and more within 3 s."""
    scn = tracking_scenario()
    ref = wmr_ftc.simulate(scn, engine="reference")
    comp = wmr_ftc.simulate(scn, engine="compiled")
    tight = wmr_ftc.simulate(scn, engine="compiled", rtol=1e-12, atol=1e-14)
    assert ref.status == comp.status == tight.status == "success", (ref.message, comp.message)
    np.testing.assert_array_equal(ref.t, comp.t)
    span = np.ptp(tight.states, axis=0)
    global_error = (np.abs(comp.states - tight.states).max(axis=0) / span).max()
    deviation = (np.abs(ref.states - comp.states).max(axis=0) / span).max()
    assert 0.0 < global_error < 1e-6  # the estimate itself is meaningful at rtol 1e-8
    assert deviation <= global_error, (deviation, global_error)


def test_both_engines_find_the_same_internal_barrier_exit_of_the_baseline_on_the_ppc_structure():
    """Kanayama's law declared a final law on the PPC structure does not track its virtual
    wheel-speed commands alpha: on the paper scenario z4 leaves its envelope (18) at once; both
    engines locate it at the same time."""
    scn = with_law(paper_scenario(horizon=2.0), "user_law_examples:kanayama_ppc")
    ref = wmr_ftc.simulate(scn, engine="reference")
    comp = wmr_ftc.simulate(scn, engine="compiled")
    assert ref.status == comp.status == "internal_barrier"
    assert ref.violated_constraint == comp.violated_constraint == "|z4| < k4 (18)"
    assert ref.violation_time == pytest.approx(comp.violation_time, abs=1e-6)
    assert 0.0 < comp.violation_time < 0.2


# ----------------------------------------------------------------------------- bad laws
@pytest.mark.parametrize("law, match", [
    ("no_such_module_xyz:law", r"`controller.law`: expected an importable \"module:function\".*got "
                               r"'no_such_module_xyz:law'.*ModuleNotFoundError"),
    ("user_law_examples:missing", r"`controller.law`: expected a function 'missing' in module "
                                  r"'user_law_examples', got 'user_law_examples:missing'"),
    ("user_law_examples:NOT_A_FUNCTION", r"`controller.law`: expected a function .*got "
                                         r"'user_law_examples:NOT_A_FUNCTION' \(.* is a float\)"),
    ("user_law_examples:not_compilable", r"`controller.law`: the law user_law_examples:not_compilable returns "
                                         r"non-numbers \(Tuple\(DictType.* but declares no state: expected 2 floats"),
    ("user_law_examples:untypable", r"`controller.law`: the law user_law_examples:untypable does not "
                                    r"compile as law\(t, state, ref, env, ppc, robot, gains\)"),
    ("user_law_examples:returns_one_value", r"the law user_law_examples:returns_one_value returns 1 value\(s\) \(float64\) but "
                                            r"declares no state: expected 2 floats"),
    ("pid", r"`controller.law`: expected one of .*mixed_gain.* or a user law \"package.module:function\", "
            r"got 'pid'"),
])
def test_a_bad_law_is_a_config_error_naming_it(law, match):
    with pytest.raises(ConfigError, match=match):
        Controller(law=law)


def test_a_bad_law_in_toml_names_the_field():
    text = scenario_to_toml(paper_scenario()).replace('law = "mixed_gain"', 'law = "no_such_module_xyz:law"')
    with pytest.raises(ConfigError, match=r"`controller.law`: expected an importable"):
        scenario_from_toml(text)


def test_a_law_that_is_nan_at_the_start_is_refused_naming_it():
    with pytest.raises(ConfigError, match=r"`controller.law`: expected a law whose u and state derivative are "
                                          r"finite at the initial state \(t = 0\), got 'user_law_examples:nan_law' "
                                          r"\(it returned u = \(nan, 0.0\)\)"):
        with_law(paper_scenario(), "user_law_examples:nan_law")


@pytest.mark.parametrize("engine", ["compiled", "reference"])
def test_a_law_that_turns_non_finite_ends_the_run_naming_it(engine):
    scn = with_law(paper_scenario(horizon=3.0), "user_law_examples:late_nan_law", {"t_fail": 1.0})
    result = wmr_ftc.simulate(scn, engine=engine)
    assert result.status == "integration_failure"
    assert "the control law user_law_examples:late_nan_law returned a non-finite u = (inf, 0.0)" in result.message
    assert result.t[-1] <= 1.0 and result.t[-1] > 0.99  # the last sample before the failure (1 ms grid)
    assert np.isfinite(result.signals).all()
    summary = wmr_ftc.simulate_batch([scn], engine="compiled", summary=True)[0] if engine == "compiled" else None
    if summary is not None:
        assert summary["status"] == "integration_failure" and "late_nan_law" in summary["message"]


@pytest.mark.parametrize("gains, match", [
    ({"k_z": 1.0}, r"`controller.gains.k_z`: unknown gain of wmr_ftc.baselines.kanayama:kanayama \(it accepts "
                   r"k_x, k_y, k_theta, k_v\)"),
    ({"k_v": "fast"}, r"`controller.gains.k_v`: expected a finite number, got 'fast'"),
    ([1.0, 2.0], r"`controller.gains`: expected 4 numbers \(k_x, k_y, k_theta, k_v\), got \[1.0, 2.0\]"),
])
def test_bad_gains_are_named(gains, match):
    with pytest.raises(ConfigError, match=match):
        Controller(law=KANAYAMA, gains=gains)


def test_a_builtin_law_takes_no_gains_table():
    with pytest.raises(ConfigError, match=r"`controller.gains`: expected no gains for the built-in law mixed_gain"):
        Controller(law="mixed_gain", gains={"k": 1.0})


# ----------------------------------------------------------------------------- naming, TOML, gains
def test_toml_names_the_law_and_its_gains_and_round_trips():
    text = scenario_to_toml(paper_scenario(horizon=1.0)).replace('law = "mixed_gain"', f'law = "{KANAYAMA}"')
    text += "\n[controller.gains]\nk_v = 8.0\nk_x = 2.0\n"
    scn = scenario_from_toml(text)
    assert scn.controller.law == KANAYAMA and scn.controller.gains == {"k_v": 8.0, "k_x": 2.0}
    # declared order, defaults filled in, zeros to the shared width
    assert user_laws.law_slot(scn.controller)[1] == (2.0, 4.0, 4.0, 8.0) + (0.0,) * (user_laws.SHARED_GAINS - 4)
    assert scenario_from_toml(scenario_to_toml(scn)) == scn
    assert scenario_from_toml(scenario_to_toml(scn, comments=True)) == scn
    # the gains change the law's output: u = k_v (command - v), doubled k_v doubles u at rest... up to k_x
    y = scn.initial.as_array()
    u8 = laws.control_law_with(user_laws.law_slot(scn.controller), scn.encode(), 0.0, *y, laws.NO_LAW_STATE)[21:23]
    u16 = laws.control_law_with(user_laws.law_slot(with_law(scn, KANAYAMA, {"k_v": 16.0, "k_x": 2.0}).controller),
                                scn.encode(), 0.0, *y, laws.NO_LAW_STATE)[21:23]
    assert u16 == pytest.approx((2 * u8[0], 2 * u8[1]), rel=1e-13)


def test_a_registered_name_runs_like_its_import_path():
    user_laws.register_law("kanayama_here", kanayama)
    try:
        scn = with_law(paper_scenario(horizon=0.2), "kanayama_here")
        named = wmr_ftc.simulate(scn, engine="compiled")
        path = wmr_ftc.simulate(with_law(paper_scenario(horizon=0.2), KANAYAMA), engine="compiled")
        assert named.status == path.status and named.violation_time == path.violation_time
        np.testing.assert_array_equal(named.states, path.states)
    finally:
        user_laws.unregister_law("kanayama_here")
    with pytest.raises(ConfigError, match=r"`controller.law`: .*got 'kanayama_here'"):
        Controller(law="kanayama_here")
    with pytest.raises(ConfigError, match=r"`name`: expected a name other than the built-in laws"):
        user_laws.register_law("mixed_gain", kanayama)


def test_extended_precision_refuses_a_user_law():
    from wmr_ftc.theorem1 import precision

    with pytest.raises(UnsupportedByEngine, match=r"`controller.law`: extended precision evaluates the built-in"):
        precision.decide(tracking_scenario(horizon=0.1))


# ----------------------------------------------------------------------------- batch, sampled, real time
def test_simulate_batch_runs_user_laws_full_and_summary():
    scns = [tracking_scenario(), with_law(paper_scenario(horizon=2.0), KANAYAMA), paper_scenario(horizon=2.0)]
    full = wmr_ftc.simulate_batch(scns, engine="compiled", workers=2)
    # on the output grid: the samples summarize() reads (the default samples the accepted steps)
    summaries = wmr_ftc.simulate_batch(scns, engine="compiled", workers=2, summary=True, summary_sampling="grid")
    for scn, result, summary in zip(scns, full, summaries):
        alone = wmr_ftc.simulate(scn, engine="compiled")
        assert result.status == alone.status == summary["status"]
        np.testing.assert_array_equal(result.states, alone.states)
        assert summary["iae_e"] == pytest.approx(metrics.summarize(alone)["iae_e"], rel=1e-9)
    assert [s["status"] for s in summaries] == ["success", "success", "success"]  # Kanayama: a whole controller


def test_the_real_time_controller_runs_a_user_law():
    scn = tracking_scenario()
    ctrl = RealTimeController(scn)
    slot = user_laws.law_slot(scn.controller)
    y = scn.initial.as_array()
    for t, dx in ((0.0, 0.0), (0.01, 0.02), (0.02, -0.01)):
        u = ctrl.step(t, (y[0] + dx, y[1], y[2]), (y[3], y[4]))
        s = laws.control_law_with(slot, scn.encode(), t, y[0] + dx, y[1], y[2], y[3], y[4], laws.NO_LAW_STATE)
        assert u == (s[21], s[22])  # inside the envelopes the clamp does nothing: the law itself
        assert ctrl.diagnostics["flags"] == []
    # a non-finite x is replaced by the last good one (0.02 m ahead was the last step's)
    u = ctrl.step(0.03, (math.nan, y[1], y[2]), (y[3], y[4]))
    s = laws.control_law_with(slot, scn.encode(), 0.03, y[0] - 0.01, y[1], y[2], y[3], y[4], laws.NO_LAW_STATE)
    assert u == (s[21], s[22]) and ctrl.diagnostics["flags"] == ["nonfinite"]
    held = ctrl.last_output
    assert ctrl.step(0.04, "not a pose", (0.0, 0.0)) != held or ctrl.diagnostics["flags"] == ["nonfinite",
                                                                                             "malformed"]
    assert "malformed" in ctrl.diagnostics["flags"]


def test_the_sampled_loop_runs_a_user_law():
    scn = tracking_scenario(horizon=1.0)
    result = simulate_sampled(scn, SampledData(rate_hz=200.0))
    assert result.status == "success", result.message
    slot = user_laws.law_slot(scn.controller)
    y = scn.initial.as_array()
    s = laws.control_law_with(slot, scn.encode(), 0.0, *y, laws.NO_LAW_STATE)
    assert (result["u1"][0], result["u2"][0]) == (s[21], s[22])  # the first held command: the law at x(0)
    # at 200 Hz the held commands track the continuous law's run: same path to within a few mm
    cont = wmr_ftc.simulate(scn, engine="compiled")
    assert np.abs(np.interp(cont.t, result.t, result.states[:, 0]) - cont.states[:, 0]).max() < 0.01


# ----------------------------------------------------------------------------- campaigns, compare, CLI
def test_a_campaign_runs_a_user_law(tmp_path):
    if importlib.util.find_spec("distributed") is None or importlib.util.find_spec("pyarrow") is None:
        pytest.skip("campaigns need dask.distributed and pyarrow")
    from wmr_ftc.campaign import load_spec, read_store, run_campaign
    from wmr_ftc.campaign.spec import run_scenario

    spec = tmp_path / "spec.toml"
    spec.write_text(f"""
[campaign]
name = "laws"
base = "paper"
controllers = ["mixed_gain", "{KANAYAMA}", {{ name = "kanayama_kv8", law = "{KANAYAMA}", gains = {{ k_v = 8.0 }} }}]
runs = 2
seed = 3
engine = "compiled"

[overrides]
horizon = 1.0

[sample."initial.theta"]
dist = "uniform"
low = 0.70
high = 0.80
""")
    summary = run_campaign(load_spec(spec), tmp_path / "store", workers=1, processes=False, progress=False)
    assert summary.complete
    table = read_store(tmp_path / "store").to_pylist()
    assert sorted({r["controller"] for r in table}) == ["kanayama", "kanayama_kv8", "mixed_gain"]
    for row in table:
        alone = wmr_ftc.simulate(run_scenario(load_spec(spec), row["run"], row["controller"]), engine="compiled")
        assert row["status"] == alone.status
        if alone.violation_time is not None:
            assert row["violation_time"] == pytest.approx(alone.violation_time, rel=1e-12)


def test_compare_takes_a_user_law(tmp_path):
    from wmr_ftc.studies.compare import compare

    cmp = compare(paper_scenario(horizon=1.0), f"mixed_gain,{KANAYAMA}", engine="compiled")
    status = dict(cmp.rows())["status"]
    assert status["mixed_gain"] == "success"
    assert status[KANAYAMA] == "success"  # a whole controller: judged on e < k alone
    assert f"`{KANAYAMA}`" in cmp.markdown()


def test_cli_compare_with_an_unimportable_law_exits_2(capsys):
    from wmr_ftc.cli import main

    code = main(["compare", "paper", "--laws", "mixed_gain,no_such_module_xyz:law", "--engine", "compiled"])
    assert code == 2
    assert "`controller.law`: expected an importable" in capsys.readouterr().err


def test_laws_of_any_number_of_gains_share_one_engine_kernel():
    """A kernel specialization costs minutes of compilation: a law of one gain and a law of
    four run on one user-law specialization of the engine kernel."""
    from wmr_ftc.engines import compiled

    for scn in (tracking_scenario(horizon=0.2), with_law(paper_scenario(horizon=0.2), KANAYAMA)):
        assert len(user_laws.law_slot(scn.controller)[1]) == user_laws.SHARED_GAINS
        assert wmr_ftc.simulate(scn, engine="compiled").t[-1] > 0.0
    user = {str(sig[0]) for sig in compiled._kernel.signatures if "FunctionType" in str(sig[0])}
    assert len(user) == 1, user
