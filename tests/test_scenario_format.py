"""Scenario files: round trip, presets, and every class of bad input named in the issue."""

from __future__ import annotations

import dataclasses

import pytest

import wmr_ftc
from wmr_ftc.presets import get_preset, load_scenario
from wmr_ftc.scenario_format import scenario_from_toml, scenario_to_toml

PAPER = scenario_to_toml(wmr_ftc.paper_scenario())


def test_round_trip_of_every_preset():
    for name in ("paper", "figure-eight"):
        scn = get_preset(name)
        assert scenario_from_toml(scenario_to_toml(scn)) == scn


def test_paper_preset_values():
    scn = wmr_ftc.paper_scenario()
    assert (scn.initial.x, scn.initial.y, scn.initial.theta) == (4.1355, 3.9355, 0.7584)
    assert scn.envelopes.k.k0 == 1.0 and scn.envelopes.k.k_inf == 0.02 and scn.envelopes.k.mu == 0.3
    assert scn.envelopes.k3.k0 == 10.0 and scn.envelopes.k3.k_inf == 0.5
    assert (scn.controller.lambda1, scn.controller.lambda2, scn.controller.lambda3) == (5.0, 5.0, 10.0)
    assert scn.horizon == 60.0 and scn.breakpoints() == (20.0, 40.0)


def test_load_preset_by_name_and_file(tmp_path):
    assert load_scenario("paper") == wmr_ftc.paper_scenario()
    path = tmp_path / "s.toml"
    path.write_text(PAPER.replace('law = "mixed_gain"', 'law = "fixed_gain"'))
    assert load_scenario(path).controller.law == "fixed_gain"


def test_minimal_file_uses_defaults():
    scn = scenario_from_toml('name = "mini"\nhorizon = 5.0\n')
    assert scn.reference == wmr_ftc.Circle() and scn.controller.law == "mixed_gain"


def test_replace_revalidates():
    scn = wmr_ftc.paper_scenario()
    with pytest.raises(wmr_ftc.ConfigError, match="`horizon`: expected a number > 0, got -1.0"):
        dataclasses.replace(scn, horizon=-1.0)


BAD = [
    (PAPER.replace("b = 0.75", 'b = "0.75"'), r"`robot.b`: input should be a valid number, got '0.75'"),
    (PAPER.replace("b = 0.75", "bb = 0.75"), r"`robot.bb`: unknown key"),
    (PAPER.replace("[robot]", "[robots]\nb = 1.0\n[robot]"), r"`robots`: unknown key"),
    (PAPER.replace("b = 0.75", "b = -0.75"), r"`robot.b`: expected a number > 0, got -0.75"),
    (PAPER.replace("offset = 0.3", "offset = 1.3"), r"`faults.right`: expected p in \(0, 1\]"),
    (PAPER.replace("offset = 0.4", "offset = -0.2"), r"`faults.left`: expected p in \(0, 1\]"),
    (PAPER.replace('kind = "circle"', 'kind = "square"'), r"`reference.kind`: expected one of"),
    (PAPER.replace("x = 4.1355", "x = 7.0"), r"`initial`: position error e\(0\) = .* \(condition \(7\)\)"),
    (PAPER.replace("theta = 0.7584", "theta = 2.0"), r"`initial.theta`: \|z2\(0\)\| = .* \(condition \(12\)\)"),
    (PAPER.replace("v1 = 0.0", "v1 = 30.0"), r"`initial.v1`: \|z3\(0\)\| = .* \(condition \(19\)\)"),
    (PAPER.replace("k0 = 0.9", "k0 = 1.2"), r"`envelopes.k2.k0`: expected k2\(0\) < 1, got 1.2 \(condition \(12\)\)"),
    (PAPER.replace("k0 = 1.0", "k0 = 0.01"), r"`envelopes.k.k0`: expected k0 > k_inf = 0.02, got 0.01"),
    (PAPER.replace("lambda3 = 10.0", "lambda3 = 0.0"), r"`controller.lambda3`: expected a number > 0, got 0.0"),
    (PAPER.replace("lambda1 = 5.0", "lambda1 = -5.0"), r"`controller.lambda1`: expected a number > 0, got -5.0"),
    (PAPER.replace('law = "mixed_gain"', 'law = "pid"'), r"`controller.law`: expected one of .* got 'pid'"),
    (PAPER.replace("horizon = 60.0", "horizon = -1.0"), r"`horizon`: expected a number > 0, got -1.0"),
    (PAPER.replace("horizon = 60.0", "horizon = nan"), r"`horizon`: expected a finite number, got nan"),
    (PAPER.replace("rtol = 1e-08", "rtol = 0.0"), r"`solver.rtol`: expected a number in \[1e-14, 0.001\], got 0.0"),
    (PAPER.replace("rtol = 1e-08", "rtol = 1e10"), r"`solver.rtol`: expected a number in \[1e-14, 0.001\], got 10000000000.0"),
    (PAPER.replace("atol = 1e-10", "atol = 1e300"), r"`solver.atol`: expected a number in \[1e-20, 0.001\], got 1e\+300"),
    (PAPER.replace("max_steps = 2000000", "max_steps = 2.5"), r"`solver.max_steps`: input should be a valid integer"),
    ("x = [", r"not valid TOML"),
    (PAPER.replace("output_dt = 0.001", "output_dt = 1e-9"), r"`solver.output_dt`: expected at most 5e\+07 output samples"),
]


@pytest.mark.parametrize("text,match", BAD)
def test_bad_scenarios(text, match):
    with pytest.raises(wmr_ftc.ConfigError, match=match):
        scenario_from_toml(text)


def test_infeasible_initial_state_has_its_own_type():
    with pytest.raises(wmr_ftc.InfeasibleInitialState):
        scenario_from_toml(PAPER.replace("x = 4.1355", "x = 7.0"))


def test_unreadable_file(tmp_path):
    with pytest.raises(wmr_ftc.ConfigError, match=r"cannot read the scenario file"):
        load_scenario(tmp_path / "missing.toml")


def test_sampled_section_round_trips_and_routes_simulate():
    scn = dataclasses.replace(wmr_ftc.paper_scenario(horizon=2.0), sampled=wmr_ftc.SampledData(rate_hz=250.0))
    text = scenario_to_toml(scn)
    assert "[sampled]" in text and "[sampled]" not in PAPER
    assert scenario_from_toml(text) == scn
    for engine in ("reference", "compiled"):
        r = wmr_ftc.simulate(scn, engine=engine)
        assert r.provenance["engine"] == "sampled" and r.provenance["sampled"]["rate_hz"] == 250.0
    with pytest.raises(wmr_ftc.ConfigError, match=r"`sampled.rate_hz`: expected a number > 0"):
        scenario_from_toml(text.replace("rate_hz = 250.0", "rate_hz = -1.0"))


# ----------------------------------------------------------------------------- JSON scenarios
def _as_json(toml_text: str) -> str | None:
    """The TOML document as JSON (None where it is not valid TOML)."""
    import json
    import tomllib

    try:
        return json.dumps(tomllib.loads(toml_text))
    except tomllib.TOMLDecodeError:
        return None


@pytest.mark.parametrize("text,match", [(t, m) for t, m in BAD if _as_json(t) is not None])
def test_json_scenarios_get_the_same_messages(text, match):
    """The same document, written as JSON, fails with the very message TOML gives."""
    from wmr_ftc.scenario_format import scenario_from_json

    with pytest.raises(wmr_ftc.ConfigError, match=match) as from_toml:
        scenario_from_toml(text)
    with pytest.raises(type(from_toml.value)) as from_json:
        scenario_from_json(_as_json(text), source="s.json")
    assert str(from_json.value) == str(from_toml.value)


def test_json_round_trip_file_and_cli(tmp_path, capsys):
    from wmr_ftc.cli import main
    from wmr_ftc.scenario_format import scenario_from_json, scenario_to_json

    for name in ("paper", "figure-eight"):
        scn = get_preset(name)
        assert scenario_from_json(scenario_to_json(scn)) == scn
    assert main(["scenario", "show", "paper", "--json"]) == 0
    path = tmp_path / "paper.JSON"                 # the suffix in any case
    path.write_text(capsys.readouterr().out)
    assert load_scenario(path) == wmr_ftc.paper_scenario()
    assert main(["scenario", "check", str(path)]) == 0
    assert "valid (mixed_gain, horizon 60 s" in capsys.readouterr().out
    (tmp_path / "bad.json").write_text('{"robot": {"b": 0.75, "bb": 1.0}}')
    assert main(["scenario", "check", str(tmp_path / "bad.json")]) == 2
    assert capsys.readouterr().err.startswith("wmr-ftc: error: `robot.bb`: unknown key; `[robot]` accepts")


@pytest.mark.parametrize("text,match", [
    ('{"horizon": 5.0, "horizon": 6.0}', r"^`s\.json`: the key 'horizon' is given twice in one object$"),
    ('{"robot": {"b": 0.7, "b": 0.8}}', r"^`s\.json`: the key 'b' is given twice in one object$"),
    ('{"horizon": 5.0,}', r"^`s\.json`: not valid JSON \(Expecting property name enclosed in double quotes: "
                          r"line 1 column 17\)$"),
    ("[1, 2]", r"^`scenario`: expected a table of sections, got list$"),
    ('{"name": "' + "n" * 5000 + '"}', r"^`name`: expected a string of at most 4096 characters, got 5000"),
    ('{"a": ' * 40 + "1" + "}" * 40, r"^`s\.json`: nested 40 levels deep, expected at most 32$"),
])
def test_json_bad_input(text, match):
    from wmr_ftc.scenario_format import scenario_from_json

    with pytest.raises(wmr_ftc.ConfigError, match=match):
        scenario_from_json(text, source="s.json")


def test_a_campaign_base_may_be_a_json_scenario(tmp_path):
    pytest.importorskip("pyarrow")
    pytest.importorskip("distributed")
    from wmr_ftc.campaign import spec_from_dict
    from wmr_ftc.scenario_format import scenario_to_json

    scn = dataclasses.replace(wmr_ftc.paper_scenario(), horizon=7.0)
    (tmp_path / "base.json").write_text(scenario_to_json(scn))
    spec = spec_from_dict({"campaign": {"name": "j", "base": "base.json", "controllers": ["mixed_gain"], "runs": 2}},
                          base_dir=tmp_path)
    assert spec.base_source.endswith("base.json") and spec.base["horizon"] == 7.0
