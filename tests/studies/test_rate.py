"""``wmr-ftc stress rate``: the bisection, the study on the user's scenario, refused horizons."""

from __future__ import annotations

import dataclasses
import json

import pytest

from wmr_ftc import faults, paper_scenario, scenario_to_toml
from wmr_ftc.cli import main
from wmr_ftc.errors import ConfigError
from wmr_ftc.studies.rate import SWEEP_RATES, figures, minimum_rate, rate_study, study_horizon


def test_minimum_rate_bisection():
    found = minimum_rate(lambda r: r >= 123.0)
    assert 123.0 <= found["min_rate_hz"] <= 123.0 * 1.02 and found["max_failing_hz"] < 123.0
    assert minimum_rate(lambda r: False)["min_rate_hz"] is None
    assert minimum_rate(lambda r: True)["bracket"] == "holds_at_low"


def _early_fault(horizon=2.0):
    scn = paper_scenario(horizon=horizon)
    return dataclasses.replace(scn, name="early-fault", faults=dataclasses.replace(
        scn.faults, right=faults.Step(onset=1.0, level=0.5)))


def test_stress_rate_command_on_a_user_scenario(tmp_path, capsys):
    path = tmp_path / "early.toml"
    path.write_text(scenario_to_toml(_early_fault()))
    out = tmp_path / "rate"
    assert main(["stress", "rate", str(path), "--out", str(out), "--noise", "--quiet"]) == 0
    study = json.loads((out / "rate.json").read_text())
    assert study["scenario"] == "early-fault" and study["horizon_s"] == 2.0 and study["first_fault_s"] == 1.0
    assert set(study["controllers"]) == {"mixed_gain", "variable_gain", "fixed_gain"}
    for entry in study["controllers"].values():
        assert {"noise-free", "noisy", "noise_study"} <= set(entry)
    for name in ("rate.md", "rate_margin.png", "rate_noise.png"):
        assert (out / name).stat().st_size > 0
    text = (out / "rate.md").read_text()
    assert "| mixed_gain |" in text and "scenario `early-fault`" in text and "first fault at 1 s" in text


def test_a_horizon_before_the_first_fault_is_refused(capsys):
    assert main(["stress", "rate", "--horizon", "10", "--out", "unused", "--quiet"]) == 2
    err = capsys.readouterr().err
    assert "`--horizon`: expected a horizon after the first fault, which starts at 20 s, got 10 s" in err
    with pytest.raises(ConfigError, match="first fault, which starts at 1 s, got 0.5 s"):
        study_horizon(_early_fault(), 0.5)
    starts_faulty = dataclasses.replace(paper_scenario(), faults=dataclasses.replace(
        paper_scenario().faults, left=faults.Step(onset=30.0, level=0.5, before=0.8)))
    assert study_horizon(starts_faulty, 5.0) == (5.0, 0.0)


def test_a_scenario_without_faults_is_studied_as_such():
    scn = paper_scenario(horizon=0.5)
    healthy = dataclasses.replace(scn, faults=dataclasses.replace(scn.faults, right=faults.Healthy(),
                                                                 left=faults.Healthy()))
    assert study_horizon(healthy, None) == (0.5, None)
    study = rate_study(noise=False, scenario=healthy)
    assert study["first_fault_s"] is None


def test_rate_plot_covers_the_failures():
    assert min(SWEEP_RATES) <= 10.0                                  # failures are at 13-17 Hz
    sweep = [{"rate_hz": r, "status": "success" if r >= 15 else "envelope_violation",
              "margin": 0.5 if r >= 15 else -0.1, "violation_time": None if r >= 15 else 3.0, "violated": None}
             for r in SWEEP_RATES]
    study = {"scenario": "paper", "controllers": {"mixed_gain": {"noise-free": {"sweep": sweep}}}}
    ax = figures(study)["rate_margin"].axes[0]
    lo, hi = ax.get_xlim()
    assert lo < min(SWEEP_RATES) and hi > max(SWEEP_RATES)
    marks = [ln for ln in ax.get_lines() if str(ln.get_label()).endswith("violated")]
    assert len(marks) == 1 and list(marks[0].get_xdata()) == [r for r in SWEEP_RATES if r < 15]
