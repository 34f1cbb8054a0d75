"""Metrics against hand computations on synthetic results."""

from __future__ import annotations

import numpy as np
import pytest

import wmr_ftc
from wmr_ftc import laws, metrics
from wmr_ftc.results import SimulationResult


def _synthetic(u1: np.ndarray, t: np.ndarray) -> SimulationResult:
    scn = wmr_ftc.paper_scenario(horizon=float(t[-1]))
    signals = np.ones((len(t), laws.N_SIGNALS))
    signals[:, laws.SIGNAL_NAMES.index("u1")] = u1
    signals[:, laws.SIGNAL_NAMES.index("tau1")] = 0.5 * u1
    return SimulationResult(t=t, states=np.zeros((len(t), 5)), signals=signals, status="success", message="",
                            scenario=scn)


def test_window_metrics_of_a_sine():
    t = np.linspace(0.0, 60.0, 600001)
    r = _synthetic(np.sin(2 * np.pi * t), t)
    w = metrics.windows(r.scenario)
    assert w == [(0.0, 20.0), (20.0, 40.0), (40.0, 60.0)]
    m = metrics.window_metrics(r, 0.0, 20.0)
    assert m["u_peak"][0] == pytest.approx(1.0, abs=1e-6)
    assert m["tau_peak"][0] == pytest.approx(0.5, abs=1e-6)
    assert m["u_rms"][0] == pytest.approx(1 / np.sqrt(2), rel=1e-4)
    assert m["u_tv_per_s"][0] == pytest.approx(4.0, rel=1e-4)  # 4 units of variation per period
    assert m["u_energy"][0] == pytest.approx(10.0, rel=1e-4)
    assert m["u_peak"][1] == 1.0 and m["u_tv_per_s"][1] == 0.0  # u2 is the constant 1


def test_summary_keys_and_ratios(paper_results):
    s = metrics.summarize(paper_results["mixed_gain"])
    for key in ("status", "max_e_over_k", "max_z2_over_k2", "max_z3_over_k3", "max_z4_over_k4", "final_e"):
        assert key in s
    assert 0 < s["max_e_over_k"] < 1 and s["final_e"] < 0.02
    assert [(w["t_start"], w["t_end"]) for w in s["windows"]] == [(0.0, 20.0), (20.0, 40.0), (40.0, 60.0)]
    assert s["fraction_not_strongly_controllable"] == 0.0
