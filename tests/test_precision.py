"""The extended-precision decision (wmr_ftc.precision): the same equations as the engines,
and its verdicts on a smooth window and on a genuine crossing."""

from __future__ import annotations

import math
from pathlib import Path

import numpy as np
import pytest

mpmath = pytest.importorskip("mpmath")

import wmr_ftc  # noqa: E402
from wmr_ftc import laws, precision  # noqa: E402
from wmr_ftc.presets import load_scenario, paper_scenario  # noqa: E402

EXAMPLES = Path(__file__).resolve().parents[1] / "examples" / "scenarios"


def _states(scn, n=20, seed=0):
    """Valid states along the scenario's float64 run (inside every envelope)."""
    r = wmr_ftc.simulate(scn, engine="compiled")
    idx = np.random.default_rng(seed).choice(len(r.t), size=min(n, len(r.t)), replace=False)
    return r.t[idx], r.states[idx]


def test_generic_laws_are_the_compiled_laws():
    """Rebound to Python's math, the laws' own code gives the compiled numbers: the same
    operations in the same order; only the libm of exp/log/sin may differ by an ulp, which the
    barriers ln((k+z)/(k-z)) amplify by at most 1/margin (margins here > 1e-3): 1e-12 relative."""
    scn = paper_scenario(horizon=5.0)
    params = scn.encode()
    generic = precision.generic_laws(math)
    for t, y in zip(*_states(scn)):
        out = [0.0] * 5
        generic.closed_loop_rhs_into(list(params), float(t), list(y), out)
        np.testing.assert_allclose(out, laws.closed_loop_rhs(params, t, y), rtol=1e-12, atol=1e-12)
        np.testing.assert_allclose(generic.control_law(list(params), float(t), *map(float, y)),
                                   laws.control_law(params, t, *y), rtol=1e-12, atol=1e-12)


def test_mpmath_laws_agree_with_float64():
    """At 50 digits the laws differ from float64 by float64's own rounding (1e-16) times the
    conditioning of the barriers (<= 1e3 here): 1e-12 relative."""
    scn = load_scenario(EXAMPLES / "theorem1-near-barrier-2.toml")
    params = scn.encode()
    mpmath.mp.dps = 50
    try:
        generic = precision.generic_laws(precision.mp_math(mpmath.mp))
        mp_params = [mpmath.mpf(float(p)) for p in params]
        for t, y in zip(*_states(scn, n=10)):
            out = [None] * 5
            generic.closed_loop_rhs_into(mp_params, mpmath.mpf(float(t)), [mpmath.mpf(float(v)) for v in y], out)
            assert all(isinstance(v, mpmath.mpf) for v in out)  # computed in mpmath, not in float
            np.testing.assert_allclose([float(v) for v in out], laws.closed_loop_rhs(params, t, y),
                                       rtol=1e-12, atol=1e-12)
    finally:
        mpmath.mp.dps = 15


def test_decide_a_smooth_window_agrees_with_a_tight_float64_run():
    """[0, 0.05] s of the kept near-barrier case (before its critical moment at 0.249 s): the
    margins stay positive, and the state agrees with the compiled engine at rtol 1e-12, whose
    own global error over 0.05 s is ~1e-12 of the state (here the mp solution is exact to
    1e-30): 1e-9 relative leaves three orders for the error growth."""
    scn = load_scenario(EXAMPLES / "theorem1-near-barrier-2.toml")
    d = precision.decide(scn, 0.0, 0.05, dps=40, tol=1e-24)
    assert d.completed and not d.crossed and d.t_end == pytest.approx(0.05, abs=1e-30)
    assert min(d.min_margin) > 0.0 and d.dps == 40
    r = wmr_ftc.simulate(scn, engine="compiled", rtol=1e-12, atol=1e-14)
    i = int(np.argmin(np.abs(r.t - 0.05)))
    assert r.t[i] == pytest.approx(0.05, abs=1e-12)
    t_last, m_last, u_last = d.trace[-1]
    assert m_last == pytest.approx(tuple(laws.constraint_margins(scn.encode(), 0.05, r.states[i])), rel=1e-9)
    assert u_last == pytest.approx(float(np.max(np.abs([r["u1"][i], r["u2"][i]]))), rel=1e-9)


@pytest.mark.slow  # about 400 steps of 90 mpmath evaluations: 45 s on one free core
def test_decide_finds_the_crossing_of_the_printed_sign():
    """The printed minus sign of (24) is positive feedback: |z3| leaves its envelope at
    t = 0.347172 s (float64, bracketed). From the float64 state 0.17 ms before, the
    extended-precision run reports the sign change within 1e-5 s of that time."""
    scn = paper_scenario("variable_gain_printed", horizon=1.0)
    r = wmr_ftc.simulate(scn, engine="compiled", rtol=1e-12, atol=1e-14)
    assert r.status == "envelope_violation"
    i = len(r.t) - 1  # the last output sample, 0.17 ms before the crossing
    d = precision.decide(scn, float(r.t[i]), r.violation_time + 1e-3, y0=r.states[i], dps=40, tol=1e-24,
                         max_steps=600)
    assert d.crossed and not d.completed, d.message
    assert d.t_end == pytest.approx(r.violation_time, abs=1e-5)
    assert d.constraint == laws.CONSTRAINT_NAMES[2]


def test_decide_checks_its_arguments():
    scn = paper_scenario(horizon=1.0)
    with pytest.raises(ValueError, match="at least 40 decimal digits"):
        precision.decide(scn, 0.0, 0.1, dps=30)
    with pytest.raises(ValueError, match="far below float64"):
        precision.decide(scn, 0.0, 0.1, tol=1e-12)
    with pytest.raises(ValueError, match="needed when the window starts"):
        precision.decide(scn, 0.5, 0.6)
