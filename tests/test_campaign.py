"""Campaigns: spec validation, paired sampling, determinism across workers, resume after a
real kill, a worker killed mid-campaign, replay, the report. Kept small (5 s horizons, a
few runs) so the whole file runs in well under a minute on two cores."""

from __future__ import annotations

import contextlib
import json
import logging
import math
import os
import shutil
import signal
import subprocess
import sys
import tomllib
from pathlib import Path

import numpy as np
import pytest

import wmr_ftc

pytest.importorskip("distributed")
pytest.importorskip("pyarrow")

from wmr_ftc.campaign import replay as campaign_replay
from wmr_ftc.campaign import runner as campaign_runner
from wmr_ftc.campaign import spec as campaign_spec
from wmr_ftc.campaign import store as campaign_store  # noqa: E402
from wmr_ftc.campaign import worker as campaign_worker
from wmr_ftc.campaign.spec import NONDETERMINISTIC_COLUMNS, load_spec, sample_run, spec_from_toml
from wmr_ftc.campaign.worker import STATUS_ERROR, STATUS_INFEASIBLE, run_chunk
from wmr_ftc.campaign.store import read_store, store_lock, versions
from wmr_ftc.campaign.replay import replay
from wmr_ftc.campaign.runner import run_campaign
from wmr_ftc.campaign.report import (_columns, analyse, bootstrap_median_ci, heatmap_figure, heatmap_grid,
                                     sweep_line_figure, wilson_interval, write_report)
from wmr_ftc.cli.main import main  # noqa: E402
from wmr_ftc.errors import ConfigError  # noqa: E402

REPO = Path(__file__).resolve().parents[1]

SPEC = """
[campaign]
name = "test"
base = "paper"
controllers = ["mixed_gain", "variable_gain"]
runs = {runs}
seed = 11
chunk_size = 2
engine = "{engine}"

[overrides]
horizon = 5.0
"faults.right" = {{ kind = "step", onset = 2.0, level = 0.5 }}

[sample."faults.right.onset"]
dist = "uniform"
low = 0.5
high = 4.0

[sample."faults.right.level"]
dist = "log_uniform"
low = 0.1
high = 1.0

[sample."initial.theta"]
dist = "normal"
mean = 0.7584
std = 0.05
low = 0.65
high = 0.85
"""


def write_spec(tmp_path: Path, runs: int = 6, engine: str = "compiled", name: str = "spec.toml") -> Path:
    path = tmp_path / name
    path.write_text(SPEC.format(runs=runs, engine=engine))
    return path


def rows(table) -> list[dict]:
    keep = [c for c in table.column_names if c not in NONDETERMINISTIC_COLUMNS]
    return table.select(keep).to_pylist()


def same_rows(a: list[dict], b: list[dict]) -> bool:
    def norm(v):
        return "nan" if isinstance(v, float) and math.isnan(v) else v
    return [{k: norm(v) for k, v in r.items()} for r in a] == [{k: norm(v) for k, v in r.items()} for r in b]


@pytest.fixture(scope="module")
def baseline(tmp_path_factory):
    """The test spec run once on an in-process (threads) LocalCluster with one worker."""
    tmp = tmp_path_factory.mktemp("baseline")
    spec_path = write_spec(tmp)
    summary = run_campaign(load_spec(spec_path), tmp / "store", workers=1, processes=False, progress=False)
    assert summary.complete and summary.chunks_run == 3
    return tmp / "store", spec_path


# --------------------------------------------------------------------------- spec validation
@pytest.mark.parametrize("change, message", [
    ("[extra]\na = 1\n", r"`extra`: unknown section"),
    ("[campaign]\nname='x'\nbase='paper'\ncontrollers=['mixed_gain']\nruns=2\nworkers=3\n",
     r"`campaign.workers`: unknown key"),
    ("[campaign]\nbase='nope'\ncontrollers=['mixed_gain']\nruns=2\n", r"`campaign.base`: 'nope' is neither a preset"),
    ("[campaign]\nbase='paper'\ncontrollers=['pid']\nruns=2\n", r"`campaign.controllers\[0\].law`: expected one of"),
    ("[campaign]\nbase='paper'\ncontrollers=['mixed_gain']\n", r"`campaign.runs`: missing"),
    ("[campaign]\nbase='paper'\ncontrollers=['mixed_gain']\nruns=2\n[sample.'faults.right.onst']\ndist='uniform'\n"
     "low=1.0\nhigh=2.0\n", r"`sample.faults.right.onst`: the scenario has no key `faults.right.onst`"),
    ("[campaign]\nbase='paper'\ncontrollers=['mixed_gain']\nruns=2\n[sample.'faults.right']\ndist='uniform'\n"
     "low=1.0\nhigh=2.0\n", r"`sample.faults.right`: `faults.right` is a section, not a value"),
    ("[campaign]\nbase='paper'\ncontrollers=['mixed_gain']\nruns=2\n[sample.'initial.theta']\ndist='gauss'\n",
     r"`sample.initial.theta.dist`: expected one of"),
    ("[campaign]\nbase='paper'\ncontrollers=['mixed_gain']\nruns=2\n[sample.'initial.theta']\ndist='uniform'\n"
     "low=1.0\nhigh=0.5\n", r"`sample.initial.theta`: expected low < high, got low = 1, high = 0.5"),
    ("[campaign]\nbase='paper'\ncontrollers=['mixed_gain']\nruns=2\n[sample.'initial.theta']\ndist='uniform'\n"
     "low=1.0\n", r"`sample.initial.theta.high`: missing"),
    ("[campaign]\nbase='paper'\ncontrollers=['mixed_gain']\nruns=2\n[sample.'initial.theta']\ndist='uniform'\n"
     "low=0.1\nhigh=0.2\nsigma=3\n", r"`sample.initial.theta.sigma`: unknown key for dist = \"uniform\""),
    ("[campaign]\nbase='paper'\ncontrollers=['mixed_gain']\nruns=2\n[sample.'initial.theta']\ndist='normal'\n"
     "mean=0.7\nstd=0.0\n", r"`sample.initial.theta.std`: expected a number > 0"),
    ("[campaign]\nbase='paper'\ncontrollers=['mixed_gain']\nruns=2\n[sample.'initial.theta']\ndist='normal'\n"
     "mean=0.7\nstd=0.01\nlow=5.0\nhigh=6.0\n", r"`sample.initial.theta`: the bounds \[5, 6\] hold no probability"),
    ("[campaign]\nbase='paper'\ncontrollers=['mixed_gain']\nruns=2\n[sample.'robot.m_c']\ndist='log_uniform'\n"
     "low=0.0\nhigh=40.0\n", r"`sample.robot.m_c.low`: a log-uniform distribution needs low > 0"),
    ("[campaign]\nbase='paper'\ncontrollers=['mixed_gain']\nruns=2\n[sample.'controller.lambda3']\ndist='choice'\n"
     "values=[5.0, 10.0]\nweights=[1.0]\n", r"`sample.controller.lambda3.weights`: expected a list of 2 numbers"),
    ("[campaign]\nbase='paper'\ncontrollers=['mixed_gain']\nruns=2\n[sample.'robot.m_c']\ndist='uniform'\n"
     "low=-5.0\nhigh=40.0\n", r"`sample.robot.m_c`: the value -5.0 \(in the distribution's support\) makes an "
                              r"invalid scenario: `robot.m_c`"),
    ("[campaign]\nbase='paper'\ncontrollers=['mixed_gain']\nruns=2\n[overrides]\n'robot.mass'=3.0\n",
     r"`overrides.robot.mass`: the scenario has no key `robot.mass`"),
    ("[campaign]\nbase='paper'\ncontrollers=['mixed_gain']\nruns=2\n[sample.'solver.max_steps']\ndist='uniform'\n"
     "low=1.0\nhigh=2.0\n", r"`sample.solver.max_steps`: `solver.max_steps` is an integer"),
    ("[campaign]\nbase='paper'\ncontrollers=['mixed_gain', 'mixed_gain']\nruns=2\n",
     r"`campaign.controllers\[1\].name`: 'mixed_gain' appears twice"),
    # keys each run sets itself: sampling or overriding them would be silently ignored
    ("[campaign]\nbase='paper'\ncontrollers=['mixed_gain']\nruns=2\n[sample.'controller.law']\ndist='choice'\n"
     "values=['mixed_gain', 'fixed_gain']\n",
     r"`sample.controller.law`: cannot be sampled or overridden: each run's law is chosen in `campaign.controllers`"),
    ("[campaign]\nbase='paper'\ncontrollers=['mixed_gain']\nruns=2\n[sample.name]\ndist='choice'\nvalues=['a', 'b']\n",
     r"`sample.name`: cannot be sampled or overridden: each run is named"),
    ("[campaign]\nbase='paper'\ncontrollers=['mixed_gain']\nruns=2\n[overrides]\n'controller.law'='fixed_gain'\n",
     r"`overrides.controller.law`: cannot be sampled or overridden: each run's law is chosen in "
     r"`campaign.controllers`"),
    ("[campaign]\nbase='paper'\ncontrollers=['mixed_gain']\nruns=2\n[overrides]\ncontroller={law='fixed_gain'}\n",
     r"`overrides.controller.law`: cannot be sampled or overridden"),
    ("[campaign]\nbase='paper'\ncontrollers=['mixed_gain']\nruns=2\n[overrides]\nname='mine'\n",
     r"`overrides.name`: cannot be sampled or overridden: .*set `campaign.name`"),
    ("[campaign]\nbase='paper'\ncontrollers=['mixed_gain']\nruns=0\n", r"`campaign.runs`: expected an integer >= 1, got 0"),
    ("[campaign]\nbase='paper'\ncontrollers=['mixed_gain']\nruns=2\nseed=true\n",
     r"`campaign.seed`: expected an integer >= 0, got True"),
])
def test_spec_validation_errors(change, message):
    with pytest.raises(ConfigError, match=message):
        spec_from_toml(change)


@pytest.mark.parametrize("argv, message", [
    (["run", "SPEC", "--out", "OUT", "--workers", "0"], "argument --workers: expected an integer >= 1, got '0'"),
    (["run", "SPEC", "--out", "OUT", "--runs", "x"], "argument --runs: expected an integer >= 1, got 'x'"),
    (["replay", "OUT", "--run", "-1", "--controller", "mixed_gain"],
     "argument --run: expected an integer >= 0, got '-1'"),
])
def test_cli_number_arguments(tmp_path, capsys, argv, message):
    argv = [str(write_spec(tmp_path)) if a == "SPEC" else str(tmp_path / "out") if a == "OUT" else a for a in argv]
    assert main(["campaign", *argv]) == 2
    assert message in capsys.readouterr().err and not (tmp_path / "out").exists()


def test_grid_spec_sets_runs_and_examples_validate():
    spec = load_spec(REPO / "examples/campaigns/severity_onset_sweep.toml")
    assert spec.grid_keys == ("faults.right.level", "faults.right.onset")
    assert spec.runs == spec.grid_points == 80
    # run i sits at grid point i (first key slowest)
    assert sample_run(spec, 8) == {"faults.right.level": 0.05, "faults.right.onset": 0.5}
    assert sample_run(spec, 9) == {"faults.right.level": 0.05, "faults.right.onset": 3.5}
    smoke = load_spec(REPO / "examples/campaigns/smoke.toml")
    assert smoke.runs <= 10 and len(smoke.controllers) >= 2


# --------------------------------------------------------------------------- sampling and pairing
def test_sampling_depends_only_on_seed_run_and_key(tmp_path):
    spec = load_spec(write_spec(tmp_path, runs=50))
    forward = [sample_run(spec, i) for i in range(50)]
    backward = [sample_run(spec, i) for i in reversed(range(50))][::-1]
    assert forward == backward
    assert len({tuple(v.values()) for v in forward}) == 50
    for v in forward:
        assert 0.5 <= v["faults.right.onset"] <= 4.0 and 0.1 <= v["faults.right.level"] <= 1.0
        assert 0.65 <= v["initial.theta"] <= 0.85
    # adding a sampled key does not change the others' values
    more = spec_from_toml(write_spec(tmp_path, runs=50).read_text() + "\n[sample.'robot.m_c']\ndist='uniform'\n"
                          "low=25.0\nhigh=35.0\n")
    assert all({k: v for k, v in sample_run(more, i).items() if k != "robot.m_c"} == forward[i] for i in range(50))
    # a chunk computed alone equals the same chunk of the whole campaign (checked below by the store)
    assert run_chunk(spec, 3).table.column("run").to_pylist() == [6, 6, 7, 7]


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
    # store instead: tests/test_campaign_grow.py)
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


def test_resume_after_kill_9(tmp_path):
    """A real SIGKILL of the command right after its 2nd chunk is committed (the test-only
    WMR_FTC_CAMPAIGN_KILL_AFTER_CHUNKS); the rerun completes; the store equals an
    uninterrupted run, each (run, controller) once."""
    spec_path = write_spec(tmp_path, runs=8, engine="reference")
    out = tmp_path / "killed"
    cmd = [sys.executable, "-m", "wmr_ftc.cli", "campaign", "run", str(spec_path), "--out", str(out),
           "--workers", "1", "--quiet"]
    env = {**os.environ, campaign_runner.KILL_AFTER_CHUNKS_ENV: "2"}
    proc = subprocess.Popen(cmd, env=env, start_new_session=True, stdout=subprocess.DEVNULL,
                            stderr=subprocess.DEVNULL)
    try:
        proc.wait(timeout=120)
    finally:
        with contextlib.suppress(ProcessLookupError):
            os.killpg(proc.pid, signal.SIGKILL)  # what is left of its LocalCluster workers
        proc.wait()
    assert proc.returncode == -signal.SIGKILL
    assert len(list((out / "runs").glob("chunk-*.parquet"))) == 2
    # resume through the command line, in-process
    assert main(["campaign", "run", str(spec_path), "--out", str(out), "--workers", "1", "--quiet"]) == 0
    table = read_store(out)
    keys = list(zip(table["run"].to_pylist(), table["controller"].to_pylist()))
    assert sorted(keys) == sorted((r, c) for r in range(8) for c in ("mixed_gain", "variable_gain"))
    assert not list((out / "runs").glob(".*tmp*"))
    fresh = tmp_path / "fresh"
    run_campaign(load_spec(spec_path), fresh, workers=1, processes=False, progress=False)
    assert same_rows(rows(table), rows(read_store(fresh)))
    sessions = strict_json(out / "manifest.json")["sessions"]
    assert len(sessions) == 2 and sessions[-1]["chunks_skipped"] == 2 and sessions[-1]["chunks_run"] == 2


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
def test_replay_matches_stored_metrics(baseline, capsys):
    out, _ = baseline
    rep = replay(out, 4, "variable_gain")
    assert rep.matches, rep.mismatches
    assert rep.compared > 60 and rep.result.provenance["engine"] == "reference"
    assert main(["campaign", "replay", str(out), "--run", "1", "--controller", "mixed_gain"]) == 0
    assert "replay matches the stored metrics" in capsys.readouterr().out
    assert main(["campaign", "replay", str(out), "--run", "99", "--controller", "mixed_gain"]) == 2
    assert main(["campaign", "replay", str(out), "--run", "1", "--controller", "pid"]) == 2


def test_replay_errors_name_the_parameter(baseline, monkeypatch):
    out, _ = baseline
    with pytest.raises(ConfigError, match=r"^`run`: no run 17 for controller mixed_gain in .* \(runs 0\.\.5\)$"):
        replay(out, 17, "mixed_gain")
    with pytest.raises(ConfigError, match=r"^`controller`: expected one of mixed_gain, variable_gain, got 'pid'"):
        replay(out, 1, "pid")
    # an exception of the engine is a recorded outcome, as in the campaign
    def broken(scenario, **kwargs):
        raise FloatingPointError("engine bug")

    monkeypatch.setattr(campaign_replay, "simulate", broken)
    rep = replay(out, 1, "mixed_gain")
    assert rep.replayed["status"] == STATUS_ERROR and rep.replayed["message"] == "FloatingPointError: engine bug"
    assert ("status", "success", STATUS_ERROR) in rep.mismatches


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
    assert row["envelope_margin"] == pytest.approx(envelope_margin(result), rel=1e-9)
    assert "max_ratio" not in read_store(out).column_names


def test_statistics():
    lo, hi = wilson_interval(10, 10)
    assert hi == 1.0 and lo == pytest.approx(0.7225, abs=1e-4)
    lo, hi = wilson_interval(5, 10)
    assert (lo, hi) == (pytest.approx(0.2366, abs=1e-4), pytest.approx(0.7634, abs=1e-4))
    d = np.arange(-5.0, 30.0)
    a, b = bootstrap_median_ci(d)
    assert a < np.median(d) < b and (a, b) == bootstrap_median_ci(d)


def test_report_writes_markdown_and_figures(baseline):
    out, _ = baseline
    report = write_report(out)
    text = (out / "report.md").read_text()
    for heading in ("## Envelopes held", "## Paired differences", "## Worst runs", "## Figures"):
        assert heading in text
    assert "wmr-ftc campaign replay" in text and r"peak \|u\|" in text
    assert [f.name for f in report.figures] == ["histograms.png"]
    # the numbers are the store's
    table = read_store(out).to_pylist()
    by = {(r["run"], r["controller"]): r for r in table}
    for h in report.held:
        mine = [r for r in table if r["controller"] == h.controller]
        assert h.held == sum(r["status"] == "success" for r in mine) and h.started == len(mine) == 6
        assert f"| {h.controller} | {h.held} / {h.started} |" in text
        margins = [r["envelope_margin"] for r in mine]
        assert h.min_margin == pytest.approx(min(margins)) and h.median_margin == pytest.approx(np.median(margins))
    assert len(report.paired) == 4
    for p in report.paired:
        both = [r for r in range(6) if by[(r, p.a)]["status"] == by[(r, p.b)]["status"] == "success"]
        d = [by[(r, p.a)][p.metric] - by[(r, p.b)][p.metric] for r in both]
        assert p.n == len(both) and (p.n == 0 or p.median_diff == pytest.approx(np.median(d)))
    for name, worst in report.worst.items():
        margins = sorted((by[(r, name)]["status"] == "success", by[(r, name)]["envelope_margin"]) for r in range(6))
        assert [(w["status"] == "success", w["margin"]) for w in worst] == margins[:5]


def test_sweep_report_has_heat_maps(tmp_path):
    """An uneven numeric grid x a boolean grid, end to end through the command line."""
    spec_path = tmp_path / "sweep.toml"
    spec_path.write_text("""
[campaign]
base = "paper"
controllers = ["mixed_gain", "fixed_gain"]
chunk_size = 4
trajectory_dt = 0.5
[overrides]
horizon = 4.0
"faults.right" = { kind = "step", onset = 1.0, level = 0.5 }
[sample."faults.right.level"]
dist = "grid"
values = [0.1, 0.5, 1.0]
[sample."faults.allow_beyond_assumptions"]
dist = "grid"
values = [false, true]
""")
    out = tmp_path / "s"
    assert main(["campaign", "run", str(spec_path), "--out", str(out), "--workers", "1", "--quiet"]) == 0
    assert main(["campaign", "report", str(out)]) == 0
    names = {p.name for p in out.iterdir()}
    assert {"report.md", "histograms.png", "heatmap_margin.png", "heatmap_tau_peak.png", "trajectories"} <= names
    import pyarrow.parquet as pq

    traj = pq.read_table(out / "trajectories" / "chunk-000000.parquet")
    assert set(traj["controller"].to_pylist()) == {"mixed_gain", "fixed_gain"}
    assert np.allclose(np.unique(traj["t"].to_numpy()), np.arange(0.0, 4.01, 0.5))
    assert analyse(out).held[0].started == 6
    # each cell holds the run at its grid values
    spec = campaign_store.stored_spec(out)
    cols = _columns(read_store(out))
    grid, _ = heatmap_grid(cols, spec, "fixed_gain", "tau_peak", "max")
    for level_i, level in enumerate((0.1, 0.5, 1.0)):
        for allow_j, allow in enumerate((False, True)):
            at = ((cols["controller"] == "fixed_gain") & (cols["sample.faults.right.level"] == level)
                  & (cols["sample.faults.allow_beyond_assumptions"] == allow))
            assert at.sum() == 1 and grid[level_i, allow_j] == cols["tau_peak"][at][0]


GRID_SPEC = """
[campaign]
base = "paper"
controllers = ["mixed_gain", "variable_gain"]
repeats = 2
[sample."faults.right.offset"]
dist = "grid"
values = [0.15, 0.2, 0.8]
[sample."solver.method"]
dist = "grid"
values = ["auto", "RK45", "LSODA", "BDF"]
"""


def synthetic_columns(spec, value_of) -> dict:
    """Store columns of ``spec`` (every run and controller) with made-up metrics:
    ``value_of(controller, samples)`` is the envelope margin, its negative the peak torque."""
    rows = []
    for run in range(spec.runs):
        samples = sample_run(spec, run)
        for ctrl in spec.controller_names:
            v = value_of(ctrl, samples) + 0.01 * (run // spec.grid_points)   # the repeats differ
            rows.append({"run": run, "controller": ctrl, "grid_point": run % spec.grid_points,
                         "status": "envelope_violation" if v < 0 else "success", "envelope_margin": v,
                         "tau_peak": -v, **{f"sample.{k}": x for k, x in samples.items()}})
    import pyarrow as pa

    return _columns(pa.Table.from_pylist(rows))


def test_heat_map_cells_sit_at_their_grid_values_uneven_and_strings():
    spec = spec_from_toml(GRID_SPEC)
    offsets, methods = [0.15, 0.2, 0.8], ["auto", "RK45", "LSODA", "BDF"]

    def value_of(ctrl, samples):
        return 10 * samples["faults.right.offset"] + methods.index(samples["solver.method"]) \
            - (9.0 if ctrl == "variable_gain" and samples["solver.method"] == "BDF" else 0.0)

    cols = synthetic_columns(spec, value_of)
    for ctrl in spec.controller_names:
        grid, violated = heatmap_grid(cols, spec, ctrl, "envelope_margin", "min")
        expected = np.array([[value_of(ctrl, {"faults.right.offset": o, "solver.method": m}) for m in methods]
                             for o in offsets])
        assert np.allclose(grid, expected)             # min over the repeats: the first
        assert (violated == (expected < 0)).all()
        worst_tau, _ = heatmap_grid(cols, spec, ctrl, "tau_peak", "max")
        assert np.allclose(worst_tau, -expected)
    fig = heatmap_figure(cols, spec.controller_names, spec, "envelope_margin", "margin", "min")
    for ax, ctrl in zip(fig.axes, spec.controller_names):
        image = ax.images[0]
        # cell (i, j) is drawn centred on index position (i, j), labelled with the grid values
        assert image.get_extent() == [-0.5, 2.5, -0.5, 3.5]
        assert np.allclose(np.asarray(image.get_array()), heatmap_grid(cols, spec, ctrl, "envelope_margin",
                                                                       "min")[0].T)
        assert list(ax.get_xticks()) == [0, 1, 2] and [t.get_text() for t in ax.get_xticklabels()] == \
            ["0.15", "0.2", "0.8"]
        assert list(ax.get_yticks()) == [0, 1, 2, 3] and [t.get_text() for t in ax.get_yticklabels()] == methods
        marks = sorted((float(line.get_xdata()[0]), float(line.get_ydata()[0])) for line in ax.lines)
        assert marks == ([(0.0, 3.0), (1.0, 3.0)] if ctrl == "variable_gain" else [])   # offsets 0.15, 0.2 x BDF


def test_sweep_line_of_a_string_grid():
    spec = spec_from_toml(GRID_SPEC.replace('[sample."faults.right.offset"]\ndist = "grid"\n'
                                            'values = [0.15, 0.2, 0.8]\n', ""))
    methods = ["auto", "RK45", "LSODA", "BDF"]
    cols = synthetic_columns(spec, lambda ctrl, s: methods.index(s["solver.method"]) + (ctrl == "mixed_gain"))
    fig = sweep_line_figure(cols, spec.controller_names, spec)
    margin_ax, tau_ax = fig.axes
    for ax, sign in ((margin_ax, 1), (tau_ax, -1)):
        assert [t.get_text() for t in ax.get_xticklabels()] == methods
        for line, ctrl in zip(ax.lines, spec.controller_names):
            assert list(line.get_xdata()) == [0, 1, 2, 3]
            # min margin and max peak torque over the repeats: the first repeat's
            assert np.allclose(line.get_ydata(), [sign * (i + (ctrl == "mixed_gain")) for i in range(4)])
