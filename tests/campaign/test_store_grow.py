"""A finished campaign grows: more runs add only the missing ones, the first are unchanged;
fewer runs report the store complete. (issue 11, item 4)"""

from __future__ import annotations

import json

import pytest

pytest.importorskip("distributed")
pytest.importorskip("pyarrow")

from campaign_setup import rows, same_rows, write_spec  # noqa: E402

from wmr_ftc.campaign.spec import load_spec
from wmr_ftc.campaign.store import read_store
from wmr_ftc.campaign.runner import run_campaign  # noqa: E402
from wmr_ftc.cli import main  # noqa: E402


def _run(spec, out):
    return run_campaign(spec, out, workers=1, processes=False, progress=False)


def test_more_runs_add_only_the_missing_ones_with_the_same_seeds(tmp_path):
    spec = load_spec(write_spec(tmp_path, runs=6))      # chunk_size 2: three full chunks
    grown = _run(spec, tmp_path / "small")
    assert grown.complete and grown.chunks_run == 3
    before = rows(read_store(tmp_path / "small"))
    summary = _run(spec.with_runs(9), tmp_path / "small")
    assert summary.chunks_skipped == 3 and summary.chunks_run == 2 and summary.new_runs == 3
    assert summary.notes == ["grown from 6 to 9 runs (runs 0-5 kept, 3 new)"]
    after = rows(read_store(tmp_path / "small"))
    assert same_rows([r for r in after if r["run"] < 6], before)
    # the grown store equals one run with 9 runs from the start
    _run(spec.with_runs(9), tmp_path / "direct")
    assert same_rows(after, rows(read_store(tmp_path / "direct")))
    manifest = json.loads((tmp_path / "small" / "manifest.json").read_text())
    assert manifest["runs"] == 9 and manifest["complete"] and manifest["resized"][0]["from_runs"] == 6
    assert load_spec(tmp_path / "small" / "spec.toml").hash == spec.with_runs(9).hash


def test_a_partial_last_chunk_is_set_aside_and_rerun(tmp_path):
    spec = load_spec(write_spec(tmp_path, runs=5))      # chunk 2 holds run 4 only
    out = tmp_path / "store"
    _run(spec, out)
    summary = _run(spec.with_runs(6), out)
    assert summary.chunks_run == 1 and summary.chunks_skipped == 2
    moved = json.loads((out / "manifest.json").read_text())["quarantined"]
    assert [m["file"] for m in moved] == ["runs/chunk-000002.parquet"] and "superseded" in moved[0]["reason"]
    assert (out / moved[0]["moved_to"]).exists()          # set aside, never deleted
    _run(spec.with_runs(6), tmp_path / "direct")
    assert same_rows(rows(read_store(out)), rows(read_store(tmp_path / "direct")))


def test_fewer_runs_report_the_store_complete(tmp_path, capsys):
    path = write_spec(tmp_path, runs=4)
    out = tmp_path / "store"
    _run(load_spec(path), out)
    assert main(["campaign", "run", str(path), "--out", str(out), "--runs", "2", "--quiet"]) == 0
    printed = capsys.readouterr().out
    assert "0 chunks run, 2 already stored" in printed
    assert "note: the store holds 4 runs, more than the 2 asked: kept as it is" in printed
    assert json.loads((out / "manifest.json").read_text())["runs"] == 4
