"""One test per class of bad input catalogued in docs/bad-input.md."""

from __future__ import annotations

import pytest

from wmr_ftc import ConfigError, InfeasibleInitialState
from wmr_ftc.cli import main
from wmr_ftc.presets import get_preset, load_scenario
from wmr_ftc.scenario_format import scenario_from_toml, scenario_to_toml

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


# ----------------------------------------------------------------------------- limits (issue 14)
def test_input_file_limits(tmp_path, capsys):
    deep = tmp_path / "deep.toml"
    deep.write_text("a = " + "[" * 500 + "]" * 500 + "\n")
    with pytest.raises(ConfigError, match=r"nested 500 levels deep, expected at most 32"):
        load_scenario(deep)
    assert main(["scenario", "check", str(deep)]) == 2
    with pytest.raises(ConfigError, match=r"`/dev/zero`: cannot read the scenario file: expected a regular file, "
                                          r"got a device"):
        load_scenario("/dev/zero")
    with pytest.raises(ConfigError, match=r"expected a regular file, got a directory"):
        load_scenario(tmp_path)
    big = tmp_path / "big.toml"
    big.write_bytes(b"#" * (5 * 1024 * 1024))
    with pytest.raises(ConfigError, match=r"has 5242880 bytes, expected at most 4194304"):
        load_scenario(big)
    bom = tmp_path / "bom.toml"
    bom.write_bytes(b"\xef\xbb\xbf" + PAPER.encode())
    assert load_scenario(bom).name == "paper"          # a UTF-8 byte-order mark is accepted
    capsys.readouterr()


def test_long_values_are_elided_in_messages(capsys, tmp_path):
    huge = "z" * 1_000_000
    with pytest.raises(ConfigError, match=r"`name`: expected a string of at most 4096 characters, got 1000000 "
                                          r"characters") as info:
        scenario_from_toml(_sub('name = "paper"', f'name = "{huge}"'))
    assert len(str(info.value)) < 300
    with pytest.raises(ConfigError, match=r"…z+' \(1002 characters\)") as info:
        scenario_from_toml(_sub('method = "auto"', f'method = "{"z" * 1000}"'))
    assert len(str(info.value)) < 300
    path = tmp_path / "long.toml"
    path.write_text(_sub('method = "auto"', f'method = "{"z" * 4000}"'))
    assert main(["scenario", "check", str(path)]) == 2
    err = capsys.readouterr().err
    assert err.count("\n") == 1 and len(err) < 500


def test_tolerance_and_memory_guards(monkeypatch):
    import dataclasses
    import importlib

    import wmr_ftc

    simulate_module = importlib.import_module("wmr_ftc.simulation")

    scn = get_preset("paper")
    for kwargs, match in [({"rtol": 1e10}, r"`rtol`: expected a number in \[1e-14, 0.001\], got 10000000000.0"),
                          ({"atol": 1e300}, r"`atol`: expected a number in \[1e-20, 0.001\], got 1e\+300"),
                          ({"rtol": True}, r"`rtol`: expected a number, got True")]:
        with pytest.raises(ConfigError, match=match):
            wmr_ftc.simulate(scn, **kwargs)
    long = dataclasses.replace(scn, horizon=50_000.0)
    assert simulate_module.estimate_memory(long) == pytest.approx(5e7 * simulate_module.BYTES_PER_OUTPUT_SAMPLE,
                                                                 rel=1e-6)
    with pytest.raises(ConfigError, match=r"`horizon`: a run of 50000 s at `solver.output_dt` = 0.001 s needs about "
                                          r"20 GB, more than 80% of the 1 GB of memory available"):
        monkeypatch.setattr(simulate_module, "available_memory_bytes", lambda: 10**9)
        wmr_ftc.simulate(long)


def test_available_memory_is_a_positive_number_or_unknown():
    from wmr_ftc._io import available_memory_bytes

    value = available_memory_bytes()
    assert value is None or value > 0
