"""``wmr-ftc scenario keys`` over every section and every kind: exit 0, one row per field of the
section's dataclass, and a default column that reads back as the default (issue 28, item 6:
``scenario keys faults`` ended in a traceback because ``Healthy()`` is not a TOML value)."""

from __future__ import annotations

import dataclasses
import tomllib

import pytest

from wmr_ftc.cli import main
from wmr_ftc.scenario_keys import SECTIONS, keys

# every section path, and every SECTION.KIND of the tagged unions
ALL_SECTIONS = [s for s in SECTIONS] + [f"{s}.{k}" for s, t in SECTIONS.items() if isinstance(t, dict) for k in t]


def _rows(out: str) -> dict[str, list[str]]:
    """name -> the row's cells split on runs of two or more spaces (the table's column gap)."""
    import re

    lines = out.splitlines()
    assert re.split(r"\s{2,}", lines[0]) == ["key", "type", "unit", "default", "meaning"]
    return {line.split()[0]: re.split(r"\s{2,}", line) for line in lines[1:]}


@pytest.mark.parametrize("section", ALL_SECTIONS, ids=lambda s: s or "top")
def test_every_section_and_kind_lists_its_keys(section, capsys):
    assert main(["scenario", "keys", section]) == 0
    captured = capsys.readouterr()
    assert captured.err == ""
    rows = _rows(captured.out)
    target = SECTIONS.get(section)
    if isinstance(target, dict):     # a tagged union without a kind: its kinds
        assert list(rows) == ["kind"] and rows["kind"][-1] == "one of " + ", ".join(target)
        return
    assert list(rows) == [k.name for k in keys(section)]
    cls = target if target is not None else SECTIONS[section.rsplit(".", 1)[0]][section.rsplit(".", 1)[1]]
    assert list(rows) == [f.name for f in dataclasses.fields(cls)]
    for key in keys(section):
        text = rows[key.name][3]
        if key.default is None:
            assert text == "-"
        elif text.startswith("see `scenario keys "):      # a nested section: its own keys command
            sub = text[len("see `scenario keys "):-1]
            assert main(["scenario", "keys", sub]) == 0
            capsys.readouterr()
        else:                                              # a TOML value: it reads back as the default
            value = tomllib.loads(f"v = {text}")["v"]
            if isinstance(value, dict) and "kind" in value:  # a tagged union: the kind, its own defaults
                assert value == {"kind": key.default.kind}
                assert type(key.default)() == key.default
            elif isinstance(value, dict):                      # an envelope
                assert value == {"k0": key.default.k0, "k_inf": key.default.k_inf, "mu": key.default.mu}
            else:
                assert value == key.default


def test_faults_section_shows_the_healthy_default(capsys):
    assert main(["scenario", "keys", "faults"]) == 0
    rows = _rows(capsys.readouterr().out)
    assert rows["right"][3] == rows["left"][3] == '{ kind = "healthy" }'
    assert main(["scenario", "keys", ""]) == 0
    rows = _rows(capsys.readouterr().out)
    assert rows["robot"][3] == "see `scenario keys robot`" and rows["reference"][3] == '{ kind = "circle" }'
    assert rows["sampled"][3] == "-"


def test_an_unknown_section_is_one_line_exit_2(capsys):
    assert main(["scenario", "keys", "fault"]) == 2
    err = capsys.readouterr().err
    assert "`section`: expected one of" in err and "got 'fault'" in err and "Traceback" not in err
