"""Faults beyond Theorem 1's assumptions: available in Python, TOML and campaigns; runs end cleanly."""

from __future__ import annotations

import dataclasses

import numpy as np
import pytest

import wmr_ftc
from wmr_ftc.studies import breakdown
from wmr_ftc import laws
from wmr_ftc.presets import paper_scenario
from wmr_ftc.scenario_format import scenario_from_toml, scenario_to_toml

FAULTS = breakdown.beyond_assumption_faults()


@pytest.mark.parametrize("name", sorted(FAULTS))
def test_beyond_assumption_fault_runs_and_ends_cleanly(name):
    scn = dataclasses.replace(paper_scenario(horizon=40.0), faults=FAULTS[name],
                              solver=wmr_ftc.Solver(output_dt=0.01, max_steps=100_000))
    # the same scenario round-trips through TOML (allow_beyond_assumptions = true where needed)
    text = scenario_to_toml(scn)
    assert scenario_from_toml(text) == scn
    r = wmr_ftc.simulate(scn, engine="compiled")
    assert r.status in ("success", "envelope_violation", "barrier_stall", "step_budget"), r.message
    assert np.isfinite(r.signals).all() and np.isfinite(r.states).all()
    if r.status == "envelope_violation":
        assert r.violated_constraint in laws.CONSTRAINT_NAMES
        assert 0 < r.violation_time <= scn.horizon
        assert r.violated_constraint in r.message and "violated at t =" in r.message


def test_total_loss_breaks_an_envelope_with_time_and_constraint():
    """With p1 = 0 from t = 20 s only the left wheel acts (on v1 through the coupling of M^-1):
    the run stops after the onset at a barrier of the wheel-speed loop (18). Measured: the step
    size collapses at margin 4e-12 of |z3| < k3 with |u| = 1.5e15 N·m and no accepted state
    outside, so it is a barrier stall (undecided in float64), not a bracketed crossing."""
    scn = dataclasses.replace(paper_scenario(horizon=40.0), faults=FAULTS["total_loss"])
    r = wmr_ftc.simulate(scn, engine="compiled")
    assert r.status in ("envelope_violation", "barrier_stall"), r.message
    stall = r.provenance.get("barrier_stall") or {"time": r.violation_time, "constraint": r.violated_constraint}
    assert stall["time"] > 20.0 and stall["constraint"] in laws.CONSTRAINT_NAMES[2:]


def test_beyond_assumption_levels_need_the_flag():
    with pytest.raises(wmr_ftc.ConfigError, match="allow_beyond_assumptions"):
        wmr_ftc.Faults(right=wmr_ftc.Step(onset=20.0, level=-1.0))
    text = scenario_to_toml(dataclasses.replace(paper_scenario(), faults=FAULTS["reversed"]))
    with pytest.raises(wmr_ftc.ConfigError, match="allow_beyond_assumptions"):
        scenario_from_toml(text.replace("allow_beyond_assumptions = true", "allow_beyond_assumptions = false"))


def test_saturation_and_reversed_polarity_reach_the_torque():
    scn = dataclasses.replace(paper_scenario(horizon=30.0), faults=FAULTS["saturation"])
    r = wmr_ftc.simulate(scn, engine="compiled")
    assert np.max(np.abs(r["tau1"])) <= 1.0 + 1e-12
    scn = dataclasses.replace(paper_scenario(horizon=30.0), faults=FAULTS["reversed"])
    r = wmr_ftc.simulate(scn, engine="compiled")
    after = r.t >= 20.0
    assert np.all(r["p1"][after] == -1.0)


def test_breakdown_command_small(tmp_path, capsys):
    from wmr_ftc.cli.main import main

    rc = main(["stress", "breakdown", "--out", str(tmp_path), "--iterations", "1", "--horizon", "25",
               "--families", "dropout", "--controllers", "mixed_gain,fixed_gain"])
    assert rc == 0
    assert (tmp_path / "breakdown.md").exists() and (tmp_path / "breakdown.png").exists()
    import json

    rows = json.loads((tmp_path / "breakdown.json").read_text())
    assert {r["controller"] for r in rows} == {"mixed_gain", "fixed_gain"}


def test_theorem_command_small(tmp_path, capsys):
    from wmr_ftc.cli.main import main

    rc = main(["stress", "theorem", "--cases", "10", "--space", "ci", "--horizon", "8", "--out", str(tmp_path)])
    assert rc in (0, 1)
    assert "10 admissible cases" in capsys.readouterr().out
    assert (tmp_path / "theorem.json").exists()


CAMPAIGN = """
[campaign]
name = "beyond"
base = "paper"
controllers = ["mixed_gain"]
runs = 2
seed = 1
chunk_size = 2
engine = "compiled"

[overrides]
horizon = 25.0
"faults.allow_beyond_assumptions" = true
"faults.tau_max" = 50.0
"faults.right" = { kind = "step", onset = 20.0, level = -1.0 }
"faults.left" = { kind = "dropout", onset = 20.0, period = 1.0, fraction = 0.3 }

[sample."faults.right.level"]
dist = "uniform"
low = -1.0
high = 0.0
"""


def test_beyond_assumption_faults_in_a_campaign():
    pytest.importorskip("pyarrow")
    from wmr_ftc.campaign.worker import run_chunk
    from wmr_ftc.campaign.spec import spec_from_toml

    spec = spec_from_toml(CAMPAIGN)
    rows = run_chunk(spec, 0)
    assert rows is not None
