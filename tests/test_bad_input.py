"""One test per class of bad input catalogued in docs/bad-input.md."""

from __future__ import annotations

import pytest

from wmr_ftc import ConfigError, InfeasibleInitialState
from wmr_ftc.cli import main
from wmr_ftc.scenarios import get_preset, load_scenario, scenario_from_toml, scenario_to_toml

PAPER = scenario_to_toml(get_preset("paper"))


def _sub(old: str, new: str) -> str:
    assert old in PAPER, old
    return PAPER.replace(old, new, 1)


CASES = [
    ("not TOML", "horizon = = 3", r"not valid TOML"),
    ("unknown top-level key", "speed = 3\n" + PAPER, r"`speed`: unknown key"),
    ("unknown nested key", _sub("[robot]\n", "[robot]\nwheels = 3\n"), r"`robot.wheels`: unknown key"),
    ("wrong type", _sub("horizon = 60.0", 'horizon = "60"'), r"`horizon`"),
    ("bool for number", _sub("horizon = 60.0", "horizon = true"), r"`horizon`"),
    ("nan", _sub("horizon = 60.0", "horizon = nan"), r"`horizon`: expected a finite number"),
    ("inf", _sub("b = 0.75", "b = inf"), r"`robot.b`: expected a finite number"),
    ("non-positive", _sub("horizon = 60.0", "horizon = -1.0"), r"`horizon`: expected a number > 0"),
    ("empty name", _sub('name = "paper"', 'name = ""'), r"`name`: expected a non-empty string"),
    ("missing kind", _sub('kind = "circle"', ""), r"`reference.kind`: missing"),
    ("unknown kind", _sub('kind = "circle"', 'kind = "spiral"'), r"`reference.kind`: expected one of"),
    ("envelope not shrinking", _sub("k0 = 0.9\n", "k0 = 0.05\n"), r"envelopes.k2.k0"),
    ("k2(0) >= 1", _sub("k0 = 0.9\n", "k0 = 1.5\n"), r"k2\(0\) < 1"),
    ("fault level outside (0, 1]", _sub("offset = 0.3", "offset = 1.5"), r"allow_beyond_assumptions"),
    ("saturation <= 0", _sub("tau_max = inf", "tau_max = 0.0"), r"`faults.tau_max`"),
    ("bad solver method", _sub('method = "auto"', 'method = "Euler"'), r"`solver.method`"),
    ("bad max_steps", _sub("max_steps = 2000000", "max_steps = 0"), r"`solver.max_steps`"),
    ("unknown law", _sub('law = "mixed_gain"', 'law = "pid"'), r"controller.law"),
]


@pytest.mark.parametrize("label,text,match", CASES, ids=[c[0] for c in CASES])
def test_bad_scenario_text(label, text, match):
    with pytest.raises(ConfigError, match=match):
        scenario_from_toml(text)


@pytest.mark.parametrize("field,value,condition", [
    ("x = 4.1355", "x = 9.0", r"condition \(7\)"),
    ("theta = 0.7584", "theta = 2.5", r"condition \(12\)"),
    ("v1 = 0.0", "v1 = 50.0", r"condition \(19\)"),
])
def test_infeasible_initial_state(field, value, condition):
    with pytest.raises(InfeasibleInitialState, match=condition):
        scenario_from_toml(_sub(field, value))


def test_unreadable_and_missing_files(tmp_path):
    with pytest.raises(ConfigError, match="cannot read the scenario file"):
        load_scenario(tmp_path / "nope.toml")
    bad = tmp_path / "latin1.toml"
    bad.write_bytes(b"name = '\xe9'\n")
    with pytest.raises(ConfigError, match="cannot read the scenario file"):
        load_scenario(bad)


def test_unknown_preset():
    with pytest.raises(ConfigError, match="`scenario`: expected one of"):
        get_preset("nope")


@pytest.mark.parametrize("argv,match", [
    (["stress", "theorem", "--cases", "0"], "--cases"),
    (["stress", "breakdown", "--families", "meteor"], "--families"),
    (["stress", "breakdown", "--controllers", "pid"], "--controllers"),
    (["nonsense"], "invalid choice"),
    (["scenario", "check", "/nonexistent/file.toml"], "cannot read"),
])
def test_cli_bad_arguments_exit_2(argv, match, capsys):
    assert main(argv) == 2
    err = capsys.readouterr().err
    assert match in err and "Traceback" not in err
