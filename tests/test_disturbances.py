"""Disturbance torques tau_d(t) against hand computations."""

from __future__ import annotations

import dataclasses
import math

import numpy as np
import pytest

import wmr_ftc
from wmr_ftc import laws


def _params(dist) -> np.ndarray:
    return dataclasses.replace(wmr_ftc.paper_scenario(horizon=1.0), disturbance=dist).encode()


def test_none_and_constant():
    p = _params(wmr_ftc.NoDisturbance())
    assert laws.disturbance_torque(p, 0, 3.0) == 0.0 and laws.disturbance_torque(p, 1, 3.0) == 0.0
    p = _params(wmr_ftc.ConstantDisturbance(right=0.1, left=-0.2))
    assert (laws.disturbance_torque(p, 0, 7.0), laws.disturbance_torque(p, 1, 7.0)) == (0.1, -0.2)


def test_sinusoid_by_hand():
    dist = wmr_ftc.SinusoidDisturbance(amplitude_right=0.3, amplitude_left=-0.2, omega=0.7, phase_left=0.1)
    p = _params(dist)
    assert laws.disturbance_torque(p, 0, 1.3) == pytest.approx(0.3 * math.sin(0.91), abs=1e-15)
    assert laws.disturbance_torque(p, 1, 1.3) == pytest.approx(-0.2 * math.sin(0.91 + 0.1), abs=1e-15)


def test_band_limited_noise_is_seeded_and_has_its_std():
    a = _params(wmr_ftc.BandLimitedNoise(std=0.5, cutoff=5.0, terms=32, seed=7))
    b = _params(wmr_ftc.BandLimitedNoise(std=0.5, cutoff=5.0, terms=32, seed=7))
    c = _params(wmr_ftc.BandLimitedNoise(std=0.5, cutoff=5.0, terms=32, seed=8))
    np.testing.assert_array_equal(a, b)
    assert not np.array_equal(a, c)
    t = np.linspace(0.0, 2000.0, 200001)
    d = np.array([laws.disturbance_torque(a, 0, float(x)) for x in t])
    assert d.std() == pytest.approx(0.5, rel=0.1)
    assert np.abs(d).max() <= 0.5 * math.sqrt(2 * 32)


def test_disturbance_enters_the_plant_through_m_inverse():
    dist = wmr_ftc.ConstantDisturbance(right=1.0, left=0.0)
    robot = wmr_ftc.RobotParams()
    p = _params(dist)
    acc = laws.wheel_dynamics(p, 0.0, 0.0, 0.0, 0.0, 0.0, 1.0, 0.0)
    np.testing.assert_allclose(acc, robot.input_matrix()[:, 0], rtol=1e-14)
