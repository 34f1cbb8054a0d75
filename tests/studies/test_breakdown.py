"""``wmr-ftc stress breakdown`` on the user's scenario, and the horizons it must refuse.

Also: Faults beyond Theorem 1's assumptions: available in Python, TOML and campaigns; runs end cleanly.
"""

from __future__ import annotations

import dataclasses
import json

import numpy as np
import pytest

import wmr_ftc
from wmr_ftc import faults, laws
from wmr_ftc.cli import main
from wmr_ftc.errors import ConfigError
from wmr_ftc.presets import paper_scenario
from wmr_ftc.scenario import Faults
from wmr_ftc.scenario_format import scenario_from_toml, scenario_to_toml
from wmr_ftc.studies import breakdown


def _healthy(horizon):
    scn = paper_scenario(horizon=horizon)
    return dataclasses.replace(scn, faults=dataclasses.replace(scn.faults, right=faults.Healthy(),
                                                               left=faults.Healthy()))


def test_onset_is_the_scenarios_first_fault_else_a_third_of_the_horizon():
    assert breakdown.breakdown_onset(paper_scenario()) == 20.0
    assert breakdown.breakdown_onset(_healthy(9.0)) == 3.0
    assert breakdown.breakdown_onset(paper_scenario(), 5.0) == 5.0
    with pytest.raises(ConfigError, match=r"`--onset`: expected a fault onset in \[0, horizon - 1 s\] = "
                                          r"\[0, 19\] s, got 20 s"):
        breakdown.breakdown_onset(paper_scenario(horizon=20.0))


def test_families_act_from_the_onset_on_the_scenarios_own_faults():
    base = paper_scenario().faults
    assert breakdown.FAMILIES["p_one_wheel"].faults(0.5, 7.0, base).right == faults.Step(onset=7.0, level=0.5)
    assert breakdown.FAMILIES["tau_max"].faults(3.0, 7.0, base) == dataclasses.replace(base, tau_max=3.0)
    assert breakdown.FAMILIES["p_dot"].faults(2.0, 7.0, base).left == base.left


def test_breakdown_runs_on_a_user_scenario_with_its_gains(tmp_path):
    scn = dataclasses.replace(_healthy(3.0), name="mine", controller=dataclasses.replace(
        paper_scenario().controller, lambda3=20.0))
    path = tmp_path / "mine.toml"
    path.write_text(scenario_to_toml(scn))
    out = tmp_path / "bd"
    assert main(["stress", "breakdown", str(path), "--out", str(out), "--iterations", "1",
                 "--families", "p_one_wheel", "--controllers", "fixed_gain"]) == 0
    text = (out / "breakdown.md").read_text()
    assert text.startswith("# Breakdown on scenario `mine`: faults from t = 1 s, horizon 3 s")
    rows = json.loads((out / "breakdown.json").read_text())
    assert [(r["controller"], r["family"]) for r in rows] == [("fixed_gain", "p_one_wheel")]
    built = breakdown.breakdown_scenario(scn, "fixed_gain", Faults())
    assert built.controller.lambda3 == 20.0 and built.controller.law == "fixed_gain" and built.robot == scn.robot


@pytest.mark.parametrize("argv, match", [
    (["--horizon", "20", "--families", "p_one_wheel"], "got 20 s (a fault that starts at or after the horizon"),
    (["--horizon", "25", "--onset", "30"], "got 30 s"),
])


def test_a_search_the_faults_cannot_reach_is_refused(argv, match, capsys, tmp_path):
    assert main(["stress", "breakdown", "--out", str(tmp_path / "bd"), *argv]) == 2
    err = capsys.readouterr().err
    assert match in err and "Traceback" not in err
    assert not (tmp_path / "bd").exists()


FAULTS = breakdown.beyond_assumption_faults()


@pytest.mark.parametrize("name", sorted(FAULTS))
def test_beyond_assumption_fault_runs_and_ends_cleanly(name):
    scn = dataclasses.replace(paper_scenario(horizon=40.0), faults=FAULTS[name],
                              solver=wmr_ftc.Solver(output_dt=0.01, max_steps=100_000))
    # the same scenario round-trips through TOML (allow_beyond_assumptions = true where needed)
    text = scenario_to_toml(scn)
    assert scenario_from_toml(text) == scn
    r = wmr_ftc.simulate(scn, engine="compiled")
    assert r.status in ("success", "envelope_violation", "internal_barrier", "barrier_stall", "step_budget"), r.message
    assert np.isfinite(r.signals).all() and np.isfinite(r.states).all()
    if r.status in ("envelope_violation", "internal_barrier"):
        assert r.violated_constraint in laws.CONSTRAINT_NAMES
        assert 0 < r.violation_time <= scn.horizon
        assert r.violated_constraint in r.message and ("violated at t =" in r.message or "left at t =" in r.message)


def test_total_loss_breaks_an_envelope_with_time_and_constraint():
    """With p1 = 0 from t = 20 s only the left wheel acts (on v1 through the coupling of M^-1):
    the run stops after the onset at a barrier of the wheel-speed loop (18). Measured: the step
    size collapses at margin 4e-12 of |z3| < k3 with |u| = 1.5e15 N·m and no accepted state
    outside, so it is a barrier stall (undecided in float64), not a bracketed crossing."""
    scn = dataclasses.replace(paper_scenario(horizon=40.0), faults=FAULTS["total_loss"])
    r = wmr_ftc.simulate(scn, engine="compiled")
    assert r.status in ("internal_barrier", "barrier_stall"), r.message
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
    from wmr_ftc.cli import main

    rc = main(["stress", "breakdown", "--out", str(tmp_path), "--iterations", "1", "--horizon", "25",
               "--families", "dropout", "--controllers", "mixed_gain,fixed_gain"])
    assert rc == 0
    assert (tmp_path / "breakdown.md").exists() and (tmp_path / "breakdown.png").exists()
    import json

    rows = json.loads((tmp_path / "breakdown.json").read_text())
    assert {r["controller"] for r in rows} == {"mixed_gain", "fixed_gain"}


def test_breakdown_takes_any_law_a_whole_controller_and_a_law_with_a_state(tmp_path):
    """Item 4 of issue 27: the breakdown search runs a user law as it runs the built-in ones;
    the adaptive FTC law (a law with a state) and Kanayama's (a whole controller) survive the
    mildest dropout and are bisected like the PPC laws."""
    from wmr_ftc.cli import main

    laws = "mixed_gain,wmr_ftc.baselines.kanayama:kanayama,wmr_ftc.baselines.adaptive_ftc:adaptive_ftc"
    rc = main(["stress", "breakdown", "--out", str(tmp_path), "--iterations", "1", "--horizon", "25",
               "--families", "dropout", "--controllers", laws])
    assert rc == 0
    import json

    rows = json.loads((tmp_path / "breakdown.json").read_text())
    assert {r["controller"] for r in rows} == set(laws.split(","))


def test_breakdown_refuses_a_law_that_is_not_one(tmp_path, capsys):
    from wmr_ftc.cli import main

    assert main(["stress", "breakdown", "--out", str(tmp_path), "--controllers", "pid"]) == 2
    assert "`--controllers`: expected names from" in capsys.readouterr().err


def test_theorem_command_small(tmp_path, capsys):
    from wmr_ftc.cli import main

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
