"""``wmr-ftc stress breakdown`` on the user's scenario, and the horizons it must refuse."""

from __future__ import annotations

import dataclasses
import json

import pytest

from wmr_ftc.studies import breakdown
from wmr_ftc import faults, paper_scenario, scenario_to_toml
from wmr_ftc.cli.main import main
from wmr_ftc.errors import ConfigError
from wmr_ftc.scenario import Faults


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
