"""Overhead of Dask and the store over the bare batch API, on the same runs.

    python benchmarks/campaign_overhead.py SPEC.toml [RUNS] [WORKERS]

1. bare: every chunk through ``run_chunk`` (the batch API plus the metric rows) serially
   in this process, after one warm-up chunk;
2. dask: ``run_campaign`` on a warm LocalCluster of WORKERS processes, writing the store.
The overhead is dask_time * WORKERS / bare_time - 1 (0 = perfect scaling).
"""

from __future__ import annotations

import logging
import shutil
import sys
import tempfile
import time


def main() -> None:
    from distributed import Client, LocalCluster

    from wmr_ftc.campaign.spec import load_spec
    from wmr_ftc.campaign.runner import run_campaign
    from wmr_ftc.campaign.worker import run_chunk

    spec = load_spec(sys.argv[1])
    if len(sys.argv) > 2:
        spec = spec.with_runs(int(sys.argv[2]))
    workers = int(sys.argv[3]) if len(sys.argv) > 3 else 2
    run_chunk(spec, 0)  # JIT cache warm
    started = time.perf_counter()
    for chunk in range(spec.n_chunks):
        run_chunk(spec, chunk)
    bare = time.perf_counter() - started
    print(f"bare batch API, 1 process: {bare:.2f} s, {spec.runs / bare:.2f} runs/s "
          f"({spec.runs * len(spec.controllers) / bare:.1f} simulations/s)")
    cluster = LocalCluster(n_workers=workers, threads_per_worker=1, processes=True, dashboard_address=":0",
                           silence_logs=logging.ERROR)
    client = Client(cluster)
    client.run(run_chunk, spec, 0)  # warm every worker
    out = tempfile.mkdtemp()
    started = time.perf_counter()
    run_campaign(spec, out + "/store", client=client, progress=False)
    dask_s = time.perf_counter() - started
    print(f"dask, {workers} workers, with the store: {dask_s:.2f} s, {spec.runs / dask_s:.2f} runs/s; "
          f"ideal {bare / workers:.2f} s; overhead {100 * (dask_s * workers / bare - 1):.1f} %")
    client.close()
    cluster.close()
    shutil.rmtree(out)


if __name__ == "__main__":
    main()
