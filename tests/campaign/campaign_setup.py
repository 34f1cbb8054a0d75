"""Shared set-up of the campaign tests: a small spec (5 s horizons, a few runs), and its rows."""

from __future__ import annotations

import math
from pathlib import Path

from wmr_ftc.campaign.spec import NONDETERMINISTIC_COLUMNS

REPO = Path(__file__).resolve().parents[2]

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
