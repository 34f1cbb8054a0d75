"""Fault trials of the campaign store, longer than the test suite's (issue 14).

    python benchmarks/campaign_faults.py OUTDIR [KILLS] [FLIPS] [SEED]

KILLS trials: ``wmr-ftc campaign run`` of a small spec gets SIGKILL, SIGTERM or SIGINT (its
whole process group for SIGINT, as a terminal's Ctrl-C) at a random moment, then the same
command resumes it; the resumed store must hold each (run, controller) once, equal to an
uninterrupted run, and an interrupted session must be closed in the manifest. FLIPS
trials: one random bit of one random chunk (or the manifest) is flipped, then the command
resumes; the store must again equal the uninterrupted run, the damaged file quarantined.
Prints one line per trial and a summary (trials, failures).
"""

from __future__ import annotations

import json
import os
import random
import shutil
import signal
import subprocess
import sys
import time
from pathlib import Path

SPEC = """
[campaign]
name = "fault-trials"
base = "paper"
controllers = ["mixed_gain", "fixed_gain"]
runs = 24
seed = 9
chunk_size = 2
[overrides]
horizon = 4.0
[sample."initial.theta"]
dist = "uniform"
low = 0.7
high = 0.8
[sample."faults.right.offset"]
dist = "uniform"
low = 0.3
high = 0.85
"""


def command(spec: Path, out: Path) -> list[str]:
    return [sys.executable, "-m", "wmr_ftc.cli", "campaign", "run", str(spec), "--out", str(out), "--workers", "2",
            "--quiet"]


def rows(out: Path) -> list[dict]:
    from wmr_ftc.campaign.store import read_store

    return [{k: v for k, v in r.items() if k != "wall_time_s"} for r in read_store(out).to_pylist()]


def main() -> int:
    root = Path(sys.argv[1])
    kills = int(sys.argv[2]) if len(sys.argv) > 2 else 6
    flips = int(sys.argv[3]) if len(sys.argv) > 3 else 6
    rng = random.Random(int(sys.argv[4]) if len(sys.argv) > 4 else 14)
    root.mkdir(parents=True, exist_ok=True)
    spec = root / "spec.toml"
    spec.write_text(SPEC)
    reference = root / "reference"
    if not (reference / "manifest.json").exists():
        subprocess.run(command(spec, reference), check=True, capture_output=True)
    expected = rows(reference)
    failures = []
    for trial in range(kills):
        out = root / f"kill-{trial}"
        shutil.rmtree(out, ignore_errors=True)
        name = rng.choice(["SIGKILL", "SIGTERM", "SIGINT"])
        delay = rng.uniform(2.0, 25.0)
        proc = subprocess.Popen(command(spec, out), start_new_session=True, stdout=subprocess.PIPE,
                                stderr=subprocess.PIPE, text=True)
        time.sleep(delay)
        sig = getattr(signal, name)
        with_suppress(lambda: os.killpg(proc.pid, sig) if name != "SIGTERM" else os.kill(proc.pid, sig))
        try:
            _, err = proc.communicate(timeout=120)
        except subprocess.TimeoutExpired:
            with_suppress(lambda: os.killpg(proc.pid, signal.SIGKILL))
            _, err = proc.communicate()
            err = "HUNG " + err
        with_suppress(lambda: os.killpg(proc.pid, signal.SIGKILL))   # what is left of the local cluster
        problems = []
        if "Traceback" in err or "HUNG" in err:
            problems.append(f"stderr: {err[-300:]!r}")
        if name != "SIGKILL" and proc.returncode not in (0, 128 + sig) :
            problems.append(f"exit {proc.returncode}")
        if name != "SIGKILL" and proc.returncode == 128 + sig:
            session = json.loads((out / "manifest.json").read_text())["sessions"][-1]
            if session.get("end_time") is None or "resume with:" not in err:
                problems.append("session not closed or no resume command")
        resumed = subprocess.run(command(spec, out), capture_output=True, text=True)
        if resumed.returncode != 0 or rows(out) != expected:
            problems.append(f"resume exit {resumed.returncode}, store equal: {resumed.returncode == 0 and rows(out) == expected}")
        print(f"kill {trial}: {name} at {delay:.1f} s, exit {proc.returncode}: {'ok' if not problems else problems}",
              flush=True)
        failures += [("kill", trial, problems)] if problems else []
    for trial in range(flips):
        out = root / f"flip-{trial}"
        shutil.rmtree(out, ignore_errors=True)
        shutil.copytree(reference, out)
        files = sorted((out / "runs").glob("chunk-*.parquet")) + [out / "manifest.json"]
        target = rng.choice(files)
        data = bytearray(target.read_bytes())
        position, bit = rng.randrange(len(data)), rng.randrange(8)
        data[position] ^= 1 << bit
        target.write_bytes(bytes(data))
        resumed = subprocess.run(command(spec, out), capture_output=True, text=True)
        equal = resumed.returncode == 0 and rows(out) == expected
        problems = [] if equal and "Traceback" not in resumed.stderr else [resumed.stderr[-300:]]
        print(f"flip {trial}: {target.name} byte {position} bit {bit}: {'ok' if not problems else problems} "
              f"({resumed.stdout.count('quarantined')} quarantined)", flush=True)
        failures += [("flip", trial, problems)] if problems else []
    print(f"{kills} kill trials, {flips} bit-flip trials, {len(failures)} failures")
    return 1 if failures else 0


def with_suppress(action) -> None:
    try:
        action()
    except ProcessLookupError:
        pass


if __name__ == "__main__":
    sys.exit(main())
