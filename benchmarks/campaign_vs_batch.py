"""Overhead of Dask and the store over the bare summary batch, on the same runs (issue 10, item 4).

    python benchmarks/campaign_vs_batch.py SPEC.toml [--runs 300] [--workers 2] [--rounds 2] [--out FILE.json]

Not part of the test suite. For the spec's first RUNS runs x its controllers, interleaved
in ROUNDS rounds (so load from other jobs hits every way alike):

* ``bare``: the very scenarios of the campaign (``campaign.run_scenario``, built before the
  clock starts; their build time is reported apart) through
  ``simulate_batch(..., summary=True, whole_run=True, workers=W)`` — W threads, one process;
* ``dask, warm cluster``: ``run_campaign`` into a fresh store on a LocalCluster of W worker
  processes started and warmed (every worker has run one short simulation, so numba's
  machine code is loaded) before the clock starts: the steady-state cost of Dask, the
  per-run Scenario construction, the rows and the store;
* ``CLI``: ``wmr-ftc campaign run SPEC --runs RUNS --workers W --quiet`` as a subprocess,
  wall clock of the whole command: what a user waits for, including Python and Dask
  start-up, the workers' imports and numba cache loads (the on-disk cache is warm: a
  one-chunk campaign runs first).

Chunk flow (warm-cluster run): the times at which each chunk is committed (``on_chunk``)
and Dask's task stream (per task: start/stop on its worker), from which every worker's
idle gaps between two tasks are measured (a worker waiting on the client or the store
would show as a gap), and the busy fraction of the workers over the run.

The overhead is t_way / t_bare - 1 for the same runs and the same W.
"""

from __future__ import annotations

import argparse
import dataclasses
import json
import logging
import os
import shutil
import statistics
import subprocess
import sys
import tempfile
import time
from pathlib import Path

# ----------------------------------------------------------------- wmr_ftc's names, in one place
from wmr_ftc import paper_scenario, simulate_batch
from wmr_ftc.campaign import load_spec, run_campaign
from wmr_ftc.campaign.spec import run_scenario      # the campaign's own scenario of one run


def _warm() -> None:
    simulate_batch([paper_scenario("mixed_gain", horizon=0.5)], summary=True, whole_run=True, workers=1)


def load() -> str:
    return " ".join(f"{x:.2f}" for x in os.getloadavg())


def bare(scns, workers: int) -> tuple[float, list]:
    started = time.perf_counter()
    sums = simulate_batch(scns, summary=True, whole_run=True, workers=workers)
    return time.perf_counter() - started, sums


def dask_warm(spec, client, workers: int) -> dict:
    from distributed import get_task_stream

    out = tempfile.mkdtemp(prefix="wmr-ftc-overhead-")
    commits: list[float] = []
    started = time.perf_counter()
    with get_task_stream(client) as ts:
        run_campaign(spec, out + "/store", client=client, progress=False,
                     on_chunk=lambda c: commits.append(time.perf_counter() - started))
    wall = time.perf_counter() - started
    rows = _read_rows(out + "/store")
    shutil.rmtree(out)
    # the task stream: per worker, sorted compute intervals
    per_worker: dict[str, list[tuple[float, float]]] = {}
    for task in ts.data:
        if "wmr-ftc-" not in str(task.get("key", "")):
            continue
        for ss in task["startstops"]:
            if ss["action"] == "compute":
                per_worker.setdefault(task["worker"], []).append((ss["start"], ss["stop"]))
    gaps, busy, spans = [], 0.0, []
    for intervals in per_worker.values():
        intervals.sort()
        busy += sum(b - a for a, b in intervals)
        spans.append(intervals[-1][1] - intervals[0][0])
        gaps += [b[0] - a[1] for a, b in zip(intervals, intervals[1:])]
    first = min(iv[0][0] for iv in per_worker.values())
    last = max(iv[-1][1] for iv in per_worker.values())
    durations = [b - a for iv in per_worker.values() for a, b in iv]
    intervals = [b - a for a, b in zip([0.0] + commits, commits)]
    return {"wall_s": wall, "rows": rows, "chunks": len(commits), "tasks": len(durations),
            "task_s": {"median": statistics.median(durations), "min": min(durations), "max": max(durations)},
            "commit_interval_s": {"median": statistics.median(intervals), "max": max(intervals),
                                  "first": commits[0] if commits else None},
            "worker_gap_s": {"n": len(gaps), "median": statistics.median(gaps) if gaps else 0.0,
                             "max": max(gaps) if gaps else 0.0, "total": sum(gaps)},
            "compute_span_s": last - first, "workers_busy_fraction_of_wall": busy / (workers * wall),
            "workers_busy_fraction_of_compute_span": busy / (workers * (last - first)),
            "tail_s": wall - (commits[-1] if commits else wall)}


def _read_rows(store: str) -> dict:
    import pyarrow.parquet as pq

    table = pq.read_table(Path(store) / "runs", columns=["run", "controller", "status", "envelope_margin", "nfev"])
    return {(r["run"], r["controller"]): (r["status"], r["envelope_margin"], r["nfev"]) for r in table.to_pylist()}


def cli(spec_path: str, runs: int, workers: int) -> float:
    out = tempfile.mkdtemp(prefix="wmr-ftc-overhead-cli-")
    exe = shutil.which("wmr-ftc") or str(Path(sys.executable).with_name("wmr-ftc"))
    started = time.perf_counter()
    subprocess.run([exe, "campaign", "run", spec_path, "--out", out + "/store", "--runs", str(runs),
                    "--workers", str(workers), "--quiet"], check=True, stdout=subprocess.DEVNULL)
    wall = time.perf_counter() - started
    shutil.rmtree(out)
    return wall


def main() -> int:
    ap = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    ap.add_argument("spec")
    ap.add_argument("--runs", type=int, default=300)
    ap.add_argument("--workers", type=int, default=2)
    ap.add_argument("--rounds", type=int, default=2)
    ap.add_argument("--chunk-sizes", default=None,
                    help="comma-separated chunk sizes for the warm-cluster run (default: the spec's)")
    ap.add_argument("--no-cli", action="store_true", help="skip the CLI subprocess runs")
    ap.add_argument("--out", default=None)
    args = ap.parse_args()
    from distributed import Client, LocalCluster

    log = {"command": "python benchmarks/campaign_vs_batch.py " + " ".join(sys.argv[1:]), "load": {}, "rounds": []}
    log["load"]["start"] = load()
    spec = load_spec(args.spec).with_runs(args.runs)
    names = spec.controller_names
    chunk_sizes = [int(c) for c in args.chunk_sizes.split(",")] if args.chunk_sizes else [spec.chunk_size]
    _warm()
    if not args.no_cli:  # the on-disk numba cache of every entry point a campaign uses
        cli(args.spec, spec.chunk_size, 1)
    started = time.perf_counter()
    keys = [(run, name) for run in range(spec.runs) for name in names]
    scns = [run_scenario(spec, run, name) for run, name in keys]
    build_s = time.perf_counter() - started
    log["scenario_build_s"] = build_s
    cluster = LocalCluster(n_workers=args.workers, threads_per_worker=1, processes=True, dashboard_address=":0",
                           silence_logs=logging.ERROR)
    client = Client(cluster)
    client.run(_warm)
    sims = len(keys)
    print(f"# {spec.runs} runs x {len(names)} controllers = {sims} simulations, chunk_size {spec.chunk_size} "
          f"({spec.n_chunks} chunks), {args.workers} workers; scenarios built in {build_s:.2f} s "
          f"({1e3 * build_s / sims:.2f} ms each); load {log['load']['start']}", file=sys.stderr)
    for rnd in range(args.rounds):
        entry = {"load_before": load(), "order": "dask first" if rnd % 2 else "bare first"}
        if rnd % 2 == 0:   # alternate the order, so that a drift of the load hits both ways alike
            entry["bare_s"], sums = bare(scns, args.workers)
        entry["dask"] = {}
        mismatch = 0
        for cs in chunk_sizes:
            if rnd % 2 and "bare_s" not in entry and cs != chunk_sizes[0]:
                entry["bare_s"], sums = bare(scns, args.workers)
            d = dask_warm(dataclasses.replace(spec, chunk_size=cs), client, args.workers)
            if "bare_s" not in entry:
                entry["bare_s"], sums = bare(scns, args.workers)
            rows = d.pop("rows")
            mismatch += sum(1 for key, s in zip(keys, sums)
                            if rows.get(key) != (s["status"], s["envelope_margin"], s["nfev"]))
            entry["dask"][cs] = d
        entry["rows_differing_from_bare"] = mismatch
        if not args.no_cli:
            entry["cli_s"] = cli(args.spec, spec.runs, args.workers)
        entry["load_after"] = load()
        log["rounds"].append(entry)
        print(f"# round {rnd}: bare {entry['bare_s']:.2f} s, dask warm "
              + ", ".join(f"(chunk {cs}) {d['wall_s']:.2f} s" for cs, d in entry["dask"].items())
              + (f", CLI {entry['cli_s']:.2f} s" if "cli_s" in entry else "")
              + f"; rows differing {mismatch}; load {entry['load_before']} -> {entry['load_after']}", file=sys.stderr)
    client.close()
    cluster.close()
    log["load"]["end"] = load()
    bare_s = statistics.median(r["bare_s"] for r in log["rounds"])
    lines = [f"{spec.runs} runs x {len(names)} laws = {sims} simulations, {args.workers} workers, "
             f"chunk_size {spec.chunk_size}; medians of {args.rounds} interleaved rounds; load average "
             f"{log['load']['start']} (start) / {log['load']['end']} (end).", "",
             "| way | wall (s) | runs/s | simulations/s | overhead vs bare |", "|---|---:|---:|---:|---:|",
             f"| bare `simulate_batch(summary=True, workers={args.workers})` | {bare_s:.2f} | {spec.runs / bare_s:.1f} | "
             f"{sims / bare_s:.1f} | – |"]
    for cs in chunk_sizes:
        dask_s = statistics.median(r["dask"][cs]["wall_s"] for r in log["rounds"])
        ratio = statistics.median(r["dask"][cs]["wall_s"] / r["bare_s"] for r in log["rounds"])
        lines.append(f"| `run_campaign`, warm {args.workers}-worker LocalCluster, store, chunk_size {cs} | {dask_s:.2f} | "
                     f"{spec.runs / dask_s:.1f} | {sims / dask_s:.1f} | {100 * (ratio - 1):+.1f} % |")
    if not args.no_cli:
        cli_s = statistics.median(r["cli_s"] for r in log["rounds"])
        ratio = statistics.median(r["cli_s"] / r["bare_s"] for r in log["rounds"])
        lines.append(f"| `wmr-ftc campaign run --workers {args.workers}` (whole command) | {cli_s:.2f} | "
                     f"{spec.runs / cli_s:.1f} | {sims / cli_s:.1f} | {100 * (ratio - 1):+.1f} % |")
    lines.append("")
    lines.append("Overhead: the median over the rounds of (way / bare in the same round) - 1; walls: medians.")
    for i, r in enumerate(log["rounds"]):
        lines.append(f"- round {i} ({r['order']}): bare {r['bare_s']:.2f} s" + (f", CLI {r['cli_s']:.2f} s" if "cli_s" in r else "")
                     + f"; rows differing from bare {r['rows_differing_from_bare']}; load {r['load_before']} -> "
                       f"{r['load_after']}")
        for cs, d in r["dask"].items():
            lines.append(f"  - chunk_size {cs}: dask {d['wall_s']:.2f} s; tasks {d['tasks']} of median {d['task_s']['median']:.2f} s (max {d['task_s']['max']:.2f}); "
                       f"commit interval median {d['commit_interval_s']['median']:.2f} s, max "
                       f"{d['commit_interval_s']['max']:.2f} s, first commit at {d['commit_interval_s']['first']:.2f} s; "
                       f"worker gaps between tasks: {d['worker_gap_s']['n']}, median "
                       f"{1e3 * d['worker_gap_s']['median']:.1f} ms, max {1e3 * d['worker_gap_s']['max']:.1f} ms; "
                       f"workers busy {100 * d['workers_busy_fraction_of_wall']:.1f} % of the wall "
                       f"({100 * d['workers_busy_fraction_of_compute_span']:.1f} % of their compute span); "
                         f"tail after the last commit {d['tail_s']:.2f} s")
    lines.append(f"- scenario construction (`run_scenario`, outside the bare clock): {build_s:.2f} s, "
                 f"{1e3 * build_s / sims:.2f} ms per simulation")
    print("\n".join(lines))
    if args.out:
        Path(args.out).write_text(json.dumps(log, indent=1, default=str) + "\n")
    return 0


if __name__ == "__main__":
    sys.exit(main())
