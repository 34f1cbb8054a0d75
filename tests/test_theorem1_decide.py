"""tools/theorem1_decide.py's whole-horizon mode: float64 hands off to extended precision where
its margin falls below the start margin, and a stopped run resumes from its journal."""

from __future__ import annotations

import importlib.util
import json
from pathlib import Path

import numpy as np
import pytest

pytest.importorskip("mpmath")

from wmr_ftc import laws  # noqa: E402
from wmr_ftc.presets import load_scenario  # noqa: E402

ROOT = Path(__file__).resolve().parents[1]
EXAMPLES = ROOT / "examples" / "scenarios"


def _tool():
    spec = importlib.util.spec_from_file_location("theorem1_decide", ROOT / "tools" / "theorem1_decide.py")
    module = importlib.util.module_from_spec(spec)
    spec.loader.exec_module(module)
    return module


def test_float_continuation_hands_off_below_the_start_margin():
    """On admissible-2200-78 the z2 margin falls at about 3.7 /s through 1e-8 at t = 0.36678173108 s
    (DOP853's event location) towards the float64 stall at 0.36678173390 s: the hand-off is the
    first accepted state in between (which one depends on the step sequence, so on the CPU),
    inside every envelope, with the margin named as the reason."""
    tool = _tool()
    scn = load_scenario(EXAMPLES / "theorem1-near-barrier" / "admissible-2200-78.toml")
    c = tool.float_continuation(scn, 0.0, scn.initial.as_array(), 1e-8)
    assert c["outcome"] == "approach" and c["why"] == "margin"
    assert 0.36678173107 <= c["t"] <= 0.3667817339
    m = laws.constraint_margins(scn.encode(), c["t"], np.array(c["state"]))
    assert 0 < min(m) < 1e-8 and min(m) == pytest.approx(c["min_margin"], rel=1e-12)


def test_decide_horizon_resumes_from_its_journal(tmp_path):
    """theorem1-near-barrier-2 with a start margin of 0.5 (crossed near t = 0.1 s): the first
    run, allowed one hand-off, keeps it in the journal and stops undecided at the second; the
    second run, allowed two, resumes after the first (same numbers) and adds one that starts
    where float64 next falls below 0.5. Each episode starts below 0.5 and is not back above it
    within --window, so it lasts --window."""
    tool = _tool()
    scn = load_scenario(EXAMPLES / "theorem1-near-barrier-2.toml")
    journal = tmp_path / "run.journal" / "case.json"
    kw = dict(window=0.004, journal=journal, dps=40, tol=1e-21, stages=5, max_steps=300)
    said: list[str] = []
    first = tool.decide_horizon(scn, 0.5, said.append, episodes_max=1, **kw)
    assert not first["completed"] and "more than 1 hand-offs" in first["message"]
    assert len(json.loads(journal.read_text())) == 1
    (e1,) = first["episodes"]
    (c1,) = first["continuations"]
    assert c1["why"] == "margin" and c1["min_margin"] < 0.5 and e1["window"][0] == c1["t"]
    assert e1["t_end"] == pytest.approx(c1["t"] + 0.004, abs=1e-12)
    second = tool.decide_horizon(scn, 0.5, said.append, episodes_max=2, **kw)
    assert any(line.startswith("resumed from") for line in said)
    assert second["episodes"][0] == e1 and len(second["episodes"]) == 2
    assert second["episodes"][1]["window"][0] > e1["t_end"]
    assert second["steps"] == sum(e["steps"] for e in second["episodes"])
