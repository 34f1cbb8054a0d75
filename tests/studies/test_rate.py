"""``wmr-ftc stress rate``: the bisection, the loop it rates (the deployment, or ``--ideal``),
the scenario's own law, the verification above the minimum, seeds, the encoder quantum,
the study on the user's scenario, refused horizons."""

from __future__ import annotations

import dataclasses
import json
import math
import types

import pytest

from wmr_ftc import faults, paper_scenario, scenario_to_toml
from wmr_ftc.cli import main
from wmr_ftc.engines.sampled import simulate_sampled
from wmr_ftc.errors import ConfigError
from wmr_ftc.metrics import envelope_margin
from wmr_ftc.scenario import SampledData
from wmr_ftc.studies import rate as rate_mod
from wmr_ftc.studies.rate import (QUANTUM_WARN_RATIO, SWEEP_RATES, figures, ideal_loop, minimum_rate, quantum_check,
                                  rate_case, rate_study, rate_verdict, report_markdown, study_horizon, verify_rates)

KANAYAMA = "wmr_ftc.baselines.kanayama:kanayama"


def test_minimum_rate_bisection():
    found = minimum_rate(lambda r: r >= 123.0)
    assert 123.0 <= found["min_rate_hz"] <= 123.0 * 1.02 and found["max_failing_hz"] < 123.0
    assert minimum_rate(lambda r: False)["min_rate_hz"] is None
    assert minimum_rate(lambda r: True)["bracket"] == "holds_at_low"


def test_verify_rates_are_five_percent_steps_up_to_twice_the_minimum():
    rates = verify_rates(100.0)
    # 1.05**14 = 1.980 <= 2 < 1.05**15 = 2.079: 14 rates
    assert len(rates) == 14 and rates[0] == pytest.approx(105.0) and rates[-1] == pytest.approx(100 * 1.05 ** 14)
    # capped at the bracket's top: 1.05**4 = 1.2155 <= 5000/4000 = 1.25 < 1.05**5 = 1.2763
    assert len(verify_rates(4000.0, 5000.0)) == 4
    assert verify_rates(5000.0, 5000.0) == []


def _row(rate, held, seeds=1, seed=None):
    return {"rate_hz": rate, "held": held, "seeds": seeds, "failing_seed": None if held else seed}


def test_verdict_states_what_was_measured():
    rows = [_row(10, False), _row(20, True), _row(40, True), _row(80, True)]
    v = rate_verdict(rows, 20.0)
    assert v["kind"] == "monotone" and v["text"] == "held at every tested rate from 20 Hz up to 80 Hz (3 rates tested)"
    rows = [_row(10, False), _row(20, True), _row(21, False, 4, 2), _row(40, True), _row(80, True), _row(160, False, 4, 0)]
    v = rate_verdict(rows, 20.0)
    assert v["kind"] == "not_monotone" and v["failing_above_hz"] == [21, 160] and v["held_from_hz"] is None
    assert v["held_bands_hz"] == [[20, 20, 1], [40, 80, 2]]
    assert v["text"] == ("not monotone: fails at 21 (seed 2), 160 (seed 0) Hz, above the bisection's minimum 20 Hz "
                         "(2 of 5 rates tested at or above it fail); held at 20 Hz, every tested rate in 40–80 Hz "
                         "(2 rates); fails at the top rate 160 Hz")
    v = rate_verdict([_row(10, False), _row(20, False)], None)
    assert v["kind"] == "never_held" and v["text"] == "held at none of the 2 tested rates from 10 to 20 Hz"


def _early_fault(horizon=2.0):
    scn = paper_scenario(horizon=horizon)
    return dataclasses.replace(scn, name="early-fault", faults=dataclasses.replace(
        scn.faults, right=faults.Step(onset=1.0, level=0.5)))


def test_the_verification_finds_a_failure_window_the_bisection_steps_over(monkeypatch):
    # a loop that holds from 30 Hz up except in [33, 36] Hz: the bisection (between the
    # sweep's 19.9 and 31.5 Hz) never tests there; the 5 % verification must
    def fake(scenario, sampled):
        held = sampled.rate_hz >= 30.0 and not 33.0 <= sampled.rate_hz <= 36.0
        return types.SimpleNamespace(success=held, status="success" if held else "envelope_violation",
                                     violation_time=None if held else 0.5, violated_constraint=None if held else "k")
    monkeypatch.setattr(rate_mod, "simulate_sampled", fake)
    monkeypatch.setattr(rate_mod, "envelope_margin", lambda res: 0.5)
    case = rate_case(_early_fault(), SampledData(), [0])
    m = case["bisection"]["min_rate_hz"]
    assert 30.0 <= m <= 30.0 * 1.02 and case["bisection"]["max_failing_hz"] < 30.0
    failing = case["verdict"]["failing_above_hz"]
    assert failing and all(33.0 <= r <= 36.0 for r in failing)
    assert [r for r in verify_rates(m) if 33.0 <= r <= 36.0] == failing      # m * 1.05**2 and ** 3
    assert case["verdict"]["kind"] == "not_monotone" and case["verdict"]["held_bands_hz"][-1][1] == 5000.0


def _deployed(horizon=2.0, **sampled):
    return dataclasses.replace(_early_fault(horizon), name="deployed",
                               sampled=SampledData(rate_hz=200.0, **sampled))


def test_the_deployment_is_rated_by_default_and_ideal_on_request():
    scn = _deployed(delay=True, u_max=3.0)
    study = rate_study(scenario=scn)
    assert study["loop"] == "deployment" and study["cases"] == ["deployment"] and study["laws"] == ["mixed_gain"]
    case = study["controllers"]["mixed_gain"]["deployment"]
    ideal = rate_study(scenario=scn, ideal=True)["controllers"]["mixed_gain"]["ideal"]
    for got, plain in zip(case["sweep"], ideal["sweep"]):   # the same rates; each equals a direct run
        r = got["rate_hz"]
        direct = simulate_sampled(scn, dataclasses.replace(scn.sampled, rate_hz=r))
        assert got["held"] == direct.success and got["margin"] == envelope_margin(direct)
        direct = simulate_sampled(scn, SampledData(rate_hz=r))
        assert plain["held"] == direct.success and plain["margin"] == envelope_margin(direct)
    assert any(a["margin"] != b["margin"] for a, b in zip(case["sweep"], ideal["sweep"]))
    text = report_markdown(study)
    assert "**Loop `deployment`**: the scenario's own deployment (`[sampled]`, the rate varied" in text
    assert "one-sample computation delay" in text and "|u| <= 3 N·m" in text
    assert "noise-free: one run per tested rate" in text.lower()
    assert "the ideal loop (`--ideal`" in report_markdown(rate_study(scenario=scn, ideal=True))
    no_section = report_markdown(rate_study(scenario=_early_fault()))
    assert "the scenario has no `[sampled]` section, so that is its deployment" in no_section


def test_a_noisy_loop_runs_every_seed_at_every_rate():
    scn = _deployed(noise_theta=0.02, seed=7)
    case = rate_study(scenario=scn, seeds=2)["controllers"]["mixed_gain"]["deployment"]
    assert case["seeds"] == [7, 8]
    for row in case["sweep"][4:7]:
        runs = [simulate_sampled(scn, dataclasses.replace(scn.sampled, rate_hz=row["rate_hz"], seed=s))
                for s in (7, 8)]
        assert row["held"] == all(r.success for r in runs)
        if row["held"]:
            assert row["held_seeds"] == 2 and row["margin"] == min(envelope_margin(r) for r in runs)
    assert "4/4 held bounds the per-run held probability below only by 51 %" in report_markdown(
        rate_study(scenario=dataclasses.replace(scn, horizon=1.5)))


def test_the_scenarios_own_law_and_named_laws(tmp_path, capsys):
    scn = dataclasses.replace(_early_fault(1.5), controller=dataclasses.replace(paper_scenario().controller,
                                                                                law=KANAYAMA))
    study = rate_study(scenario=scn)
    assert study["laws"] == [KANAYAMA] and list(study["controllers"]) == [KANAYAMA]
    path = tmp_path / "k.toml"
    path.write_text(scenario_to_toml(scn))
    out = tmp_path / "rate"
    assert main(["stress", "rate", str(path), "--out", str(out), "--quiet", "--laws", f"{KANAYAMA},fixed_gain"]) == 0
    assert list(json.loads((out / "rate.json").read_text())["controllers"]) == [KANAYAMA, "fixed_gain"]
    capsys.readouterr()
    assert main(["stress", "rate", str(path), "--out", str(out), "--quiet", "--laws", "mixed_gain,nope"]) == 2
    err = capsys.readouterr().err
    assert "`--laws`: 'nope' cannot rate on scenario 'early-fault'" in err and "controller.law" in err
    assert main(["stress", "rate", "--out", str(out), "--quiet", "--laws", "mixed_gain,"]) == 2
    assert "`--laws`: expected comma-separated law names, got 'mixed_gain,'" in capsys.readouterr().err


def test_the_encoder_quantum_is_compared_with_the_wheel_speed_envelopes():
    scn = paper_scenario()                       # k3_inf = k4_inf = 0.5 rad/s
    hot = quantum_check(scn, 1024, 500.0)       # 2 pi / 1024 * 500 = 3.068 rad/s = 6.14 k3_inf
    assert hot["quantum_rad_s"] == pytest.approx(2 * math.pi / 1024 * 500) and hot["ratio"] == pytest.approx(6.1359, abs=1e-4)
    assert hot["comparable"] and hot["exceeds"]
    # comparable from 0.5 * 0.5 * 1024 / (2 pi) = 40.74 Hz
    assert hot["warn_rate_hz"] == pytest.approx(QUANTUM_WARN_RATIO * 0.5 * 1024 / (2 * math.pi))
    cool = quantum_check(scn, 1024, 40.0)       # 0.2454 rad/s = 0.49 k3_inf
    assert not cool["comparable"] and cool["ratio"] == pytest.approx(0.4909, abs=1e-4)
    assert quantum_check(scn, 0, 500.0) is None
    whole = dataclasses.replace(scn, controller=dataclasses.replace(scn.controller, law=KANAYAMA))
    assert quantum_check(whole, 1024, 500.0) is None           # not judged on k3, k4


def test_stress_rate_command_on_a_user_scenario(tmp_path, capsys):
    path = tmp_path / "early.toml"
    path.write_text(scenario_to_toml(_early_fault()))
    out = tmp_path / "rate"
    assert main(["stress", "rate", str(path), "--out", str(out), "--noise", "--quiet", "--seeds", "2"]) == 0
    study = json.loads((out / "rate.json").read_text())
    assert study["scenario"] == "early-fault" and study["horizon_s"] == 2.0 and study["first_fault_s"] == 1.0
    assert study["cases"] == ["ideal", "noisy"] and study["loops"]["noisy"]["seeds"] == [0, 1]
    for entry in study["controllers"].values():
        assert {"ideal", "noisy", "noise_study"} <= set(entry)
    for name in ("rate.md", "rate_margin.png", "rate_noise.png"):
        assert (out / name).stat().st_size > 0
    text = (out / "rate.md").read_text()
    assert "| mixed_gain | ideal |" in text and "scenario `early-fault`" in text and "first fault at 1 s" in text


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
    assert ideal_loop(SampledData(rate_hz=50.0, delay=True, noise_x=1.0, max_step=2e-3)) == SampledData(
        rate_hz=50.0, max_step=2e-3)


def test_rate_plot_covers_the_failures():
    assert min(SWEEP_RATES) <= 10.0             # the ideal loop's failures start at 10-106 Hz
    sweep = [{"rate_hz": r, "held": r >= 15, "margin": 0.5 if r >= 15 else 0.0} for r in SWEEP_RATES]
    study = {"scenario": "paper", "cases": ["ideal"], "controllers": {"mixed_gain": {"ideal": {"tested": sweep}}}}
    ax = figures(study)["rate_margin"].axes[0]
    lo, hi = ax.get_xlim()
    assert lo < min(SWEEP_RATES) and hi > max(SWEEP_RATES)
    marks = [ln for ln in ax.get_lines() if str(ln.get_label()).endswith("violated")]
    assert len(marks) == 1 and list(marks[0].get_xdata()) == [r for r in SWEEP_RATES if r < 15]
