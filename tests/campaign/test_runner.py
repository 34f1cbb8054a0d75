"""Running campaigns (wmr_ftc.campaign.runner, worker): pairing, determinism across workers,
a worker killed mid-campaign, failures recorded as rows (resume after a real kill of the
client: tests/campaign/test_client_loss.py)."""

from __future__ import annotations

import json
import logging
import os
import shutil
import signal
import subprocess
import sys
import tomllib
from pathlib import Path

import pytest

import wmr_ftc

pytest.importorskip("distributed")
pytest.importorskip("pyarrow")

from wmr_ftc.campaign import runner as campaign_runner
from wmr_ftc.campaign import spec as campaign_spec
from wmr_ftc.campaign import worker as campaign_worker
from wmr_ftc.campaign.spec import load_spec, sample_run, spec_from_toml
from wmr_ftc.campaign.worker import STATUS_ERROR, STATUS_INFEASIBLE, run_chunk
from wmr_ftc.campaign.store import read_store, store_lock, versions
from wmr_ftc.campaign.runner import run_campaign
from wmr_ftc.cli import main  # noqa: E402
from wmr_ftc.errors import ConfigError  # noqa: E402

from campaign_setup import rows, same_rows, write_spec


def test_pairing_every_controller_sees_the_same_sample(baseline):
    out, _ = baseline
    table = read_store(out)
    assert table.num_rows == 12
    sample_cols = [c for c in table.column_names if c.startswith("sample.")]
    assert len(sample_cols) == 3
    by_run: dict[int, list[tuple]] = {}
    for r in table.to_pylist():
        by_run.setdefault(r["run"], []).append(tuple(r[c] for c in sample_cols))
    assert sorted(by_run) == list(range(6))
    for values in by_run.values():
        assert len(values) == 2 and values[0] == values[1]
    # and these are exactly the values the seed sequence gives
    spec = load_spec(baseline[1])
    for run, values in by_run.items():
        assert values[0] == tuple(sample_run(spec, run)[c[len("sample."):]] for c in sample_cols)


def test_determinism_one_vs_two_workers(baseline, tmp_path):
    out, spec_path = baseline
    summary = run_campaign(load_spec(spec_path), tmp_path / "two", workers=2, processes=False, progress=False)
    assert summary.complete
    assert same_rows(rows(read_store(out)), rows(read_store(tmp_path / "two")))


def test_infeasible_sample_is_a_recorded_row(tmp_path):
    text = write_spec(tmp_path, runs=2).read_text() + "\n[sample.'initial.x']\ndist='choice'\nvalues=[4.1355, 9.0]\n"
    spec = spec_from_toml(text)
    table = run_chunk(spec, 0).table
    statuses = dict(zip(zip(table["run"].to_pylist(), table["controller"].to_pylist()), table["status"].to_pylist()))
    xs = dict(zip(table["run"].to_pylist(), table["sample.initial.x"].to_pylist()))
    for (run, _ctrl), status in statuses.items():
        assert (status == STATUS_INFEASIBLE) == (xs[run] == 9.0)
    bad = [r for r in table.to_pylist() if r["status"] == STATUS_INFEASIBLE]
    for r in bad:
        assert "condition (7)" in r["message"] and r["held"] is False


# --------------------------------------------------------------------------- store, resume, refusal
def strict_json(path: Path) -> dict:
    def refuse(name):
        raise AssertionError(f"{path.name} is not strict JSON: {name}")
    return json.loads(path.read_text(), parse_constant=refuse)


def test_store_layout_manifest_and_refusal(baseline, tmp_path):
    out, spec_path = baseline
    manifest = strict_json(out / "manifest.json")
    for key in ("package_version", "spec_hash", "seed", "start_time", "end_time"):
        assert manifest[key] is not None
    assert manifest["complete"] and manifest["seed"] == 11 and manifest["base_source"] == "paper"
    assert manifest["sessions"][0]["versions"] == versions()
    assert set(versions()) == {"wmr_ftc", "numpy", "scipy", "numba"}
    # spec.toml: the normalised spec (base inlined), which loads to the same campaign
    copy_spec = load_spec(out / "spec.toml")
    assert isinstance(tomllib.loads((out / "spec.toml").read_text())["campaign"]["base"], dict)
    assert copy_spec.hash == load_spec(spec_path).hash == manifest["spec_hash"]
    assert sorted(p.name for p in (out / "runs").iterdir()) == [f"chunk-00000{i}.parquet" for i in range(3)]
    # the same spec again, or the stored copy: nothing to do
    again = run_campaign(load_spec(spec_path), out, workers=1, processes=False, progress=False)
    assert again.chunks_run == 0 and again.chunks_skipped == 3
    assert main(["campaign", "run", str(out / "spec.toml"), "--out", str(out), "--quiet"]) == 0
    # a different spec: refused, naming what differs (another number of runs alone grows the
    # store instead: tests/campaign/test_store_grow.py)
    other = tmp_path / "other.toml"
    other.write_text(write_spec(tmp_path, runs=7).read_text().replace("seed = 11", "seed = 12"))
    with pytest.raises(ConfigError, match=r"holds a different campaign .*`runs`: stored 6, given 7; `seed`: "
                                          r"stored 11, given 12"):
        run_campaign(load_spec(other), out, workers=1, processes=False, progress=False)
    assert main(["campaign", "run", str(other), "--out", str(out), "--quiet"]) == 2


def test_spec_copy_of_a_runs_override_resumes(tmp_path, capsys):
    """With --runs the stored spec.toml says runs = that value, so running DIR/spec.toml
    on DIR is the same campaign (resumed), and the unbounded normal stays unbounded."""
    text = write_spec(tmp_path, runs=6).read_text().replace("low = 0.65\nhigh = 0.85\n", "")
    spec = spec_from_toml(text).with_runs(4)
    out = tmp_path / "store"
    run_campaign(spec, out, workers=1, processes=False, progress=False)
    (out / "runs" / "chunk-000001.parquet").unlink()    # as if interrupted
    stored = tomllib.loads((out / "spec.toml").read_text())
    assert stored["campaign"]["runs"] == 4 and stored["sample"]["initial.theta"] == {
        "dist": "normal", "mean": 0.7584, "std": 0.05}
    summary = run_campaign(load_spec(out / "spec.toml"), out, workers=1, processes=False, progress=False)
    assert summary.chunks_skipped == 1 and summary.chunks_run == 1 and summary.complete
    assert main(["campaign", "run", str(out / "spec.toml"), "--out", str(out), "--quiet"]) == 0
    assert "0 chunks run, 2 already stored" in capsys.readouterr().out
    strict_json(out / "manifest.json")


def test_second_writer_is_refused_and_live_tmp_files_kept(baseline, tmp_path):
    out, spec_path = baseline
    spec = load_spec(spec_path)
    with store_lock(out):   # another run holds the store
        with pytest.raises(ConfigError, match=r"is being written by another campaign run \(pid %d\)" % os.getpid()):
            run_campaign(spec, out, workers=1, processes=False, progress=False)
        assert main(["campaign", "run", str(spec_path), "--out", str(out), "--quiet"]) == 2
    # temporary files: a dead writer's are removed, a live process's are left alone
    dead = subprocess.Popen([sys.executable, "-c", "pass"])
    dead.wait()
    live = subprocess.Popen([sys.executable, "-c", "import time; time.sleep(60)"])
    try:
        stale = out / "runs" / f".chunk-000001.parquet.tmp-{dead.pid}"
        busy = out / "runs" / f".chunk-000002.parquet.tmp-{live.pid}"
        stale.write_bytes(b"partial")
        busy.write_bytes(b"in flight")
        run_campaign(spec, out, workers=1, processes=False, progress=False)
        assert not stale.exists() and busy.exists()
    finally:
        live.kill()
        live.wait()
        busy.unlink(missing_ok=True)


def test_resume_with_other_versions_is_refused_unless_forced(baseline, tmp_path, monkeypatch):
    out = tmp_path / "store"
    shutil.copytree(baseline[0], out)
    (out / "runs" / "chunk-000002.parquet").unlink()
    spec = load_spec(baseline[1])
    other = {**versions(), "numpy": "0.0.1"}
    monkeypatch.setattr(campaign_runner, "versions", lambda: other)
    with pytest.raises(ConfigError, match=r"session 1 of \d+ of this store ran numpy \S+ \(now 0.0.1\); "
                                          r"resuming would mix"):
        run_campaign(spec, out, workers=1, processes=False, progress=False)
    assert main(["campaign", "run", str(baseline[1]), "--out", str(out), "--quiet"]) == 2
    summary = run_campaign(spec, out, workers=1, processes=False, progress=False, force_resume=True)
    assert summary.complete and summary.chunks_run == 1
    session = strict_json(out / "manifest.json")["sessions"][-1]
    assert session["versions"] == other and session["force_resume"] is True


def test_failed_chunk_records_its_exception(tmp_path, monkeypatch):
    def run_chunk_failing(spec, chunk):
        if chunk == 1:
            raise RuntimeError("chunk 1 broke")
        return run_chunk(spec, chunk)

    monkeypatch.setattr(campaign_runner, "run_chunk", run_chunk_failing)
    out = tmp_path / "store"
    summary = run_campaign(load_spec(write_spec(tmp_path, runs=4)), out, workers=1, processes=False,
                           progress=False, retries=0)
    assert summary.chunks_failed == [1] and not summary.complete
    assert summary.failures == {1: "RuntimeError('chunk 1 broke')"}
    assert "chunk 1 failed: RuntimeError('chunk 1 broke')" in summary.text()
    assert strict_json(out / "manifest.json")["sessions"][-1]["failures"] == {"1": "RuntimeError('chunk 1 broke')"}


def test_worker_killed_mid_campaign_completes(tmp_path):
    from distributed import Client, LocalCluster

    spec = load_spec(write_spec(tmp_path, runs=12, engine="reference"))
    spec = spec.__class__(**{**spec.__dict__, "chunk_size": 1})
    killed: list[int] = []
    with LocalCluster(n_workers=2, threads_per_worker=1, processes=True, dashboard_address=":0",
                      silence_logs=logging.ERROR) as cluster, Client(cluster) as client:
        pids = client.run(os.getpid)

        def kill_one(chunk: int) -> None:
            if not killed:
                pid = next(iter(pids.values()))
                os.kill(pid, signal.SIGKILL)  # a worker process this test's cluster started
                killed.append(pid)

        summary = run_campaign(spec, tmp_path / "store", client=client, progress=False, on_chunk=kill_one)
        assert killed and summary.complete and summary.chunks_run == 12
        assert killed[0] not in client.run(os.getpid).values()
    table = read_store(tmp_path / "store")
    keys = list(zip(table["run"].to_pylist(), table["controller"].to_pylist()))
    assert len(keys) == len(set(keys)) == 24
    assert set(table["status"].to_pylist()) <= {"success", "envelope_violation"}


# --------------------------------------------------------------------------- replay and report
def test_a_raising_batch_is_rerun_run_by_run(tmp_path, monkeypatch):
    real = campaign_worker.simulate

    def batch_raises(scenarios, **kwargs):
        raise RuntimeError("batch bug")

    def one_raises(scenario, **kwargs):
        if scenario.name.endswith("run1-variable_gain"):
            raise ZeroDivisionError("run bug")
        return real(scenario, **kwargs)

    monkeypatch.setattr(campaign_worker, "simulate_batch", batch_raises)
    monkeypatch.setattr(campaign_worker, "simulate", one_raises)
    table = run_chunk(load_spec(write_spec(tmp_path, runs=2)), 0).table.to_pylist()
    outcome = {(r["run"], r["controller"]): (r["status"], r["message"], r["held"]) for r in table}
    assert outcome.pop((1, "variable_gain")) == (STATUS_ERROR, "ZeroDivisionError: run bug", False)
    assert {status for status, _, _ in outcome.values()} <= {"success", "envelope_violation"}


def test_envelope_margin_is_the_metrics_one(baseline):
    from wmr_ftc.metrics import envelope_margin

    out, spec_path = baseline
    row = read_store(out).to_pylist()[3]
    result = wmr_ftc.simulate(campaign_spec.run_scenario(load_spec(spec_path), row["run"], row["controller"]),
                              engine="compiled")
    # the row is sampled at the accepted steps, the full run on its 1 ms grid: the largest
    # ratio |z_i| / k_i (~1) agrees to the integration's accuracy, 1e-6 of it
    # (tests/engines/test_compiled_summary.py)
    assert row["envelope_margin"] == pytest.approx(envelope_margin(result), abs=1e-6)
    assert "max_ratio" not in read_store(out).column_names
