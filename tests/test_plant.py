"""Plant (1) and Remark 1."""

from __future__ import annotations

import math

import numpy as np
import pytest

import wmr_ftc
from wmr_ftc import laws
from wmr_ftc.plant import RobotParams, controllability_matrix, drift, strong_controllability_margin


def test_remark1_matrix_and_eigenvalues():
    """The paper prints [[4.0, 2.4], [2.4, 1.2]]; the correct matrix is [[3.0, -1.2], [-1.2, 0.4]],
    whose eigenvalues are the printed -0.0692 and 3.4692."""
    b = np.array([[1.5, -1.0], [-1.0, 1.0]])
    s = controllability_matrix(b, np.array([1.0, 0.2]))
    np.testing.assert_allclose(s, [[3.0, -1.2], [-1.2, 0.4]], atol=1e-15)
    eig = np.linalg.eigvalsh(s)
    np.testing.assert_allclose(eig, [-0.0692, 3.4692], atol=5e-5)
    printed = np.array([[4.0, 2.4], [2.4, 1.2]])
    assert not np.allclose(np.linalg.eigvalsh(printed), eig, atol=1e-2)  # the printed matrix is wrong
    assert strong_controllability_margin(b, np.array([1.0, 0.2])) == pytest.approx(eig[0], abs=1e-12)


def test_mass_matrix_by_hand():
    robot = RobotParams()
    m = 30 + 2 * 1.0
    inertia = 30 * 0.3**2 + 2 * 1.0 * 0.75**2 + 15.625 + 2 * 0.0025
    c = 0.15**2 / (4 * 0.75**2)
    expected = [[c * (m * 0.75**2 + inertia) + 0.005, c * (m * 0.75**2 - inertia)],
                [c * (m * 0.75**2 - inertia), c * (m * 0.75**2 + inertia) + 0.005]]
    np.testing.assert_allclose(robot.mass_matrix(), expected, rtol=1e-14)
    assert np.all(np.linalg.eigvalsh(robot.mass_matrix()) > 0)


def _params(robot: RobotParams) -> np.ndarray:
    p = np.zeros(laws.N_PARAMS)
    p[: laws.PLANT_SIZE] = robot.encode()
    return p


def test_no_torque_no_coriolis_keeps_speed():
    robot = RobotParams(d=0.0)  # d = 0 removes the Coriolis coupling
    np.testing.assert_allclose(drift(robot, 0.3, np.array([2.0, -1.0])), [0.0, 0.0], atol=1e-15)


def test_coriolis_couples_the_wheels_when_turning():
    robot = RobotParams()
    a = drift(robot, 0.0, np.array([2.0, 1.0]))
    assert np.linalg.norm(a) > 0
    # energy-neutral: v^T C v = 0, so with no torque the kinetic energy v^T M v is constant
    v = np.array([2.0, 1.0])
    assert v @ robot.mass_matrix() @ a == pytest.approx(0.0, abs=1e-12)


def test_friction_decelerates():
    robot = RobotParams(d=0.0, friction_right=0.5, friction_left=0.5)
    a = drift(robot, 0.0, np.array([1.0, 1.0]))
    assert a[0] < 0 and a[1] < 0


def test_pure_translation_and_pure_rotation():
    robot = RobotParams()
    p = _params(robot)
    xdot, ydot, thdot = laws.kinematics(p, math.pi / 6, 2.0, 2.0)
    assert (xdot, ydot, thdot) == pytest.approx((0.15 * 2.0 * math.cos(math.pi / 6),
                                                 0.15 * 2.0 * math.sin(math.pi / 6), 0.0))
    xdot, ydot, thdot = laws.kinematics(p, 0.4, 1.0, -1.0)
    assert (xdot, ydot) == pytest.approx((0.0, 0.0), abs=1e-15)
    assert thdot == pytest.approx(0.15 * 2.0 / (2 * 0.75))


def test_fukao_parameters_are_strongly_controllable_under_the_paper_faults():
    b = RobotParams().input_matrix()
    for p in ([1.0, 1.0], [0.2, 1.0], [0.2, 0.3]):
        assert strong_controllability_margin(b, np.array(p)) > 0


@pytest.mark.parametrize("field,value,match", [
    ("b", 0.0, r"`robot.b`: expected a number > 0, got 0.0"),
    ("m_c", -1.0, r"`robot.m_c`: expected a number > 0"),
    ("I_c", math.nan, r"`robot.I_c`: expected a finite number"),
])


def test_bad_robot_params(field, value, match):
    with pytest.raises(wmr_ftc.ConfigError, match=match):
        RobotParams(**{field: value})
