"""Monte Carlo and sweep campaigns: a validated spec, paired sampling, Dask execution and a
resumable Parquet store.

A campaign spec (TOML) names a base scenario, the controllers to compare, the number of
runs, a master seed and the distributions of the sampled scenario keys::

    [campaign]
    name = "smoke"
    base = "paper"                 # a preset name, or a scenario file (relative to the spec)
    controllers = ["mixed_gain", "variable_gain"]
    runs = 8
    seed = 2024
    chunk_size = 4                 # runs per task and per Parquet file
    engine = "compiled"            # or "reference"
    trajectory_dt = 0.0            # > 0: also store trajectories decimated to this step, s

    [overrides]                    # fixed changes to the base (deep merge; a table with
    horizon = 10.0                 # `kind` replaces that section wholesale)

    [sample."faults.right.onset"]
    dist = "uniform"
    low = 2.0
    high = 8.0

Distributions: ``uniform`` (low, high), ``normal`` (mean, std, optional low/high: a
truncated normal), ``log_uniform`` (low > 0, high), ``choice`` (values, optional weights),
``grid`` (values, or start/stop/num: every grid key spans a Cartesian product, run i sits
at grid point i mod G; ``[campaign] repeats`` runs per point) and ``seed`` (an integer
derived from the run's seed sequence, e.g. for ``disturbance.seed``).

Pairing: run i draws each key from ``numpy.random.SeedSequence(seed, spawn_key=(i,
crc32(key)))``, so its sample depends on nothing but the master seed, the run index and
the key — not on the order, the worker or the number of workers — and every controller
simulates exactly the same sampled scenario.

Store (``DIR``): ``spec.toml`` (the normalised spec: the base scenario inlined, ``runs``
the value run; running it on ``DIR`` resumes), ``manifest.json`` (strict JSON: package
version, spec hash, seed, start/end times and per session the package versions, chunks
run and failures), ``runs/chunk-NNNNNN.parquet`` (one row per run and controller; each
file is written to a temporary name and renamed, so a chunk is in the store completely
or not at all) and, with ``trajectory_dt > 0``, ``trajectories/chunk-NNNNNN.parquet``.
Running the same spec again on ``DIR`` skips the chunks present; a different spec, or
other package versions than the earlier sessions', is refused. One run writes a store at
a time (``DIR/.lock``).
"""

from __future__ import annotations

import contextlib
import copy
import dataclasses
import datetime as _dt
import hashlib
import json
import math
import os
import re
import signal
import time
import zlib
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any, Callable, Iterable, Iterator, Mapping, Sequence

import numpy as np

from ._io import describe_os_error, elide, parse_toml, read_input_text, write_json
from ._validate import finite, integer, known_keys
from .controllers import LAWS
from .errors import CampaignInterrupted, ConfigError, EnvironmentFailure, InfeasibleInitialState
from .user_laws import is_user_law

SPEC_FORMAT = 1
DEFAULT_CHUNK_SIZE = 25
DEFAULT_SEED = 0
# Dask: how often a chunk whose worker died (or that raised) is re-run before it counts as failed
TASK_RETRIES = 3
# scenarios per call of the batch API inside a chunk (bounds a worker's memory: a 60 s
# result at 1 ms output is ~16 MB)
SUB_BATCH = 8
# without a terminal, a progress line at most this often (s)
PLAIN_PROGRESS_EVERY_S = 15.0
# size limits, checked before any work (each task and file costs the scheduler and the disk)
MAX_RUNS = 10_000_000
MAX_CHUNKS = 100_000
MAX_GRID_VALUES = 100_000        # values of one grid key
# at most this many values of a sampled key are tried when the spec is validated
_VALIDATION_PROBES = 16
# normal distributions whose bounds keep less probability than this are impossible
_MIN_TRUNCATED_MASS = 1e-9

STATUS_INFEASIBLE = "infeasible"    # the sampled initial state violates (7), (12) or (19)
STATUS_INVALID = "invalid"          # the sampled values make no valid scenario
STATUS_ERROR = "error"              # the engine raised (a bug): recorded, never a crash

CHUNK_RE = re.compile(r"^chunk-(\d{6})\.parquet$")
MANIFEST = "manifest.json"
SPEC_COPY = "spec.toml"
RUNS_DIR = "runs"
TRAJ_DIR = "trajectories"
LOCK_FILE = ".lock"              # held (flock) by the run writing the store
QUARANTINE_DIR = "quarantine"    # corrupt or foreign files, moved aside (never deleted)
CHECKSUM = "sha256"              # of every chunk file, recorded in the manifest
CONTENT_KEY = b"wmr_ftc.content_sha256"   # a chunk's own hash of its values, in its Parquet metadata
_TMP_MARK = ".tmp-"              # temporary files: .<name>.tmp-<pid of the writer>
# besides wmr_ftc itself, the packages whose versions a session records (a resume with
# other versions is refused unless forced)
VERSIONED_PACKAGES = ("numpy", "scipy", "numba")
# test-only (see _test_signal_after_chunks): signal this process after N committed chunks
KILL_AFTER_CHUNKS_ENV = "WMR_FTC_CAMPAIGN_KILL_AFTER_CHUNKS"
KILL_SIGNAL_ENV = "WMR_FTC_CAMPAIGN_KILL_SIGNAL"
# liveness: a campaign with no live worker (or no scheduler) for this long stops (s)
LIVENESS_TIMEOUT_S = 60.0
CONNECT_TIMEOUT_S = 20.0         # to reach a --scheduler (s)
CLOSE_TIMEOUT_S = 10.0           # to close the client and the local cluster (s)
POLL_S = 0.1                     # how often the runner looks at the futures and the watchdog (s)
MANIFEST_EVERY_S = 2.0           # the manifest is rewritten (with the new chunks' checksums) at most this often

# columns excluded when two stores are compared (measured time, not results)
NONDETERMINISTIC_COLUMNS = ("wall_time_s",)
TRAJECTORY_SIGNALS = ("x", "y", "theta", "v1", "v2", "e", "u1", "u2", "tau1", "tau2")


# ----------------------------------------------------------------------------- distributions
@dataclass(frozen=True)
class Distribution:
    """A sampled key's distribution (see the module docstring for the kinds)."""

    dist: str
    params: Mapping[str, Any]

    def sample(self, rng: np.random.Generator) -> Any:
        p = self.params
        if self.dist == "uniform":
            return float(rng.uniform(p["low"], p["high"]))
        if self.dist == "log_uniform":
            return float(math.exp(rng.uniform(math.log(p["low"]), math.log(p["high"]))))
        if self.dist == "normal":
            low, high = p["low"], p["high"]
            if math.isinf(low) and math.isinf(high):
                return float(rng.normal(p["mean"], p["std"]))
            from scipy.stats import truncnorm

            a, b = (low - p["mean"]) / p["std"], (high - p["mean"]) / p["std"]
            return float(truncnorm.rvs(a, b, loc=p["mean"], scale=p["std"], random_state=rng))
        if self.dist == "choice":
            values = p["values"]
            if p["weights"] is None:
                index = int(rng.integers(len(values)))
            else:
                weights = np.asarray(p["weights"], dtype=float)
                index = int(rng.choice(len(values), p=weights / weights.sum()))
            return values[index]
        if self.dist == "seed":
            return int(rng.integers(0, 2**31 - 1))
        raise AssertionError(self.dist)  # grid values are assigned by run index, not sampled

    def probes(self) -> list[Any]:
        """A few values in the support, tried when the spec is validated."""
        p = self.params
        if self.dist in ("uniform", "log_uniform"):
            return [p["low"], p["high"]]
        if self.dist == "normal":
            low = p["low"] if math.isfinite(p["low"]) else p["mean"] - 3 * p["std"]
            high = p["high"] if math.isfinite(p["high"]) else p["mean"] + 3 * p["std"]
            return [low, min(max(p["mean"], low), high), high]
        if self.dist in ("choice", "grid"):
            return list(p["values"])[:_VALIDATION_PROBES]
        return [0]

    def to_dict(self) -> dict[str, Any]:
        out: dict[str, Any] = {"dist": self.dist}
        for k, v in self.params.items():
            if v is None or (isinstance(v, float) and math.isinf(v)):  # absent (normal's bounds: unbounded)
                continue
            out[k] = list(v) if isinstance(v, tuple) else v
        return out


_DIST_KEYS = {
    "uniform": ({"low", "high"}, set()),
    "log_uniform": ({"low", "high"}, set()),
    "normal": ({"mean", "std"}, {"low", "high"}),
    "choice": ({"values"}, {"weights"}),
    "grid": (set(), {"values", "start", "stop", "num"}),
    "seed": (set(), set()),
}


def parse_distribution(key: str, table: Any) -> Distribution:
    """Validate one ``[sample."KEY"]`` table; errors name ``sample.KEY.<param>``."""
    where = f"sample.{key}"
    if not isinstance(table, dict):
        raise ConfigError(f"`{where}`: expected a table with `dist = ...`, got {table!r}")
    dist = table.get("dist")
    if not isinstance(dist, str) or dist not in _DIST_KEYS:
        raise ConfigError(f"`{where}.dist`: expected one of {', '.join(sorted(_DIST_KEYS))}, got {dist!r}")
    required, optional = _DIST_KEYS[dist]
    for name in table:
        if name != "dist" and name not in required | optional:
            allowed = ", ".join(sorted(required | optional)) or "none"
            raise ConfigError(f"`{where}.{name}`: unknown key for dist = \"{dist}\" (allowed: {allowed})")
    for name in sorted(required):
        if name not in table:
            raise ConfigError(f"`{where}.{name}`: missing (dist = \"{dist}\" needs {', '.join(sorted(required))})")
    params: dict[str, Any] = {}
    if dist in ("uniform", "log_uniform"):
        low, high = finite(f"{where}.low", table["low"]), finite(f"{where}.high", table["high"])
        if not low < high:
            raise ConfigError(f"`{where}`: expected low < high, got low = {low:g}, high = {high:g}")
        if dist == "log_uniform" and low <= 0:
            raise ConfigError(f"`{where}.low`: a log-uniform distribution needs low > 0, got {low:g}")
        params = {"low": low, "high": high}
    elif dist == "normal":
        mean, std = finite(f"{where}.mean", table["mean"]), finite(f"{where}.std", table["std"])
        if std <= 0:
            raise ConfigError(f"`{where}.std`: expected a number > 0, got {std:g}")
        low = finite(f"{where}.low", table["low"]) if "low" in table else -math.inf
        high = finite(f"{where}.high", table["high"]) if "high" in table else math.inf
        if not low < high:
            raise ConfigError(f"`{where}`: expected low < high, got low = {low:g}, high = {high:g}")
        from scipy.stats import norm

        mass = norm.cdf((high - mean) / std) - norm.cdf((low - mean) / std)
        if not mass > _MIN_TRUNCATED_MASS:
            raise ConfigError(f"`{where}`: the bounds [{low:g}, {high:g}] hold no probability of "
                              f"normal(mean = {mean:g}, std = {std:g}); move them towards the mean")
        params = {"mean": mean, "std": std, "low": low, "high": high}
    elif dist in ("choice", "grid"):
        if dist == "grid" and "values" not in table:
            for name in ("start", "stop", "num"):
                if name not in table:
                    raise ConfigError(f"`{where}`: a grid needs `values = [...]` or `start`, `stop` and `num`")
            start, stop = finite(f"{where}.start", table["start"]), finite(f"{where}.stop", table["stop"])
            num = integer(f"{where}.num", table["num"], 1)
            if num > MAX_GRID_VALUES:
                raise ConfigError(f"`{where}.num`: expected an integer <= {MAX_GRID_VALUES} (grid points of one "
                                  f"key), got {num}")
            values: tuple[Any, ...] = tuple(float(v) for v in np.linspace(start, stop, num))
        else:
            if dist == "grid" and {"start", "stop", "num"} & set(table):
                raise ConfigError(f"`{where}`: give either `values` or `start`/`stop`/`num`, not both")
            raw = table["values"]
            if not isinstance(raw, list) or not raw:
                raise ConfigError(f"`{where}.values`: expected a non-empty list, got {elide(repr(raw))}")
            if len(raw) > MAX_GRID_VALUES:
                raise ConfigError(f"`{where}.values`: expected at most {MAX_GRID_VALUES} values, got {len(raw)}")
            kinds = {_value_kind(v) for v in raw}
            if None in kinds or len(kinds) > 1:
                raise ConfigError(f"`{where}.values`: expected numbers, strings or booleans of one kind, got {raw!r}")
            values = tuple(float(v) if isinstance(v, float) else v for v in raw)
            if any(isinstance(v, float) and not math.isfinite(v) for v in values):
                raise ConfigError(f"`{where}.values`: expected finite numbers, got {raw!r}")
        weights = None
        if dist == "choice" and "weights" in table:
            w = table["weights"]
            if not isinstance(w, list) or len(w) != len(values):
                raise ConfigError(f"`{where}.weights`: expected a list of {len(values)} numbers (one per value), "
                                  f"got {w!r}")
            w = [finite(f"{where}.weights", x) for x in w]
            if min(w) < 0 or sum(w) <= 0:
                raise ConfigError(f"`{where}.weights`: expected numbers >= 0 with a positive sum, got {w!r}")
            weights = tuple(w)
        params = {"values": values} if dist == "grid" else {"values": values, "weights": weights}
    return Distribution(dist, params)


def _value_kind(value: Any) -> str | None:
    if isinstance(value, bool):
        return "bool"
    if isinstance(value, (int, float)):
        return "number"
    if isinstance(value, str):
        return "str"
    return None


# ----------------------------------------------------------------------------- the spec
@dataclass(frozen=True)
class ControllerSpec:
    """One compared controller: a label, the law and gains that override the scenario's."""

    name: str
    law: str
    gains: Mapping[str, float] = field(default_factory=dict)

    def to_dict(self) -> dict[str, Any]:
        return {"name": self.name, "law": self.law, **dict(self.gains)}


@dataclass(frozen=True, eq=False)
class CampaignSpec:
    """A validated campaign: build it with :func:`load_spec` or :func:`spec_from_dict`."""

    name: str
    base: Mapping[str, Any]                   # the base scenario as plain data (TOML layout)
    base_source: str
    overrides: Mapping[str, Any]
    controllers: tuple[ControllerSpec, ...]
    runs: int
    seed: int
    chunk_size: int
    engine: str
    trajectory_dt: float
    samples: tuple[tuple[str, Distribution], ...]
    source_text: str | None = field(default=None, repr=False)   # the spec file as written

    # ---- derived
    @property
    def scenario_data(self) -> dict[str, Any]:
        """The base scenario with the overrides applied (plain data)."""
        data = copy.deepcopy(dict(self.base))
        _merge(data, self.overrides, "overrides")
        return data

    @property
    def grid_keys(self) -> tuple[str, ...]:
        return tuple(k for k, d in self.samples if d.dist == "grid")

    @property
    def grid_shape(self) -> tuple[int, ...]:
        return tuple(len(d.params["values"]) for _, d in self.samples if d.dist == "grid")

    @property
    def grid_points(self) -> int:
        return int(np.prod(self.grid_shape)) if self.grid_keys else 1

    @property
    def controller_names(self) -> tuple[str, ...]:
        return tuple(c.name for c in self.controllers)

    @property
    def n_chunks(self) -> int:
        return -(-self.runs // self.chunk_size)

    def chunk_runs(self, chunk: int) -> range:
        return range(chunk * self.chunk_size, min((chunk + 1) * self.chunk_size, self.runs))

    def with_runs(self, runs: int) -> "CampaignSpec":
        """The same campaign with ``runs`` runs."""
        check_size("runs", integer("runs", runs, 1), self.chunk_size)
        return dataclasses.replace(self, runs=runs)

    def to_dict(self) -> dict[str, Any]:
        """The normalised spec (what the hash covers, with ``base_source`` left out of it)."""
        return {
            "format": SPEC_FORMAT, "name": self.name, "base_source": self.base_source,
            "base": copy.deepcopy(dict(self.base)), "overrides": copy.deepcopy(dict(self.overrides)),
            "controllers": [c.to_dict() for c in self.controllers], "runs": self.runs, "seed": self.seed,
            "chunk_size": self.chunk_size, "engine": self.engine, "trajectory_dt": self.trajectory_dt,
            "sample": {k: d.to_dict() for k, d in self.samples},
        }

    @property
    def hash(self) -> str:
        """sha256 of the normalised spec; None-valued (absent optional) scenario entries are
        left out, so a package that adds an optional section keeps the hash of old stores."""
        data = _drop_none(self.to_dict())
        data.pop("base_source")
        text = json.dumps(data, sort_keys=True, allow_nan=True, separators=(",", ":"))
        return hashlib.sha256(text.encode()).hexdigest()


def check_size(field_name: str, runs: int, chunk_size: int) -> None:
    """Refuse, before any work, a campaign too large to schedule: more than MAX_RUNS runs
    or more than MAX_CHUNKS chunks (Dask tasks and Parquet files)."""
    if runs > MAX_RUNS:
        raise ConfigError(f"`{field_name}`: expected at most {MAX_RUNS} runs, got {runs}")
    chunks = -(-runs // chunk_size)
    if chunks > MAX_CHUNKS:
        raise ConfigError(f"`{field_name}`: {runs} runs in chunks of {chunk_size} make {chunks} chunks, expected "
                          f"at most {MAX_CHUNKS}; raise `campaign.chunk_size` to at least {-(-runs // MAX_CHUNKS)}")


def _drop_none(data: Any) -> Any:
    if isinstance(data, dict):
        return {k: _drop_none(v) for k, v in data.items() if v is not None}
    return data


_CAMPAIGN_KEYS = {"name", "base", "controllers", "runs", "seed", "chunk_size", "engine", "trajectory_dt", "repeats"}
_TOP_KEYS = {"campaign", "overrides", "sample"}


def load_spec(path: str | Path) -> CampaignSpec:
    """Read and validate a campaign spec file (errors are ConfigError naming the key)."""
    path = Path(path)
    text = read_input_text(path, "campaign spec")
    spec = spec_from_toml(text, base_dir=path.parent, source=str(path))
    return dataclasses.replace(spec, source_text=text)


def spec_from_toml(text: str, *, base_dir: str | Path = ".", source: str = "<string>") -> CampaignSpec:
    return spec_from_dict(parse_toml(text, source), base_dir=base_dir)


def _resolve_base(base: Any, base_dir: Path, field: str = "campaign.base") -> tuple[dict[str, Any], str]:
    """A spec's ``base``: an inlined scenario table, a preset name or a scenario file, as
    (scenario data, source); errors name ``field``."""
    from .scenarios import PRESETS, get_preset, load_scenario, scenario_to_dict

    if isinstance(base, dict):  # an inlined scenario (a store's normalised spec.toml)
        from .scenarios import scenario_from_dict

        try:
            scenario_from_dict(base)
        except InfeasibleInitialState:
            pass
        return copy.deepcopy(base), "<inline>"
    if not isinstance(base, str) or not base:
        raise ConfigError(f"`{field}`: expected a preset name ({', '.join(sorted(PRESETS))}) or a scenario "
                          f"file, got {base!r}")
    if base in PRESETS and not (base_dir / base).exists():
        return scenario_to_dict(get_preset(base)), base
    path = Path(base) if Path(base).is_absolute() else base_dir / base
    if not path.exists():
        raise ConfigError(f"`{field}`: {base!r} is neither a preset ({', '.join(sorted(PRESETS))}) "
                          f"nor an existing scenario file (looked for {path})")
    return scenario_to_dict(load_scenario(path)), str(path)


def spec_header(data: Mapping[str, Any], section: str, top_keys: Iterable[str], keys: Iterable[str], *,
                base_dir: str | Path, needs: str) -> tuple[dict[str, Any], dict[str, Any], str, str]:
    """The part every spec file (campaign, tune) shares: a table whose sections are
    ``top_keys``, a ``[section]`` with ``keys`` and a ``base`` scenario (a preset name, a
    scenario file or an inlined table) and an optional non-empty ``name``. Returns
    (section table, base scenario data, base source, name); ``needs`` completes the message
    of a missing section."""
    if not isinstance(data, Mapping):
        raise ConfigError(f"`{section} spec`: expected a table, got {type(data).__name__}")
    known_keys(data, top_keys, what="section")
    table = data.get(section)
    if not isinstance(table, dict):
        raise ConfigError(f"`{section}`: missing section (a spec needs `[{section}]` with {needs})")
    known_keys(table, keys, prefix=f"{section}.")
    if "base" not in table:
        raise ConfigError(f"`{section}.base`: missing (a preset name such as \"paper\" or a scenario file)")
    base, base_source = _resolve_base(table["base"], Path(base_dir), f"{section}.base")
    name = table.get("name", section)
    if not isinstance(name, str) or not name:
        raise ConfigError(f"`{section}.name`: expected a non-empty string, got {name!r}")
    return table, base, base_source, name


def spec_from_dict(data: Mapping[str, Any], *, base_dir: str | Path = ".") -> CampaignSpec:
    """Validate a parsed spec document (``base`` may be an inlined scenario table)."""
    camp, base, base_source, name = spec_header(data, "campaign", _TOP_KEYS, _CAMPAIGN_KEYS, base_dir=base_dir,
                                                needs="`base` and `controllers`")
    seed = integer("campaign.seed", camp.get("seed", DEFAULT_SEED), 0)
    chunk_size = integer("campaign.chunk_size", camp.get("chunk_size", DEFAULT_CHUNK_SIZE), 1)
    repeats = integer("campaign.repeats", camp.get("repeats", 1), 1)
    engine = camp.get("engine", "compiled")
    if engine not in ("compiled", "reference"):
        raise ConfigError(f"`campaign.engine`: expected \"compiled\" or \"reference\", got {engine!r}")
    traj = finite("campaign.trajectory_dt", camp.get("trajectory_dt", 0.0))
    if traj < 0:
        raise ConfigError(f"`campaign.trajectory_dt`: expected a number >= 0 (0: no trajectories), got {traj!r}")

    overrides = data.get("overrides", {})
    if not isinstance(overrides, dict):
        raise ConfigError(f"`overrides`: expected a table, got {overrides!r}")
    for key in _dotted_keys(overrides):
        _check_not_fixed(f"overrides.{key}", key)
    scenario_data = copy.deepcopy(base)
    _merge(scenario_data, overrides, "overrides")

    controllers = _parse_controllers(camp.get("controllers"), scenario_data)

    raw_samples = data.get("sample", {})
    if not isinstance(raw_samples, dict):
        raise ConfigError(f"`sample`: expected a table of `[sample.\"KEY\"]` tables, got {raw_samples!r}")
    samples: list[tuple[str, Distribution]] = []
    for key, table in _flatten_samples(raw_samples):
        _check_not_fixed(f"sample.{key}", key)
        leaf = _leaf(scenario_data, key)
        dist = parse_distribution(key, table)
        _check_leaf_type(key, leaf, dist)
        for ctrl in controllers:
            if key.startswith("controller.") and key.split(".", 1)[1] in ctrl.gains:
                raise ConfigError(f"`sample.{key}`: also set by controller {ctrl.name!r}; sample it or set it, "
                                  "not both")
        samples.append((key, dist))

    grid_points = math.prod(len(d.params["values"]) for _, d in samples if d.dist == "grid")
    if grid_points > MAX_RUNS:
        raise ConfigError(f"`sample`: the grid keys span {grid_points:.3g} points, expected at most {MAX_RUNS} "
                          "(runs of one campaign)")
    if "runs" in camp:
        runs = integer("campaign.runs", camp["runs"], 1)
        if "repeats" in camp:
            raise ConfigError("`campaign.repeats`: give `runs` or `repeats` (runs = grid points x repeats), not both")
    elif any(d.dist == "grid" for _, d in samples):
        runs = grid_points * repeats
    else:
        raise ConfigError("`campaign.runs`: missing (the number of sampled runs)")

    check_size("campaign.runs", runs, chunk_size)
    spec = CampaignSpec(name=name, base=base, base_source=base_source, overrides=overrides,
                        controllers=controllers, runs=runs, seed=seed, chunk_size=chunk_size, engine=engine,
                        trajectory_dt=float(traj), samples=tuple(samples))
    _probe(spec)
    return spec


def _parse_controllers(raw: Any, scenario_data: dict[str, Any]) -> tuple[ControllerSpec, ...]:
    if not isinstance(raw, list) or not raw:
        raise ConfigError(f"`campaign.controllers`: expected a non-empty list of law names "
                          f"({', '.join(sorted(LAWS))}) or tables with `name`, `law` and gains, got {raw!r}")
    gains_allowed = {k for k in scenario_data.get("controller", {}) if k != "law"}
    out: list[ControllerSpec] = []
    for i, item in enumerate(raw):
        where = f"campaign.controllers[{i}]"
        if isinstance(item, str):
            item = {"name": item.rpartition(":")[2], "law": item}  # a user law's label: its function name
        if not isinstance(item, dict):
            raise ConfigError(f"`{where}`: expected a law name or a table, got {item!r}")
        law = item.get("law", item.get("name"))
        if not isinstance(law, str) or not (law in LAWS or is_user_law(law)):
            raise ConfigError(f"`{where}.law`: expected one of {', '.join(sorted(LAWS))} or a user law "
                              f"\"package.module:function\", got {law!r}")
        label = item.get("name", law.rpartition(":")[2])
        if not isinstance(label, str) or not label or not re.fullmatch(r"[A-Za-z0-9_.+-]+", label):
            raise ConfigError(f"`{where}.name`: expected a label of letters, digits and _.+-, got {label!r}")
        gains = {}
        for key, value in item.items():
            if key in ("name", "law"):
                continue
            if key == "gains":  # a user law's own gains (checked when the runs' scenarios are built)
                gains[key] = value
                continue
            if key not in gains_allowed:
                raise ConfigError(f"`{where}.{key}`: unknown key (expected name, law or one of "
                                  f"{', '.join(sorted(gains_allowed))})")
            gains[key] = finite(f"{where}.{key}", value)
        if label in {c.name for c in out}:
            raise ConfigError(f"`{where}.name`: {label!r} appears twice; give each controller its own name")
        out.append(ControllerSpec(label, law, gains))
    return tuple(out)


# scenario keys each run sets itself: a sampled or overridden value would be ignored
_FIXED_KEYS = {
    "controller.law": "each run's law is chosen in `campaign.controllers` (e.g. controllers = "
                      "[\"mixed_gain\", \"variable_gain\"])",
    "name": "each run is named <campaign name>-run<i>-<controller>; set `campaign.name`",
}


def _check_not_fixed(where: str, key: str) -> None:
    if key in _FIXED_KEYS:
        raise ConfigError(f"`{where}`: cannot be sampled or overridden: {_FIXED_KEYS[key]}")


def _dotted_keys(table: Mapping[str, Any], prefix: str = "") -> Iterable[str]:
    """Every key an overrides table sets, dotted (``controller.law`` for both ``"controller.law" = ...``
    and ``controller = { law = ... }``)."""
    for key, value in table.items():
        yield prefix + key
        if isinstance(value, dict):
            yield from _dotted_keys(value, f"{prefix}{key}.")


def _flatten_samples(table: Mapping[str, Any], prefix: str = "") -> Iterable[tuple[str, Any]]:
    for key, value in table.items():
        full = f"{prefix}{key}"
        if isinstance(value, dict) and "dist" not in value:
            if not value:
                raise ConfigError(f"`sample.{full}`: empty table (expected `dist = ...`)")
            yield from _flatten_samples(value, full + ".")
        else:
            yield full, value


def _leaf(data: Mapping[str, Any], key: str) -> Any:
    node: Any = data
    parts = key.split(".")
    for depth, part in enumerate(parts):
        if not isinstance(node, dict) or part not in node:
            where = ".".join(parts[:depth]) or "the scenario"
            options = ", ".join(sorted(node)) if isinstance(node, dict) else "none (a value, not a section)"
            raise ConfigError(f"`sample.{key}`: the scenario has no key `{key}` (`{where}` has: {options})")
        node = node[part]
    if isinstance(node, dict):
        raise ConfigError(f"`sample.{key}`: `{key}` is a section, not a value; sample one of its keys "
                          f"({', '.join(sorted(node))})")
    return node


def _check_leaf_type(key: str, leaf: Any, dist: Distribution) -> None:
    if dist.dist == "seed":
        if isinstance(leaf, bool) or not isinstance(leaf, int):
            raise ConfigError(f"`sample.{key}`: dist = \"seed\" needs an integer key, `{key}` is {leaf!r}")
        return
    if isinstance(leaf, bool) or isinstance(leaf, str):
        if dist.dist not in ("choice", "grid") or any(type(v) is not type(leaf) for v in dist.params["values"]):
            raise ConfigError(f"`sample.{key}`: `{key}` is a {type(leaf).__name__} ({leaf!r}); use dist = "
                              "\"choice\" or \"grid\" with values of that type")
        return
    if isinstance(leaf, int):
        if dist.dist not in ("choice", "grid") or any(isinstance(v, bool) or not isinstance(v, int)
                                                       for v in dist.params["values"]):
            raise ConfigError(f"`sample.{key}`: `{key}` is an integer; use dist = \"choice\" or \"grid\" with "
                              "integer values (or \"seed\")")
        return
    if dist.dist in ("choice", "grid") and any(_value_kind(v) != "number" for v in dist.params["values"]):
        raise ConfigError(f"`sample.{key}`: `{key}` is a number; the values must be numbers")


def _merge(target: dict[str, Any], changes: Mapping[str, Any], where: str) -> None:
    """Deep-merge ``changes`` (dotted keys allowed) into ``target``; a table with ``kind``
    replaces the section, since its kind decides its keys."""
    for key, value in changes.items():
        parts = key.split(".")
        node = target
        for depth, part in enumerate(parts[:-1]):
            if not isinstance(node.get(part), dict):
                raise ConfigError(f"`{where}.{key}`: the scenario has no section `{'.'.join(parts[:depth + 1])}`")
            node = node[part]
        last = parts[-1]
        if last not in node:
            raise ConfigError(f"`{where}.{key}`: the scenario has no key `{key}` (this section has: "
                              f"{', '.join(sorted(node))})")
        if isinstance(value, dict) and "kind" not in value and node[last] is not None:
            # (an absent optional section, None, is set wholesale from the table)
            if not isinstance(node[last], dict):
                raise ConfigError(f"`{where}.{key}`: `{key}` is a value, not a section")
            _merge(node[last], value, f"{where}.{key}")
        else:
            node[last] = copy.deepcopy(value)


def _set(data: dict[str, Any], key: str, value: Any) -> None:
    node = data
    parts = key.split(".")
    for part in parts[:-1]:
        node = node[part]
    node[parts[-1]] = value


def _probe(spec: CampaignSpec) -> None:
    """Reject a spec whose base or whose sampled values cannot make a valid scenario."""
    from .scenarios import scenario_from_dict

    base = spec.scenario_data
    try:
        scenario_from_dict(_with_controller(base, spec.controllers[0]))
    except InfeasibleInitialState:
        pass  # the sampled initial states may well be feasible
    except ConfigError as exc:
        raise ConfigError(f"`overrides`: the base scenario with the overrides is invalid: {exc}") from None
    for ctrl in spec.controllers[1:]:
        try:
            scenario_from_dict(_with_controller(base, ctrl))
        except InfeasibleInitialState:
            pass
        except ConfigError as exc:
            raise ConfigError(f"`campaign.controllers`: {ctrl.name!r} makes an invalid scenario: {exc}") from None
    for key, dist in spec.samples:
        for value in dist.probes():
            data = copy.deepcopy(base)
            _set(data, key, _coerce(_leaf(base, key), value))
            try:
                scenario_from_dict(_with_controller(data, spec.controllers[0]))
            except InfeasibleInitialState:
                pass
            except ConfigError as exc:
                raise ConfigError(f"`sample.{key}`: the value {value!r} (in the distribution's support) makes an "
                                  f"invalid scenario: {exc}") from None


def _coerce(leaf: Any, value: Any) -> Any:
    if isinstance(leaf, float) and not isinstance(value, bool) and isinstance(value, (int, float)):
        return float(value)
    return value


def _with_controller(data: dict[str, Any], ctrl: ControllerSpec) -> dict[str, Any]:
    data = copy.deepcopy(data)
    base = dict(data["controller"])
    if base.get("law") != ctrl.law:
        base.pop("gains", None)  # a user law's gains belong to that law only
    data["controller"] = {**base, "law": ctrl.law, **dict(ctrl.gains)}
    return data


# ----------------------------------------------------------------------------- sampling
def run_seed_sequence(seed: int, run: int, key: str) -> np.random.SeedSequence:
    """The seed sequence of ``key`` in run ``run``: independent of order, worker and other keys."""
    return np.random.SeedSequence(entropy=seed, spawn_key=(run, zlib.crc32(key.encode())))


def grid_index(spec: CampaignSpec, run: int) -> tuple[int, ...]:
    """Run ``run``'s position in the grid (first grid key slowest); () without a grid."""
    if not spec.grid_keys:
        return ()
    return tuple(int(i) for i in np.unravel_index(run % spec.grid_points, spec.grid_shape))


def sample_run(spec: CampaignSpec, run: int) -> dict[str, Any]:
    """The sampled values of run ``run``, by scenario key, in spec order."""
    if not 0 <= run < spec.runs:
        raise ConfigError(f"`run`: expected a run index in [0, {spec.runs - 1}], got {run}")
    position = iter(grid_index(spec, run))
    base = spec.scenario_data
    values: dict[str, Any] = {}
    for key, dist in spec.samples:
        if dist.dist == "grid":
            value = dist.params["values"][next(position)]
        else:
            value = dist.sample(np.random.default_rng(run_seed_sequence(spec.seed, run, key)))
        values[key] = _coerce(_leaf(base, key), value)
    return values


def run_scenario_data(spec: CampaignSpec, values: Mapping[str, Any], controller: str) -> dict[str, Any]:
    """The scenario (plain data) of one run and controller."""
    ctrl = {c.name: c for c in spec.controllers}.get(controller)
    if ctrl is None:
        raise ConfigError(f"`controller`: expected one of {', '.join(spec.controller_names)}, got {controller!r}")
    data = spec.scenario_data
    for key, value in values.items():
        _set(data, key, value)
    return _with_controller(data, ctrl)


def run_scenario(spec: CampaignSpec, run: int, controller: str):
    """The validated :class:`~wmr_ftc.scenario.Scenario` of one stored run (raises
    ConfigError / InfeasibleInitialState as the campaign recorded)."""
    from .scenarios import scenario_from_dict

    return scenario_from_dict(_run_data(spec, run, sample_run(spec, run), controller))


# ----------------------------------------------------------------------------- execution (worker side)
def _simulate_sub_batch(scenarios: Sequence[Any], engine: str, summary: bool = False) -> list[Any]:
    """Results (with ``summary``: summaries with the whole-run window, see
    :func:`wmr_ftc.simulate_batch`) in input order through the batch API (in-process: the
    campaign's parallelism is Dask's). Should the batch raise, its runs are re-run one by one
    (in full) and each exception becomes that run's entry: a crashed run is data, never a
    crashed campaign."""
    from .batch import simulate_batch
    from .simulate import simulate

    try:
        return list(simulate_batch(scenarios, engine=engine, workers=1, summary=summary, whole_run=summary))
    except Exception:  # noqa: BLE001 - find the run(s) that raised
        out: list[Any] = []
        for scn in scenarios:
            try:
                out.append(simulate(scn, engine=engine))
            except Exception as exc:  # noqa: BLE001
                out.append(exc)
        return out


def flatten_summary(summary: Mapping[str, Any]) -> dict[str, Any]:
    """metrics.summarize's nested dict as flat columns: windows become ``w{j}_...``,
    per-wheel pairs ``..._right`` / ``..._left``."""
    out: dict[str, Any] = {}

    def put(name: str, value: Any) -> None:
        if isinstance(value, (list, tuple)) and len(value) == 2:
            out[f"{name}_right"], out[f"{name}_left"] = value
        else:
            out[name] = value

    for key, value in summary.items():
        if key == "windows":
            for j, window in enumerate(value):
                for wkey, wvalue in window.items():
                    put(f"w{j}_{wkey}", wvalue)
        else:
            put(key, value)
    return out


def _combined(result: Any) -> dict[str, Any]:
    """Whole-run metrics over both wheels: the quantities the paired comparison uses."""
    from .metrics import window_metrics

    if len(result.t) < 2:
        return {}
    return _combined_window(window_metrics(result, 0.0, float(result.t[-1]), closed=True))


def _combined_window(w: Mapping[str, Any]) -> dict[str, Any]:
    """:func:`_combined` from the whole run's window metrics (``{}`` without two samples)."""
    if w["u_peak"][0] is None:
        return {}
    out = {}
    for key in ("u_peak", "tau_peak", "u_rms", "u_tv_per_s", "u_energy"):
        out[f"all_{key}_right"], out[f"all_{key}_left"] = w[key]
    out["u_peak"] = max(w["u_peak"])
    out["tau_peak"] = max(w["tau_peak"])
    out["u_rms"] = math.sqrt((w["u_rms"][0] ** 2 + w["u_rms"][1] ** 2) / 2.0)
    out["u_tv_per_s"] = w["u_tv_per_s"][0] + w["u_tv_per_s"][1]
    out["u_energy"] = w["u_energy"][0] + w["u_energy"][1]
    return out


def result_row(result: Any) -> dict[str, Any]:
    """Every metric of one result as flat columns (the store's metric columns), including
    :func:`wmr_ftc.metrics.envelope_margin` (``envelope_margin``) and ``held``; a summary
    of :func:`wmr_ftc.simulate_batch` (``summary=True, whole_run=True``) gives the same row."""
    if isinstance(result, Mapping):
        summary = dict(result)
        whole = summary.pop("whole_run")
        row = flatten_summary(summary)
        row.update(_combined_window(whole))
    else:
        from .metrics import summarize

        row = flatten_summary(summarize(result))
        row.update(_combined(result))
    row["held"] = row["status"] == "success"
    return row


def _not_simulated(row: dict[str, Any], status: str, message: str) -> dict[str, Any]:
    """A row of a run that has no result (infeasible, invalid, the engine raised)."""
    row.update(status=status, message=message, envelope_margin=None, held=False)
    return row


@dataclass
class ChunkResult:
    chunk: int
    table: Any            # pyarrow.Table, one row per (run, controller)
    trajectories: Any     # pyarrow.Table or None
    wall_s: float


def _run_data(spec: CampaignSpec, run: int, values: Mapping[str, Any], controller: str) -> dict[str, Any]:
    data = run_scenario_data(spec, values, controller)
    data["name"] = f"{spec.name}-run{run}-{controller}"
    return data


def _scenario_or_row(data: dict[str, Any], row: dict[str, Any]) -> Any:
    """The validated scenario (``row["status"] = None``: to be simulated), or None with
    ``row`` marked infeasible or invalid."""
    from .scenarios import scenario_from_dict

    try:
        scenario = scenario_from_dict(data)
    except InfeasibleInitialState as exc:
        _not_simulated(row, STATUS_INFEASIBLE, str(exc))
        return None
    except ConfigError as exc:
        _not_simulated(row, STATUS_INVALID, str(exc))
        return None
    row["status"] = None
    return scenario


def _error_message(exc: BaseException) -> str:
    return f"{type(exc).__name__}: {exc}"


def run_chunk(spec: CampaignSpec, chunk: int) -> ChunkResult:
    """Simulate every (run, controller) of one chunk and return its rows (never raises for
    a run: infeasible, invalid and failed runs are rows with their status)."""
    import pyarrow as pa

    started = time.perf_counter()
    cases: list[dict[str, Any]] = []
    scenarios: list[Any] = []
    for run in spec.chunk_runs(chunk):
        values = sample_run(spec, run)
        point = grid_index(spec, run)
        for ctrl in spec.controllers:
            row: dict[str, Any] = {"run": run, "controller": ctrl.name, "law": ctrl.law, "chunk": chunk,
                                   "grid_point": run % spec.grid_points if point else -1}
            row.update({f"sample.{k}": v for k, v in values.items()})
            scenario = _scenario_or_row(_run_data(spec, run, values, ctrl.name), row)
            if scenario is not None:
                scenarios.append(scenario)
            cases.append(row)
    traj_rows: list[dict[str, Any]] = []
    to_run = [row for row in cases if row["status"] is None]   # in the order of `scenarios`
    # sub-batches: a full result holds every signal at 1 ms; summarise and drop it soon
    # without trajectories, the summary path: the metrics accumulated inside the integrator
    summary = spec.trajectory_dt <= 0
    for start in range(0, len(scenarios), SUB_BATCH):
        batch = _simulate_sub_batch(scenarios[start:start + SUB_BATCH], spec.engine, summary)
        for scn_row, result in zip(to_run[start:start + SUB_BATCH], batch, strict=True):
            if isinstance(result, Exception):
                _not_simulated(scn_row, STATUS_ERROR, _error_message(result))
                continue
            scn_row.update(result_row(result))
            if spec.trajectory_dt > 0 and len(result.t):
                traj_rows.append(_trajectory(result, scn_row["run"], scn_row["controller"], spec.trajectory_dt))
    table = _table(cases)
    traj = None
    if traj_rows:
        traj = pa.concat_tables([pa.table(t) for t in traj_rows])
    return ChunkResult(chunk, table, traj, time.perf_counter() - started)


def _trajectory(result: Any, run: int, controller: str, dt: float) -> dict[str, Any]:
    t = result.t
    step = max(1, int(round(dt / result.scenario.solver.output_dt)))
    idx = np.arange(0, len(t), step)
    if idx[-1] != len(t) - 1:
        idx = np.append(idx, len(t) - 1)
    out: dict[str, Any] = {"run": np.full(len(idx), run, dtype=np.int64),
                           "controller": [controller] * len(idx), "t": t[idx]}
    for name in TRAJECTORY_SIGNALS:
        out[name] = result[name][idx]
    return out


_STRING_COLUMNS = {"controller", "law", "status", "message", "violated_constraint", "direction", "engine"}


def _table(rows: list[dict[str, Any]]) -> Any:
    import pyarrow as pa

    names: list[str] = []
    for row in rows:
        for key in row:
            if key not in names:
                names.append(key)
    columns = {}
    for name in names:
        values = [row.get(name) for row in rows]
        if name in _STRING_COLUMNS:
            columns[name] = pa.array(values, type=pa.string())
        elif all(v is None for v in values):
            columns[name] = pa.array(values, type=pa.float64())
        else:
            columns[name] = pa.array(values)
    return pa.table(columns)


# ----------------------------------------------------------------------------- the store
def _now() -> str:
    return _dt.datetime.now(_dt.timezone.utc).isoformat(timespec="seconds")


def _atomic_write(path: Path, write: Callable[[Path], Any]) -> None:
    """``write(tmp)`` a temporary file beside ``path`` (named after this process's pid),
    fsync it and rename it over ``path``: readers see the old file or the new one."""
    tmp = path.with_name(f".{path.name}{_TMP_MARK}{os.getpid()}")
    try:
        write(tmp)
        fd = os.open(tmp, os.O_RDONLY)
        try:
            os.fsync(fd)
        finally:
            os.close(fd)
        os.replace(tmp, path)
    finally:
        tmp.unlink(missing_ok=True)


def chunk_name(chunk: int) -> str:
    return f"chunk-{chunk:06d}.parquet"


def _sha256(path: Path) -> str:
    digest = hashlib.sha256()
    with open(path, "rb") as fh:
        for block in iter(lambda: fh.read(1 << 20), b""):
            digest.update(block)
    return digest.hexdigest()


def _content_hash(table: Any) -> str:
    """sha256 of the table's values and schema (its Arrow IPC stream, metadata left out):
    stored in the chunk's own metadata, so that a chunk proves its contents even without
    the manifest (the Parquet page checksums do not cover the footer)."""
    import pyarrow as pa

    table = table.replace_schema_metadata(None).combine_chunks()
    sink = pa.BufferOutputStream()
    with pa.ipc.new_stream(sink, table.schema) as writer:
        writer.write_table(table)
    return hashlib.sha256(sink.getvalue().to_pybytes()).hexdigest()


def _write_parquet(path: Path, table: Any) -> dict[str, Any]:
    """Write ``table`` through :func:`_atomic_write` with Parquet page checksums (CRC32 of
    every page, verified on read); returns the file's record for the manifest (sha256 of
    the bytes, size, rows)."""
    import pyarrow.parquet as pq

    record: dict[str, Any] = {}
    meta = {**(table.schema.metadata or {}), CONTENT_KEY: _content_hash(table).encode()}
    table = table.replace_schema_metadata(meta)

    def write(tmp: Path) -> None:
        pq.write_table(table, tmp, write_page_checksum=True)
        record.update({CHECKSUM: _sha256(tmp), "bytes": tmp.stat().st_size, "rows": table.num_rows})

    _atomic_write(path, write)
    return record


def write_chunk(out: Path, result: ChunkResult) -> dict[str, Any]:
    """Commit one chunk: trajectories first, the runs file last (its presence marks the
    chunk done); each through :func:`_atomic_write`, with page checksums. Returns the
    chunk's manifest record (``{"runs": {sha256, bytes, rows}, "trajectories": ...}``)."""
    record: dict[str, Any] = {}
    if result.trajectories is not None:
        (out / TRAJ_DIR).mkdir(exist_ok=True)
        record[TRAJ_DIR] = _write_parquet(out / TRAJ_DIR / chunk_name(result.chunk), result.trajectories)
    record[RUNS_DIR] = _write_parquet(out / RUNS_DIR / chunk_name(result.chunk), result.table)
    return record


class ManifestUnreadable(ConfigError):
    """``manifest.json`` is missing or is not a manifest (``wmr-ftc campaign repair`` rebuilds it)."""


def read_manifest(out: str | Path) -> dict[str, Any]:
    """The store's manifest; :class:`ManifestUnreadable` when it is missing or is not a
    JSON object with a ``spec_hash`` (the message says how to rebuild it)."""
    path = Path(out) / MANIFEST
    repair = f"rebuild it with `wmr-ftc campaign repair {_quote(out)}`"
    try:
        raw = path.read_bytes()
    except FileNotFoundError:
        raise ManifestUnreadable(f"`{elide(str(out))}`: not a campaign directory (no {MANIFEST}; run `wmr-ftc "
                                 f"campaign run` first, or {repair} from spec.toml and the chunks)") from None
    except OSError as exc:
        raise ManifestUnreadable(f"`{elide(str(path))}`: unreadable manifest ({exc.__class__.__name__}: "
                                 f"{exc.strerror}); {repair}") from None
    try:
        manifest = json.loads(raw.decode("utf-8"))
    except (UnicodeDecodeError, json.JSONDecodeError, RecursionError) as exc:
        raise ManifestUnreadable(f"`{elide(str(path))}`: unreadable manifest ({exc.__class__.__name__}: "
                                 f"{elide(str(exc), 100)}); {repair}") from None
    problem = _manifest_problem(manifest)
    if problem is None and "checksum" in manifest:
        recorded = manifest.pop("checksum")
        if recorded != _manifest_checksum(manifest):
            problem = f"its checksum {str(recorded)[:12]} does not match its content {_manifest_checksum(manifest)[:12]}"
    if problem:
        raise ManifestUnreadable(f"`{elide(str(path))}`: unreadable manifest ({problem}); {repair}")
    return manifest


def _manifest_checksum(manifest: Mapping[str, Any]) -> str:
    """sha256 of the manifest as written (strict JSON, keys sorted), its checksum left out."""
    from ._io import _finite

    data = {k: v for k, v in manifest.items() if k != "checksum"}
    text = json.dumps(_finite(data), sort_keys=True, separators=(",", ":"), allow_nan=False)
    return hashlib.sha256(text.encode()).hexdigest()


def _manifest_problem(manifest: Any) -> str | None:
    if not isinstance(manifest, dict):
        return f"expected a JSON object, got {type(manifest).__name__} {elide(repr(manifest), 40)}"
    if not isinstance(manifest.get("spec_hash"), str):
        return "no `spec_hash`"
    for key, kind in (("sessions", list), ("chunks", dict), ("quarantined", list)):
        if key in manifest and not isinstance(manifest[key], kind):
            return f"`{key}`: expected a JSON {'array' if kind is list else 'object'}"
    if not all(isinstance(v, dict) for v in manifest.get("sessions", [])):
        return "`sessions`: expected objects"
    return None


def _write_manifest(out: Path, manifest: dict[str, Any]) -> None:
    """Atomically, with the sha256 of its content (``checksum``: a damaged manifest is
    detected, moved aside and rebuilt)."""
    data = {k: v for k, v in manifest.items() if k != "checksum"}
    data["checksum"] = _manifest_checksum(data)
    _atomic_write(out / MANIFEST, lambda tmp: write_json(tmp, data))


def _quote(path: Any) -> str:
    import shlex

    return shlex.quote(str(path))


def resume_command(out: str | Path, *, workers: int | None = None, scheduler: str | None = None) -> str:
    """The command that resumes the campaign stored in ``out`` (its ``spec.toml`` on it)."""
    out = Path(out)
    cmd = f"wmr-ftc campaign run {_quote(out / SPEC_COPY)} --out {_quote(out)}"
    if scheduler is not None:
        cmd += f" --scheduler {_quote(scheduler)}"
    elif workers is not None:
        cmd += f" --workers {workers}"
    return cmd


def stored_spec(out: str | Path) -> CampaignSpec:
    """The spec a store was written with (its normalised ``spec.toml``)."""
    out = Path(out)
    manifest = read_manifest(out)
    path = out / SPEC_COPY
    text = read_input_text(path, "stored spec")
    spec = spec_from_toml(text, base_dir=out, source=str(path))
    return dataclasses.replace(spec, base_source=manifest.get("base_source", spec.base_source), source_text=text)


def spec_document(spec: CampaignSpec) -> dict[str, Any]:
    """The normalised spec as a spec document (base scenario inlined, ``runs`` the value
    run): loading it gives a spec with the same hash."""
    camp = {"name": spec.name, "base": _drop_none(copy.deepcopy(dict(spec.base))),
            "controllers": [c.to_dict() for c in spec.controllers], "runs": spec.runs, "seed": spec.seed,
            "chunk_size": spec.chunk_size, "engine": spec.engine, "trajectory_dt": spec.trajectory_dt}
    return {"campaign": camp, "overrides": _drop_none(copy.deepcopy(dict(spec.overrides))),
            "sample": {k: d.to_dict() for k, d in spec.samples}}


def spec_toml(spec: CampaignSpec) -> str:
    """:func:`spec_document` as TOML, with a header saying what it is (``DIR/spec.toml``)."""
    import tomli_w

    from .results import package_version

    header = (f"# The normalised spec of campaign {spec.name!r} (written by wmr-ftc {package_version()}):\n"
              f"# the base scenario ({spec.base_source}) inlined and runs = {spec.runs}.\n"
              "# Running it again with this directory as the output resumes the campaign.\n\n")
    return header + tomli_w.dumps(spec_document(spec))


def done_chunks(out: str | Path, spec: CampaignSpec) -> set[int]:
    """Chunks completely in the store whose files verify (:func:`check_store`, against the
    manifest's checksums when the manifest is readable)."""
    try:
        manifest = read_manifest(out)
    except ConfigError:
        manifest = {}
    return set(check_store(out, spec, manifest).good)


@dataclass
class StoreCheck:
    """What :func:`check_store` found: ``good`` chunk -> its manifest record (``adopted``:
    chunks that verified but had no record, e.g. after a kill between the chunk's rename
    and the manifest's update, or a rebuilt manifest), ``bad`` (path, reason) of every
    file that failed verification or does not belong to the campaign."""

    good: dict[int, dict[str, Any]]
    adopted: list[int]
    bad: list[tuple[Path, str]]


def check_store(out: str | Path, spec: CampaignSpec, manifest: Mapping[str, Any], *,
                deep: bool = False) -> StoreCheck:
    """Verify every chunk file of ``out`` against ``spec`` and the manifest's records.

    A chunk with a recorded sha256 verifies when its bytes have that checksum (``deep``:
    its Parquet pages are read and checked too); a chunk without a record is read in full
    with page-checksum verification and must hold exactly the (run, controller) rows of
    its index with this campaign's sampled values (then it is adopted). A chunk index
    beyond the campaign, or a file of another campaign, is bad. Never modifies the store."""
    out = Path(out)
    records = manifest.get("chunks", {}) if isinstance(manifest.get("chunks"), dict) else {}
    good: dict[int, dict[str, Any]] = {}
    adopted: list[int] = []
    bad: list[tuple[Path, str]] = []
    runs_dir = out / RUNS_DIR
    files = sorted(p for p in runs_dir.iterdir() if CHUNK_RE.match(p.name)) if runs_dir.is_dir() else []
    for path in files:
        chunk = int(CHUNK_RE.match(path.name).group(1))
        if chunk >= spec.n_chunks:
            bad.append((path, f"chunk {chunk} is beyond this campaign's {spec.n_chunks} chunks (a foreign file)"))
            continue
        record = records.get(str(chunk))
        record = record if isinstance(record, dict) else None
        problem = None
        if record is not None and isinstance(record.get(RUNS_DIR), dict):
            problem = _checksum_problem(path, record[RUNS_DIR])
            if problem is None and deep:
                problem = _content_problem(path, spec, chunk, samples=False)
        else:
            record = None
            problem = _content_problem(path, spec, chunk, samples=True)
        traj = out / TRAJ_DIR / path.name
        if problem is None and traj.exists():
            traj_record = (record or {}).get(TRAJ_DIR)
            problem = (_checksum_problem(traj, traj_record) if isinstance(traj_record, dict)
                       else _readable_problem(traj))
            if problem is not None:
                problem = f"its trajectories file {TRAJ_DIR}/{traj.name}: {problem}"
        if problem is not None:
            bad.append((path, problem))
            continue
        if record is None:
            record = {RUNS_DIR: _file_record(path)}
            if traj.exists():
                record[TRAJ_DIR] = _file_record(traj)
            adopted.append(chunk)
        good[chunk] = record
    return StoreCheck(good, adopted, bad)


def _file_record(path: Path) -> dict[str, Any]:
    import pyarrow.parquet as pq

    return {CHECKSUM: _sha256(path), "bytes": path.stat().st_size, "rows": pq.read_metadata(path).num_rows}


def _checksum_problem(path: Path, record: Mapping[str, Any]) -> str | None:
    try:
        actual = _sha256(path)
    except OSError as exc:
        return f"unreadable ({exc.__class__.__name__}: {exc.strerror})"
    if actual != record.get(CHECKSUM):
        return f"{CHECKSUM} {actual[:12]} differs from the manifest's {str(record.get(CHECKSUM))[:12]}"
    return None


def _read_verified(path: Path, columns: Sequence[str] | None = None) -> Any:
    """The Parquet file with every page's checksum verified and, when all columns are
    read, its content hash (:func:`_content_hash`) checked; raises on any damage."""
    import pyarrow.parquet as pq

    table = pq.read_table(path, columns=list(columns) if columns else None, page_checksum_verification=True)
    stored = (table.schema.metadata or {}).get(CONTENT_KEY)
    if not columns and stored is not None and stored.decode(errors="replace") != _content_hash(table):
        raise ValueError(f"content sha256 {_content_hash(table)[:12]} differs from the one stored in the file "
                         f"({stored[:12].decode(errors='replace')})")
    return table


def _readable_problem(path: Path) -> str | None:
    try:
        _read_verified(path)
    except Exception as exc:  # noqa: BLE001 - any failure to read is damage
        return f"unreadable Parquet ({exc.__class__.__name__}: {elide(str(exc), 100)})"
    return None


def _content_problem(path: Path, spec: CampaignSpec, chunk: int, *, samples: bool) -> str | None:
    """Why the runs file ``path`` is not chunk ``chunk`` of ``spec`` (None: it is)."""
    try:
        return _content_problem_of(path, spec, chunk, samples=samples)
    except Exception as exc:  # noqa: BLE001 - damage can break the reading at any point
        return f"unreadable ({exc.__class__.__name__}: {elide(str(exc), 100)})"


def _content_problem_of(path: Path, spec: CampaignSpec, chunk: int, *, samples: bool) -> str | None:
    try:
        table = _read_verified(path)
    except Exception as exc:  # noqa: BLE001 - any failure to read is damage
        return f"unreadable Parquet ({exc.__class__.__name__}: {elide(str(exc), 100)})"
    for column in ("run", "controller"):
        if column not in table.column_names:
            return f"no `{column}` column (not a campaign chunk)"
    try:
        keys = list(zip(table["run"].to_pylist(), table["controller"].to_pylist()))
    except Exception:  # noqa: BLE001
        return "unreadable `run`/`controller` columns"
    expected = [(r, c) for r in spec.chunk_runs(chunk) for c in spec.controller_names]
    if sorted(keys, key=repr) != sorted(expected, key=repr):
        runs = sorted({k[0] for k in keys if isinstance(k[0], int)})
        return (f"holds {len(keys)} rows of runs {runs[:3]}{'…' if len(runs) > 3 else ''}, expected the "
                f"{len(expected)} rows of runs {spec.chunk_runs(chunk).start}..{spec.chunk_runs(chunk).stop - 1} "
                f"x {', '.join(spec.controller_names)} (a chunk of another campaign or another index)")
    if samples and spec.samples:
        stored = table.to_pylist()
        for row in stored:
            values = sample_run(spec, row["run"])
            for key, value in values.items():
                got = row.get(f"sample.{key}")
                if not (got == value or (isinstance(got, float) and isinstance(value, float)
                                         and math.isnan(got) and math.isnan(value))):
                    return (f"run {row['run']} has `sample.{key}` = {elide(repr(got), 40)}, this campaign samples "
                            f"{elide(repr(value), 40)} (a chunk of another campaign)")
    return None


def quarantine(out: str | Path, bad: Sequence[tuple[Path, str]], manifest: dict[str, Any]) -> list[dict[str, str]]:
    """Move each bad chunk (and its trajectories file) to ``out/quarantine/<time>-<pid>/``,
    never deleting anything, and record it in ``manifest["quarantined"]`` (the caller
    writes the manifest). Returns the records."""
    out = Path(out)
    if not bad:
        return []
    stamp = _dt.datetime.now(_dt.timezone.utc).strftime("%Y%m%dT%H%M%SZ")
    target = out / QUARANTINE_DIR / f"{stamp}-{os.getpid()}"
    moved = []
    for path, reason in bad:
        for source in (path, out / TRAJ_DIR / path.name):
            if not source.exists() or (source != path and path.parent.name != RUNS_DIR):
                continue
            dest = target / source.relative_to(out)
            dest.parent.mkdir(parents=True, exist_ok=True)
            os.replace(source, dest)
            moved.append({"file": str(source.relative_to(out)), "moved_to": str(dest.relative_to(out)),
                          "reason": reason, "time": _now()})
        match = CHUNK_RE.match(path.name)
        if match:
            manifest.get("chunks", {}).pop(str(int(match.group(1))), None)
    manifest.setdefault("quarantined", []).extend(moved)
    return moved


def _spec_differences(old: Mapping[str, Any], new: Mapping[str, Any], prefix: str = "") -> list[str]:
    diffs = []
    for key in sorted(set(old) | set(new)):
        if key == "base_source":
            continue
        a, b = old.get(key, "<absent>"), new.get(key, "<absent>")
        if isinstance(a, dict) and isinstance(b, dict):
            diffs += _spec_differences(a, b, f"{prefix}{key}.")
        elif json.dumps(a, sort_keys=True, allow_nan=True) != json.dumps(b, sort_keys=True, allow_nan=True):
            diffs.append(f"`{prefix}{key}`: stored {a!r}, given {b!r}")
    return diffs


# ---- versions, the lock, stale temporary files
def versions() -> dict[str, str]:
    """Versions of the packages a run's numbers depend on (recorded per session)."""
    from importlib.metadata import PackageNotFoundError, version

    from .results import package_version

    out = {"wmr_ftc": package_version()}
    for name in VERSIONED_PACKAGES:
        try:
            out[name] = version(name)
        except PackageNotFoundError:
            out[name] = "absent"
    return out


class VersionMismatch(ConfigError):
    """Resuming a store whose runs were computed with other package versions."""


def _check_versions(out: Path, manifest: Mapping[str, Any], current: Mapping[str, str]) -> None:
    """Raise :class:`VersionMismatch` if an earlier session of ``out`` recorded other versions."""
    sessions = manifest.get("sessions", [])
    for i, session in enumerate(sessions):
        recorded = session.get("versions") or {"wmr_ftc": manifest.get("package_version")}
        diff = [f"{k} {recorded[k]} (now {current.get(k, 'absent')})" for k in sorted(recorded)
                if recorded[k] != current.get(k, "absent")]
        if diff:
            raise VersionMismatch(
                f"`{out}`: session {i + 1} of {len(sessions)} of this store ran {', '.join(diff)}; "
                "resuming would mix results of different package versions in one store. Use a new directory, "
                "reinstall those versions, or resume anyway with `force_resume=True`")


def _pid_alive(pid: int) -> bool:
    try:
        os.kill(pid, 0)
    except ProcessLookupError:
        return False
    except PermissionError:
        return True
    return True


def _remove_stale_tmp(out: Path) -> None:
    """Delete temporary files left by a dead writer (or by this process: the lock is ours)."""
    for folder in (out, out / RUNS_DIR, out / TRAJ_DIR):
        if not folder.is_dir():
            continue
        for path in folder.glob(f".*{_TMP_MARK}*"):
            pid = path.name.rsplit(_TMP_MARK, 1)[1]
            if not pid.isdigit() or int(pid) == os.getpid() or not _pid_alive(int(pid)):
                path.unlink(missing_ok=True)


@contextlib.contextmanager
def store_lock(out: str | Path) -> Iterator[None]:
    """Hold ``out/.lock`` exclusively (``fcntl.flock``, non-blocking) while writing the store;
    a second writer gets a ConfigError naming the holder's pid. Creates ``out``."""
    import fcntl

    out = Path(out)
    out.mkdir(parents=True, exist_ok=True)
    with open(out / LOCK_FILE, "a+", encoding="utf-8") as fh:
        try:
            fcntl.flock(fh, fcntl.LOCK_EX | fcntl.LOCK_NB)
        except BlockingIOError:
            fh.seek(0)
            holder = fh.read().strip() or "?"
            raise ConfigError(f"`{out}`: is being written by another campaign run (pid {holder}); wait for it "
                              "to end or use another directory") from None
        fh.seek(0)
        fh.truncate()
        fh.write(f"{os.getpid()}\n")
        fh.flush()
        yield   # closing the file releases the lock


# what a store directory may hold besides temporary files: a directory with only these is
# a (perhaps stranded) store that resume or repair can heal
_STORE_ENTRIES = {MANIFEST, SPEC_COPY, RUNS_DIR, TRAJ_DIR, LOCK_FILE, "report.md"}


def _is_store_entry(name: str) -> bool:
    return (name in _STORE_ENTRIES or name == "quarantine" or name.endswith(".png")
            or (name.startswith(".") and _TMP_MARK in name))


def _check_out(out: Path) -> None:
    if out.exists() and not out.is_dir():
        raise ConfigError(f"`{elide(str(out))}`: exists and is not a directory; choose a new or empty directory")
    if out.is_dir() and not (out / MANIFEST).exists() and not all(_is_store_entry(p.name) for p in out.iterdir()):
        raise ConfigError(f"`{elide(str(out))}`: exists, is not empty and holds no campaign ({MANIFEST}); "
                          "choose a new or empty directory")


def _new_manifest(spec: CampaignSpec) -> dict[str, Any]:
    from .results import package_version

    return {
        "campaign": spec.name, "package_version": package_version(), "spec_hash": spec.hash,
        "base_source": spec.base_source, "seed": spec.seed, "runs": spec.runs,
        "controllers": list(spec.controller_names), "chunk_size": spec.chunk_size, "n_chunks": spec.n_chunks,
        "engine": spec.engine, "start_time": _now(), "end_time": None, "complete": False, "sessions": [],
        "chunks": {}, "quarantined": [],
    }


def _refuse_other_spec(out: Path, stored_hash: str, stored: CampaignSpec | None, spec: CampaignSpec) -> None:
    if stored is not None:
        diffs = _spec_differences(_drop_none(stored.to_dict()), _drop_none(spec.to_dict()))
    else:
        diffs = []
    detail = "; ".join(diffs[:5]) + (f"; and {len(diffs) - 5} more" if len(diffs) > 5 else "")
    raise ConfigError(f"`{elide(str(out))}`: holds a different campaign (spec hash {stored_hash[:12]}"
                      f", given {spec.hash[:12]}): {detail or 'the specs differ'}. Use a new directory, "
                      "or the same spec to resume")


def _stored_spec_text(out: Path) -> tuple[CampaignSpec | None, str | None]:
    """The store's spec.toml as a spec, or (None, why not)."""
    path = out / SPEC_COPY
    if not path.exists():
        return None, "missing"
    try:
        return spec_from_toml(read_input_text(path, "stored spec"), base_dir=out, source=str(path)), None
    except ConfigError as exc:
        return None, str(exc)


def _write_spec_copy(out: Path, spec: CampaignSpec) -> None:
    text = spec_toml(spec)
    _atomic_write(out / SPEC_COPY, lambda tmp: tmp.write_text(text, encoding="utf-8"))


def _move_aside(out: Path, name: str, reason: str, manifest: dict[str, Any]) -> None:
    """Quarantine a damaged top-level file (manifest.json, spec.toml) of the store."""
    stamp = _dt.datetime.now(_dt.timezone.utc).strftime("%Y%m%dT%H%M%SZ")
    dest = out / QUARANTINE_DIR / f"{stamp}-{os.getpid()}" / name
    dest.parent.mkdir(parents=True, exist_ok=True)
    os.replace(out / name, dest)
    manifest.setdefault("quarantined", []).append({"file": name, "moved_to": str(dest.relative_to(out)),
                                                   "reason": reason, "time": _now()})


def resize_store(out: str | Path, spec: CampaignSpec) -> tuple[CampaignSpec, str | None]:
    """The spec to run into ``out`` when its stored campaign differs from ``spec`` in the
    number of runs only (call it holding :func:`store_lock`); returns (spec, note).

    * more runs: the store grows. Every run keeps its seed stream (:func:`run_seed_sequence`
      depends on the seed, the run and the key only), so the stored runs stay valid and
      only the new ones are simulated; a last chunk that held fewer runs than a chunk holds
      is moved to ``quarantine/`` (never deleted) and re-run with its new runs. The
      manifest is rewritten first, then ``spec.toml``: a kill in between is healed by
      :func:`open_store`.
    * fewer runs: the store is left as it is and its own spec returned: a finished store
      reports itself complete, an unfinished one resumes.

    Anything else (no store, a damaged one, another campaign) is left to :func:`open_store`."""
    out = Path(out)
    if not (out / MANIFEST).exists():
        return spec, None
    try:
        manifest = read_manifest(out)
    except ManifestUnreadable:
        return spec, None
    stored, _ = _stored_spec_text(out)
    if (stored is None or manifest.get("spec_hash") != stored.hash or stored.runs == spec.runs
            or stored.with_runs(spec.runs).hash != spec.hash):
        return spec, None
    if spec.runs < stored.runs:
        return stored, (f"the store holds {stored.runs} runs, more than the {spec.runs} asked: kept as it is "
                        f"(its first {spec.runs} runs are the ones asked for)")
    last = stored.n_chunks - 1
    held = len(stored.chunk_runs(last))
    if held < stored.chunk_size and held < len(spec.chunk_runs(last)):
        path = out / RUNS_DIR / chunk_name(last)
        if path.exists():
            quarantine(out, [(path, f"superseded: the campaign grew from {stored.runs} to {spec.runs} runs and "
                                    f"chunk {last} now holds {len(spec.chunk_runs(last))} runs, not {held}")],
                       manifest)
        manifest.get("chunks", {}).pop(str(last), None)
    manifest.setdefault("resized", []).append({"time": _now(), "from_runs": stored.runs, "to_runs": spec.runs})
    manifest.update({"spec_hash": spec.hash, "runs": spec.runs, "n_chunks": spec.n_chunks, "complete": False,
                     "end_time": None})
    _write_manifest(out, manifest)
    _write_spec_copy(out, spec)
    return spec, (f"grown from {stored.runs} to {spec.runs} runs (runs 0-{stored.runs - 1} kept, "
                  f"{spec.runs - stored.runs} new)")


def open_store(out: str | Path, spec: CampaignSpec | None = None) -> tuple[dict[str, Any], list[str]]:
    """The manifest of the store ``out`` for ``spec``, creating, checking or healing it;
    returns it with a list of what was repaired. Call it holding :func:`store_lock`.

    * a new directory: the manifest first (atomically), then ``spec.toml``, then ``runs/``;
      an early kill leaves a store this function resumes;
    * a manifest of another spec: refused, naming what differs;
    * a missing or unreadable manifest (moved aside to ``quarantine/``): rebuilt from
      ``spec`` (or the stored ``spec.toml`` when ``spec`` is None) and the chunks, which
      are then verified in full by :func:`check_store`;
    * a missing or damaged ``spec.toml``: rewritten from ``spec``.
    """
    out = Path(out)
    _check_out(out)
    _remove_stale_tmp(out)
    repairs: list[str] = []
    manifest: dict[str, Any] | None = None
    had_manifest = (out / MANIFEST).exists()
    broken_manifest = None
    if had_manifest:
        try:
            manifest = read_manifest(out)
        except ManifestUnreadable as exc:
            broken_manifest = str(exc)
    stored, spec_problem = _stored_spec_text(out)
    if spec is None:
        if stored is None:
            raise ConfigError(f"`{elide(str(out))}`: cannot rebuild the store without its spec ({SPEC_COPY}: "
                              f"{elide(spec_problem or '', 200)}); give the campaign spec: "
                              f"`wmr-ftc campaign repair {_quote(out)} --spec SPEC.toml`")
        spec = stored
    if manifest is not None and manifest.get("spec_hash") != spec.hash:
        if stored is not None and stored.hash == spec.hash:   # the manifest disagrees with its own spec.toml
            broken_manifest = f"its spec_hash {manifest['spec_hash'][:12]} is not that of {SPEC_COPY}"
            manifest = None
        else:
            _refuse_other_spec(out, manifest["spec_hash"], stored, spec)
    if manifest is None and stored is not None and stored.hash != spec.hash:
        _refuse_other_spec(out, stored.hash, stored, spec)
    if manifest is None:
        manifest = _new_manifest(spec)
        if broken_manifest is not None:
            _move_aside(out, MANIFEST, broken_manifest, manifest)
            repairs.append(f"the manifest was unreadable (moved to {manifest['quarantined'][-1]['moved_to']}); "
                           "rebuilt from the spec and the verified chunks")
        elif (out / RUNS_DIR).is_dir() or (out / SPEC_COPY).exists():
            repairs.append("the manifest was missing; rebuilt from the spec and the verified chunks")
        if repairs:
            manifest.setdefault("repairs", []).append({"time": _now(), "what": repairs[-1]})
        _write_manifest(out, manifest)       # first, so that an early kill leaves a resumable store
    else:
        manifest.setdefault("chunks", {})
        manifest.setdefault("quarantined", [])
    if stored is None or stored.hash != spec.hash:
        if (out / SPEC_COPY).exists():
            _move_aside(out, SPEC_COPY, spec_problem or "another spec", manifest)
        _write_spec_copy(out, spec)
        if had_manifest or repairs:
            repairs.append(f"{SPEC_COPY} was {'missing' if spec_problem == 'missing' else 'unreadable'}; rewritten")
            manifest.setdefault("repairs", []).append({"time": _now(), "what": repairs[-1]})
        _write_manifest(out, manifest)
    (out / RUNS_DIR).mkdir(exist_ok=True)
    return manifest, repairs


def prepare_store(out: str | Path, spec: CampaignSpec) -> dict[str, Any]:
    """Create ``out`` for ``spec`` or check that it already holds ``spec`` (healing a lost
    manifest or spec.toml, :func:`open_store`); returns the manifest. Call it holding
    :func:`store_lock`."""
    return open_store(out, spec)[0]


def repair_store(out: str | Path, spec: CampaignSpec | None = None) -> "RepairSummary":
    """``wmr-ftc campaign repair``: rebuild a lost or unreadable manifest (from ``spec`` or
    the stored spec.toml), rewrite a missing spec.toml, verify every chunk and quarantine
    the corrupt or foreign ones (to be re-run by the next ``campaign run``)."""
    out = Path(out)
    if not out.is_dir():
        raise ConfigError(f"`{elide(str(out))}`: not a directory")
    with store_lock(out):
        manifest, repairs = open_store(out, spec)
        spec = stored_spec(out)
        check = check_store(out, spec, manifest, deep=True)
        moved = quarantine(out, check.bad, manifest)
        manifest.setdefault("chunks", {}).update({str(c): r for c, r in check.good.items()})
        manifest["complete"] = len(check.good) == spec.n_chunks
        if moved or check.adopted or repairs:
            manifest.setdefault("repairs", []).append({"time": _now(), "what": "campaign repair", "quarantined":
                                                       [m["file"] for m in moved], "adopted": len(check.adopted)})
        _write_manifest(out, manifest)
    return RepairSummary(out, spec.n_chunks, len(check.good), len(check.adopted), moved, repairs)


@dataclass
class RepairSummary:
    out: Path
    n_chunks: int
    verified: int
    adopted: int
    quarantined: list[dict[str, str]]
    repairs: list[str]

    def text(self) -> str:
        lines = [f"campaign {self.out}: {self.verified} of {self.n_chunks} chunks verified"
                 + (f" ({self.adopted} adopted into the manifest)" if self.adopted else "")
                 + (f", {len(self.quarantined)} files quarantined" if self.quarantined else "")]
        lines += [f"  repaired: {r}" for r in self.repairs]
        lines += [f"  quarantined {q['file']} -> {q['moved_to']}: {q['reason']}" for q in self.quarantined]
        if self.verified < self.n_chunks:
            lines.append(f"  {self.n_chunks - self.verified} chunks to run: {resume_command(self.out)}")
        return "\n".join(lines)


def read_store(out: str | Path, *, columns: Sequence[str] | None = None, exclude: Iterable[Path] = ()) -> Any:
    """All stored rows as one pyarrow Table sorted by (run, controller); each (run,
    controller) once (a chunk file is the unit: duplicates cannot arise, and are checked).
    Every page's checksum is verified; a damaged file is a ConfigError naming it (files in
    ``exclude``, e.g. those :func:`check_store` found bad, are left out)."""
    import pyarrow as pa

    runs_dir = Path(out) / RUNS_DIR
    skip = {Path(p).name for p in exclude}
    files = sorted(p for p in runs_dir.iterdir() if CHUNK_RE.match(p.name) and p.name not in skip) \
        if runs_dir.is_dir() else []
    if not files:
        raise ConfigError(f"`{elide(str(out))}`: no stored runs in {elide(str(runs_dir))}")
    tables = []
    for p in files:
        try:
            tables.append(_read_verified(p, columns))
        except Exception as exc:  # noqa: BLE001 - any failure to read is damage
            raise ConfigError(f"`{elide(str(p))}`: unreadable chunk ({exc.__class__.__name__}: "
                              f"{elide(str(exc), 100)}); resume the campaign to quarantine and re-run it: "
                              f"{resume_command(out)}") from None
    try:
        table = pa.concat_tables(tables, promote_options="permissive")
    except Exception as exc:  # noqa: BLE001 - chunks of incompatible schemas
        raise ConfigError(f"`{elide(str(out))}`: chunks of incompatible columns ({exc.__class__.__name__}: "
                          f"{elide(str(exc), 100)}); run `wmr-ftc campaign repair {_quote(out)}`") from None
    order = sorted(range(table.num_rows), key=lambda i: (table["run"][i].as_py(), table["controller"][i].as_py()))
    table = table.take(pa.array(order, type=pa.int64()))
    keys = list(zip(table["run"].to_pylist(), table["controller"].to_pylist()))
    if len(set(keys)) != len(keys):
        raise ConfigError(f"`{elide(str(out))}`: the store holds some (run, controller) twice; run "
                          f"`wmr-ftc campaign repair {_quote(out)}`")
    return table


# ----------------------------------------------------------------------------- execution (client side)
@dataclass
class CampaignSummary:
    """What one ``run_campaign`` call did; ``new_runs`` were simulated in ``wall_s``."""

    out: Path
    runs: int
    rows: int
    chunks_run: int
    chunks_skipped: int
    chunks_failed: list[int]
    wall_s: float
    status_counts: dict[str, dict[str, int]]
    new_runs: int = 0
    failures: dict[int, str] = field(default_factory=dict)   # chunk -> repr of its exception
    quarantined: list[dict[str, str]] = field(default_factory=list)   # files moved aside this session
    repairs: list[str] = field(default_factory=list)                   # what open_store healed
    notes: list[str] = field(default_factory=list)                     # e.g. the store grew (resize_store)

    @property
    def runs_per_s(self) -> float:
        return self.new_runs / self.wall_s if self.wall_s > 0 else float("nan")

    @property
    def complete(self) -> bool:
        return not self.chunks_failed

    def text(self) -> str:
        lines = [f"campaign {self.out}: {self.runs} runs x {len(self.status_counts)} controllers, "
                 f"{self.chunks_run} chunks run, {self.chunks_skipped} already stored"
                 + (f", {len(self.chunks_failed)} FAILED ({self.chunks_failed[:10]})" if self.chunks_failed else "")]
        lines.append(f"  {self.wall_s:.1f} s" + (f", {self.new_runs / self.wall_s:.1f} runs/s"
                                                  if self.wall_s > 0 and self.new_runs else ""))
        for chunk, error in list(self.failures.items())[:10]:
            lines.append(f"  chunk {chunk} failed: {error}")
        for text in self.notes:
            lines.append(f"  note: {text}")
        for text in self.repairs:
            lines.append(f"  repaired: {text}")
        for q in self.quarantined[:10]:
            lines.append(f"  quarantined {q['file']} -> {q['moved_to']} ({q['reason']}); re-run")
        for ctrl, counts in self.status_counts.items():
            total = sum(counts.values())
            text = ", ".join(f"{k} {v}" for k, v in sorted(counts.items()))
            lines.append(f"  {ctrl}: {counts.get('success', 0)}/{total} held ({text})")
        return "\n".join(lines)


def _status_counts(out: Path) -> dict[str, dict[str, int]]:
    try:
        table = read_store(out, columns=["run", "controller", "status"])
    except ConfigError:  # nothing stored yet (every chunk failed)
        return {}
    counts: dict[str, dict[str, int]] = {}
    for ctrl, status in zip(table["controller"].to_pylist(), table["status"].to_pylist()):
        counts.setdefault(ctrl, {})
        counts[ctrl][status] = counts[ctrl].get(status, 0) + 1
    return counts


class _Progress:
    """Runs done, runs/s and ETA: a rich bar on a terminal, a line every
    PLAIN_PROGRESS_EVERY_S seconds otherwise (logs, CI)."""

    def __init__(self, total: int, done: int) -> None:
        from rich.console import Console

        self.total, self.done, self.start_done = total, done, done
        self.started = self.last_line = time.perf_counter()
        self.console = Console(stderr=True)
        self.bar = None
        if self.console.is_terminal:
            from rich.progress import (BarColumn, MofNCompleteColumn, Progress, ProgressColumn, TextColumn,
                                       TimeElapsedColumn, TimeRemainingColumn)
            from rich.text import Text

            class RateColumn(ProgressColumn):
                def render(self, task):  # type: ignore[override]
                    speed = task.finished_speed or task.speed
                    return Text("— runs/s" if speed is None else f"{speed:.1f} runs/s")

            self.bar = Progress(TextColumn("[bold]campaign"), BarColumn(), MofNCompleteColumn(), TextColumn("runs"),
                                RateColumn(), TimeElapsedColumn(), TextColumn("ETA"), TimeRemainingColumn(),
                                console=self.console)
            self.task = self.bar.add_task("runs", total=total, completed=done)
            self.bar.start()

    def advance(self, runs: int) -> None:
        self.done += runs
        if self.bar is not None:
            self.bar.update(self.task, advance=runs)
            return
        now = time.perf_counter()
        if now - self.last_line >= PLAIN_PROGRESS_EVERY_S or self.done >= self.total:
            self.last_line = now
            rate = (self.done - self.start_done) / max(now - self.started, 1e-9)
            eta = (self.total - self.done) / rate if rate > 0 else math.inf
            self.console.print(f"campaign: {self.done}/{self.total} runs, {rate:.2f} runs/s, ETA "
                               f"{'?' if math.isinf(eta) else f'{eta:.0f} s'}", highlight=False)

    def stop(self) -> None:
        if self.bar is not None:
            self.bar.stop()


def run_campaign(spec: CampaignSpec, out: str | Path, *, workers: int | None = None, scheduler: str | None = None,
                 client: Any = None, processes: bool = True, progress: bool = True,
                 on_chunk: Callable[[int], None] | None = None, retries: int = TASK_RETRIES,
                 force_resume: bool = False, liveness_timeout: float = LIVENESS_TIMEOUT_S,
                 connect_timeout: float = CONNECT_TIMEOUT_S) -> CampaignSummary:
    """Run (or resume) ``spec`` into the store ``out`` on Dask.

    Parameters
    ----------
    workers : worker processes of the LocalCluster started here (default: one per CPU).
    scheduler : address of an existing Dask scheduler (``tcp://host:8786``) instead.
    client : an existing ``distributed.Client`` (tests); wins over ``workers``/``scheduler``.
    processes : LocalCluster workers as processes (default) or threads.
    on_chunk : called with each chunk index after it is committed to the store.
    retries : Dask retries of a chunk whose worker died or that raised.
    force_resume : resume even though earlier sessions ran other package versions
        (:func:`versions`); otherwise that is refused with :class:`VersionMismatch`.
    liveness_timeout : s without a live worker (or without the scheduler) after which the
        campaign stops with :class:`~wmr_ftc.errors.EnvironmentFailure` naming the cluster
        and the resume command (default LIVENESS_TIMEOUT_S).
    connect_timeout : s to reach ``scheduler`` before giving up (EnvironmentFailure).

    SIGINT and SIGTERM (in the main thread) stop the campaign cleanly: the session is
    closed in the manifest and :class:`~wmr_ftc.errors.CampaignInterrupted` carries the
    resume command. Every chunk is verified before it is skipped (:func:`check_store`);
    corrupt or foreign files are quarantined and re-run.
    """
    out = Path(out)
    if workers is not None and scheduler is not None:
        raise ConfigError("`workers` and `scheduler`: give one of them (workers start a local cluster)")
    if workers is not None:
        integer("workers", workers, 1)
    if scheduler is not None:
        check_scheduler_address(scheduler)
    for name, value in (("liveness_timeout", liveness_timeout), ("connect_timeout", connect_timeout)):
        if isinstance(value, bool) or not isinstance(value, (int, float)) or not 0 < value < math.inf:
            raise ConfigError(f"`{name}`: expected a finite number of seconds > 0, got {elide(repr(value))}")
    _check_out(out)  # before the lock file is created in it
    with store_lock(out):
        return _run_locked(spec, out, workers=workers, scheduler=scheduler, client=client, processes=processes,
                           progress=progress, on_chunk=on_chunk, retries=retries, force_resume=force_resume,
                           liveness_timeout=float(liveness_timeout), connect_timeout=float(connect_timeout))


_SCHEDULER_RE = re.compile(r"^(?:(tcp|tls|ws|wss|ucx|inproc)://)?(\[[0-9A-Fa-f:.]+\]|[A-Za-z0-9_.-]+):(\d{1,5})$")


def check_scheduler_address(address: Any) -> str:
    """``address`` as ``[protocol://]host:port`` (a ConfigError otherwise, before any connection)."""
    match = _SCHEDULER_RE.match(address) if isinstance(address, str) else None
    if match is None or not 0 < int(match.group(3)) < 65536:
        raise ConfigError(f"`--scheduler`: expected a Dask scheduler address such as tcp://host:8786, got "
                          f"{elide(repr(address))}")
    return address


def _test_signal_after_chunks() -> tuple[int, int] | None:
    """Test-only: WMR_FTC_CAMPAIGN_KILL_AFTER_CHUNKS=N makes the process send itself a signal
    right after its N-th chunk is committed (a deterministic `kill` for the resume tests):
    SIGKILL, or the signal named by WMR_FTC_CAMPAIGN_KILL_SIGNAL (``TERM``, ``INT``).
    Never set them otherwise."""
    text = os.environ.get(KILL_AFTER_CHUNKS_ENV)
    if not text:
        return None
    name = os.environ.get(KILL_SIGNAL_ENV, "KILL")
    return int(text), int(getattr(signal, f"SIG{name}"))


def _kill_after_chunks() -> int | None:
    found = _test_signal_after_chunks()
    return None if found is None else found[0]


class _Terminated(KeyboardInterrupt):
    """SIGTERM, raised in the main thread by the handler :func:`_signals` installs."""


@contextlib.contextmanager
def _signals() -> Iterator[None]:
    """SIGTERM raises :class:`_Terminated` (like SIGINT's KeyboardInterrupt) while the
    campaign runs; the previous handler comes back afterwards. Main thread only."""
    import threading

    if threading.current_thread() is not threading.main_thread():
        yield
        return

    def on_term(signum: int, frame: Any) -> None:
        raise _Terminated()

    previous = signal.signal(signal.SIGTERM, on_term)
    try:
        yield
    finally:
        signal.signal(signal.SIGTERM, previous)


@contextlib.contextmanager
def _cluster_start_window() -> Iterator[None]:
    """Start the local cluster with SIGINT ignored and SIGTERM deferred.

    A process started with SIGINT ignored keeps it ignored (Python too), whichever thread
    starts it: a Ctrl-C of the terminal's process group then reaches this process only,
    which closes the cluster, and the workers print nothing. A SIGTERM that arrives while
    the cluster is half built is raised once it is complete (so that it can be closed).
    A Ctrl-C during the start itself (a few seconds) is lost: press it again."""
    import threading

    if threading.current_thread() is not threading.main_thread():
        yield
        return
    pending: list[int] = []
    previous_int = signal.signal(signal.SIGINT, signal.SIG_IGN)
    previous_term = signal.signal(signal.SIGTERM, lambda signum, frame: pending.append(signum))
    try:
        yield
    finally:
        signal.signal(signal.SIGINT, previous_int)
        signal.signal(signal.SIGTERM, previous_term)
    if pending:
        raise _Terminated()


def _connect(scheduler: str | None, workers: int | None, processes: bool, connect_timeout: float) -> tuple[Any, Any]:
    """(client, own cluster or None) for a scheduler address or a new LocalCluster."""
    import logging

    from distributed import Client, LocalCluster

    if scheduler is not None:
        try:
            return Client(scheduler, timeout=connect_timeout), None
        except (OSError, TimeoutError, ValueError) as exc:
            raise EnvironmentFailure(f"`--scheduler`: cannot reach the Dask scheduler at {elide(scheduler)} within "
                                     f"{connect_timeout:g} s ({exc.__class__.__name__}: {elide(str(exc), 120)})") \
                from None
    cluster = client = None
    try:
        with _cluster_start_window():
            cluster = LocalCluster(n_workers=workers or os.cpu_count() or 1, threads_per_worker=1,
                                   processes=processes, dashboard_address=":0", silence_logs=logging.ERROR)
            client = Client(cluster, timeout=connect_timeout)
    except BaseException:
        with _quiet_dask():
            for thing in (client, cluster):
                if thing is not None:
                    with contextlib.suppress(Exception):
                        thing.close()
        raise
    return client, cluster


def _cluster_name(scheduler: str | None, workers: int | None, client: Any, own: bool) -> str:
    if scheduler is not None:
        return f"the Dask scheduler at {scheduler}"
    if own:
        return f"the local Dask cluster started here ({workers or os.cpu_count() or 1} workers)"
    return f"the Dask scheduler at {getattr(client.scheduler, 'address', '?')}"


class _Watchdog:
    """Liveness of the cluster: how long it has had no live worker, or the client no
    running connection to the scheduler."""

    def __init__(self, client: Any, timeout: float) -> None:
        self.client, self.timeout = client, timeout
        self.dead_since: float | None = None
        self.what = ""

    def check(self) -> str | None:
        """None while alive; otherwise (after ``timeout`` s of it) what is wrong."""
        status = str(getattr(self.client, "status", "running"))
        if status not in ("running", "newly-created"):
            problem = f"lost the connection to the scheduler (client {status})"
        else:
            try:
                live = len(self.client.scheduler_info().get("workers", {}))
            except Exception as exc:  # noqa: BLE001 - no answer is no life
                live, problem = 0, f"no answer from the scheduler ({exc.__class__.__name__})"
            else:
                problem = "no live worker"
            if live:
                self.dead_since = None
                return None
        now = time.monotonic()
        if self.dead_since is None or problem != self.what:
            self.dead_since, self.what = now, problem
        return problem if now - self.dead_since >= self.timeout else None


def _run_locked(spec: CampaignSpec, out: Path, *, workers: int | None, scheduler: str | None, client: Any,
                processes: bool, progress: bool, on_chunk: Callable[[int], None] | None, retries: int,
                force_resume: bool, liveness_timeout: float = LIVENESS_TIMEOUT_S,
                connect_timeout: float = CONNECT_TIMEOUT_S) -> CampaignSummary:
    spec, resized = resize_store(out, spec)
    notes = [resized] if resized else []
    manifest, repairs = open_store(out, spec)
    check = check_store(out, spec, manifest)
    moved = quarantine(out, check.bad, manifest)
    manifest.setdefault("chunks", {}).update({str(c): r for c, r in check.good.items()})
    done = set(check.good)
    pending = [c for c in range(spec.n_chunks) if c not in done]
    current = versions()
    if done and pending and not force_resume:
        _check_versions(out, manifest, current)
    runs_done = sum(len(spec.chunk_runs(c)) for c in done)
    started = time.perf_counter()
    session: dict[str, Any] = {"start_time": _now(), "end_time": None, "versions": current,
                               "chunks_skipped": len(done), "chunks_run": 0, "workers": workers,
                               "scheduler": scheduler, "failures": {}}
    if force_resume:
        session["force_resume"] = True
    if moved:
        session["quarantined"] = [m["file"] for m in moved]
    if check.adopted:
        session["chunks_adopted"] = len(check.adopted)
    if repairs:
        session["repairs"] = repairs
    if notes:
        session["notes"] = notes
    manifest.setdefault("sessions", []).append(session)
    _write_manifest(out, manifest)
    failed: dict[int, str] = session["failures"]
    resume = resume_command(out, workers=workers, scheduler=scheduler)
    counter = {"new_runs": 0}
    try:
        with _signals():
            if pending:
                _execute(spec, out, pending, manifest, session, failed, counter, runs_done=runs_done,
                         workers=workers, scheduler=scheduler, client=client, processes=processes, progress=progress,
                         on_chunk=on_chunk, retries=retries, liveness_timeout=liveness_timeout,
                         connect_timeout=connect_timeout, resume=resume)
    except KeyboardInterrupt as exc:
        name = "SIGTERM" if isinstance(exc, _Terminated) else "SIGINT"
        _close_session(out, manifest, session, started, f"interrupted ({name})")
        raise CampaignInterrupted(
            f"campaign {out}: interrupted ({name}) after {session['chunks_run']} chunks this session; the store is "
            f"consistent ({len(done) + session['chunks_run']} of {spec.n_chunks} chunks); resume with: {resume}",
            signal.SIGTERM if name == "SIGTERM" else signal.SIGINT) from None
    except EnvironmentFailure as exc:
        _close_session(out, manifest, session, started, f"stopped: {elide(str(exc), 1000)}")
        raise
    except OSError as exc:
        _close_session(out, manifest, session, started, f"stopped: {exc.__class__.__name__}")
        raise EnvironmentFailure(f"{describe_os_error(exc)}; every chunk committed before is kept "
                                 f"({len(done) + session['chunks_run']} of {spec.n_chunks}); fix that, then resume "
                                 f"with: {resume}") from None
    except BaseException:
        _close_session(out, manifest, session, started, "stopped by an error")
        raise
    wall = time.perf_counter() - started
    session["end_time"] = _now()
    session["wall_s"] = wall
    complete = len(done) + session["chunks_run"] == spec.n_chunks and not failed
    manifest["complete"] = complete
    if complete:
        manifest["end_time"] = session["end_time"]
    _write_manifest(out, manifest)
    return CampaignSummary(out=out, runs=spec.runs, rows=spec.runs * len(spec.controllers),
                           chunks_run=session["chunks_run"], chunks_skipped=len(done),
                           chunks_failed=sorted(failed), wall_s=wall, status_counts=_status_counts(out),
                           new_runs=counter["new_runs"], failures=dict(sorted(failed.items())), quarantined=moved,
                           repairs=repairs, notes=notes)


def _close_session(out: Path, manifest: dict[str, Any], session: dict[str, Any], started: float, ended: str) -> None:
    """Record the session's end (best effort: the disk may be what failed)."""
    session["end_time"] = _now()
    session["wall_s"] = time.perf_counter() - started
    session["ended"] = ended
    manifest["complete"] = False
    with contextlib.suppress(OSError):
        _write_manifest(out, manifest)


def _execute(spec: CampaignSpec, out: Path, pending: list[int], manifest: dict[str, Any], session: dict[str, Any],
             failed: dict[int, str], counter: dict[str, int], *, runs_done: int, workers: int | None,
             scheduler: str | None, client: Any, processes: bool, progress: bool,
             on_chunk: Callable[[int], None] | None, retries: int, liveness_timeout: float, connect_timeout: float,
             resume: str) -> None:
    """Submit the pending chunks, commit each as it completes (chunk file, then its
    checksum in the manifest), watch the cluster's liveness."""
    from distributed import as_completed

    signal_after = _test_signal_after_chunks()
    own_cluster = own_client = None
    if client is None:
        client, own_cluster = _connect(scheduler, workers, processes, connect_timeout)
        own_client = client
    where = _cluster_name(scheduler, workers, client, own_cluster is not None)
    bar = None
    try:
        futures = client.map(run_chunk, [spec] * len(pending), pending, retries=retries, pure=False,
                             key=[f"wmr-ftc-{spec.hash[:12]}-chunk-{c}-{time.time_ns()}" for c in pending])
        index = {f.key: c for f, c in zip(futures, pending)}
        bar = _Progress(spec.runs, runs_done) if progress else None
        watchdog = _Watchdog(client, liveness_timeout)
        last_manifest = time.monotonic()
        completed = as_completed(futures)
        while not completed.is_empty():
            batch = completed.next_batch(block=False) if completed.has_ready() else []
            if not batch:
                problem = watchdog.check()
                if problem is not None:
                    raise EnvironmentFailure(
                        f"campaign {out}: {problem} for {liveness_timeout:g} s on {where}; "
                        f"{len(pending) - len(index)} of {len(pending)} pending chunks done this session; "
                        f"check the cluster, then resume with: {resume}")
                time.sleep(POLL_S)
                continue
            for future in batch:
                chunk = index.pop(future.key)
                if future.status != "finished":
                    if future.status == "cancelled" and str(getattr(client, "status", "running")) != "running":
                        raise EnvironmentFailure(f"campaign {out}: lost {where} (task of chunk {chunk} cancelled); "
                                                 f"check the scheduler, then resume with: {resume}")
                    exc = future.exception() if future.status == "error" else None
                    failed[chunk] = repr(exc) if exc is not None else f"task {future.status}"
                    continue
                result = future.result()
                record = write_chunk(out, result)
                future.release()
                manifest.setdefault("chunks", {})[str(chunk)] = record
                counter["new_runs"] += len(spec.chunk_runs(chunk))
                session["chunks_run"] += 1
                if time.monotonic() - last_manifest >= MANIFEST_EVERY_S:
                    # (a chunk committed since is verified by its content on resume: no loss)
                    _write_manifest(out, manifest)
                    last_manifest = time.monotonic()
                if signal_after is not None and session["chunks_run"] >= signal_after[0]:
                    os.kill(os.getpid(), signal_after[1])
                if bar:
                    bar.advance(len(spec.chunk_runs(chunk)))
                if on_chunk is not None:
                    on_chunk(chunk)
    finally:
        if bar:
            bar.stop()
        with _quiet_dask():
            if own_client is not None:
                with contextlib.suppress(Exception):
                    own_client.close(timeout=CLOSE_TIMEOUT_S)
            if own_cluster is not None:
                with contextlib.suppress(Exception):
                    own_cluster.close(timeout=CLOSE_TIMEOUT_S)


@contextlib.contextmanager
def _quiet_dask() -> Iterator[None]:
    """Closing a cluster after a fault or an interrupt: no log lines of Dask's own."""
    import logging

    names = [n for n in list(logging.root.manager.loggerDict) if n.split(".")[0] in ("distributed", "tornado")]
    loggers = [logging.getLogger(name) for name in ("distributed", "tornado", "asyncio", *names)]
    levels = [lg.level for lg in loggers]
    for lg in loggers:
        lg.setLevel(logging.CRITICAL)
    try:
        yield
    finally:
        for lg, level in zip(loggers, levels):
            lg.setLevel(level)


# ----------------------------------------------------------------------------- replay
REPLAY_RTOL = 1e-3
REPLAY_ATOL = 1e-6
# metrics of the engine, not of the run
_REPLAY_SKIP = {"wall_time_s", "nfev", "engine", "message", "chunk"}


@dataclass
class ReplayReport:
    run: int
    controller: str
    scenario: Any
    result: Any
    stored: dict[str, Any]
    replayed: dict[str, Any]
    mismatches: list[tuple[str, Any, Any]]
    compared: int

    @property
    def matches(self) -> bool:
        return not self.mismatches


def replay(out: str | Path, run: int, controller: str, *, engine: str = "reference",
           rtol: float = REPLAY_RTOL, atol: float = REPLAY_ATOL) -> ReplayReport:
    """Re-simulate one stored run as a single scenario and compare its metrics with the store's."""
    import pyarrow.compute as pc

    from .simulate import simulate

    out = Path(out)
    spec = stored_spec(out)
    if controller not in spec.controller_names:
        raise ConfigError(f"`controller`: expected one of {', '.join(spec.controller_names)}, got {controller!r}")
    if isinstance(run, bool) or not isinstance(run, int) or not 0 <= run < spec.runs:
        raise ConfigError(f"`run`: no run {run!r} for controller {controller} in {out} (runs 0..{spec.runs - 1})")
    chunk = run // spec.chunk_size
    path = out / RUNS_DIR / chunk_name(chunk)
    if not path.exists():
        raise ConfigError(f"`run`: run {run} is not in {out} yet (its chunk {path.name} is missing); "
                          "resume the campaign")
    try:
        table = _read_verified(path)
        table = table.filter(pc.and_(pc.equal(table["run"], run), pc.equal(table["controller"], controller)))
    except Exception as exc:  # noqa: BLE001 - any failure to read is damage
        raise ConfigError(f"`{elide(str(path))}`: unreadable chunk ({exc.__class__.__name__}: "
                          f"{elide(str(exc), 100)}); resume the campaign to quarantine and re-run it: "
                          f"{resume_command(out)}") from None
    if table.num_rows != 1:
        raise ConfigError(f"`run`: no run {run} for controller {controller} in {out} ({path.name} holds "
                          f"{table.num_rows} such rows)")
    stored = {k: v[0] for k, v in table.to_pydict().items()}
    values = sample_run(spec, run)
    replayed: dict[str, Any] = {"run": run, "controller": controller, "law": stored["law"], "chunk": chunk,
                                "grid_point": stored["grid_point"]}
    replayed.update({f"sample.{k}": v for k, v in values.items()})
    scenario = _scenario_or_row(_run_data(spec, run, values, controller), replayed)
    result = None
    if scenario is not None:
        try:
            result = simulate(scenario, engine=engine)
        except Exception as exc:  # noqa: BLE001 - recorded as the campaign records it
            _not_simulated(replayed, STATUS_ERROR, _error_message(exc))
        else:
            replayed.update(result_row(result))
    mismatches = []
    compared = 0
    for key, old in stored.items():
        if key in _REPLAY_SKIP:
            continue
        new = replayed.get(key)
        compared += 1
        if not _close(old, new, key, rtol, atol):
            mismatches.append((key, old, new))
    return ReplayReport(run, controller, scenario, result, stored, replayed, mismatches, compared)


def _close(old: Any, new: Any, key: str, rtol: float, atol: float) -> bool:
    if isinstance(old, float) and isinstance(new, (int, float)) and not isinstance(new, bool):
        if math.isnan(old) and math.isnan(new):
            return True
        if key.endswith("violation_time"):
            return abs(old - new) <= max(1e-3, rtol * abs(old))
        return math.isclose(old, new, rel_tol=rtol, abs_tol=atol)
    if old is None and isinstance(new, float) and math.isnan(new):
        return True
    return old == new
