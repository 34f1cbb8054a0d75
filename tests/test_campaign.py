"""Campaigns: spec validation, paired sampling, determinism across workers, resume after a
real kill, a worker killed mid-campaign, replay, the report. Kept small (5 s horizons, a
few runs) so the whole file runs in well under a minute on two cores."""

from __future__ import annotations

import logging
import math
import os
import signal
import subprocess
import sys
import time
from pathlib import Path

import numpy as np
import pytest

pytest.importorskip("distributed")
pytest.importorskip("pyarrow")

from wmr_ftc.campaign import (NONDETERMINISTIC_COLUMNS, STATUS_INFEASIBLE, load_spec, read_store, replay,  # noqa: E402
                              run_campaign, run_chunk, sample_run, spec_from_toml)
from wmr_ftc.campaign_report import analyse, bootstrap_median_ci, wilson_interval, write_report  # noqa: E402
from wmr_ftc.cli import main  # noqa: E402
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
])
def test_spec_validation_errors(change, message):
    with pytest.raises(ConfigError, match=message):
        spec_from_toml(change)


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
def test_store_layout_manifest_and_refusal(baseline, tmp_path):
    import json

    out, spec_path = baseline
    manifest = json.loads((out / "manifest.json").read_text())
    for key in ("package_version", "spec_hash", "seed", "start_time", "end_time"):
        assert manifest[key] is not None
    assert manifest["complete"] and manifest["seed"] == 11
    assert (out / "spec.toml").read_text() == spec_path.read_text()
    assert sorted(p.name for p in (out / "runs").iterdir()) == [f"chunk-00000{i}.parquet" for i in range(3)]
    # the same spec again: nothing to do
    again = run_campaign(load_spec(spec_path), out, workers=1, processes=False, progress=False)
    assert again.chunks_run == 0 and again.chunks_skipped == 3
    # a different spec: refused, naming what differs
    other = write_spec(tmp_path, runs=7)
    with pytest.raises(ConfigError, match=r"holds a different campaign .*`runs`: stored 6, given 7"):
        run_campaign(load_spec(other), out, workers=1, processes=False, progress=False)
    assert main(["campaign", "run", str(other), "--out", str(out), "--quiet"]) == 2


def test_resume_after_kill_9(tmp_path):
    """A real `kill -9` of the command part-way; the rerun completes; the store equals an
    uninterrupted run, each (run, controller) once."""
    spec_path = write_spec(tmp_path, runs=24, engine="reference")
    out = tmp_path / "killed"
    cmd = [sys.executable, "-m", "wmr_ftc.cli", "campaign", "run", str(spec_path), "--out", str(out),
           "--workers", "1", "--quiet"]
    proc = subprocess.Popen(cmd, start_new_session=True, stdout=subprocess.DEVNULL, stderr=subprocess.DEVNULL)
    deadline = time.monotonic() + 120
    try:
        while time.monotonic() < deadline:
            done = list((out / "runs").glob("chunk-*.parquet")) if (out / "runs").is_dir() else []
            if len(done) >= 3 or proc.poll() is not None:
                break
            time.sleep(0.02)
    finally:
        if proc.poll() is None:
            os.killpg(proc.pid, signal.SIGKILL)  # the command and its LocalCluster workers
        proc.wait()
    assert proc.returncode == -signal.SIGKILL, "the campaign ended before it could be killed"
    partial = len(list((out / "runs").glob("chunk-*.parquet")))
    assert 3 <= partial < 12
    # resume through the command line, in-process
    assert main(["campaign", "run", str(spec_path), "--out", str(out), "--workers", "1", "--quiet"]) == 0
    table = read_store(out)
    keys = list(zip(table["run"].to_pylist(), table["controller"].to_pylist()))
    assert sorted(keys) == sorted((r, c) for r in range(24) for c in ("mixed_gain", "variable_gain"))
    assert not list((out / "runs").glob(".*tmp*"))
    fresh = tmp_path / "fresh"
    run_campaign(load_spec(spec_path), fresh, workers=2, processes=False, progress=False)
    assert same_rows(rows(table), rows(read_store(fresh)))
    import json

    sessions = json.loads((out / "manifest.json").read_text())["sessions"]
    assert sessions[-1]["chunks_skipped"] == partial and sessions[-1]["chunks_run"] == 12 - partial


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
    assert all(f.stat().st_size > 5000 for f in report.figures)
    assert {h.controller for h in report.held} == {"mixed_gain", "variable_gain"}
    assert len(report.paired) == 4 and all(p.n == report.held[0].held for p in report.paired if p.n)


def test_sweep_report_has_heat_maps(tmp_path):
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
[sample."faults.right.onset"]
dist = "grid"
start = 1.0
stop = 2.0
num = 2
""")
    assert main(["campaign", "run", str(spec_path), "--out", str(tmp_path / "s"), "--workers", "1", "--quiet"]) == 0
    assert main(["campaign", "report", str(tmp_path / "s")]) == 0
    names = {p.name for p in (tmp_path / "s").iterdir()}
    assert {"report.md", "histograms.png", "heatmap_margin.png", "heatmap_tau_peak.png", "trajectories"} <= names
    import pyarrow.parquet as pq

    traj = pq.read_table(tmp_path / "s" / "trajectories" / "chunk-000000.parquet")
    assert set(traj["controller"].to_pylist()) == {"mixed_gain", "fixed_gain"}
    assert np.allclose(np.unique(traj["t"].to_numpy()), np.arange(0.0, 4.01, 0.5))
    assert analyse(tmp_path / "s").held[0].started == 6
