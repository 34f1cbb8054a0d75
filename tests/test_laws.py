"""The control laws (8)–(24) at t = 0 against values computed by hand here, and the
structural facts of the paper (eq 27, Remark 3)."""

from __future__ import annotations

import math

import numpy as np
import pytest
from hypothesis import given, settings, strategies as st

import wmr_ftc
from wmr_ftc import laws

X0, Y0, TH0 = 4.1355, 3.9355, 0.7584


def hand_values(law: str) -> dict[str, float]:
    """Section 5 at t = 0, written out from the paper's equations with plain math."""
    xd = 5 * math.cos(0.25 * math.pi)
    yd = 5 * math.sin(0.25 * math.pi)
    ex, ey = xd - X0, yd - Y0                      # (4): -0.6, -0.4
    e = math.hypot(ex, ey)                         # (5)
    k = 0.98 + 0.02                                # (76) at t = 0
    phi1 = math.log(e / (k - e))                   # (8)
    z2 = (ex * math.sin(TH0) - ey * math.cos(TH0)) / e   # (9)
    s2 = (ex * math.cos(TH0) + ey * math.sin(TH0)) / e   # (10)
    k2 = 0.8 + 0.1
    phi2 = math.log((k2 + z2) / (k2 - z2))         # (13)
    sgn = math.copysign(1.0, s2)
    alpha1 = 5 * sgn * phi1                        # (14)
    alpha2 = -5 * sgn * phi2                       # (15)
    z3 = 0.5 * alpha1 + 0.5 * alpha2 - 0.0         # (16)
    z4 = 0.5 * alpha1 - 0.5 * alpha2 - 0.0         # (17)
    k3 = 9.5 + 0.5
    phi3 = math.log((k3 + z3) / (k3 - z3))         # (20)
    phi4 = math.log((k3 + z4) / (k3 - z4))
    rho3 = k3 / (k3**2 - z3**2)                    # (21)
    rho4 = k3 / (k3**2 - z4**2)
    if law == "mixed_gain":                        # (23)
        gain = 10 * math.hypot(phi3, phi4)
    elif law == "variable_gain":                   # (24), sign corrected
        gain = 10 * math.hypot(rho3 * phi3, rho4 * phi4)
    else:                                          # fixed gain
        gain = 10.0
    return dict(e=e, phi1=phi1, z2=z2, s2=s2, phi2=phi2, alpha1=alpha1, alpha2=alpha2, z3=z3, z4=z4,
                phi3=phi3, phi4=phi4, rho3=rho3, rho4=rho4, u1=gain * rho3 * phi3, u2=gain * rho4 * phi4)


def test_hand_values_are_the_expected_numbers():
    # a few numbers worked out on paper, so that hand_values itself is checked
    v = hand_values("mixed_gain")
    assert v["e"] == pytest.approx(math.sqrt(0.52), abs=1e-4)
    assert v["z2"] == pytest.approx(-0.1695, abs=1e-3)
    assert v["s2"] == pytest.approx(-0.9855, abs=1e-3)  # reverse driving: sign(s2) = -1


@pytest.mark.parametrize("law", ["mixed_gain", "variable_gain", "fixed_gain"])
def test_laws_at_t0_match_hand_computation(law):
    scn = wmr_ftc.paper_scenario(law)
    s = laws.control_law(scn.encode(), 0.0, X0, Y0, TH0, 0.0, 0.0)
    got = dict(zip(laws.SIGNAL_NAMES, s))
    for name, value in hand_values(law).items():
        assert got[name] == pytest.approx(value, rel=1e-12, abs=1e-12), name


def test_three_laws_differ_at_t0():
    u = {law: hand_values(law)["u1"] for law in ("mixed_gain", "variable_gain", "fixed_gain")}
    assert len({round(v, 9) for v in u.values()}) == 3


def test_printed_sign_of_24_is_the_negative_of_the_corrected_law():
    scn = wmr_ftc.paper_scenario("variable_gain_printed")
    s = dict(zip(laws.SIGNAL_NAMES, laws.control_law(scn.encode(), 0.0, X0, Y0, TH0, 0.0, 0.0)))
    assert s["u1"] == pytest.approx(-hand_values("variable_gain")["u1"], rel=1e-12)


def test_envelope_and_its_derivative():
    k, kdot = laws.envelope(1.0, 0.02, 0.3, 2.0)
    assert k == pytest.approx(0.98 * math.exp(-0.6) + 0.02)
    assert kdot == pytest.approx(-0.3 * 0.98 * math.exp(-0.6))
    assert laws.envelope(1.0, 0.02, 0.3, 1e9)[0] == pytest.approx(0.02)


@settings(max_examples=200, deadline=None)
@given(st.floats(-50, 50), st.floats(-50, 50), st.floats(-10, 10), st.floats(0, 30))
def test_z2_and_s2_lie_on_the_unit_circle(x, y, theta, t):
    """Eq (27): z2² + s2² = 1 whenever e > 0."""
    scn = wmr_ftc.paper_scenario()
    s = dict(zip(laws.SIGNAL_NAMES, laws.control_law(scn.encode(), t, x, y, theta, 0.0, 0.0)))
    if s["e"] > 1e-9:
        assert s["z2"] ** 2 + s["s2"] ** 2 == pytest.approx(1.0, abs=1e-12)


def test_zero_position_error_gives_finite_signals():
    """The e -> 0 guard (laws.E_FLOOR): no NaN when the robot sits on the reference."""
    scn = wmr_ftc.paper_scenario()
    params = scn.encode()
    xd, yd, _, _ = laws.reference(params, 3.0)
    s = dict(zip(laws.SIGNAL_NAMES, laws.control_law(params, 3.0, xd, yd, 0.3, 0.0, 0.0)))
    assert s["z2"] == 0.0 and s["s2"] == scn.direction
    assert s["phi1"] == pytest.approx(math.log(laws.E_FLOOR / (s["k"] - laws.E_FLOOR)))
    # wheel speeds equal to the commands (z3 = z4 = 0) keep the inner envelopes: all finite
    v1 = 0.5 * s["alpha1"] + 0.5 * s["alpha2"]
    v2 = 0.5 * s["alpha1"] - 0.5 * s["alpha2"]
    out = laws.closed_loop_signals(params, np.array([3.0]), np.array([[xd, yd, 0.3, v1, v2]]))
    assert np.isfinite(out).all()
    # e = 0 is the lower side of |z1| < k1 (eq 25): its margin is 0, reported as that envelope
    assert laws.constraint_margins(params, 3.0, np.array([xd, yd, 0.3, v1, v2]))[0] == pytest.approx(0.0, abs=1e-9)


def test_mixed_gain_is_lower_than_variable_gain_near_the_envelope():
    """Remark 3: rho_i grows as |z_i| -> k_i, so ||rho phi|| >> ||phi|| there."""
    scn_m = wmr_ftc.paper_scenario("mixed_gain").encode().copy()
    scn_v = wmr_ftc.paper_scenario("variable_gain").encode().copy()
    # choose v1 so that z3 is 99 % of k3(0) = 10
    alpha = hand_values("mixed_gain")
    v1 = 0.5 * alpha["alpha1"] + 0.5 * alpha["alpha2"] - 9.9
    um = laws.control_law(scn_m, 0.0, X0, Y0, TH0, v1, 0.0)[21]
    uv = laws.control_law(scn_v, 0.0, X0, Y0, TH0, v1, 0.0)[21]
    assert abs(uv) > 5 * abs(um)


def test_outside_an_envelope_the_rhs_is_nan():
    scn = wmr_ftc.paper_scenario()
    out = laws.closed_loop_rhs(scn.encode(), 0.0, np.array([X0 + 2.0, Y0, TH0, 0.0, 0.0]))
    assert math.isnan(out[0])


def test_control_law_is_control_law_with_the_builtin_law():
    # control_law is the one-line wrapper of control_law_with(None, ...): the same floats
    p = wmr_ftc.paper_scenario("variable_gain").encode()
    for t, state in ((0.0, (X0, Y0, TH0, 0.0, 0.0)), (0.2, (X0 + 0.05, Y0 - 0.05, TH0 + 0.1, 1.0, -2.0)),
                     (1.5, (X0, Y0, TH0, 0.0, 0.0))):  # the last one outside (6): NaN signals
        plain, with_none = np.array(laws.control_law(p, t, *state)), np.array(laws.control_law_with(None, p, t, *state, laws.NO_LAW_STATE))
        assert np.array_equal(plain, with_none, equal_nan=True)
    assert np.isfinite(laws.control_law(p, 0.0, X0, Y0, TH0, 0.0, 0.0)).all()


def test_signals_into_stops_at_the_first_row_outside_an_envelope():
    p = wmr_ftc.paper_scenario().encode()
    t = np.zeros(3)
    y = np.array([[X0, Y0, TH0, 0.0, 0.0], [X0 + 2.0, Y0, TH0, 0.0, 0.0], [X0, Y0, TH0, 0.0, 0.0]])  # row 1: e > k
    m, terms = laws.model(p)
    out = np.full((3, laws.N_SIGNALS), -1.0)
    assert laws.signals_into(m, terms, t, y, out, True) == 1
    np.testing.assert_array_equal(out[:2], laws.closed_loop_signals(p, t, y)[:2])  # NaN rows compare equal
    assert (out[2] == -1.0).all()  # not evaluated
    assert laws.N_CONTROLLER_SIGNALS == laws.S_U2 + 1 == laws.SIGNAL_NAMES.index("p1")


def test_every_signal_has_its_named_index():
    # S_<NAME> is the column of <name> in every signal table (laws.SIGNAL_NAMES)
    named = {k: v for k, v in vars(laws).items() if k.startswith("S_") and isinstance(v, int)}
    assert named == {f"S_{name.upper()}": i for i, name in enumerate(laws.SIGNAL_NAMES)}
