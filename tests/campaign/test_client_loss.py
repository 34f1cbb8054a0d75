"""No worker outlives its client (issue 29): ``wmr-ftc campaign run`` with a local cluster of
2 worker processes is SIGKILLed once the cluster is up (right after its first committed
chunk), or while its workers are still starting; every process it started (the workers and
multiprocessing's resource tracker) must then exit by itself, within a bound that is a
hang guard, not a timing claim. What ends them: distributed's AsyncProcess exits a worker
process as soon as the pipe from its parent (the client, which holds the nannies) closes;
a worker still importing reaches that check when its start-up is done. The resumed
campaign must equal the uninterrupted one."""

from __future__ import annotations

import contextlib
import os
import signal
import subprocess
import sys
import time

import pytest

psutil = pytest.importorskip("psutil")   # a dependency of distributed
pytest.importorskip("distributed")
pytest.importorskip("pyarrow")

from wmr_ftc.campaign import runner as campaign_runner  # noqa: E402
from wmr_ftc.campaign.store import read_store  # noqa: E402
from wmr_ftc.cli import main  # noqa: E402

from campaign_setup import rows, same_rows  # noqa: E402

WAIT_S = 180.0       # for the client to get that far, then for what it started to exit: hang guards
POLL_S = 0.02


def _alive(procs: dict[int, "psutil.Process"]) -> list[str]:
    left = []
    for proc in procs.values():
        try:
            if proc.is_running() and proc.status() != psutil.STATUS_ZOMBIE:
                left.append(f"{proc.pid}: {' '.join(proc.cmdline())[-90:]}")
        except psutil.NoSuchProcess:
            pass
    return left


def _is_worker(proc: "psutil.Process") -> bool:
    with contextlib.suppress(psutil.Error):
        return "--multiprocessing-fork" in proc.cmdline()
    return False


@pytest.mark.parametrize("moment", ["after-first-chunk", "while-workers-start"])
def test_no_worker_outlives_a_killed_client_and_the_resume_is_the_uninterrupted_store(baseline, tmp_path, moment):
    store, spec_path = baseline
    out = tmp_path / "killed"
    cmd = [sys.executable, "-m", "wmr_ftc.cli", "campaign", "run", str(spec_path), "--out", str(out),
           "--workers", "2", "--quiet"]
    env = dict(os.environ)
    if moment == "after-first-chunk":   # the client SIGKILLs itself right after it commits chunk 1
        env[campaign_runner.KILL_AFTER_CHUNKS_ENV] = "1"
    client = subprocess.Popen(cmd, env=env, start_new_session=True, stdout=subprocess.DEVNULL,
                              stderr=subprocess.DEVNULL)
    started: dict[int, psutil.Process] = {}
    try:
        me = psutil.Process(client.pid)
        deadline = time.monotonic() + WAIT_S
        while client.poll() is None:
            with contextlib.suppress(psutil.Error):
                started.update({p.pid: p for p in me.children(recursive=True)})
            if moment == "while-workers-start" and sum(map(_is_worker, started.values())) >= 2:
                os.kill(client.pid, signal.SIGKILL)
            assert time.monotonic() < deadline, "the client neither finished nor was killed"
            time.sleep(POLL_S)
        assert client.returncode == -signal.SIGKILL
        assert sum(map(_is_worker, started.values())) == 2, [p.pid for p in started.values()]
        while _alive(started) and time.monotonic() < deadline + WAIT_S:
            time.sleep(0.1)
        assert not _alive(started), f"outlived the killed client: {_alive(started)}"
    finally:
        for proc in started.values():   # only what this test's command started
            with contextlib.suppress(psutil.Error):
                proc.kill()
    if moment == "after-first-chunk":
        assert len(list((out / "runs").glob("chunk-*.parquet"))) >= 1
    assert main(["campaign", "run", str(spec_path), "--out", str(out), "--workers", "1", "--quiet"]) == 0
    assert same_rows(rows(read_store(out)), rows(read_store(store)))
