"""The scenario format's catalogue: keys per section and kind, the commented TOML, unknown-key help."""

from __future__ import annotations

import dataclasses
import re
import tomllib
from pathlib import Path

import pytest

import wmr_ftc
from wmr_ftc import faults, scenario_keys
from wmr_ftc.cli import main
from wmr_ftc.errors import ConfigError, did_you_mean
from wmr_ftc.presets import PRESETS, get_preset
from wmr_ftc.scenario_format import scenario_from_toml, scenario_to_dict, scenario_to_toml

README = Path(__file__).resolve().parents[1] / "README.md"


@pytest.mark.parametrize("name", sorted(PRESETS))
def test_commented_toml_round_trips_with_kind_first(name):
    scn = get_preset(name)
    text = scenario_to_toml(scn, comments=True)
    assert scenario_from_toml(text) == scn
    assert tomllib.loads(text) == scenario_to_dict(scn)
    for header in re.finditer(r"^\[(faults\.right|faults\.left|disturbance|reference)\].*\n(.*)$", text, re.M):
        assert header.group(2).startswith("kind = "), header.group(0)
    assert "# kinds: healthy, constant, step, ramp, sinusoid, stuck, bias, dropout" in text
    assert re.search(r"^horizon = .*# s$", text, re.M) and re.search(r"^I_c = .*# kg·m²$", text, re.M)


@pytest.mark.skipif(not README.exists(), reason="README not in this checkout")
def test_readme_shows_exactly_what_scenario_show_prints():
    block = re.search(r"```toml\n(.*?)```", README.read_text(encoding="utf-8"), re.S).group(1)
    assert block == scenario_to_toml(wmr_ftc.paper_scenario(), comments=True)


def test_keys_of_every_kind_are_the_dataclass_fields_with_defaults():
    step = {k.name: k for k in scenario_keys.keys("faults.right.step")}
    assert list(step) == [f.name for f in dataclasses.fields(faults.Step)]
    assert step["onset"].unit == "s" and step["onset"].default == 0.0 and step["onset"].type == "float"
    sampled = {k.name: k for k in scenario_keys.keys("sampled")}
    assert sampled["noise_x"].unit == "m" and sampled["encoder_cpr"].type == "integer"
    assert sampled["delay"].type == "integer or boolean" and sampled["delay"].default is False
    kinds = scenario_keys.keys("faults.left")
    assert [k.name for k in kinds] == ["kind"] and "dropout" in kinds[0].meaning
    assert {k.name for k in scenario_keys.keys("")} >= {"name", "horizon", "robot", "sampled"}


def test_every_key_of_every_section_has_a_meaning():
    sections = [s for s, t in scenario_keys.SECTIONS.items() if not isinstance(t, dict)]
    sections += [f"{s}.{kind}" for s, t in scenario_keys.SECTIONS.items() if isinstance(t, dict) for kind in t]
    missing = [(s, k.name) for s in sections for k in scenario_keys.keys(s) if not k.meaning]
    assert not missing


@pytest.mark.parametrize("section, match", [
    ("faults.right.stp", r"`faults.right.kind`: expected one of .*got 'stp' \(did you mean `step`\?\)"),
    ("robots", r"`section`: expected one of .*got 'robots' \(did you mean `robot`\?\)"),
])


def test_unknown_section_or_kind(section, match):
    with pytest.raises(ConfigError, match=match):
        scenario_keys.keys(section)


@pytest.mark.parametrize("toml, match", [
    ('[faults.right]\nkind = "step"\noffset = 0.3',
     r"`faults.right.offset`: unknown key; `\[faults.right\]` with kind = 'step' accepts onset, level, before, kind$"),
    ("[sampled]\nnoise_position = 1e-3", r"`sampled.noise_position`: unknown key; `\[sampled\]` accepts .*noise_x, "
                                         r"noise_y"),
    ("[controller]\nlamda3 = 4.0", r"`controller.lamda3`: .*accepts law, lambda1, lambda2, lambda3, gains, "
                                   r"initial_state, policy_file \(did you mean `lambda3`\?\)"),
    ("horizn = 3.0", r"`horizn`: unknown key; the top level accepts .*\(did you mean `horizon`\?\)"),
    ('[controller]\nlaw = "mixed-gain"', r"`controller.law`: .*got 'mixed-gain' \(did you mean `mixed_gain`\?\)"),
    ('[reference]\nkind = "circel"', r"`reference.kind`: .*got 'circel' \(did you mean `circle`\?\)"),
])


def test_unknown_key_lists_the_accepted_keys_and_the_closest(toml, match):
    with pytest.raises(ConfigError, match=match):
        scenario_from_toml(toml)


def test_names_get_a_suggestion():
    assert did_you_mean("mixed-gain", ["mixed_gain", "fixed_gain"]) == "did you mean `mixed_gain`?"
    assert did_you_mean("zzz", ["mixed_gain"]) == "" and did_you_mean(3, ["a"]) == ""
    with pytest.raises(ConfigError, match=r"got 'papr' \(did you mean `paper`\?\)"):
        get_preset("papr")
    with pytest.raises(ConfigError, match=r"got 'compild' \(did you mean `compiled`\?\)"):
        wmr_ftc.simulate(wmr_ftc.paper_scenario(horizon=0.1), engine="compild")
    with pytest.raises(ConfigError, match=r"did you mean `variable_gain`\?"):
        wmr_ftc.Controller("variable-gain")


def test_scenario_list_keys_and_show_commands(capsys):
    assert main(["scenario", "list"]) == 0
    listed = capsys.readouterr().out.splitlines()
    assert [line.split()[0] for line in listed] == sorted(PRESETS)
    assert all(len(line.split(maxsplit=1)) == 2 for line in listed)
    assert main(["scenario", "keys", "faults.right.step"]) == 0
    table = capsys.readouterr().out.splitlines()
    assert table[0].split() == ["key", "type", "unit", "default", "meaning"]
    assert [row.split()[0] for row in table[1:]] == ["onset", "level", "before", "kind"]
    assert main(["scenario", "keys", "faults.right.stp"]) == 2
    assert "did you mean `step`?" in capsys.readouterr().err
    assert main(["scenario", "show", "paper", "--plain"]) == 0
    assert capsys.readouterr().out == scenario_to_toml(wmr_ftc.paper_scenario())


def test_help_shows_defaults_and_exit_codes(capsys):
    with pytest.raises(SystemExit):
        main(["simulate", "--help"])
    text = " ".join(capsys.readouterr().out.split())
    assert "(default: reference)" in text
    assert "exit status: 0 success; 1 a simulation ran but did not succeed" in text and "2 bad input" in text


def test_spec_files_suggest_the_closest_key():
    from wmr_ftc._validate import known_keys

    with pytest.raises(ConfigError, match=r"^`campaign.chunk_sise`: unknown key \(expected one of chunk_size, "
                                          r"runs\) \(did you mean `chunk_size`\?\)$"):
        known_keys({"runs": 1, "chunk_sise": 2}, {"runs", "chunk_size"}, prefix="campaign.")
    with pytest.raises(ConfigError, match=r"^`extra`: unknown section \(expected campaign, sample\)$"):
        known_keys({"extra": {}}, {"campaign", "sample"}, what="section")
