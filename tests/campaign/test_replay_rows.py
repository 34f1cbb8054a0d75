"""Every stored row replays (issue 29): random rows of a campaign of every built-in law and
two user laws are recomputed by :func:`wmr_ftc.campaign.replay.replay` on the store's engine
and must equal the stored rows to the bit.

The tolerance, derived: the store's row and the replay come from one computation
(:func:`wmr_ftc.campaign.worker.simulate_rows`: the same scenario, built from the same
spec and run index, the same engine, tolerances and sampling, the compiled kernel's
in-kernel summary on the accepted steps), and a compiled kernel is deterministic on one
machine (no threads inside a run, no data-dependent reduction order); the Parquet round
trip of float64 and int64 is exact. So every value must agree exactly: rtol = atol = 0
(NaN with NaN). Only a replay on another CPU (other FMA contraction) could differ, by the
rounding carried through the adaptive steps; the CLI's REPLAY_RTOL = 1e-3 is for that.
Before issue 29 the replay summarised a full result on the 1 ms output grid instead: a law
that ends between two output times (kanayama, an envelope event at 0.0766 s) or whose u
turns within a millisecond (pd_ppc) replayed 0.2-3.5 % off.
"""

from __future__ import annotations

import random

import pytest

pytest.importorskip("distributed")
pytest.importorskip("pyarrow")

from wmr_ftc.campaign.replay import replay  # noqa: E402
from wmr_ftc.campaign.runner import run_campaign  # noqa: E402
from wmr_ftc.campaign.spec import load_spec  # noqa: E402
from wmr_ftc.controllers import LAWS  # noqa: E402

SPEC = """
[campaign]
name = "replay"
base = "paper"
controllers = [{controllers}]
runs = 3
seed = 29
chunk_size = 2
engine = "compiled"
[overrides]
horizon = 1.0
"faults.right" = {{ kind = "step", onset = 0.5, level = 0.5 }}
[sample."faults.right.onset"]
dist = "uniform"
low = 0.2
high = 0.8
"""
USER_LAWS = ("wmr_ftc.baselines.kanayama:kanayama", "user_law_examples:pd_ppc",
             "wmr_ftc.baselines.adaptive_ftc:adaptive_ftc")  # the last: a law with a state


@pytest.fixture(scope="module")
def store(tmp_path_factory):
    tmp = tmp_path_factory.mktemp("replay")
    names = [*sorted(LAWS), *USER_LAWS]
    (tmp / "spec.toml").write_text(SPEC.format(controllers=", ".join(f'"{n}"' for n in names)))
    spec = load_spec(tmp / "spec.toml")
    assert run_campaign(spec, tmp / "store", workers=1, processes=False, progress=False).complete
    return tmp / "store", spec


def test_random_rows_of_every_law_replay_exactly(store):
    out, spec = store
    rng = random.Random(29)
    assert len(spec.controllers) == len(LAWS) + len(USER_LAWS)
    for ctrl in spec.controller_names:
        run = rng.randrange(spec.runs)
        rep = replay(out, run, ctrl, rtol=0.0, atol=0.0)
        assert rep.matches, (ctrl, run, rep.mismatches)
        assert rep.compared > 50 and rep.engine == "compiled" and rep.note is None


def test_replay_on_another_engine_says_why_it_may_differ(store):
    out, spec = store
    rep = replay(out, 0, "kanayama", engine="reference")
    assert rep.engine == "reference"
    assert "replay with --engine compiled to reproduce the stored row" in rep.note
