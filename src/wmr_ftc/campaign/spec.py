"""A campaign spec: its distributions, validation, paired sampling and the scenario of each run."""

from __future__ import annotations

import copy
import dataclasses
import functools
import hashlib
import json
import math
import re
import zlib
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any, Iterable, Mapping

import numpy as np

from .._io import parse_toml, read_input_text
from .._validate import finite, integer, known_keys
from ..controllers import LAWS
from ..engines import ENGINES
from ..errors import ConfigError, InfeasibleInitialState, closest, elide
from ..presets import PRESETS, get_preset, load_scenario
from ..scenario import Scenario
from ..scenario_format import scenario_from_dict, scenario_to_dict
from ..user_laws import is_user_law


SPEC_FORMAT = 1
DEFAULT_CHUNK_SIZE = 25
DEFAULT_SEED = 0
# size limits, checked before any work (each task and file costs the scheduler and the disk)
MAX_RUNS = 10_000_000
MAX_CHUNKS = 100_000
MAX_GRID_VALUES = 100_000        # values of one grid key
# at most this many values of a sampled key are tried when the spec is validated
_VALIDATION_PROBES = 16
# normal distributions whose bounds keep less probability than this are impossible
_MIN_TRUNCATED_MASS = 1e-9
# columns excluded when two stores are compared (measured time, not results)
NONDETERMINISTIC_COLUMNS = ("wall_time_s",)


# ----------------------------------------------------------------------------- distributions
@dataclass(frozen=True)
class Distribution:
    """A sampled key's distribution (the kinds: see :mod:`wmr_ftc.campaign`)."""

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
        """The base scenario with the overrides applied (plain data, a fresh copy to change)."""
        return copy.deepcopy(self._scenario_data)

    @functools.cached_property
    def _scenario_data(self) -> dict[str, Any]:
        # merged once per spec; read, never changed (sample_run reads each run's leaf types here)
        data = copy.deepcopy(dict(self.base))
        _merge(data, self.overrides, "overrides")
        return data

    @functools.cached_property
    def base_scenarios(self) -> dict[str, Scenario | None]:
        """The base scenario (overrides applied) under each controller, validated once per
        spec; None where it is no valid scenario by itself (an infeasible initial state that
        the sampled values may make feasible), or where a sampled key is a ``kind`` (its
        section's class changes): those runs are built from plain data."""
        if any(key == "kind" or key.endswith(".kind") for key, _ in self.samples):
            return {c.name: None for c in self.controllers}
        data = self.scenario_data
        out: dict[str, Scenario | None] = {}
        for ctrl in self.controllers:
            try:
                out[ctrl.name] = scenario_from_dict(_with_controller(data, ctrl))
            except ConfigError:
                out[ctrl.name] = None
        return out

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
        data = drop_none(self.to_dict())
        data.pop("base_source")
        text = json.dumps(data, sort_keys=True, allow_nan=True, separators=(",", ":"))
        return hashlib.sha256(text.encode()).hexdigest()

    @property
    def digest(self) -> str:
        """The spec digest: sha256 of the normalised spec (base scenario, overrides,
        controllers, distributions, seed, chunk size, engine, solver, trajectory step) less
        its number of runs, which a store may grow. Recorded in the manifest and in every
        chunk's Parquet metadata: the campaign a stored row belongs to."""
        data = drop_none(self.to_dict())
        data.pop("base_source")
        data.pop("runs")
        text = json.dumps(data, sort_keys=True, allow_nan=True, separators=(",", ":"))
        return hashlib.sha256(f"spec-digest:{text}".encode()).hexdigest()


def check_size(field_name: str, runs: int, chunk_size: int) -> None:
    """Refuse, before any work, a campaign too large to schedule: more than MAX_RUNS runs
    or more than MAX_CHUNKS chunks (Dask tasks and Parquet files)."""
    if runs > MAX_RUNS:
        raise ConfigError(f"`{field_name}`: expected at most {MAX_RUNS} runs, got {runs}")
    chunks = -(-runs // chunk_size)
    if chunks > MAX_CHUNKS:
        raise ConfigError(f"`{field_name}`: {runs} runs in chunks of {chunk_size} make {chunks} chunks, expected "
                          f"at most {MAX_CHUNKS}; raise `campaign.chunk_size` to at least {-(-runs // MAX_CHUNKS)}")


def drop_none(data: Any) -> Any:
    """``data`` with every ``None`` value of its (nested) tables left out: TOML has no null."""
    if isinstance(data, dict):
        return {k: drop_none(v) for k, v in data.items() if v is not None}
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
    if isinstance(base, dict):  # an inlined scenario (a store's normalised spec.toml)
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
    if not isinstance(engine, str) or engine not in ENGINES:
        raise ConfigError(f"`campaign.engine`: expected one of {', '.join(map(repr, sorted(ENGINES)))}, got "
                          f"{engine!r}" + closest(engine, ENGINES))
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
            if key in ("gains", "initial_state"):  # a user law's own (checked when the runs' scenarios are built)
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


def set_key(data: dict[str, Any], key: str, value: Any) -> None:
    """Set the dotted ``key`` (``faults.right.onset``) of a scenario document in place."""
    node = data
    parts = key.split(".")
    for part in parts[:-1]:
        node = node[part]
    node[parts[-1]] = value


def _probe(spec: CampaignSpec) -> None:
    """Reject a spec whose base or whose sampled values cannot make a valid scenario."""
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
            set_key(data, key, _coerce(_leaf(base, key), value))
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
        base.pop("gains", None)  # a user law's gains and initial state belong to that law only
        base.pop("initial_state", None)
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
    base = spec._scenario_data
    values: dict[str, Any] = {}
    for key, dist in spec.samples:
        if dist.dist == "grid":
            value = dist.params["values"][next(position)]
        else:
            value = dist.sample(np.random.default_rng(run_seed_sequence(spec.seed, run, key)))
        values[key] = _coerce(_leaf(base, key), value)
    return values


def draw_values(spec: CampaignSpec, rng: np.random.Generator) -> dict[str, Any]:
    """Values of every sampled key drawn from its distribution with ``rng`` (not from a run's
    seed sequence: a fresh scenario of the campaign's distribution, outside its runs), by
    scenario key, in spec order; a ``grid`` key takes one of its values, uniformly. Used by
    :mod:`wmr_ftc.gym` to draw an episode."""
    base = spec._scenario_data
    values: dict[str, Any] = {}
    for key, dist in spec.samples:
        if dist.dist == "grid":
            grid = dist.params["values"]
            value = grid[int(rng.integers(len(grid)))]
        else:
            value = dist.sample(rng)
        values[key] = _coerce(_leaf(base, key), value)
    return values


def run_scenario_data(spec: CampaignSpec, values: Mapping[str, Any], controller: str) -> dict[str, Any]:
    """The scenario (plain data) of one run and controller."""
    ctrl = {c.name: c for c in spec.controllers}.get(controller)
    if ctrl is None:
        raise ConfigError(f"`controller`: expected one of {', '.join(spec.controller_names)}, got {controller!r}")
    data = spec.scenario_data
    for key, value in values.items():
        set_key(data, key, value)
    return _with_controller(data, ctrl)


def run_data(spec: CampaignSpec, run: int, values: Mapping[str, Any], controller: str) -> dict[str, Any]:
    """The scenario document of run ``run`` under ``controller``, named after both."""
    data = run_scenario_data(spec, values, controller)
    data["name"] = f"{spec.name}-run{run}-{controller}"
    return data


def with_values(scenario: Scenario, values: Mapping[str, Any], **top: Any) -> Scenario:
    """``scenario`` with the dotted keys of ``values`` (``faults.right.onset``) and the top-level
    fields ``top`` set: one :func:`dataclasses.replace` per section touched, so each section
    (and the scenario) validates itself once; numbers are coerced to the field's type."""
    tree: dict[str, Any] = {}
    for key, value in values.items():
        node = tree
        parts = key.split(".")
        for part in parts[:-1]:
            node = node.setdefault(part, {})
        node[parts[-1]] = value
    return _replaced(scenario, {**tree, **top})


def _replaced(obj: Any, changes: Mapping[str, Any]) -> Any:
    kwargs = {}
    for name, change in changes.items():
        old = getattr(obj, name)
        kwargs[name] = _replaced(old, change) if isinstance(change, dict) else _coerce(old, change)
    return dataclasses.replace(obj, **kwargs)


def run_scenario(spec: CampaignSpec, run: int, controller: str, values: Mapping[str, Any] | None = None, *,
                 name: str | None = None) -> Scenario:
    """The validated :class:`~wmr_ftc.scenario.Scenario` of one run (raises ConfigError /
    InfeasibleInitialState as the campaign records them); ``name``: the scenario's name
    (default ``{campaign}-run{run}-{controller}``).

    The sampled values go straight into the spec's validated base scenario
    (:func:`with_values`); a run whose values make no valid scenario is built again from
    plain data, so that its error message is the scenario format's, naming the full key."""
    values = sample_run(spec, run) if values is None else values
    if controller not in spec.controller_names:
        raise ConfigError(f"`controller`: expected one of {', '.join(spec.controller_names)}, got {controller!r}")
    base = spec.base_scenarios[controller]
    if base is not None:
        try:
            return with_values(base, values, name=name or f"{spec.name}-run{run}-{controller}")
        except ConfigError:
            pass
    data = run_data(spec, run, values, controller)
    if name:
        data["name"] = name
    return scenario_from_dict(data)


