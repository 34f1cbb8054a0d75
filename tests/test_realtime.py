"""RealTimeController: the same law as the engines inside the envelopes (checked by hand
at t = 0), a finite, flagged output for every unusable measurement, no allocation."""

from __future__ import annotations

import math
import os
import subprocess
import sys
import tracemalloc
from pathlib import Path

import numpy as np
import pytest

import wmr_ftc
from wmr_ftc import laws, paper_scenario
from wmr_ftc.errors import ConfigError
from wmr_ftc.realtime import (DIAG_NAMES, FLAG_BAD_OUTPUT, FLAG_CLAMP_E, FLAG_CLAMP_Z2, FLAG_CLAMP_Z3, FLAG_HELD,
                              FLAG_LIMITED, FLAG_MALFORMED, FLAG_NONFINITE, FLAG_OUT_OF_RANGE, RealTimeController,
                              SafetyPolicy, clamped_control_law)

X0, Y0, TH0 = 4.1355, 3.9355, 0.7584
ROOT = Path(__file__).resolve().parents[1]


def hand_u_mixed_gain_t0() -> tuple[float, float]:
    """Eqs (4)-(23) at t = 0 of Section 5 with plain math (v = 0)."""
    xd, yd = 5 * math.cos(math.pi / 4), 5 * math.sin(math.pi / 4)
    ex, ey = xd - X0, yd - Y0
    e = math.hypot(ex, ey)
    phi1 = math.log(e / (1.0 - e))
    z2 = (ex * math.sin(TH0) - ey * math.cos(TH0)) / e
    s2 = (ex * math.cos(TH0) + ey * math.sin(TH0)) / e
    phi2 = math.log((0.9 + z2) / (0.9 - z2))
    sgn = math.copysign(1.0, s2)
    a1, a2 = 5 * sgn * phi1, -5 * sgn * phi2
    z3, z4 = 0.5 * a1 + 0.5 * a2, 0.5 * a1 - 0.5 * a2
    phi3, phi4 = math.log((10 + z3) / (10 - z3)), math.log((10 + z4) / (10 - z4))
    rho3, rho4 = 10 / (100 - z3**2), 10 / (100 - z4**2)
    gain = 10 * math.hypot(phi3, phi4)
    return gain * rho3 * phi3, gain * rho4 * phi4


def test_exported():
    assert wmr_ftc.RealTimeController is RealTimeController
    assert "RealTimeController" in wmr_ftc.__all__


def test_step_matches_hand_computation_at_t0():
    ctrl = RealTimeController(paper_scenario())
    u = ctrl.step(0.0, (X0, Y0, TH0), (0.0, 0.0))
    assert isinstance(u, tuple) and all(isinstance(v, float) for v in u)
    assert u == pytest.approx(hand_u_mixed_gain_t0(), rel=1e-12)
    assert ctrl.diagnostics["flags"] == []


@pytest.mark.parametrize("law", ["mixed_gain", "variable_gain", "fixed_gain"])
def test_step_equals_control_law_inside_the_envelope(law):
    scn = paper_scenario(law, horizon=3.0)
    res = wmr_ftc.simulate(scn)
    ctrl = RealTimeController(scn)
    params = scn.encode()
    for i in range(0, len(res.t), 97):
        t, state = float(res.t[i]), res.states[i]
        u = ctrl.step(t, state[:3], state[3:])
        s = laws.control_law(params, t, *state)
        assert u == (s[21], s[22])  # bit for bit: the same law, nothing clamped
        assert ctrl.diagnostics["flag_bits"] == 0
        assert u == pytest.approx((res["u1"][i], res["u2"][i]), rel=1e-12, abs=1e-12)


def test_reset_shifts_the_time_origin():
    a = RealTimeController("mixed_gain")
    b = RealTimeController("mixed_gain")
    b.reset(1000.0)
    assert a.step(0.5, (X0, Y0, TH0), (0.1, 0.2)) == b.step(1000.5, (X0, Y0, TH0), (0.1, 0.2))


BAD = [
    ("out of e envelope", 1.0, (100.0, 3.9, 0.7), (0.0, 0.0), FLAG_CLAMP_E),
    ("out of z2 envelope", 0.0, (X0, Y0, TH0 + 1.5), (0.0, 0.0), FLAG_CLAMP_Z2),
    ("out of z3 envelope", 0.0, (X0, Y0, TH0), (50.0, 0.0), FLAG_CLAMP_Z3),
    ("NaN pose", 0.1, (math.nan, Y0, TH0), (0.0, 0.0), FLAG_NONFINITE),
    ("inf heading, -inf speed", 0.1, (X0, Y0, math.inf), (0.0, -math.inf), FLAG_NONFINITE),
    ("NaN time", math.nan, (X0, Y0, TH0), (0.0, 0.0), FLAG_NONFINITE),
    ("all NaN", math.nan, (math.nan,) * 3, (math.nan,) * 2, FLAG_NONFINITE),
    ("huge finite", 0.1, (1e300, -1e300, 1e300), (1e300, -1e300), FLAG_OUT_OF_RANGE),
    ("far but plausible", 0.1, (1e5, -1e5, 3.0), (0.0, 0.0), FLAG_CLAMP_E),
    ("absurd heading", 0.1, (X0, Y0, 1e300), (0.0, 0.0), FLAG_OUT_OF_RANGE),
    ("absurd time", 1e30, (X0, Y0, TH0), (0.0, 0.0), FLAG_OUT_OF_RANGE),
    ("time before the reset", -5.0, (X0, Y0, TH0), (0.0, 0.0), FLAG_OUT_OF_RANGE),
    ("boolean", 0.1, (X0, Y0, TH0), (0.0, True), FLAG_MALFORMED),
    ("string", "0.1", (X0, Y0, TH0), (0.0, 0.0), FLAG_MALFORMED),
    ("malformed", 0.1, None, (0.0, 0.0), FLAG_MALFORMED),
    ("wrong length", 0.1, (1.0, 2.0), (0.0, 0.0, 0.0), FLAG_MALFORMED),
]


@pytest.mark.parametrize("policy", [SafetyPolicy(), SafetyPolicy(on_envelope="hold", on_nonfinite="hold"),
                                    SafetyPolicy(epsilon=1e-9), SafetyPolicy(u_max=50.0)])


@pytest.mark.parametrize("case", BAD, ids=[c[0] for c in BAD])
def test_unusable_measurement_gives_finite_flagged_output(case, policy):
    _, t, pose, speeds, flag = case
    ctrl = RealTimeController(paper_scenario(), policy=policy)
    ctrl.step(0.0, (X0, Y0, TH0), (0.0, 0.0))
    u = ctrl.step(t, pose, speeds)
    assert all(math.isfinite(v) for v in u)
    d = ctrl.diagnostics
    assert d["flag_bits"] & flag
    assert all(math.isfinite(d[name]) for name in DIAG_NAMES if name != "flags")
    if flag & FLAG_CLAMP_E:
        assert d["margin_e"] < 0 and d["e"] / d["k"] == pytest.approx(1 - policy.epsilon, abs=1e-9)
    if flag & (FLAG_NONFINITE | FLAG_MALFORMED):
        assert d["n_nonfinite"] == 1
    if flag & FLAG_OUT_OF_RANGE:
        assert d["n_out_of_range"] == 1 and d["margin_e"] > 0   # the last good measurement was used
    if policy.u_max < math.inf:
        assert max(abs(v) for v in u) <= policy.u_max
    # the next good measurement is used normally again
    u2 = ctrl.step(0.0, (X0, Y0, TH0), (0.0, 0.0))
    assert ctrl.diagnostics["flag_bits"] in (0, FLAG_LIMITED)
    assert ctrl.diagnostics["steps"] == 3
    assert all(math.isfinite(v) for v in u2)


def test_nonfinite_component_replaced_by_last_good_value():
    ctrl = RealTimeController(paper_scenario())
    good = ctrl.step(0.2, (X0 + 0.01, Y0, TH0), (0.3, 0.1))
    again = ctrl.step(0.2, (math.nan, Y0, TH0), (0.3, math.inf))
    assert again == good
    assert ctrl.diagnostics["x"] == X0 + 0.01 and ctrl.diagnostics["v2"] == 0.1


def test_hold_policy_repeats_the_previous_output():
    ctrl = RealTimeController(paper_scenario(), policy=SafetyPolicy(on_envelope="hold"))
    good = ctrl.step(0.0, (X0, Y0, TH0), (0.0, 0.0))
    held = ctrl.step(0.0, (100.0, 0.0, 0.0), (0.0, 0.0))
    assert held == good and ctrl.diagnostics["flag_bits"] & FLAG_HELD


def test_torque_limit_clips_and_flags():
    ctrl = RealTimeController(paper_scenario(), policy=SafetyPolicy(u_max=0.1))
    u = ctrl.step(0.0, (X0, Y0, TH0), (0.0, 0.0))
    assert u == (-0.1, -0.1) and ctrl.diagnostics["flag_bits"] & FLAG_LIMITED
    assert ctrl.diagnostics["u1_law"] == pytest.approx(hand_u_mixed_gain_t0()[0])


def test_clamped_law_projects_onto_the_shrunk_envelopes():
    params = paper_scenario().encode()
    rng = np.random.default_rng(3)
    eps = 0.05
    for _ in range(300):
        t = rng.uniform(0, 60)
        x, y = rng.uniform(-8, 8, 2)
        theta = rng.uniform(-10, 10)
        v1, v2 = rng.uniform(-30, 30, 2)
        s, mask, *raw = clamped_control_law(params, t, x, y, theta, v1, v2, eps)
        assert np.isfinite(s).all()
        ratios = (s[4] / s[5], abs(s[7]) / s[9], abs(s[13]) / s[15], abs(s[14]) / s[16])
        assert max(ratios) <= 1 - eps + 1e-9
        if mask == 0:
            assert s == laws.control_law(params, t, x, y, theta, v1, v2)
            assert min(raw) >= eps - 1e-12
        else:
            assert min(raw) < eps


def test_integer_and_float32_measurements_are_converted_booleans_refused():
    ctrl = RealTimeController(paper_scenario())
    u = ctrl.step(0, (np.float32(4.0), 4, 0.7), (0, np.int64(1)))
    assert all(isinstance(v, float) and math.isfinite(v) for v in u)
    assert ctrl.diagnostics["flag_bits"] == 0
    for flagged in (ctrl.step(0, (4.0, 4.0, 0.7), (0, True)), ctrl.step_arrays(0.0, 4.0, 4.0, np.bool_(True), 0, 0)):
        assert all(math.isfinite(v) for v in flagged) and ctrl.diagnostics["flag_bits"] & FLAG_MALFORMED


class _Exploding:
    def __iter__(self):
        raise RuntimeError("sensor driver bug")

    def __repr__(self):
        raise RuntimeError("cannot even print")


def test_step_never_raises():
    """Whatever the arguments: a finite output, flagged (issue 14: a pose whose __iter__
    raises, a string time, a huge integer, None)."""
    ctrl = RealTimeController(paper_scenario())
    good = ctrl.step(0.0, (X0, Y0, TH0), (0.0, 0.0))
    for args in [(0.1, _Exploding(), (0.0, 0.0)), (0.1, (X0, Y0, TH0), _Exploding()), (None, None, None),
                 (10**400, (X0, Y0, TH0), (0.0, 0.0)), (0.1, (X0, Y0, 10**400), (0.0, 0.0)),
                 (0.1, "abc", "de"), (0.1, {"x": 1}, [0.0, 0.0]), (b"1", (X0, Y0, TH0), (0.0, 0.0))]:
        u = ctrl.step(*args)
        assert all(isinstance(v, float) and math.isfinite(v) for v in u), args
        assert ctrl.diagnostics["flag_bits"] & (FLAG_MALFORMED | FLAG_OUT_OF_RANGE | FLAG_NONFINITE), args
    for args in [("0.1", X0, Y0, TH0, 0.0, 0.0), (0.1, None, Y0, TH0, 0.0, 0.0), (0.1, X0, Y0, TH0, 0.0, 10**400)]:
        u = ctrl.step_arrays(*args)
        assert all(math.isfinite(v) for v in u) and ctrl.diagnostics["flag_bits"], args
    assert ctrl.step(0.0, (X0, Y0, TH0), (0.0, 0.0)) == good


def test_step_survives_a_failing_kernel(monkeypatch):
    import wmr_ftc.realtime as rt

    ctrl = RealTimeController(paper_scenario())
    good = ctrl.step(0.0, (X0, Y0, TH0), (0.0, 0.0))

    def broken(*args):
        raise ZeroDivisionError("kernel bug")

    ctrl._kernel = broken
    monkeypatch.setattr(rt, "rt_step_malformed", broken)
    assert ctrl.step(0.1, (X0, Y0, TH0), (0.0, 0.0)) == good
    assert ctrl.diagnostics["flag_bits"] == FLAG_MALFORMED | FLAG_BAD_OUTPUT


def test_absurd_time_without_u_max_is_flagged_not_a_huge_torque():
    ctrl = RealTimeController(paper_scenario())
    normal = ctrl.step(1.0, (X0, Y0, TH0), (0.0, 0.0))
    absurd = ctrl.step(1e30, (X0, Y0, TH0), (0.0, 0.0))
    assert absurd == normal and ctrl.diagnostics["flag_bits"] & FLAG_OUT_OF_RANGE


@pytest.mark.parametrize("kwargs, match", [
    ({"t0": True}, r"`t0`: expected a finite number, got True"),
    ({"t0": "0"}, r"`t0`: expected a finite number, got '0'"),
    ({"t0": 10**400}, r"`t0`: expected a finite number"),
    ({"pose": ("a", "b", "c")}, r"`pose.x`: expected a finite number, got 'a'"),
    ({"pose": (1.0, 2.0)}, r"`pose`: expected 3 numbers \(x, y, theta\)"),
    ({"pose": _Exploding()}, r"`pose`: expected 3 numbers .*cannot be printed"),
    ({"pose": (1.0, 2.0, math.nan)}, r"`pose.theta`: expected a finite number, got nan"),
    ({"wheel_speeds": (0.0, True)}, r"`wheel_speeds.v2`: expected a finite number, got True"),
    ({"wheel_speeds": 3.0}, r"`wheel_speeds`: expected 2 numbers"),
])


def test_reset_raises_config_error_only(kwargs, match):
    ctrl = RealTimeController(paper_scenario())
    with pytest.raises(ConfigError, match=match):
        ctrl.reset(**kwargs)


def test_step_allocates_nothing_that_stays():
    ctrl = RealTimeController(paper_scenario())
    ctrl.step(0.0, (X0, Y0, TH0), (0.0, 0.0))
    pose, speeds = (X0, Y0, TH0), (0.0, 0.0)
    tracemalloc.start()
    before = tracemalloc.take_snapshot()
    for i in range(20000):
        ctrl.step(i * 1e-3, pose, speeds)
    after = tracemalloc.take_snapshot()
    tracemalloc.stop()
    growth = sum(stat.size_diff for stat in after.compare_to(before, "filename"))
    assert growth < 20_000  # bytes: no per-step arrays retained


@pytest.mark.parametrize("kwargs, match", [
    ({"epsilon": 0.0}, "policy.epsilon"), ({"epsilon": 1.0}, "policy.epsilon"),
    ({"on_envelope": "ignore"}, "policy.on_envelope"), ({"on_nonfinite": "raise"}, "policy.on_nonfinite"),
    ({"u_max": -1.0}, "policy.u_max"), ({"max_time": 0.0}, "policy.max_time"),
    ({"max_abs_state": True}, "policy.max_abs_state"),
])


def test_policy_validation(kwargs, match):
    with pytest.raises(ConfigError, match=match):
        SafetyPolicy(**kwargs)


def test_bad_config_is_a_config_error():
    with pytest.raises(ConfigError, match="scenario_or_controller_config"):
        RealTimeController(3.0)
    with pytest.raises(ConfigError, match="controller"):
        RealTimeController("no_such_law")


def test_ros2_style_example_runs(tmp_path):
    env = {**os.environ, "MPLBACKEND": "Agg"}
    proc = subprocess.run([sys.executable, str(ROOT / "examples" / "ros2_style_loop.py"), "--out", str(tmp_path)],
                          capture_output=True, text=True, timeout=120, env=env, cwd=tmp_path)
    assert proc.returncode == 0, proc.stderr
    assert "envelopes held" in proc.stdout
    assert (tmp_path / "ros2_style_loop.png").exists()
