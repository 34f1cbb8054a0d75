"""The compiled engine's Butcher tableaux (wmr_ftc.engines.tableaux): equal, bit for bit, to
scipy's public RK45 / DOP853 class attributes, and satisfying the order conditions."""

from __future__ import annotations

import math

import numpy as np
import pytest
from scipy.integrate import DOP853, RK45

from wmr_ftc.engines import tableaux as tb


def test_rk45_equals_scipys():
    for ours, theirs in ((tb.RK45_A, RK45.A), (tb.RK45_B, RK45.B), (tb.RK45_C, RK45.C), (tb.RK45_E, RK45.E),
                         (tb.RK45_P, RK45.P)):
        assert np.array_equal(ours, theirs)
    assert (tb.RK45_N_STAGES, tb.RK45_ERROR_ORDER) == (RK45.n_stages, RK45.error_estimator_order)


def test_dop853_equals_scipys():
    n = DOP853.n_stages
    assert tb.DOP853_N_STAGES == n and tb.DOP853_ERROR_ORDER == DOP853.error_estimator_order
    assert np.array_equal(tb.DOP853_A[:n, :n], DOP853.A)
    assert np.array_equal(tb.DOP853_A[n + 1:], DOP853.A_EXTRA)
    assert np.array_equal(tb.DOP853_C[:n], DOP853.C) and np.array_equal(tb.DOP853_C[n + 1:], DOP853.C_EXTRA)
    for ours, theirs in ((tb.DOP853_B, DOP853.B), (tb.DOP853_E3, DOP853.E3), (tb.DOP853_E5, DOP853.E5),
                         (tb.DOP853_D, DOP853.D)):
        assert np.array_equal(ours, theirs)


def test_dop853_fsal_row_is_b():
    n = tb.DOP853_N_STAGES
    assert np.array_equal(tb.DOP853_A[n, :n], tb.DOP853_B) and tb.DOP853_C[n] == 1.0


@pytest.mark.parametrize("a, b, c, order", [(tb.RK45_A, tb.RK45_B, tb.RK45_C, 5),
                                            (tb.DOP853_A[:12, :12], tb.DOP853_B, tb.DOP853_C[:12], 8)])


def test_order_conditions(a, b, c, order):
    # consistency: every row of A sums to its node (A 1 = c)
    assert np.allclose(np.hstack([a, np.zeros((a.shape[0], len(c) - a.shape[1]))]).sum(axis=1), c, atol=1e-14)
    # the quadrature conditions of an order-p method: b . c^k = 1 / (k + 1), k < p
    for k in range(order):
        assert math.isclose(float(b @ c**k), 1.0 / (k + 1), rel_tol=0, abs_tol=1e-14), k
    # b . A c = 1/6 (order >= 3)
    a_full = np.zeros((len(c), len(c)))
    a_full[:, :a.shape[1]] = a
    assert math.isclose(float(b @ a_full @ c), 1.0 / 6.0, abs_tol=1e-14)


def test_error_estimates_vanish_on_constants():
    # an error estimate is a difference of two weight vectors: it sums to zero
    for e in (tb.RK45_E, tb.DOP853_E3, tb.DOP853_E5):
        assert abs(float(np.sum(e))) < 1e-14
