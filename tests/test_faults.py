"""Actuator faults (2) and Assumption 1."""

from __future__ import annotations

import math

import numpy as np
import pytest

import wmr_ftc
from wmr_ftc.faults import Dropout, Ramp, Step, Stuck, paper_faults


def test_paper_profiles():
    h1, h2 = paper_faults()
    for t in (0.0, 10.0, 19.999):
        assert h1.value(t) == 1.0
    for t in (20.0, 25.3, 59.0):
        assert h1.value(t) == pytest.approx(0.3 + 0.1 * math.sin(t), abs=1e-15)
    assert h2.value(39.99) == 1.0
    for t in (40.0, 47.1, 60.0):
        assert h2.value(t) == pytest.approx(0.4 - 0.1 * math.cos(0.5 * t), abs=1e-15)
    assert h1.breakpoints() == (20.0,) and h2.breakpoints() == (40.0,)


def test_assumption1_report_of_the_paper_faults():
    h1, h2 = paper_faults()
    r1 = h1.assumption1(60.0)
    assert r1.holds and r1.p_min == pytest.approx(0.2, abs=1e-4) and r1.p_dot_max == pytest.approx(0.1, abs=1e-4)
    assert r1.jumps == (20.0,)
    r2 = h2.assumption1(60.0)
    assert r2.p_min == pytest.approx(0.3, abs=1e-4) and r2.p_dot_max == pytest.approx(0.05, abs=1e-4)


def test_step_ramp_and_beyond_assumption_profiles():
    assert Step(onset=5.0, level=0.4).value(4.9) == 1.0
    assert Step(onset=5.0, level=0.4).value(5.0) == 0.4
    ramp = Ramp(onset=10.0, duration=4.0, level=0.2)
    assert ramp.value(12.0) == pytest.approx(0.6)
    assert ramp.value(20.0) == pytest.approx(0.2)
    assert ramp.breakpoints() == (10.0, 14.0)
    assert ramp.assumption1(30.0).p_dot_max == pytest.approx(0.2)
    drop = Dropout(onset=1.0, period=2.0, fraction=0.25)
    assert drop.value(1.2) == 1.0 and drop.value(2.6) == 0.0 and drop.value(3.1) == 1.0
    assert not Stuck(onset=1.0, torque=0.5).assumption1(5.0).holds  # p = 0


def test_fault_outside_zero_one_is_refused_by_the_paper_model():
    with pytest.raises(wmr_ftc.ConfigError, match=r"`faults.right.level`: expected p in \(0, 1\]"):
        wmr_ftc.Faults(right=Step(onset=1.0, level=0.0))
    with pytest.raises(wmr_ftc.ConfigError, match=r"`faults.left.level`: expected p in \(0, 1\]"):
        wmr_ftc.Faults(left=Step(onset=1.0, level=1.5))
    wmr_ftc.Faults(right=Step(onset=1.0, level=0.0), allow_beyond_assumptions=True)


def test_values_vector_matches_scalar():
    h1, _ = paper_faults()
    t = np.linspace(0, 60, 101)
    np.testing.assert_array_equal(h1.values(t), [h1.value(x) for x in t])
