"""Design for a real robot: search the envelopes and gains that a sampled-data deployment
(loop rate, delay, sensor noise, encoders, actuator limits) keeps under a fault distribution.

Owns the tune spec (:func:`load_tune_spec`), the evaluation of one design on a paired batch
of runs (:func:`evaluate_design`), the optuna study (:func:`run_tuning`), the held-out
verification (:func:`verify`), the accuracy-vs-noise table (:func:`accuracy_table`) and
the report (:func:`tune`, which does all of it into a directory).

A spec (TOML)::

    [tune]
    name = "paper-200hz"
    base = "paper"            # a preset or a scenario file (relative to the spec)
    seed = 1
    trials = 200              # budgets (also --trials, --runs-per-trial, --verify-runs)
    runs_per_trial = 50
    verify_runs = 1000
    objectives = ["k_end", "tau_peak"]   # k(T): the accuracy promised at the end of the runs

    [sampled]                 # the deployment (the scenario's [sampled] keys)
    rate_hz = 200.0
    delay = true

    [overrides]               # fixed changes to the base, campaign syntax
    [sample."faults.right.onset"]   # the fault / disturbance distribution, campaign syntax
    dist = "uniform"
    low = 5.0
    high = 40.0

    [search]                  # the design space
    "controller.lambda3" = { low = 5.0, high = 80.0, log = true }
    "envelopes.k4.k_inf" = { same_as = "envelopes.k3.k_inf" }

    [k0]
    mode = "derived"          # or "searched"
    margin = 0.2

Runs are drawn with the campaign sampler (:mod:`wmr_ftc.campaign`): run i of every trial is
the same sampled scenario (the same faults, disturbance, initial state and noise seed), so
trials are compared on common random numbers; verification uses another seed (fresh runs).
"""

from __future__ import annotations

import copy
import dataclasses
import hashlib
import itertools
import json
import math
import time
import tomllib
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any, Callable, Mapping, Sequence

import numpy as np
import tomli_w

from .. import laws
from .._io import write_json
from .._validate import finite, integer
from ..campaign.spec import run_scenario_data, sample_run, spec_from_dict, spec_header
from ..controllers import LAWS, Controller
from ..envelopes import Envelope, Envelopes
from ..errors import ConfigError, InfeasibleInitialState
from ..scenario import encode_law_blocks
from ..scenario_format import sampled_from_dict, scenario_from_dict, scenario_to_toml
from ..simulation import simulate, simulate_batch
from .rate import RATE_LOW, minimum_rate

# ----------------------------------------------------------------------------- constants
DEFAULT_TRIALS = 200
DEFAULT_RUNS_PER_TRIAL = 50
DEFAULT_VERIFY_RUNS = 1000
DEFAULT_BATCH = 10                 # runs of the first sub-batch: a trial may stop after each sub-batch
LATER_BATCH_FACTOR = 4             # later sub-batches: this many times larger
DEFAULT_K0_MARGIN = 0.2            # derived k0: x(0) / k0 = 1 - margin
DEFAULT_ACCEPT_LOWER = 0.985       # Wilson lower bound of the held rate a tuned design needs
DEFAULT_CONFIDENCE = 0.95
DEFAULT_VERIFY_DESIGNS = 3
# k_inf is a tested promise only if k(t) has come down to it within the runs: k(horizon) <= (1 + this) k_inf
DEFAULT_SETTLE_TOLERANCE = 0.1
VERIFY_SEED_OFFSET = 1_000_003     # verification runs: seed + this (fresh runs)
ACCURACY_SEED_OFFSET = 2_000_003
RATE_RUNS = 4                      # runs behind each evaluation of the minimum-rate bisection
ACCURACY_CANDIDATES = 8            # designs walked per noise cell of the accuracy table
LOOSE_K = 1e9                      # envelope start that keeps every initial state inside
LOOSE_K2 = 1.0 - 1e-9
STUDY_FILE = "study.db"
SPEC_COPY = "spec.toml"

SEARCHABLE = tuple(["controller.lambda1", "controller.lambda2", "controller.lambda3"]
                   + [f"envelopes.{env}.{p}" for env in ("k", "k2", "k3", "k4") for p in ("k_inf", "mu", "k0")])
K0_KEYS = tuple(f"envelopes.{env}.k0" for env in ("k", "k2", "k3", "k4"))
ENVS = ("k", "k2", "k3", "k4")
# with k0.mode = "derived", the margins of the initial conditions may be searched too
MARGIN_KEYS = tuple(f"k0.margin.{env}" for env in ENVS)

# objective name -> (direction, what it is)
OBJECTIVES = {
    "k_end": ("minimize", "position accuracy k(T) that envelope (6) promises at the end T of the runs, m: the "
                          "promised final accuracy as far as the runs test it (k(T) -> k_inf beyond T, untested)"),
    "k_inf": ("minimize", "asymptotic position accuracy k_inf of envelope (6), m; with it, k(T) must be within "
                          "`settle_tolerance` of k_inf so the promise is reached inside the runs"),
    "tau_peak": ("minimize", "largest peak |tau| over the trial's runs, N·m"),
    "margin": ("maximize", "smallest envelope margin 1 - |z|/k over the trial's runs"),
    "u_tv": ("minimize", "median total variation of u per second (both wheels), N·m/s: chattering"),
}

_TUNE_KEYS = {"name", "base", "law", "seed", "trials", "runs_per_trial", "verify_runs", "verify_seed", "workers",
              "settle_tolerance",
              "time_budget_s", "sampler", "objectives", "batch_size", "max_violations", "min_margin",
              "accept_lower_bound", "confidence", "verify_designs"}
_TOP_KEYS = {"tune", "sampled", "overrides", "sample", "search", "k0", "accuracy"}
_ACCURACY_KEYS = {"noise_pose", "encoder_cpr", "runs", "candidates"}
SAMPLERS = ("tpe", "nsga2", "random")


# ----------------------------------------------------------------------------- the spec
@dataclass(frozen=True)
class SearchParam:
    """One searched scenario key: a range (``log`` scale or not) or ``same_as`` another key."""

    key: str
    low: float = math.nan
    high: float = math.nan
    log: bool = False
    same_as: str | None = None

    def to_dict(self) -> dict[str, Any]:
        if self.same_as is not None:
            return {"same_as": self.same_as}
        return {"low": self.low, "high": self.high, "log": self.log}


@dataclass(frozen=True, eq=False)
class TuneSpec:
    """A validated tune spec: build it with :func:`load_tune_spec` or :func:`tune_spec_from_dict`."""

    name: str
    law: str
    seed: int
    trials: int
    runs_per_trial: int
    verify_runs: int
    verify_seed: int
    workers: int | None
    time_budget_s: float
    sampler: str
    objectives: tuple[str, ...]
    batch_size: int
    max_violations: int
    min_margin: float
    accept_lower_bound: float
    confidence: float
    verify_designs: int
    settle_tolerance: float
    search: tuple[SearchParam, ...]
    k0_mode: str
    k0_margin: Mapping[str, float]      # per envelope (k, k2, k3, k4)
    accuracy_noise_pose: tuple[float, ...]
    accuracy_cpr: tuple[int, ...]
    accuracy_runs: int
    accuracy_candidates: int
    campaign: Any                     # the CampaignSpec of the tuning runs (base + deployment inlined)
    base_source: str
    document: Mapping[str, Any] = field(repr=False)   # the normalised spec (what the hash covers)

    @property
    def deployment(self) -> dict[str, Any]:
        return dict(self.campaign.base["sampled"])

    @property
    def horizon(self) -> float:
        return float(self.campaign.scenario_data["horizon"])

    @property
    def hash(self) -> str:
        text = json.dumps(self.document, sort_keys=True, allow_nan=True, separators=(",", ":"))
        return hashlib.sha256(text.encode()).hexdigest()

    def with_budgets(self, *, trials: int | None = None, runs_per_trial: int | None = None,
                     verify_runs: int | None = None) -> "TuneSpec":
        """The same spec with other budgets (the command line's ``--trials`` ...)."""
        spec = self
        if trials is not None:
            spec = dataclasses.replace(spec, trials=integer("trials", trials, 1))
        if runs_per_trial is not None:
            runs = integer("runs_per_trial", runs_per_trial, 1)
            spec = dataclasses.replace(spec, runs_per_trial=runs, campaign=spec.campaign.with_runs(runs))
        if verify_runs is not None:
            spec = dataclasses.replace(spec, verify_runs=integer("verify_runs", verify_runs, 1))
        doc = copy.deepcopy(dict(spec.document))
        doc["tune"] = {**doc["tune"], "trials": spec.trials, "runs_per_trial": spec.runs_per_trial,
                       "verify_runs": spec.verify_runs}
        return dataclasses.replace(spec, document=doc)

    @property
    def study_hash(self) -> str:
        """What a resumed study must share: everything but the trial and verification budgets."""
        doc = copy.deepcopy(dict(self.document))
        for key in ("trials", "verify_runs", "time_budget_s", "workers", "verify_designs"):
            doc["tune"].pop(key, None)
        doc.pop("accuracy", None)
        text = json.dumps(doc, sort_keys=True, allow_nan=True, separators=(",", ":"))
        return hashlib.sha256(text.encode()).hexdigest()


def load_tune_spec(path: str | Path) -> TuneSpec:
    """Read and validate a tune spec file (errors are ConfigError naming the key)."""
    path = Path(path)
    try:
        text = path.read_text(encoding="utf-8")
    except (OSError, UnicodeDecodeError) as exc:
        raise ConfigError(f"`{path}`: cannot read the tune spec ({exc.__class__.__name__}: "
                          f"{getattr(exc, 'strerror', None) or exc})") from None
    try:
        data = tomllib.loads(text)
    except tomllib.TOMLDecodeError as exc:
        raise ConfigError(f"`{path}`: not valid TOML ({exc})") from None
    return tune_spec_from_dict(data, base_dir=path.parent)


def _number(where: str, value: Any, *, low: float | None = None, high: float | None = None,
            low_open: bool = False, high_open: bool = False) -> float:
    value = finite(where, value)
    if (low is not None and (value < low or (low_open and value == low))) or \
            (high is not None and (value > high or (high_open and value == high))):
        lo = "-inf" if low is None else f"{low:g}"
        hi = "inf" if high is None else f"{high:g}"
        raise ConfigError(f"`{where}`: expected a number in {'(' if low_open else '['}{lo}, {hi}"
                          f"{')' if high_open else ']'}, got {value!r}")
    return value


def _parse_search(raw: Any, k0_mode: str) -> tuple[SearchParam, ...]:
    if not isinstance(raw, dict) or not raw:
        raise ConfigError(f"`search`: expected a table of searched keys (one of {', '.join(SEARCHABLE)}) with "
                          f"`{{ low = ..., high = ..., log = ... }}` or `{{ same_as = \"KEY\" }}`, got {raw!r}")
    flat: list[tuple[str, Any]] = []

    def walk(table: Mapping[str, Any], prefix: str) -> None:
        for key, value in table.items():
            full = prefix + key
            if isinstance(value, dict) and not ({"low", "high", "log", "same_as"} & set(value)) and value:
                walk(value, full + ".")
            else:
                flat.append((full, value))

    walk(raw, "")
    params: list[SearchParam] = []
    for key, table in flat:
        where = f"search.{key}"
        if key not in SEARCHABLE + MARGIN_KEYS:
            raise ConfigError(f"`{where}`: not a searchable key (expected one of {', '.join(SEARCHABLE + MARGIN_KEYS)})")
        if key in MARGIN_KEYS and k0_mode != "derived":
            raise ConfigError(f"`{where}`: a margin of derived k0 is searched only with `k0.mode = \"derived\"`")
        if key in K0_KEYS and k0_mode == "derived":
            raise ConfigError(f"`{where}`: k0 is derived from the initial conditions (k0.mode = \"derived\"); "
                              "remove it from [search] or set `k0.mode = \"searched\"`")
        if not isinstance(table, dict):
            raise ConfigError(f"`{where}`: expected a table `{{ low = ..., high = ... }}`, got {table!r}")
        for name in table:
            if name not in ("low", "high", "log", "same_as"):
                raise ConfigError(f"`{where}.{name}`: unknown key (expected low, high, log or same_as)")
        if "same_as" in table:
            if set(table) != {"same_as"}:
                raise ConfigError(f"`{where}`: `same_as` ties this key to another; give it alone")
            params.append(SearchParam(key, same_as=table["same_as"]))
            continue
        for name in ("low", "high"):
            if name not in table:
                raise ConfigError(f"`{where}.{name}`: missing (a searched key needs low and high)")
        low = _number(f"{where}.low", table["low"], low=0.0, low_open=True)
        high = _number(f"{where}.high", table["high"], low=0.0, low_open=True)
        if not low < high:
            raise ConfigError(f"`{where}`: expected low < high, got low = {low:g}, high = {high:g}")
        log = table.get("log", False)
        if not isinstance(log, bool):
            raise ConfigError(f"`{where}.log`: expected true or false, got {log!r}")
        if key in MARGIN_KEYS and high >= 1.0:
            raise ConfigError(f"`{where}.high`: expected a margin < 1, got {high:g}")
        if key == "envelopes.k2.k0" and high >= 1.0:
            raise ConfigError(f"`{where}.high`: expected a number < 1 (condition (12): k2(0) < 1), got {high:g}")
        params.append(SearchParam(key, low, high, log))
    ranged = {p.key for p in params if p.same_as is None}
    for p in params:
        if p.same_as is not None and p.same_as not in ranged:
            raise ConfigError(f"`search.{p.key}.same_as`: expected a key searched with a range "
                              f"({', '.join(sorted(ranged)) or 'none'}), got {p.same_as!r}")
    return tuple(params)


def tune_spec_from_dict(data: Mapping[str, Any], *, base_dir: str | Path = ".") -> TuneSpec:
    """Validate a parsed tune spec document (see the module documentation)."""

    tune, base, base_source, name = spec_header(data, "tune", _TOP_KEYS, _TUNE_KEYS, base_dir=base_dir,
                                                needs="at least `base`")

    law = tune.get("law", base.get("controller", {}).get("law", "mixed_gain"))
    if law not in LAWS:
        raise ConfigError(f"`tune.law`: expected one of {', '.join(sorted(LAWS))}, got {law!r}")
    seed = integer("tune.seed", tune.get("seed", 0), 0)
    trials = integer("tune.trials", tune.get("trials", DEFAULT_TRIALS), 1)
    runs = integer("tune.runs_per_trial", tune.get("runs_per_trial", DEFAULT_RUNS_PER_TRIAL), 1)
    verify_runs = integer("tune.verify_runs", tune.get("verify_runs", DEFAULT_VERIFY_RUNS), 1)
    verify_seed = integer("tune.verify_seed", tune.get("verify_seed", seed + VERIFY_SEED_OFFSET), 0)
    if verify_seed == seed:
        raise ConfigError(f"`tune.verify_seed`: expected a seed other than `tune.seed` = {seed} (held-out runs must "
                          "be fresh), got {verify_seed}")
    workers = tune.get("workers")
    if workers is not None:
        workers = integer("tune.workers", workers, 1)
    budget = _number("tune.time_budget_s", tune.get("time_budget_s", 0.0), low=0.0)
    sampler = tune.get("sampler", "tpe")
    if sampler not in SAMPLERS:
        raise ConfigError(f"`tune.sampler`: expected one of {', '.join(SAMPLERS)}, got {sampler!r}")
    objectives = tune.get("objectives", ["k_end", "tau_peak"])
    if not isinstance(objectives, list) or not objectives or any(o not in OBJECTIVES for o in objectives) \
            or len(set(objectives)) != len(objectives):
        raise ConfigError(f"`tune.objectives`: expected a list of distinct names from {', '.join(OBJECTIVES)}, "
                          f"got {objectives!r}")
    batch = integer("tune.batch_size", tune.get("batch_size", DEFAULT_BATCH), 1)
    max_violations = integer("tune.max_violations", tune.get("max_violations", 0), 0)
    min_margin = _number("tune.min_margin", tune.get("min_margin", 0.0), low=0.0, high=1.0, high_open=True)
    accept = _number("tune.accept_lower_bound", tune.get("accept_lower_bound", DEFAULT_ACCEPT_LOWER),
                     low=0.0, high=1.0)
    confidence = _number("tune.confidence", tune.get("confidence", DEFAULT_CONFIDENCE), low=0.0, high=1.0,
                         low_open=True, high_open=True)
    verify_designs = integer("tune.verify_designs", tune.get("verify_designs", DEFAULT_VERIFY_DESIGNS), 1)
    # the settling constraint applies when k_inf itself is minimised (k_end needs none)
    default_settle = DEFAULT_SETTLE_TOLERANCE if "k_inf" in (tune.get("objectives") or []) else math.inf
    settle = tune.get("settle_tolerance", default_settle)
    if settle != math.inf:
        settle = _number("tune.settle_tolerance", settle, low=0.0, low_open=True)

    # the deployment
    raw_sampled = data.get("sampled", base.get("sampled"))
    if raw_sampled is None:
        raise ConfigError("`sampled`: missing (the deployment: `rate_hz`, `delay`, `noise_*`, `encoder_cpr`, "
                          "`u_max`, ...; a tuning designs for a sampled-data loop)")
    deployment = sampled_from_dict(raw_sampled).to_dict()
    base = copy.deepcopy(base)
    base["sampled"] = deployment

    k0 = data.get("k0", {})
    if not isinstance(k0, dict):
        raise ConfigError(f"`k0`: expected a table with `mode` and `margin`, got {k0!r}")
    for key in k0:
        if key not in ("mode", "margin"):
            raise ConfigError(f"`k0.{key}`: unknown key (expected mode, margin)")
    k0_mode = k0.get("mode", "derived")
    if k0_mode not in ("derived", "searched"):
        raise ConfigError(f"`k0.mode`: expected \"derived\" or \"searched\", got {k0_mode!r}")
    raw_margin = k0.get("margin", DEFAULT_K0_MARGIN)
    if isinstance(raw_margin, dict):
        for key in raw_margin:
            if key not in ENVS:
                raise ConfigError(f"`k0.margin.{key}`: unknown envelope (expected one of {', '.join(ENVS)})")
        k0_margin = {env: _number(f"k0.margin.{env}", raw_margin.get(env, DEFAULT_K0_MARGIN), low=0.0, high=1.0,
                                  low_open=True, high_open=True) for env in ENVS}
    else:
        m = _number("k0.margin", raw_margin, low=0.0, high=1.0, low_open=True, high_open=True)
        k0_margin = {env: m for env in ENVS}
    search = _parse_search(data.get("search"), k0_mode)

    overrides = data.get("overrides", {})
    samples = copy.deepcopy(data.get("sample", {}))
    if not isinstance(samples, dict):
        raise ConfigError(f"`sample`: expected a table of `[sample.\"KEY\"]` tables, got {samples!r}")
    searched = {p.key for p in search}
    if isinstance(overrides, dict):
        for key in _sample_keys(overrides, leaves_only=False):
            if key in searched:
                raise ConfigError(f"`overrides.{key}`: also searched in [search]; search it or fix it, not both")
    sampled_keys = _sample_keys(samples)
    for key in sampled_keys:
        if key in searched:
            raise ConfigError(f"`sample.{key}`: also searched in [search]; a design parameter is not random")
    if "sampled.seed" not in sampled_keys:   # each run its own noise (paired across trials)
        samples["sampled.seed"] = {"dist": "seed"}
    camp = {"name": name, "base": base, "controllers": [{"name": "design", "law": law}], "runs": runs,
            "seed": seed, "engine": "compiled"}
    campaign = spec_from_dict({"campaign": camp, "overrides": overrides, "sample": samples}, base_dir=base_dir)
    _check_horizon(campaign)
    for p in search:   # the ranges' ends make valid scenarios (initial conditions aside)
        _check_range(campaign, p)

    acc = data.get("accuracy", {})
    if not isinstance(acc, dict):
        raise ConfigError(f"`accuracy`: expected a table, got {acc!r}")
    for key in acc:
        if key not in _ACCURACY_KEYS:
            raise ConfigError(f"`accuracy.{key}`: unknown key (expected one of {', '.join(sorted(_ACCURACY_KEYS))})")
    pose = acc.get("noise_pose", sorted({0.0, 1e-4, deployment["noise_x"], 3 * deployment["noise_x"] or 1e-3}))
    if not isinstance(pose, list) or not pose:
        raise ConfigError(f"`accuracy.noise_pose`: expected a non-empty list of numbers >= 0 (m), got {pose!r}")
    pose = [_number("accuracy.noise_pose", v, low=0.0) for v in pose]
    cpr = acc.get("encoder_cpr", sorted({0, 1024, deployment["encoder_cpr"], 16384}))
    if not isinstance(cpr, list) or not cpr:
        raise ConfigError(f"`accuracy.encoder_cpr`: expected a non-empty list of integers >= 0, got {cpr!r}")
    cpr = [integer("accuracy.encoder_cpr", v, 0) for v in cpr]
    acc_runs = integer("accuracy.runs", acc.get("runs", 10), 0)
    acc_candidates = integer("accuracy.candidates", acc.get("candidates", ACCURACY_CANDIDATES), 1)

    document = {
        "tune": {"name": name, "law": law, "seed": seed, "trials": trials, "runs_per_trial": runs,
                 "verify_runs": verify_runs, "verify_seed": verify_seed, "workers": workers,
                 "time_budget_s": budget, "sampler": sampler, "objectives": list(objectives), "batch_size": batch,
                 "max_violations": max_violations, "min_margin": min_margin, "accept_lower_bound": accept,
                 "confidence": confidence, "verify_designs": verify_designs, "settle_tolerance": settle,
                 "base": base},
        "overrides": copy.deepcopy(overrides), "sample": copy.deepcopy(samples),
        "search": {p.key: p.to_dict() for p in search}, "k0": {"mode": k0_mode, "margin": dict(k0_margin)},
        "accuracy": {"noise_pose": pose, "encoder_cpr": cpr, "runs": acc_runs, "candidates": acc_candidates},
    }
    return TuneSpec(name=name, law=law, seed=seed, trials=trials, runs_per_trial=runs, verify_runs=verify_runs,
                    verify_seed=verify_seed, workers=workers, time_budget_s=budget, sampler=sampler,
                    objectives=tuple(objectives), batch_size=batch, max_violations=max_violations,
                    min_margin=min_margin, accept_lower_bound=accept, confidence=confidence,
                    verify_designs=verify_designs, settle_tolerance=settle, search=search, k0_mode=k0_mode, k0_margin=k0_margin,
                    accuracy_noise_pose=tuple(pose), accuracy_cpr=tuple(cpr), accuracy_runs=acc_runs,
                    accuracy_candidates=acc_candidates, campaign=campaign, base_source=base_source,
                    document=document)


def _sample_keys(samples: Mapping[str, Any], prefix: str = "", *, leaves_only: bool = True) -> list[str]:
    """Dotted keys of a ``[sample]`` table (its leaves: tables with ``dist``), or of an
    ``[overrides]`` table (every key, sections included)."""
    keys = []
    for key, value in samples.items():
        if isinstance(value, dict) and (not leaves_only or "dist" not in value):
            if not leaves_only:
                keys.append(prefix + key)
            keys += _sample_keys(value, f"{prefix}{key}.", leaves_only=leaves_only)
        else:
            keys.append(prefix + key)
    return keys


def _check_horizon(campaign: Any) -> None:
    """Refuse a horizon that ends before a fault can start: such a study could not ask its question."""
    data = campaign.scenario_data
    horizon = float(data["horizon"])
    dists = dict(campaign.samples)
    for wheel in ("right", "left"):
        profile = data["faults"][wheel]
        if profile.get("kind") == "healthy" or "onset" not in profile:
            continue
        key = f"faults.{wheel}.onset"
        if key in dists:
            d = dists[key]
            support = [float(v) for v in d.probes()]
            high = max(support)
            if high >= horizon:
                raise ConfigError(
                    f"`sample.{key}`: the onset's support reaches {high:g} s, at or past the horizon "
                    f"{horizon:g} s: runs whose fault starts after the end test no fault, so the tuning could not "
                    f"show that the design survives it; raise `overrides.horizon` above {high:g} or narrow the "
                    "distribution")
        elif float(profile["onset"]) >= horizon:
            raise ConfigError(f"`faults.{wheel}.onset`: the fault starts at {float(profile['onset']):g} s, at or past "
                              f"the horizon {horizon:g} s (no run would see it); raise `overrides.horizon`")


def _check_range(campaign: Any, p: SearchParam) -> None:
    if p.same_as is not None or p.key in MARGIN_KEYS:
        return
    for value in (p.low, p.high):
        data = campaign.scenario_data
        _set_key(data, p.key, value)
        if p.key.endswith(".k_inf"):   # a shrinking envelope: keep k0 above the probe
            env = p.key.split(".")[1]
            data["envelopes"][env]["k0"] = max(data["envelopes"][env]["k0"], value * 2.0) if env != "k2" \
                else max(data["envelopes"][env]["k0"], min(LOOSE_K2, value * 1.5))
        try:
            scenario_from_dict(data)
        except InfeasibleInitialState:
            pass
        except ConfigError as exc:
            raise ConfigError(f"`search.{p.key}`: the value {value:g} (an end of the range) makes an invalid "
                              f"scenario: {exc}") from None


def _set_key(data: dict[str, Any], key: str, value: Any) -> None:
    node = data
    parts = key.split(".")
    for part in parts[:-1]:
        node = node[part]
    node[parts[-1]] = value


def _get_key(data: Mapping[str, Any], key: str) -> Any:
    node: Any = data
    for part in key.split("."):
        node = node[part]
    return node


# ----------------------------------------------------------------------------- designs
def base_design(spec: TuneSpec) -> dict[str, float]:
    """The base scenario's own values of every searchable key (the paper's design for the paper preset)."""
    data = spec.campaign.scenario_data
    return {key: float(_get_key(data, key)) for key in SEARCHABLE}


def _initial_states(spec: TuneSpec, campaign: Any) -> list[dict[str, Any]]:
    """Scenario data whose initial states and references k0 is derived over: the base, the
    tuning runs and the corners of the sampled initial-state keys' supports."""

    states = [campaign.scenario_data]
    for run in range(campaign.runs):
        states.append(run_scenario_data(campaign, sample_run(campaign, run), "design"))
    init = [(k, d) for k, d in campaign.samples if k.startswith("initial.")]
    if init:
        for combo in itertools.islice(itertools.product(*[d.probes() for _, d in init]), 64):
            data = campaign.scenario_data
            for (key, _), value in zip(init, combo):
                _set_key(data, key, float(value))
            states.append(data)
    return states


@dataclass
class _PoseStart:
    """Design-independent quantities of one initial state: e(0), z2(0), sign(s2(0)), its reference."""

    e: float
    z2: float
    direction: float
    state: tuple[float, float, float, float, float]
    reference: Any


def _pose_starts(states: Sequence[dict[str, Any]]) -> list[_PoseStart]:
    out = []
    for data in states:
        data = copy.deepcopy(data)
        data.pop("sampled", None)
        for env in ("k", "k3", "k4"):
            data["envelopes"][env]["k0"] = LOOSE_K
        data["envelopes"]["k2"]["k0"] = LOOSE_K2
        try:
            scn = scenario_from_dict(data)
        except ConfigError:
            continue   # no design can start there (e = 0, |z2| = 1): that run is infeasible for all
        s = laws.control_law(scn.encode(), 0.0, *scn.initial.as_array())
        out.append(_PoseStart(float(s[4]), float(s[7]), float(scn.direction),
                              tuple(float(v) for v in scn.initial.as_array()), scn.reference))
    return out


def derive_k0(design: Mapping[str, float], starts: Sequence[_PoseStart], margin: Mapping[str, float],
              law: str) -> dict[str, float]:
    """k0 of each envelope so that the initial conditions (7), (12), (19) hold with the
    envelope's ``margin`` over every start: k0 = max(max_starts |x(0)|, k_inf) / (1 - margin),
    x = e, z2, z3, z4 (z3, z4 with the design's lambda1, lambda2 and the derived k(0), k2(0))."""
    scale = {env: 1.0 / (1.0 - margin[env]) for env in ENVS}
    k0 = max(max((s.e for s in starts), default=0.0), design["envelopes.k.k_inf"]) * scale["k"]
    k20 = max(max((abs(s.z2) for s in starts), default=0.0), design["envelopes.k2.k_inf"]) * scale["k2"]
    out = {"envelopes.k.k0": k0, "envelopes.k2.k0": k20}
    if k20 >= 1.0:   # (12) cannot hold with this margin: the design is infeasible
        out["envelopes.k3.k0"] = out["envelopes.k4.k0"] = math.nan
        return out
    z3, z4 = _max_z34(design, k0, k20, starts, law)
    out["envelopes.k3.k0"] = max(z3, design["envelopes.k3.k_inf"]) * scale["k3"]
    out["envelopes.k4.k0"] = max(z4, design["envelopes.k4.k_inf"]) * scale["k4"]
    return out


def _max_z34(design: Mapping[str, float], k0: float, k20: float, starts: Sequence[_PoseStart],
             law: str) -> tuple[float, float]:
    """max over the starts of |z3(0)|, |z4(0)| (eqs 16, 17) with k(0) = k0, k2(0) = k20."""

    envs = Envelopes(k=Envelope(k0, design["envelopes.k.k_inf"], design["envelopes.k.mu"]),
                     k2=Envelope(k20, design["envelopes.k2.k_inf"], design["envelopes.k2.mu"]),
                     k3=Envelope(LOOSE_K, design["envelopes.k3.k_inf"], design["envelopes.k3.mu"]),
                     k4=Envelope(LOOSE_K, design["envelopes.k4.k_inf"], design["envelopes.k4.mu"]))
    ctrl = Controller(law, design["controller.lambda1"], design["controller.lambda2"], design["controller.lambda3"])
    z3 = z4 = 0.0
    params = np.zeros(laws.N_PARAMS)
    for s in starts:
        encode_law_blocks(params, s.reference, envs, ctrl, s.direction)
        sig = laws.control_law(params, 0.0, *s.state)
        z3, z4 = max(z3, abs(float(sig[13]))), max(z4, abs(float(sig[14])))
    return z3, z4


def complete_design(spec: TuneSpec, values: Mapping[str, float], starts: Sequence[_PoseStart]) -> dict[str, float]:
    """Every searchable key of a design: the base's values, the searched ``values``, ties,
    and k0 derived (``k0.mode = "derived"``)."""
    design = base_design(spec)
    merged = {**{f"k0.margin.{env}": m for env, m in spec.k0_margin.items()}, **design}
    merged.update({k: float(v) for k, v in values.items()})
    for p in spec.search:
        if p.same_as is not None:
            merged[p.key] = merged[p.same_as]
    design = {k: v for k, v in merged.items() if k in SEARCHABLE}
    if spec.k0_mode == "derived":
        design.update(derive_k0(design, starts, {env: merged[f"k0.margin.{env}"] for env in ENVS}, spec.law))
    return design


def design_scenario_data(data: dict[str, Any], design: Mapping[str, float]) -> dict[str, Any]:
    data = copy.deepcopy(data)
    for key, value in design.items():
        _set_key(data, key, float(value))
    return data


def design_scenario(spec: TuneSpec, design: Mapping[str, float], *, name: str | None = None) -> Any:
    """The base scenario (with the overrides and the deployment) under ``design``: a
    :class:`~wmr_ftc.scenario.Scenario` ready for ``simulate``."""

    data = design_scenario_data(spec.campaign.scenario_data, design)
    data["name"] = name or f"{spec.name}-tuned"
    return scenario_from_dict(data)


# ----------------------------------------------------------------------------- evaluation
@dataclass
class DesignEvaluation:
    """One design on a paired batch of runs; ``rows`` one dict per run done."""

    design: dict[str, float]
    rows: list[dict[str, Any]]
    runs_planned: int
    stopped_early: bool
    wall_s: float
    horizon: float = math.nan

    @property
    def runs_done(self) -> int:
        return len(self.rows)

    @property
    def held(self) -> int:
        return sum(r["held"] for r in self.rows)

    @property
    def violations(self) -> int:
        return self.runs_done - self.held

    @property
    def min_margin(self) -> float:
        return min((r["margin"] for r in self.rows), default=0.0)

    @property
    def tau_peak(self) -> float:
        return max((r["tau_peak"] for r in self.rows if r["tau_peak"] is not None), default=math.nan)

    def tau_peak_median(self) -> float:
        vals = [r["tau_peak"] for r in self.rows if r["tau_peak"] is not None]
        return float(np.median(vals)) if vals else math.nan

    def u_tv_median(self) -> float:
        vals = [r["u_tv"] for r in self.rows if r.get("u_tv") is not None]
        return float(np.median(vals)) if vals else math.nan

    def status_counts(self) -> dict[str, int]:
        counts: dict[str, int] = {}
        for r in self.rows:
            counts[r["status"]] = counts.get(r["status"], 0) + 1
        return counts

    def objective(self, name: str) -> float:
        if name == "k_inf":
            return self.design["envelopes.k.k_inf"]
        if name == "k_end":
            return k_at(self.design, self.horizon)
        if name == "tau_peak":
            value = self.tau_peak
            return value if math.isfinite(value) else 1e12
        if name == "margin":
            return self.min_margin
        if name == "u_tv":
            value = self.u_tv_median()
            return value if math.isfinite(value) else 1e12
        raise AssertionError(name)

    def summary(self) -> dict[str, Any]:
        return {"runs_done": self.runs_done, "runs_planned": self.runs_planned, "held": self.held,
                "violations": self.violations, "stopped_early": self.stopped_early,
                "min_margin": self.min_margin, "tau_peak": self.tau_peak, "tau_peak_median": self.tau_peak_median(),
                "u_tv_median": self.u_tv_median(),
                "statuses": self.status_counts(), "wall_s": self.wall_s,
                "violated": _violation_counts(self.rows),
                "first_violation_s": min((float(r["violation_time"] or 0.0) for r in self.rows if not r["held"]),
                                         default=None)}


def _violation_counts(rows: Sequence[Mapping[str, Any]]) -> dict[str, int]:
    out: dict[str, int] = {}
    for r in rows:
        if r.get("violated"):
            out[r["violated"]] = out.get(r["violated"], 0) + 1
    return out


def _row(run: int, summary: Mapping[str, Any]) -> dict[str, Any]:
    peaks = [p for w in summary["windows"] for p in w["tau_peak"] if p is not None]
    t_end = float(summary["t_end"])
    tv = 0.0
    for w in summary["windows"]:   # total variation of u over the run, both wheels, per second
        span = max(0.0, min(w["t_end"], t_end) - w["t_start"])
        tv += sum(v * span for v in w["u_tv_per_s"] if v is not None)
    return {"run": run, "status": summary["status"], "held": summary["status"] == "success",
            "margin": float(summary["envelope_margin"]), "tau_peak": max(peaks) if peaks else None,
            "u_tv": tv / t_end if t_end > 0 else None,
            "violated": summary["violated_constraint"], "violation_time": summary["violation_time"],
            "max_e_over_k": summary["max_e_over_k"], "final_e": summary["final_e"]}


def run_data(campaign: Any) -> list[tuple[int, dict[str, Any]]]:
    """(run index, scenario data without the design) of every run of ``campaign``."""

    return [(run, run_scenario_data(campaign, sample_run(campaign, run), "design")) for run in range(campaign.runs)]


def evaluate_design(design: Mapping[str, float], runs: Sequence[tuple[int, dict[str, Any]]], *,
                    workers: int | None = None, batch_size: int = DEFAULT_BATCH, stop_after: int | None = None,
                    sampled: Mapping[str, Any] | None = None, name: str = "design") -> DesignEvaluation:
    """Simulate ``design`` on ``runs`` (from :func:`run_data`) through the batch API, in sub-batches.

    A run whose initial state the design cannot start from (conditions (7), (12), (19)) is a
    row with status ``infeasible``; a violated envelope a row with its constraint: failures
    are data. ``stop_after``: stop after the sub-batch in which the violations exceed it
    (the trial is then scored on the runs done). ``sampled``: replace deployment keys
    (the accuracy table's noise grid).
    """

    started = time.perf_counter()
    rows: list[dict[str, Any]] = []
    stopped = False
    # the first sub-batch is small (a design that violates early stops there), later ones larger
    bounds = [0, min(batch_size, len(runs))]
    while bounds[-1] < len(runs):
        bounds.append(min(len(runs), bounds[-1] + LATER_BATCH_FACTOR * batch_size))
    for start, end in zip(bounds[:-1], bounds[1:]):
        chunk = runs[start:end]
        scenarios, indices = [], []
        for run, data in chunk:
            d = design_scenario_data(data, design)
            if sampled:
                d["sampled"] = {**d["sampled"], **sampled}
            d["name"] = f"{name}-run{run}"
            try:
                scenarios.append(scenario_from_dict(d))
                indices.append(run)
            except ConfigError as exc:   # infeasible start (or k0 not above k_inf): no run possible
                rows.append({"run": run, "status": "infeasible", "held": False, "margin": 0.0, "tau_peak": None,
                             "u_tv": None,
                             "violated": "initial conditions (7), (12), (19)", "violation_time": 0.0,
                             "max_e_over_k": None, "final_e": None, "message": str(exc)})
        if scenarios:
            for run, summary in zip(indices, simulate_batch(scenarios, workers=workers, summary=True), strict=True):
                rows.append(_row(run, summary))
        if stop_after is not None and sum(not r["held"] for r in rows) > stop_after and end < len(runs):
            stopped = True
            break
    rows.sort(key=lambda r: r["run"])
    horizon = float(runs[0][1]["horizon"]) if runs else math.nan
    return DesignEvaluation(dict(design), rows, len(runs), stopped, time.perf_counter() - started, horizon)


# ----------------------------------------------------------------------------- the study
def wilson(held: int, n: int, confidence: float = DEFAULT_CONFIDENCE) -> tuple[float, float]:
    """Wilson score interval of a held rate (``scipy.stats.binomtest(...).proportion_ci``)."""
    from scipy.stats import binomtest

    if n == 0:
        return (0.0, 1.0)
    ci = binomtest(held, n).proportion_ci(confidence_level=confidence, method="wilson")
    return float(ci.low), float(ci.high)


def require_optuna() -> Any:
    try:
        import optuna
    except ModuleNotFoundError:
        raise ConfigError("`tune`: needs optuna, not installed; install the extra: pip install 'wmr-ftc[tune]'") \
            from None
    return optuna


def _constraints(trial: Any) -> Sequence[float]:
    return trial.user_attrs.get("constraint", [1.0])


def _sampler(spec: TuneSpec, n_done: int) -> Any:
    optuna = require_optuna()
    # re-seeded by the number of trials already told: a resumed study is as deterministic as a fresh one
    seed = spec.seed + n_done
    # optuna >= 5 reads the constraints a trial sets itself (Trial.set_constraint); before, a constraints_func
    cons = {} if _HAS_SET_CONSTRAINT() else {"constraints_func": _constraints}
    if spec.sampler == "nsga2":
        return optuna.samplers.NSGAIISampler(seed=seed, population_size=max(4, min(20, spec.trials // 5)), **cons)
    if spec.sampler == "random":
        return optuna.samplers.RandomSampler(seed=seed)
    return optuna.samplers.TPESampler(seed=seed, multivariate=True, n_startup_trials=max(5, min(20, spec.trials // 10)),
                                      **cons)


def _HAS_SET_CONSTRAINT() -> bool:
    import optuna

    return hasattr(optuna.trial.Trial, "set_constraint")


def storage_url(out: Path) -> str:
    return f"sqlite:///{(out / STUDY_FILE).resolve()}"


def open_study(spec: TuneSpec, out: str | Path) -> Any:
    """Create or resume the study in ``out/study.db`` (a different spec is refused)."""
    optuna = require_optuna()
    out = Path(out)
    out.mkdir(parents=True, exist_ok=True)
    optuna.logging.set_verbosity(optuna.logging.WARNING)
    directions = [OBJECTIVES[o][0] for o in spec.objectives]
    storage = storage_url(out)
    names = optuna.get_all_study_names(storage) if (out / STUDY_FILE).exists() else []
    if names and spec.name not in names:
        raise ConfigError(f"`{out}`: holds the tuning {names[0]!r}, not {spec.name!r}; use a new directory")
    if spec.name in names:
        study = optuna.load_study(study_name=spec.name, storage=storage)
        stored = study.user_attrs.get("spec_hash")
        if stored != spec.study_hash:
            raise ConfigError(f"`{out}`: holds a tuning of another spec (hash {str(stored)[:12]}, given "
                              f"{spec.study_hash[:12]}); use a new directory, or the same spec to resume "
                              "(only `trials`, `verify_runs`, `time_budget_s`, `workers` may change)")
        done = len(study.get_trials(deepcopy=False))
        study.sampler = _sampler(spec, done)
        return study
    study = optuna.create_study(study_name=spec.name, storage=storage, directions=directions,
                                sampler=_sampler(spec, 0))
    study.set_user_attr("spec_hash", spec.study_hash)
    study.set_user_attr("objectives", list(spec.objectives))
    return study


def trial_constraints(ev: DesignEvaluation, spec: TuneSpec) -> list[float]:
    """optuna's constraints of a trial (feasible when all are <= 0).

    [0]: 0 with at most ``max_violations`` violated runs; else the lost fraction of the
    horizon summed over the violated runs, sum (1 - t_violation / horizon) > 0, so that a
    design that keeps its envelopes longer is less infeasible (a violated trial scores as
    such, and still tells the sampler which way is better). [1]: ``min_margin`` minus the
    smallest margin of the runs (when none violated)."""
    horizon = spec.horizon
    if ev.violations > spec.max_violations:
        lost = sum(1.0 - min(horizon, float(r["violation_time"] or 0.0)) / horizon for r in ev.rows if not r["held"])
        first = max(lost, 1e-9)
    else:
        first = 0.0
    second = float(spec.min_margin - ev.min_margin) if ev.violations == 0 else 0.0
    return [float(first), second]


def accuracy_of(design: Mapping[str, float], spec: TuneSpec) -> float:
    """The design's promised accuracy as the spec measures it: k(T) (objective ``k_end``,
    the default) or k_inf (objective ``k_inf``, with the settling constraint)."""
    if "k_inf" in spec.objectives and "k_end" not in spec.objectives:
        return float(design["envelopes.k.k_inf"])
    return k_at(design, spec.horizon)


def k_at(design: Mapping[str, float], t: float) -> float:
    """The position envelope k(t) of eq (6) of ``design``."""
    k0, kinf, mu = design["envelopes.k.k0"], design["envelopes.k.k_inf"], design["envelopes.k.mu"]
    return (k0 - kinf) * math.exp(-mu * t) + kinf


def settle_excess(design: Mapping[str, float], spec: TuneSpec) -> float:
    """k(horizon) / k_inf - (1 + settle_tolerance): > 0 when the envelope has not come down
    to its promised final accuracy by the end of the runs (a promise the runs cannot test)."""
    if math.isinf(spec.settle_tolerance):
        return 0.0
    value = k_at(design, spec.horizon) / design["envelopes.k.k_inf"] - (1.0 + spec.settle_tolerance)
    return float(value) if math.isfinite(value) else 1e12


def _anchor(spec: TuneSpec, starts: Sequence[_PoseStart]) -> dict[str, float]:
    """The base (paper) design as searched values, each clipped into its range: the study's
    first trial, so the sampler starts from the published design. Derived-k0 margins are
    those the base's own k0 would have (1 - max|x(0)| / k0)."""
    base = base_design(spec)
    values: dict[str, float] = {}
    x0 = {"k": max((s.e for s in starts), default=0.0), "k2": max((abs(s.z2) for s in starts), default=0.0)}
    if starts and x0["k"] < base["envelopes.k.k0"] and x0["k2"] < base["envelopes.k2.k0"]:
        x0["k3"], x0["k4"] = _max_z34(base, base["envelopes.k.k0"], base["envelopes.k2.k0"], starts, spec.law)
    for p in spec.search:
        if p.same_as is not None:
            continue
        if p.key in MARGIN_KEYS:
            env = p.key.rsplit(".", 1)[1]
            value = 1.0 - x0[env] / base[f"envelopes.{env}.k0"] if env in x0 else spec.k0_margin[env]
        else:
            value = base[p.key]
        values[p.key] = min(p.high, max(p.low, value))
    return values


def _suggest(trial: Any, spec: TuneSpec) -> dict[str, float]:
    return {p.key: trial.suggest_float(p.key, p.low, p.high, log=p.log) for p in spec.search if p.same_as is None}


@dataclass
class TuningSummary:
    trials_run: int
    trials_total: int
    wall_s: float
    runs_simulated: int
    stopped_by_budget: bool


def run_tuning(spec: TuneSpec, out: str | Path, *, workers: int | None = None,
               progress: Callable[[str], None] | None = None) -> tuple[Any, TuningSummary]:
    """Run (or resume) the study until ``spec.trials`` trials are complete (or the time budget)."""
    require_optuna()
    from optuna.trial import TrialState

    say = progress or (lambda _m: None)
    study = open_study(spec, out)
    for t in study.get_trials(deepcopy=False, states=(TrialState.RUNNING,)):
        study.tell(t.number, state=TrialState.FAIL)   # interrupted in an earlier session
    runs = run_data(spec.campaign)
    starts = _pose_starts(_initial_states(spec, spec.campaign)) if spec.k0_mode == "derived" else []
    workers = workers if workers is not None else spec.workers
    if not study.get_trials(deepcopy=False):
        study.enqueue_trial(_anchor(spec, starts))
    started = time.perf_counter()
    n_run = simulated = 0
    by_budget = False
    while True:
        complete = len(study.get_trials(deepcopy=False, states=(TrialState.COMPLETE,)))
        if complete >= spec.trials:
            break
        if spec.time_budget_s and time.perf_counter() - started > spec.time_budget_s:
            by_budget = True
            break
        trial = study.ask()
        values = _suggest(trial, spec)
        design = complete_design(spec, values, starts)
        unsettled = settle_excess(design, spec)
        if unsettled > 0:   # k(t) does not reach k_inf within the runs: an untestable promise, not simulated
            ev = DesignEvaluation(design, [], len(runs), False, 0.0, spec.horizon)
        else:
            ev = evaluate_design(design, runs, workers=workers, batch_size=spec.batch_size,
                                 stop_after=spec.max_violations, name=f"{spec.name}-trial{trial.number}")
        simulated += ev.runs_done
        constraint = trial_constraints(ev, spec) + [unsettled]
        if unsettled > 0:   # worse than any simulated design: as if its first sub-batch failed at t = 0
            constraint[0] = float(min(spec.batch_size, len(runs)))
        trial.set_user_attr("constraint", constraint)
        if _HAS_SET_CONSTRAINT():
            trial.set_constraint("violations", constraint[0])
            trial.set_constraint("margin", constraint[1])
            trial.set_constraint("settled", constraint[2])
        trial.set_user_attr("design", design)
        trial.set_user_attr("evaluation", ev.summary())
        study.tell(trial, [ev.objective(o) for o in spec.objectives])
        n_run += 1
        feasible = all(c <= 0 for c in constraint)
        if unsettled > 0:
            say(f"trial {trial.number}: k_inf {design['envelopes.k.k_inf']:.4g} m, k(horizon) "
                f"{k_at(design, spec.horizon):.4g} m: envelope (6) does not settle within the horizon, not simulated")
            continue
        survived = [min(spec.horizon, float(r["violation_time"] or 0.0)) for r in ev.rows if not r["held"]]
        say(f"trial {trial.number}: k(T) {k_at(design, spec.horizon):.4g} m (k_inf {design['envelopes.k.k_inf']:.4g}), "
            f"{ev.held}/{ev.runs_done} held"
            + (f" (violations at {min(survived):.2f}-{max(survived):.2f} s)" if survived else "")
            + f"{' (stopped early)' if ev.stopped_early else ''}, peak |tau| {ev.tau_peak:.3g} N·m, margin "
            f"{ev.min_margin:.3f}{', feasible' if feasible else ''} ({ev.wall_s:.1f} s)")
    total = len(study.get_trials(deepcopy=False, states=(TrialState.COMPLETE,)))
    return study, TuningSummary(n_run, total, time.perf_counter() - started, simulated, by_budget)


def trial_records(study: Any) -> list[dict[str, Any]]:
    """Every complete trial as plain data: number, design, evaluation, objectives, feasible."""
    from optuna.trial import TrialState

    objectives = study.user_attrs.get("objectives", [])
    out = []
    for t in study.get_trials(deepcopy=False, states=(TrialState.COMPLETE,)):
        constraint = t.user_attrs.get("constraint", [1.0])
        out.append({"number": t.number, "params": dict(t.params), "design": t.user_attrs["design"],
                    "evaluation": t.user_attrs["evaluation"],
                    "values": dict(zip(objectives, t.values)), "constraint": constraint,
                    "feasible": all(c <= 0 for c in constraint)})
    return out


def pareto_front(records: Sequence[Mapping[str, Any]], objectives: Sequence[str]) -> list[Mapping[str, Any]]:
    """The non-dominated feasible records (sorted by the first objective)."""
    sign = {o: (1.0 if OBJECTIVES[o][0] == "minimize" else -1.0) for o in objectives}
    feas = [r for r in records if r["feasible"]]

    def vec(r: Mapping[str, Any]) -> list[float]:
        return [sign[o] * r["values"][o] for o in objectives]

    front = []
    for r in feas:
        a = vec(r)
        if not any(all(x <= y for x, y in zip(vec(q), a)) and vec(q) != a for q in feas):
            front.append(r)
    return sorted(front, key=lambda r: vec(r))


def choose_for_verification(records: Sequence[Mapping[str, Any]], objectives: Sequence[str], n: int) -> list[Mapping[str, Any]]:
    """Up to ``n`` designs to verify: spread along the feasible Pareto front (smallest k_inf
    first); without a feasible trial, the closest ones (fewest violations, largest margin)."""
    records = [r for r in records if r["evaluation"]["runs_done"] > 0]   # not simulated: never verified
    front = pareto_front(records, objectives)
    if front:
        if len(front) <= n:
            return front
        idx = sorted({round(i * (len(front) - 1) / (n - 1)) for i in range(n)}) if n > 1 else [0]
        return [front[i] for i in idx]
    ranked = sorted(records, key=lambda r: (r["evaluation"]["violations"] / max(1, r["evaluation"]["runs_done"]),
                                            -r["evaluation"]["runs_done"], -r["evaluation"]["min_margin"]))
    return ranked[:n]


# ----------------------------------------------------------------------------- verification
def verification_campaign(spec: TuneSpec, runs: int | None = None, seed: int | None = None) -> Any:
    """The held-out runs: the same distribution, another seed."""
    camp = spec.campaign.with_runs(runs or spec.verify_runs)
    return dataclasses.replace(camp, seed=spec.verify_seed if seed is None else seed)


def verified_entry(label: str, ev: DesignEvaluation, confidence: float) -> dict[str, Any]:
    low, high = wilson(ev.held, ev.runs_done, confidence)
    margins = [r["margin"] for r in ev.rows]
    return {"label": label, "design": ev.design, "runs": ev.runs_done, "held": ev.held,
            "held_rate": ev.held / ev.runs_done if ev.runs_done else math.nan, "wilson_low": low, "wilson_high": high,
            "min_margin": ev.min_margin, "margin_p05": float(np.percentile(margins, 5)) if margins else math.nan,
            "tau_peak_max": ev.tau_peak, "tau_peak_median": ev.tau_peak_median(), "u_tv_median": ev.u_tv_median(),
            "statuses": ev.status_counts(), "violated": _violation_counts(ev.rows), "wall_s": ev.wall_s}


def minimum_rate_of(spec: TuneSpec, design: Mapping[str, float], runs: Sequence[tuple[int, dict[str, Any]]], *,
                    noise: bool = True, workers: int | None = None) -> dict[str, Any]:
    """The lowest control rate (<= the deployment's) at which ``design`` holds on ``runs``
    (:func:`wmr_ftc.studies.rate.minimum_rate`, geometric bisection), with the deployment's
    noise or (``noise=False``) noise-free and with exact wheel speeds."""

    quiet = {} if noise else {"noise_x": 0.0, "noise_y": 0.0, "noise_theta": 0.0, "noise_wheel": 0.0,
                              "encoder_cpr": 0}

    def holds(rate: float) -> bool:
        ev = evaluate_design(design, runs, workers=workers, batch_size=len(runs), sampled={"rate_hz": rate, **quiet})
        return ev.violations == 0

    high = float(spec.deployment["rate_hz"])
    return minimum_rate(holds, low=min(RATE_LOW, high / 2), high=high)


def verify(spec: TuneSpec, candidates: Sequence[Mapping[str, Any]], *, workers: int | None = None,
           progress: Callable[[str], None] | None = None) -> tuple[dict[str, Any], dict[int, DesignEvaluation]]:
    """Re-run the paper's (base) design and each candidate on the same fresh runs; returns
    the JSON-ready verification and each candidate's evaluation by trial number."""
    say = progress or (lambda _m: None)
    runs = run_data(verification_campaign(spec))
    out: dict[str, Any] = {"runs": len(runs), "seed": spec.verify_seed, "designs": []}
    ev = evaluate_design(base_design(spec), runs, workers=workers, batch_size=max(spec.batch_size, 50),
                         name="paper")
    out["paper"] = verified_entry("paper design", ev, spec.confidence)
    evals: dict[int, DesignEvaluation] = {}
    say(f"verify paper design: {ev.held}/{ev.runs_done} held ({ev.wall_s:.0f} s)")
    for rec in candidates:
        ev = evaluate_design(rec["design"], runs, workers=workers, batch_size=max(spec.batch_size, 50),
                             name=f"trial{rec['number']}")
        entry = verified_entry(f"trial {rec['number']}", ev, spec.confidence)
        entry["trial"] = rec["number"]
        entry["tuning"] = rec["evaluation"]
        out["designs"].append(entry)
        evals[rec["number"]] = ev
        say(f"verify trial {rec['number']}: {ev.held}/{ev.runs_done} held, Wilson low {entry['wilson_low']:.4f} "
            f"({ev.wall_s:.0f} s)")
    accepted = [d for d in out["designs"] if d["wilson_low"] >= spec.accept_lower_bound]
    if accepted:
        best = min(accepted, key=lambda d: (accuracy_of(d["design"], spec), d["tau_peak_max"]))
        out["tuned"] = {"trial": best["trial"], "accepted": True}
    elif out["designs"]:
        best = max(out["designs"], key=lambda d: (d["wilson_low"], d["min_margin"]))
        out["tuned"] = {"trial": best["trial"], "accepted": False}
    return out, evals


# ----------------------------------------------------------------------------- accuracy table
def accuracy_table(spec: TuneSpec, records: Sequence[Mapping[str, Any]], tuned: Mapping[str, float] | None, *,
                   workers: int | None = None, progress: Callable[[str], None] | None = None) -> dict[str, Any]:
    """The smallest k_inf found per (pose noise, encoder counts) cell at the deployment's rate.

    Candidates: the tuned design, the base (paper) design and up to ``accuracy.candidates`` designs of the study
    spread over its k_inf range (in each k_inf bin the one that did best at the deployment);
    per cell they are tried from the smallest k_inf up, and the first that holds every one
    of ``accuracy.runs`` fresh runs is the cell's promise. Heading noise scales with the
    pose noise as in the deployment (sigma_theta / sigma_pose; 1 rad/m if it is noise-free).
    """
    say = progress or (lambda _m: None)
    dep = spec.deployment
    ratio = dep["noise_theta"] / dep["noise_x"] if dep["noise_x"] > 0 else 1.0
    cands = _accuracy_candidates(records, spec.accuracy_candidates) + [base_design(spec)]
    if tuned is not None:
        cands.append(dict(tuned))
    uniq: dict[float, dict[str, float]] = {}
    for d in sorted(cands, key=lambda d: accuracy_of(d, spec)):
        uniq.setdefault(round(accuracy_of(d, spec), 12), d)
    ordered = list(uniq.values())
    runs = run_data(verification_campaign(spec, runs=spec.accuracy_runs, seed=spec.seed + ACCURACY_SEED_OFFSET))
    cells = []
    for pose in spec.accuracy_noise_pose:
        for cpr in spec.accuracy_cpr:
            noise = {"noise_x": pose, "noise_y": pose, "noise_theta": pose * ratio, "encoder_cpr": cpr}
            found = None
            tried = 0
            for d in ordered:
                tried += 1
                ev = evaluate_design(d, runs, workers=workers, batch_size=spec.batch_size, stop_after=0,
                                     sampled=noise)
                if ev.violations == 0 and ev.runs_done == len(runs):
                    found = {"accuracy": accuracy_of(d, spec), "k_inf": d["envelopes.k.k_inf"],
                             "k_end": k_at(d, spec.horizon), "min_margin": ev.min_margin, "tau_peak": ev.tau_peak}
                    break
            cells.append({"noise_pose": pose, "noise_theta": pose * ratio, "encoder_cpr": cpr, "found": found,
                          "tried": tried})
            say(f"accuracy: pose {pose:g} m, cpr {cpr}: " + (f"{found['accuracy']:.4g} m" if found else "none held"))
    return {"rate_hz": dep["rate_hz"], "runs": len(runs), "candidates": len(ordered),
            "candidate_accuracy": [accuracy_of(d, spec) for d in ordered], "theta_per_pose": ratio, "cells": cells}


def _accuracy_candidates(records: Sequence[Mapping[str, Any]], n: int) -> list[dict[str, float]]:
    records = [r for r in records if r["evaluation"]["runs_done"] > 0]
    if not records:
        return []
    kinf = np.array([r["values"].get("k_end", r["design"]["envelopes.k.k_inf"]) for r in records])
    lo, hi = float(kinf.min()), float(kinf.max())
    edges = np.geomspace(lo, hi * (1 + 1e-12), n + 1) if hi > lo else np.array([lo, hi * (1 + 1e-12) + 1e-300])
    out = []
    for a, b in zip(edges[:-1], edges[1:]):
        members = [r for r, k in zip(records, kinf) if a <= k < b or (b == edges[-1] and k == hi)]
        if members:
            best = max(members, key=lambda r: (r["evaluation"]["held"] / max(1, r["evaluation"]["runs_done"]),
                                               r["evaluation"]["runs_done"], r["evaluation"]["min_margin"]))
            out.append(dict(best["design"]))
    return out


# ----------------------------------------------------------------------------- the whole tool
@dataclass
class TuneReport:
    out: Path
    tuning: TuningSummary
    verification: dict[str, Any]
    accuracy: dict[str, Any] | None
    headline: str
    files: list[str]


def tune(spec: TuneSpec, out: str | Path, *, workers: int | None = None, verify_runs: bool = True,
         accuracy: bool = True, figures: bool = True, progress: Callable[[str], None] | None = None) -> TuneReport:
    """Tune, verify, tabulate and report into ``out`` (``report.md``, ``tuned.toml``,
    ``tune.json``, ``study.db``, figures). Running it again on ``out`` resumes the study."""

    say = progress or (lambda _m: None)
    out = Path(out)
    if out.exists() and not out.is_dir():
        raise ConfigError(f"`{out}`: exists and is not a directory; choose a new or empty directory")
    if out.is_dir() and any(out.iterdir()) and not (out / STUDY_FILE).exists():
        raise ConfigError(f"`{out}`: exists, is not empty and holds no tuning ({STUDY_FILE}); "
                          "choose a new or empty directory")
    workers = workers if workers is not None else spec.workers
    study, summary = run_tuning(spec, out, workers=workers, progress=progress)
    (out / SPEC_COPY).write_text("# The normalised tune spec (base scenario and deployment inlined).\n"
                                 + tomli_w.dumps(_drop_none(spec.document)), encoding="utf-8")
    records = trial_records(study)
    runs = run_data(spec.campaign)
    paper_tuning = evaluate_design(base_design(spec), runs, workers=workers, batch_size=spec.batch_size,
                                   name="paper").summary()
    verification: dict[str, Any] = {}
    tuned_design = None
    tuned_eval = None
    rate: dict[str, Any] = {}
    if verify_runs and records:
        chosen = choose_for_verification(records, spec.objectives, spec.verify_designs)
        verification, evals = verify(spec, chosen, workers=workers, progress=progress)
        if "tuned" in verification:
            tuned_eval = evals[verification["tuned"]["trial"]]
            rec = next(r for r in records if r["number"] == verification["tuned"]["trial"])
            tuned_design = rec["design"]
            vruns = run_data(verification_campaign(spec, runs=min(RATE_RUNS, spec.verify_runs)))
            rate = {"with_noise": minimum_rate_of(spec, tuned_design, vruns, workers=workers),
                    "noise_free": minimum_rate_of(spec, tuned_design, vruns, noise=False, workers=workers)}
            say(f"minimum rate: {rate['with_noise']['min_rate_hz']} Hz with the deployment's noise")
            scn = design_scenario(spec, tuned_design)
            header = (f"# Tuned by `wmr-ftc tune` (trial {rec['number']} of {spec.name!r}): "
                      f"{'accepted' if verification['tuned']['accepted'] else 'NOT accepted (closest design)'}; "
                      "see report.md.\n# Simulate: wmr-ftc simulate tuned.toml --out DIR\n")
            (out / "tuned.toml").write_text(header + scenario_to_toml(scn), encoding="utf-8")
    acc = None
    if accuracy and spec.accuracy_runs > 0 and records:
        acc = accuracy_table(spec, records, tuned_design, workers=workers, progress=progress)
    data = {"spec_hash": spec.hash, "tuning": dataclasses.asdict(summary), "trials": records,
            "paper_on_tuning_runs": paper_tuning, "verification": verification, "minimum_rate": rate,
            "accuracy": acc, "deployment": spec.deployment}
    write_json(out / "tune.json", data)
    files = ["report.md", "tune.json", STUDY_FILE, SPEC_COPY] + (["tuned.toml"] if tuned_design else [])
    if figures:
        files += _figures(spec, out, records, paper_tuning, verification, tuned_design, tuned_eval)
    text, headline = report_markdown(spec, data, files)
    (out / "report.md").write_text(text, encoding="utf-8")
    return TuneReport(out, summary, verification, acc, headline, files)


def _drop_none(data: Any) -> Any:
    if isinstance(data, dict):
        return {k: _drop_none(v) for k, v in data.items() if v is not None}
    return data


# ----------------------------------------------------------------------------- figures
def _figures(spec: TuneSpec, out: Path, records: Sequence[Mapping[str, Any]], paper: Mapping[str, Any],
             verification: Mapping[str, Any], tuned: Mapping[str, float] | None,
             tuned_eval: DesignEvaluation | None) -> list[str]:
    from matplotlib.figure import Figure

    files = []
    fig = Figure(figsize=(7, 4.8), layout="constrained")
    ax = fig.add_subplot()
    feas = [r for r in records if r["feasible"]]
    infeas = [r for r in records if not r["feasible"]]

    def peak(ev: Mapping[str, Any]) -> float:
        v = ev["tau_peak"]
        return v if v is not None and math.isfinite(v) else math.nan

    def acc(d: Mapping[str, float]) -> float:
        return accuracy_of(d, spec)

    simulated = [r for r in infeas if r["evaluation"]["runs_done"] > 0]
    ax.scatter([acc(r["design"]) for r in simulated], [peak(r["evaluation"]) for r in simulated],
               marker="x", color="0.6", s=18, label="violated on the tuning runs")
    ax.scatter([acc(r["design"]) for r in feas], [peak(r["evaluation"]) for r in feas],
               color="tab:blue", s=22, label="every run held")
    front = pareto_front(records, (("k_end" if "k_end" in spec.objectives else "k_inf"), "tau_peak")) \
        if feas and "tau_peak" in spec.objectives else []
    if front:
        ax.plot([acc(r["design"]) for r in front], [peak(r["evaluation"]) for r in front],
                "-", color="tab:blue", lw=1, label="Pareto front (accuracy, peak |tau|)")
    pd = base_design(spec)
    ax.scatter([acc(pd)], [peak(paper)], marker="*", s=160, color="tab:red", zorder=5,
               label=f"paper design ({paper['held']}/{paper['runs_done']} held)")
    for d in verification.get("designs", []):
        ax.annotate(f"#{d['trial']}: {100 * d['held_rate']:.1f} %", (acc(d["design"]),
                    d["tuning"]["tau_peak"]), fontsize=7, xytext=(4, 4), textcoords="offset points")
    ax.set_xscale("log")
    from matplotlib.ticker import NullFormatter

    ax.xaxis.set_minor_formatter(NullFormatter())   # decade labels only (minor ones overlap)
    ax.set_xlabel("promised accuracy " + ("k_inf" if "k_end" not in spec.objectives else
                                           f"k(T), T = {spec.horizon:g} s") + " (m)")
    ax.set_ylabel("peak |tau| over the tuning runs (N·m)")
    ax.set_title(f"{spec.name}: trials on the tuning runs (labels: held-out held rate)")
    ax.grid(True, which="both", alpha=0.3)
    ax.legend(fontsize=7)
    fig.savefig(out / "pareto.png", dpi=120)
    files.append("pareto.png")
    if tuned is not None and tuned_eval is not None:
        camp = verification_campaign(spec)
        pick = _representative(spec, camp, tuned_eval)
        data = run_scenario_data(camp, sample_run(camp, pick), "design")
        d = design_scenario_data(data, tuned)
        d["name"] = f"{spec.name}-tuned-run{pick}"

        try:
            res = simulate(scenario_from_dict(d))
        except ConfigError:
            res = None
        if res is not None and len(res.t):
            fig = Figure(figsize=(8, 7), layout="constrained")
            axes = fig.subplots(3, 1, sharex=True)
            t = res.t
            axes[0].plot(t, res["e"] / res["k"], lw=0.8)
            axes[0].set_ylabel("e / k")
            axes[1].plot(t, np.abs(res["z3"]) / res["k3"], lw=0.8, label="|z3|/k3")
            axes[1].plot(t, np.abs(res["z4"]) / res["k4"], lw=0.8, label="|z4|/k4")
            axes[1].legend(fontsize=7)
            axes[1].set_ylabel("|z| / k")
            axes[2].plot(t, np.abs(res["u1"]), lw=0.6, label="|u1|")
            axes[2].plot(t, np.abs(res["u2"]), lw=0.6, label="|u2|")
            axes[2].legend(fontsize=7)
            axes[2].set_ylabel("|u| (N·m)")
            axes[2].set_xlabel("t (s)")
            for ax in axes:
                ax.axhline(1.0 if ax is not axes[2] else spec.deployment["u_max"], color="k", lw=0.5, ls="--")
                ax.grid(True, alpha=0.3)
            onsets = [data["faults"][w].get("onset") for w in ("right", "left")
                      if data["faults"][w].get("kind") != "healthy"]
            for o in onsets:
                if o is not None:
                    for ax in axes:
                        ax.axvline(o, color="tab:red", lw=0.6, ls=":")
            axes[0].set_title(f"tuned design on held-out run {pick} ({res.status}); dotted: fault onsets")
            fig.savefig(out / "tuned_run.png", dpi=120)
            files.append("tuned_run.png")
    return files


def _representative(spec: TuneSpec, camp: Any, ev: DesignEvaluation) -> int:
    """The held-out run with the median envelope margin among those whose faults both start
    inside the horizon (and that the design could start)."""

    horizon = spec.horizon
    rows = [r for r in ev.rows if r["status"] != "infeasible"] or list(ev.rows)

    def faulty(run: int) -> bool:
        data = run_scenario_data(camp, sample_run(camp, run), "design")
        return all(data["faults"][w].get("kind") != "healthy" and float(data["faults"][w].get("onset", 0.0)) < horizon
                   for w in ("right", "left"))

    pool = [r for r in rows[:200] if faulty(r["run"])] or rows
    pool.sort(key=lambda r: r["margin"])
    return int(pool[len(pool) // 2]["run"])


# ----------------------------------------------------------------------------- the report
_SHORT = {"controller.lambda1": "λ1", "controller.lambda2": "λ2", "controller.lambda3": "λ3"}


def _short(key: str) -> str:
    if key in _SHORT:
        return _SHORT[key]
    _, env, p = key.split(".")
    return f"{env}.{p}"


def _fmt(v: Any, digits: int = 4) -> str:
    if v is None or (isinstance(v, float) and not math.isfinite(v)):
        return "—"
    if isinstance(v, float):
        return f"{v:.{digits}g}"
    return str(v)


def _design_table(entries: Sequence[tuple[str, Mapping[str, float]]]) -> list[str]:
    keys = list(SEARCHABLE)
    lines = ["| parameter | " + " | ".join(label for label, _ in entries) + " |",
             "|---|" + "---|" * len(entries)]
    for k in keys:
        lines.append(f"| {_short(k)} | " + " | ".join(_fmt(d[k]) for _, d in entries) + " |")
    return lines


def report_markdown(spec: TuneSpec, data: Mapping[str, Any], files: Sequence[str]) -> tuple[str, str]:
    """``(report.md text, one-line headline)``."""
    dep = data["deployment"]
    tun = data["tuning"]
    records = data["trials"]
    ver = data["verification"]
    feas = [r for r in records if r["feasible"]]
    stopped = sum(r["evaluation"]["stopped_early"] for r in records)
    lines = [f"# Tuning `{spec.name}`: envelopes and gains for the deployment", ""]
    lines += ["## The question", "",
              f"Base scenario `{spec.base_source}` (law `{spec.law}`, horizon {spec.horizon:g} s) under sampled-data "
              f"control at **{dep['rate_hz']:g} Hz**{', one-sample delay' if dep['delay'] else ''}, pose noise "
              f"σ = {dep['noise_x']:g} m (x, y), σθ = {dep['noise_theta']:g} rad, wheel-speed noise "
              f"{dep['noise_wheel']:g} rad/s, encoders {dep['encoder_cpr'] or 'exact'} counts/rev, |u| ≤ "
              f"{dep['u_max']:g} N·m, |u̇| ≤ {dep['u_rate_max']:g} N·m/s; plant sub-step {dep['max_step']:g} s.",
              "", "Fault and disturbance distribution (campaign syntax, each run's noise seed drawn too):", ""]
    for key, dist in spec.campaign.samples:
        lines.append(f"- `{key}`: {json.dumps(dist.to_dict())}")
    lines += ["", "Searched: " + ", ".join(
        f"`{p.key}` ∈ [{p.low:g}, {p.high:g}]{' (log)' if p.log else ''}" if p.same_as is None
        else f"`{p.key}` = `{p.same_as}`" for p in spec.search) + ".",
        f"k0: {'derived: k0 = max(|x(0)|, k_inf) / (1 − margin) over the base, tuning and support-corner initial states, x = e, z2, z3, z4 (conditions (7), (12), (19)); margins ' + ', '.join(f'{e} {m:g}' for e, m in spec.k0_margin.items()) + ' unless searched' if spec.k0_mode == 'derived' else 'searched or fixed at the base'}.",
        f"Objectives: {', '.join(f'{o} ({OBJECTIVES[o][0]}: {OBJECTIVES[o][1]})' for o in spec.objectives)}; "
        f"subject to at most {spec.max_violations} violated run(s) per trial"
        + ("" if math.isinf(spec.settle_tolerance) else
           f", k(T) ≤ {1 + spec.settle_tolerance:g} k_inf (the promise is reached, and so tested, within the runs; "
           "designs that do not settle are scored infeasible without simulation)")
        + (f" and an envelope margin ≥ {spec.min_margin:g}" if spec.min_margin else "") + ".", ""]
    lines += ["## The study", "",
              f"optuna, sampler `{spec.sampler}` (seed {spec.seed}, constrained multi-objective), study in `study.db` "
              f"(resume: run the same command again; inspect: `optuna.load_study(study_name={spec.name!r}, "
              f"storage=\"sqlite:///study.db\")`). {tun['trials_total']} trials complete ({tun['trials_run']} in this "
              f"session, {tun['wall_s']:.0f} s, {tun['runs_simulated']} runs simulated: "
              f"{tun['runs_simulated'] / tun['wall_s'] if tun['wall_s'] > 0 else float('nan'):.1f} runs/s"
              f"{'; stopped by the time budget' if tun['stopped_by_budget'] else ''}), "
              f"{spec.runs_per_trial} paired runs per trial (seed {spec.seed}), sub-batches of {spec.batch_size}: "
              f"{stopped} trials stopped early after violations, {len(feas)} held every run.", ""]
    paper = data["paper_on_tuning_runs"]
    lines += [f"The paper's design on the same tuning runs: {paper['held']}/{paper['runs_done']} held"
              + (f" (violated: {', '.join(f'{k} ×{v}' for k, v in paper['violated'].items())})" if paper['violated']
                 else "") + f", peak |τ| {_fmt(paper['tau_peak'])} N·m.", ""]
    front = pareto_front(records, spec.objectives)
    if front:
        lines += ["Pareto front (feasible trials):", "",
                  "| trial | k_inf (m) | k(T) (m) | peak \\|τ\\| (N·m) | min margin | λ1 | λ2 | λ3 | k2.k_inf | k3.k_inf | "
                  "k4.k_inf |", "|---|---|---|---|---|---|---|---|---|---|---|"]
        for r in front[:20]:
            d, ev = r["design"], r["evaluation"]
            lines.append(f"| {r['number']} | {_fmt(d['envelopes.k.k_inf'])} | {_fmt(k_at(d, spec.horizon))} | "
                         f"{_fmt(ev['tau_peak'])} | "
                         f"{_fmt(ev['min_margin'], 3)} | {_fmt(d['controller.lambda1'], 3)} | "
                         f"{_fmt(d['controller.lambda2'], 3)} | {_fmt(d['controller.lambda3'], 3)} | "
                         f"{_fmt(d['envelopes.k2.k_inf'], 3)} | {_fmt(d['envelopes.k3.k_inf'], 3)} | "
                         f"{_fmt(d['envelopes.k4.k_inf'], 3)} |")
        lines.append("")
    else:
        lines += ["**No trial held every tuning run.** The closest designs (fewest violations) were verified below.",
                  ""]
    if "pareto.png" in files:
        lines += ["![Pareto front](pareto.png)", ""]
    headline = f"{spec.name}: {tun['trials_total']} trials, {len(feas)} feasible"
    if ver:
        n = ver["runs"]
        lines += ["## Held-out verification", "",
                  f"{n} fresh runs (seed {ver['seed']}), the same for every design; held = every envelope kept by the "
                  f"TRUE state for the whole horizon; {100 * spec.confidence:g} % Wilson interval "
                  "(`scipy.stats.binomtest(...).proportion_ci(method=\"wilson\")`).", "",
                  "| design | k_inf (m) | k(T) (m) | held | held rate | Wilson interval | min margin | 5th pct margin | "
                  "peak \\|τ\\| max | median | TV of u (N·m/s, median) | violated |",
                  "|---|---|---|---|---|---|---|---|---|---|---|---|"]
        for e in [ver["paper"], *ver["designs"]]:
            lines.append(f"| {e['label']} | {_fmt(e['design']['envelopes.k.k_inf'])} | "
                         f"{_fmt(k_at(e['design'], spec.horizon))} | {e['held']}/{e['runs']} | "
                         f"{100 * e['held_rate']:.1f} % | {100 * e['wilson_low']:.1f}–{100 * e['wilson_high']:.1f} % | "
                         f"{_fmt(e['min_margin'], 3)} | {_fmt(e['margin_p05'], 3)} | {_fmt(e['tau_peak_max'], 3)} | "
                         f"{_fmt(e['tau_peak_median'], 3)} | {_fmt(e.get('u_tv_median'), 3)} | "
                         + (", ".join(f"{k} ×{v}" for k, v in e["violated"].items()).replace("|", "\\|") or "—")
                         + " |")
        lines.append("")
        tuned = ver.get("tuned")
        if tuned:
            best = next(d for d in ver["designs"] if d["trial"] == tuned["trial"])
            if tuned["accepted"]:
                lines += [f"**Tuned design: trial {tuned['trial']}**, the smallest promised accuracy among the verified designs "
                          f"whose Wilson lower bound reaches {100 * spec.accept_lower_bound:g} %: promised accuracy "
                          f"**k(T) = {k_at(best['design'], spec.horizon):.4g} m** at the end of the {spec.horizon:g} s "
                          f"runs (k_inf = {best['design']['envelopes.k.k_inf']:.4g} m beyond it), held in "
                          f"{best['held']}/{best['runs']} held-out runs ({100 * best['wilson_low']:.1f}–"
                          f"{100 * best['wilson_high']:.1f} %). Written to `tuned.toml`.", ""]
                headline += (f"; tuned trial {tuned['trial']}: k(T) {k_at(best['design'], spec.horizon):.4g} m, "
                             f"k_inf {best['design']['envelopes.k.k_inf']:.4g} m, "
                             f"held {best['held']}/{best['runs']} (Wilson {100 * best['wilson_low']:.1f}–"
                             f"{100 * best['wilson_high']:.1f} %)")
            else:
                lines += [f"**No verified design reaches a Wilson lower bound of {100 * spec.accept_lower_bound:g} % in "
                          f"the searched ranges.** The closest is trial {tuned['trial']} (k(T) = "
                          f"{k_at(best['design'], spec.horizon):.4g} m, k_inf = "
                          f"{best['design']['envelopes.k.k_inf']:.4g} m, {best['held']}/{best['runs']} held, "
                          f"{100 * best['wilson_low']:.1f}–{100 * best['wilson_high']:.1f} %), written to `tuned.toml` "
                          "as the closest design, not as a tuned one.", ""]
                headline += (f"; NO design accepted; closest trial {tuned['trial']}: held {best['held']}/{best['runs']}")
            lines += _design_table([("paper", ver["paper"]["design"]), (f"trial {tuned['trial']}", best["design"])])
            lines.append("")
        rate = data.get("minimum_rate") or {}
        if rate:
            def fmt_rate(r: Mapping[str, Any]) -> str:
                if r["min_rate_hz"] is None:
                    return f"fails at {r['max_failing_hz']:g} Hz"
                if r["bracket"] == "holds_at_low":
                    return f"≤ {r['min_rate_hz']:g} Hz"
                return f"{r['min_rate_hz']:.1f} Hz (fails at {r['max_failing_hz']:.1f} Hz)"

            lines += [f"Minimum control rate of the tuned design (geometric bisection up to the deployment's "
                      f"{dep['rate_hz']:g} Hz, on {min(RATE_RUNS, spec.verify_runs)} held-out runs, "
                      f"`wmr_ftc.studies.rate.minimum_rate`): with the deployment's noise and encoders "
                      f"{fmt_rate(rate['with_noise'])}; noise-free with exact wheel speeds "
                      f"{fmt_rate(rate['noise_free'])}.", ""]
        if "tuned_run.png" in files:
            lines += ["![tuned design on a representative faulty run](tuned_run.png)", ""]
    acc = data.get("accuracy")
    acc_name = "k_inf" if accuracy_of({"envelopes.k.k_inf": 1.0, "envelopes.k.k0": 2.0, "envelopes.k.mu": 0.0},
                                      spec) == 1.0 else "k(T)"
    if acc:
        lines += ["## The accuracy your sensors can promise", "",
                  f"The smallest promised accuracy {acc_name} (m) among {acc['candidates']} designs (of the study, the "
                  f"paper's, the tuned; {', '.join(_fmt(k, 3) for k in acc['candidate_accuracy'])}) that held all "
                  f"{acc['runs']} fresh runs at "
                  f"{acc['rate_hz']:g} Hz, per pose noise and encoder resolution; σθ = "
                  f"{acc['theta_per_pose']:g} rad/m × σ_pose. A full re-tuning per cell could only find smaller "
                  "values; \"none\" means none of these designs held there. This is a screening: "
                  f"{acc['runs']}/{acc['runs']} held is a Wilson lower bound of "
                  f"{100 * wilson(acc['runs'], acc['runs'])[0]:.0f} %, so a marginal design (one whose held-out rate "
                  "is below 100 %) can hold in one cell and not in its neighbour by chance; verify a cell's design "
                  "with its own `wmr-ftc tune` run before promising it.", ""]
        cprs = sorted({c["encoder_cpr"] for c in acc["cells"]})
        lines += ["| σ_pose (m) | " + " | ".join(f"{c} cpr" if c else "exact speeds" for c in cprs) + " |",
                  "|---|" + "---|" * len(cprs)]
        for pose in sorted({c["noise_pose"] for c in acc["cells"]}):
            row = []
            for c in cprs:
                cell = next(x for x in acc["cells"] if x["noise_pose"] == pose and x["encoder_cpr"] == c)
                row.append(_fmt(cell["found"]["accuracy"], 3) if cell["found"] else "none")
            lines.append(f"| {pose:g} | " + " | ".join(row) + " |")
        lines.append("")
    lines += ["## What this shows and what it does not", "",
              "Theorem 1 of the paper is a continuous-time result for exact state feedback: it says nothing about a "
              "controller sampled at a finite rate, behind a computation delay, on noisy poses and quantised "
              "encoder speeds, through a saturating actuator. Under those conditions the barrier functions can be "
              "driven to their envelopes by measurement error alone, so no design here carries the theorem's "
              "guarantee. What this report shows is **empirical**: the fraction of held-out runs, drawn from the "
              "stated fault, disturbance, initial-state and noise distribution, in which the TRUE state kept every "
              "envelope, with its Wilson interval. It says nothing about faults, noise levels, rates or horizons "
              "outside that distribution, and the plant is the simulated model (its parameters assumed, see the "
              "README), integrated by RK4 with the stated sub-step.", ""]
    lines += ["## Files", "", ", ".join(f"`{f}`" for f in files), ""]
    return "\n".join(lines), headline


__all__ = ["TuneSpec", "SearchParam", "load_tune_spec", "tune_spec_from_dict", "base_design", "derive_k0",
           "complete_design", "design_scenario", "evaluate_design", "DesignEvaluation", "run_data", "run_tuning",
           "trial_records", "pareto_front", "verify", "wilson", "minimum_rate_of", "accuracy_table", "tune",
           "TuneReport", "OBJECTIVES", "SEARCHABLE"]
