"""``wmr-ftc stress rate``: how slow may the control loop be, on the loop the robot runs.

For each rated law (the scenario's own by default, a built-in, a user law or a baseline,
``--laws``) on a scenario (the paper's by default, or any preset or TOML file):

* the loop is the scenario's **deployment** (its ``[sampled]`` section: delay, noise,
  encoders, command limits, clamp margin, sub-step) with the rate varied, or, with
  ``ideal=True`` (``--ideal``), the **ideal** loop: zero-order hold, no delay, exact
  state, no command limits (the deployment's clamp margin and sub-step kept). A scenario
  without ``[sampled]`` has the ideal loop as its deployment, and the report says so;
* the margin sweep: min_t,i (1 - |z_i| / k_i) at :data:`SWEEP_RATES` (plotted);
* the lowest rate that holds, by geometric bisection (:func:`minimum_rate`) below the
  lowest sweep rate that holds;
* the **verification** above it (:func:`verify_rates`): every tested rate (bisection,
  sweep, verification) at or above the minimum is checked, and the result is reported as
  what was measured (:func:`rate_verdict`): "held at every tested rate from X Hz up to
  Y Hz" or "not monotone: fails at ...";
* with noise in the loop, each tested rate is run with ``seeds`` noise realisations
  (seeds s, s+1, ...; default :data:`DEFAULT_NOISY_SEEDS`), and a rate holds when every
  realisation kept every envelope: a claim about those seeded realisations, not a
  probability (the report gives the Wilson lower bound that n/n held implies);
* with ``noise=True`` (``--noise``), also the ideal loop with the sensor noise of
  :data:`NOISE` and the control fluctuation (total variation of u per second) against the
  noise level (multiples of :data:`NOISE`) at :data:`NOISE_STUDY_RATE`.

A horizon that ends before the scenario's first fault is refused (the minimum rate of
runs in which no fault happens does not answer the question); a scenario without faults
is studied as such and says so. Writes ``rate.md``, ``rate.json``, ``rate_margin.png``
(and ``rate_noise.png``) under ``--out``.
"""

from __future__ import annotations

import dataclasses
import math
from typing import Any, Callable, Sequence

import numpy as np

from ..engines.sampled import simulate_sampled
from ..errors import ConfigError
from ..faults import first_fault_start
from ..metrics import envelope_margin, window_metrics
from ..presets import paper_scenario
from ..scenario import SampledData, Scenario

# sensor noise of the "with noise" study (std): pose x, y (m), heading (rad), wheel speeds (rad/s)
NOISE = {"noise_x": 1e-5, "noise_y": 1e-5, "noise_theta": 1e-4, "noise_wheel": 0.01}
NOISE_KEYS = tuple(NOISE)
RATE_LOW, RATE_HIGH = 5.0, 5000.0          # Hz, the bracket (both ends are tested)
REL_TOL = 0.02                             # bisection stops when hi / lo < 1 + REL_TOL
# 16 rates, ratio 1.585, from 5 Hz (below the 55-106 Hz under which the built-in laws fail on
# the paper's scenario, ideal loop, 60 s: the plot shows the failures) to the bracket's top
SWEEP_RATES = tuple(float(r) for r in np.round(np.geomspace(RATE_LOW, RATE_HIGH, 16), 1))
# The verification above the minimum m: rates m * VERIFY_RATIO**i up to VERIFY_SPAN * m.
# Independent checks found failures above a bisected minimum at 1.02-1.08 m (variable_gain,
# 64.9 Hz reported, failing at 66-70 Hz) and 1.08-1.26 m (fixed_gain, 158 Hz, failing at
# 170-200 Hz): the narrowest window, 66-70 Hz, spans 6 %, so a 5 % grid puts a tested rate
# in each; up to 2 m it costs floor(log 2 / log 1.05) = 14 rates, about the bisection's own
# count. Above 2 m the sweep's 1.585 ratio tests the rest: a failure window narrower than
# that can be missed, and the report counts the rates it tested.
VERIFY_RATIO = 1.05
VERIFY_SPAN = 2.0
# noise realisations per tested rate on a noisy loop: 4/4 held is a 95 % Wilson lower bound
# of 51 % on the per-run held probability, so the claim is the realisations', stated as such
DEFAULT_NOISY_SEEDS = 4
# The encoder speed estimate (floor(q_k/dq) - floor(q_k-1/dq)) dq / T is off the interval's
# mean speed by less than one count per interval, the quantum dq / T = 2 pi / cpr * rate
# (rad/s), and that error enters the measured z3, z4 whole. The laws keep the MEASURED
# z3 inside k3; at steady state the true |z3| then has k3_inf - quantum of room. "Comparable":
# the quantum takes at least half of that room (ratio >= 0.5); at ratio >= 1 the
# measurement alone can reach the envelope with the true error zero. Independent checks:
# 100 % held at ratio 0.33 (200 Hz, 4096 cpr, k3_inf 0.93 rad/s), 86 % at 3.3 (500 Hz, 1024 cpr).
QUANTUM_WARN_RATIO = 0.5
NOISE_LEVELS = (0.0, 0.3, 1.0, 3.0, 10.0)  # multiples of NOISE
NOISE_STUDY_RATE = 1000.0                  # Hz


# ----------------------------------------------------------------------------- the loops
def ideal_loop(deployment: SampledData | None = None) -> SampledData:
    """The ideal loop: zero-order hold, no delay, exact state and wheel speeds, no command
    limits; the deployment's clamp margin and RK4 sub-step kept (numerics, not hardware)."""
    base = deployment or SampledData()
    return SampledData(rate_hz=base.rate_hz, epsilon=base.epsilon, max_step=base.max_step)


def loop_of(scenario: Scenario, *, ideal: bool) -> tuple[str, SampledData]:
    """``(label, settings)`` of the rated loop: ``"ideal"`` or ``"deployment"`` (the
    scenario's ``[sampled]``; the ideal loop when it has none)."""
    if ideal or scenario.sampled is None:
        return ("ideal", ideal_loop(scenario.sampled))
    return ("deployment", scenario.sampled)


def delay_text(delay: Any) -> str:
    """``sampled.delay`` in words (true / false, or a count of samples)."""
    n = int(delay)
    return "no computation delay" if n == 0 else ("one-sample computation delay" if n == 1
                                                  else f"{n}-sample computation delay")


def describe_loop(label: str, loop: SampledData, *, has_section: bool, asked_ideal: bool) -> str:
    """One sentence: which loop was rated, with its settings."""
    parts = [delay_text(loop.delay)]
    noise = [f"{n} {getattr(loop, n):g}" for n in NOISE_KEYS if getattr(loop, n) > 0]
    parts.append("sensor noise std " + ", ".join(noise) + " (m, rad, rad/s)" if noise else "exact measurements")
    parts.append(f"encoders {loop.encoder_cpr} counts/rev" if loop.encoder_cpr else "exact wheel speeds")
    parts.append(f"|u| <= {loop.u_max:g} N·m, |du/dt| <= {loop.u_rate_max:g} N·m/s")
    parts.append(f"clamp margin {loop.epsilon:g}, RK4 sub-step <= {loop.max_step:g} s")
    if label == "deployment":
        head = "the scenario's own deployment (`[sampled]`, the rate varied; `--ideal` for the ideal loop)"
    elif asked_ideal:
        head = "the ideal loop (`--ideal`; the scenario's deployment not used)"
    elif has_section:
        head = "the ideal loop"
    else:
        head = "the ideal loop: the scenario has no `[sampled]` section, so that is its deployment"
    return f"{head}: zero-order hold, " + "; ".join(parts) + "."


def with_noise(loop: SampledData, scale: float) -> SampledData:
    """``loop`` with the sensor noise of :data:`NOISE` times ``scale`` (replacing its own)."""
    return dataclasses.replace(loop, **{k: v * scale for k, v in NOISE.items()})


def encoder_quantum(encoder_cpr: int, rate_hz: float) -> float:
    """Speed quantum of an encoder read once per sample: 2 pi / cpr * rate, rad/s (0: exact speeds)."""
    return 2.0 * math.pi / encoder_cpr * rate_hz if encoder_cpr else 0.0


def quantum_check(scenario: Scenario, encoder_cpr: int, rate_hz: float) -> dict[str, Any] | None:
    """The encoder speed quantum at ``rate_hz`` against the wheel-speed envelopes' final
    values (see :data:`QUANTUM_WARN_RATIO`): ``{"quantum_rad_s", "k34_inf", "ratio",
    "comparable", "exceeds", "warn_rate_hz" (the rate at which the ratio reaches
    QUANTUM_WARN_RATIO), "text"}``; None for exact speeds or a law not judged on k3, k4."""
    if not encoder_cpr or scenario.controller.structure != "ppc":
        return None
    k34 = min(scenario.envelopes.k3.k_inf, scenario.envelopes.k4.k_inf)
    q = encoder_quantum(encoder_cpr, rate_hz)
    ratio = q / k34
    warn_rate = QUANTUM_WARN_RATIO * k34 * encoder_cpr / (2.0 * math.pi)
    text = (f"encoder speed quantum 2π/{encoder_cpr} × {rate_hz:g} Hz = {q:.3g} rad/s is {ratio:.2f} × "
            f"min(k3_inf, k4_inf) = {k34:.3g} rad/s")
    if ratio >= QUANTUM_WARN_RATIO:
        text += (": comparable (>= " + f"{QUANTUM_WARN_RATIO:g}): the quantisation alone takes "
                 + ("all" if ratio >= 1 else "half or more") + " of the wheel-speed envelopes' final width; "
                 f"it falls below {QUANTUM_WARN_RATIO:g} × at rates under {warn_rate:.4g} Hz or with more counts")
    return {"quantum_rad_s": q, "k34_inf": k34, "ratio": ratio, "comparable": ratio >= QUANTUM_WARN_RATIO,
            "exceeds": ratio >= 1.0, "warn_rate_hz": warn_rate, "text": text}


# ----------------------------------------------------------------------------- one rate, many seeds
class RateProbe:
    """Runs one scenario on one loop at any rate, each rate once (memoised), over ``seeds``
    noise realisations; :meth:`tested` lists every rate it ran."""

    def __init__(self, scenario: Scenario, loop: SampledData, seeds: Sequence[int]) -> None:
        self.scenario, self.loop, self.seeds = scenario, loop, tuple(seeds) if loop.noisy else tuple(seeds)[:1]
        self._done: dict[float, dict[str, Any]] = {}

    def run(self, rate: float) -> dict[str, Any]:
        """``{"rate_hz", "held", "held_seeds", "seeds", "status", "margin", "violation_time",
        "violated", "failing_seed"}``: held when every seed held; the first failing seed
        stops the rate (its status, time and constraint are reported)."""
        rate = float(rate)
        if rate in self._done:
            return self._done[rate]
        margins, row = [], None
        for seed in self.seeds:
            res = simulate_sampled(self.scenario, dataclasses.replace(self.loop, rate_hz=rate, seed=seed))
            if not res.success:
                row = {"status": res.status, "violation_time": res.violation_time,
                       "violated": res.violated_constraint, "failing_seed": seed}
                break
            margins.append(envelope_margin(res))
        held = row is None
        out = {"rate_hz": rate, "held": held, "held_seeds": len(margins), "seeds": len(self.seeds),
               "status": "success" if held else row["status"], "margin": min(margins) if held else 0.0,
               "violation_time": None if held else row["violation_time"],
               "violated": None if held else row["violated"], "failing_seed": None if held else row["failing_seed"]}
        self._done[rate] = out
        return out

    def holds(self, rate: float) -> bool:
        return bool(self.run(rate)["held"])

    def tested(self) -> list[dict[str, Any]]:
        return [self._done[r] for r in sorted(self._done)]


def minimum_rate(holds: Callable[[float], bool], *, low: float = RATE_LOW, high: float = RATE_HIGH,
                 rel_tol: float = REL_TOL) -> dict[str, Any]:
    """Geometric bisection for the lowest rate at which ``holds(rate)`` is true.

    Assumes monotonicity (a faster loop never hurts) between ``low`` and ``high``: callers
    verify it (:func:`verify_rates`, :func:`rate_verdict`). Returns ``{"min_rate_hz": hi,
    "max_failing_hz": lo, "evaluations": n, "bracket": "ok" | "fails_at_high" |
    "holds_at_low"}``; ``min_rate_hz`` is None when even ``high`` fails.
    """
    n = 0
    n += 1
    if not holds(high):
        return {"min_rate_hz": None, "max_failing_hz": high, "evaluations": n, "bracket": "fails_at_high"}
    n += 1
    if holds(low):
        return {"min_rate_hz": low, "max_failing_hz": None, "evaluations": n, "bracket": "holds_at_low"}
    lo, hi = low, high
    while hi / lo > 1.0 + rel_tol:
        mid = math.sqrt(lo * hi)
        n += 1
        if holds(mid):
            hi = mid
        else:
            lo = mid
    return {"min_rate_hz": hi, "max_failing_hz": lo, "evaluations": n, "bracket": "ok"}


def verify_rates(min_rate: float, high: float = RATE_HIGH) -> list[float]:
    """The verification rates above ``min_rate``: min_rate * VERIFY_RATIO**i, i >= 1, up to
    min(VERIFY_SPAN * min_rate, high) (see :data:`VERIFY_RATIO`)."""
    top = min(VERIFY_SPAN * min_rate, high)
    n = int(math.floor(math.log(top / min_rate) / math.log(VERIFY_RATIO) + 1e-9))
    return [min_rate * VERIFY_RATIO ** i for i in range(1, n + 1)]


def rate_verdict(tested: Sequence[dict[str, Any]], min_rate: float | None) -> dict[str, Any]:
    """What the tested rates show, stated as measured.

    ``tested``: rows of :meth:`RateProbe.run` (any order); ``min_rate``: the bisection's
    minimum (None: no tested rate held). Returns ``{"kind": "monotone" | "not_monotone" |
    "never_held", "min_rate_hz", "top_hz" (the highest tested rate), "tested_above" (rates
    tested at or above the minimum), "failing_above_hz", "held_bands_hz" ([[from, to, n],
    ...] maximal runs of consecutive held tested rates), "held_from_hz" (the lowest tested
    rate from which every higher tested rate held; None when the top fails), "text"}``.
    """
    rows = sorted(tested, key=lambda r: r["rate_hz"])
    bands: list[list[float]] = []
    for prev, row in zip([None, *rows[:-1]], rows):
        if row["held"]:
            if prev is not None and prev["held"]:
                bands[-1][1] = row["rate_hz"]
                bands[-1][2] += 1
            else:
                bands.append([row["rate_hz"], row["rate_hz"], 1])
    top = rows[-1]["rate_hz"] if rows else math.nan
    held_from = bands[-1][0] if bands and rows[-1]["held"] else None
    out: dict[str, Any] = {"min_rate_hz": min_rate, "top_hz": top, "held_bands_hz": bands, "held_from_hz": held_from}
    if min_rate is None:
        out.update(kind="never_held", tested_above=0, failing_above_hz=[],
                   text=f"held at none of the {len(rows)} tested rates from {rows[0]['rate_hz']:g} to {top:g} Hz"
                   if rows else "no rate tested")
        return out
    above = [r for r in rows if r["rate_hz"] >= min_rate]
    failing = [r for r in above if not r["held"]]
    out.update(tested_above=len(above), failing_above_hz=[r["rate_hz"] for r in failing])
    if not failing:
        out.update(kind="monotone", text=f"held at every tested rate from {min_rate:.4g} Hz up to {top:g} Hz "
                                         f"({len(above)} rates tested)")
        return out

    def rate_text(r: dict[str, Any]) -> str:   # the failing seed, to replay it, when several were run
        return f"{r['rate_hz']:.4g}" + (f" (seed {r['failing_seed']})" if r.get("seeds", 1) > 1 else "")

    shown = ", ".join(rate_text(r) for r in failing[:8]) + (f" and {len(failing) - 8} more" if len(failing) > 8
                                                             else "")
    kept = [b for b in bands if b[1] >= min_rate]
    text = (f"not monotone: fails at {shown} Hz, above the bisection's minimum {min_rate:.4g} Hz "
            f"({len(failing)} of {len(above)} rates tested at or above it fail); held at "
            + ", ".join(f"every tested rate in {b[0]:.4g}–{b[1]:.4g} Hz ({b[2]} rates)" if b[2] > 1
                        else f"{b[0]:.4g} Hz" for b in kept[:6])
            + ("" if held_from is not None else f"; fails at the top rate {top:g} Hz"))
    out.update(kind="not_monotone", text=text)
    return out


def rate_case(scenario: Scenario, loop: SampledData, seeds: Sequence[int], *, low: float = RATE_LOW,
              high: float = RATE_HIGH, sweep_rates: Sequence[float] = SWEEP_RATES) -> dict[str, Any]:
    """The sweep, the bisection below the lowest sweep rate that holds, the verification
    above the minimum and the verdict, for one law on one loop (JSON-ready)."""
    probe = RateProbe(scenario, loop, seeds)
    grid = sorted({float(r) for r in sweep_rates if low <= r <= high} | {low, high})
    sweep = [probe.run(r) for r in grid]
    first = next((i for i, s in enumerate(sweep) if s["held"]), None)
    if first is None:   # not even the top rate held (it is the grid's last)
        found: dict[str, Any] = {"min_rate_hz": None, "max_failing_hz": high, "evaluations": 0,
                                 "bracket": "fails_at_high"}
    elif first == 0:
        found = {"min_rate_hz": grid[0], "max_failing_hz": None, "evaluations": 0, "bracket": "holds_at_low"}
    else:
        found = minimum_rate(probe.holds, low=grid[first - 1], high=grid[first])
    m = found["min_rate_hz"]
    verification = [probe.run(r) for r in (verify_rates(m, high) if m is not None else [])]
    tested = probe.tested()
    verdict = rate_verdict(tested, m)
    return {"seeds": list(probe.seeds), "bisection": found, "sweep": sweep, "verification": verification,
            "tested": tested, "runs": sum(r["held_seeds"] + (0 if r["held"] else 1) for r in tested),
            "verdict": verdict}


def study_horizon(scenario: Scenario, horizon: float | None, *, field: str = "--horizon") -> tuple[float, float | None]:
    """The study's horizon (``scenario.horizon`` when None) and the first fault's start;
    :class:`ConfigError` when faults exist but none starts before the horizon."""
    horizon = scenario.horizon if horizon is None else float(horizon)
    start = first_fault_start(scenario.faults.right, scenario.faults.left)
    if start is not None and start >= horizon:
        raise ConfigError(f"`{field}`: expected a horizon after the first fault, which starts at {start:g} s, "
                          f"got {horizon:g} s (runs without a fault cannot answer a fault-tolerance question)")
    return horizon, start


def rated_scenario(base: Scenario, law: str, horizon: float) -> Scenario:
    """``base`` with ``law`` (its own controller when ``law`` is its law; another law with
    the same lambda gains and none of the user law's own: gains, initial state, policy file)
    and ``horizon``."""
    if law == base.controller.law:
        ctrl = base.controller
    else:   # ConfigError (naming the field) for an unknown law or a user law that needs gains
        ctrl = dataclasses.replace(base.controller, law=law, gains=None, initial_state=None, policy_file=None)
    return dataclasses.replace(base, horizon=horizon, controller=ctrl)


def wilson_low(held: int, n: int, confidence: float = 0.95) -> float:
    """Lower end of the Wilson score interval of ``held``/``n`` (scipy's ``binomtest``)."""
    from scipy.stats import binomtest

    return float(binomtest(held, n).proportion_ci(confidence_level=confidence, method="wilson").low)


def rate_study(*, noise: bool = False, horizon: float | None = None, seed: int | None = None,
               scenario: Scenario | None = None, laws: Sequence[str] | None = None, ideal: bool = False,
               seeds: int | None = None, progress: Callable[[str], None] | None = None) -> dict[str, Any]:
    """Run the study (see the module documentation); returns JSON-ready data.

    Parameters
    ----------
    noise : also the ideal loop with :data:`NOISE` and the noise-level study.
    horizon : s (default: the scenario's; 60 s for the default paper scenario).
    seed : first noise seed (default: the deployment's ``sampled.seed``, else 0).
    scenario : default the paper's.
    laws : law names to rate (built-in, user ``"package.module:function"`` or registered);
        default: the scenario's own law, its gains kept.
    ideal : rate the ideal loop instead of the scenario's deployment.
    seeds : noise realisations per tested rate on a noisy loop (default
        :data:`DEFAULT_NOISY_SEEDS`; a noise-free loop runs one).
    """
    base = paper_scenario() if scenario is None else scenario
    horizon, first_fault = study_horizon(base, 60.0 if scenario is None and horizon is None else horizon)
    laws = list(laws) if laws else [base.controller.law]
    say = progress or (lambda _msg: None)
    label, loop = loop_of(base, ideal=ideal)
    seed = (base.sampled.seed if base.sampled is not None else 0) if seed is None else int(seed)
    n_seeds = DEFAULT_NOISY_SEEDS if seeds is None else int(seeds)
    if n_seeds < 1:
        raise ConfigError(f"`seeds`: expected an integer >= 1, got {seeds!r}")
    seed_list = list(range(seed, seed + n_seeds))
    cases = [(label, loop)] + ([("noisy", with_noise(ideal_loop(loop), 1.0))] if noise else [])
    out: dict[str, Any] = {
        "scenario": base.name, "horizon_s": horizon, "first_fault_s": first_fault, "seed": seed,
        "noise": NOISE, "bracket_hz": [RATE_LOW, RATE_HIGH], "rel_tol": REL_TOL,
        "verify_ratio": VERIFY_RATIO, "verify_span": VERIFY_SPAN, "sweep_rates_hz": list(SWEEP_RATES),
        "loop": label, "loops": {name: {"settings": lp.to_dict(), "noisy": lp.noisy,
                                        "seeds": seed_list if lp.noisy else seed_list[:1],
                                        "text": describe_loop(name, lp, has_section=base.sampled is not None,
                                                              asked_ideal=ideal) if name == label else
                                        "the ideal loop with the sensor noise of `NOISE` (`--noise`)."}
                                 for name, lp in cases},
        "cases": [name for name, _ in cases], "laws": laws, "controllers": {}}
    for law in laws:
        scn = rated_scenario(base, law, horizon)
        entry: dict[str, Any] = {}
        for name, lp in cases:
            entry[name] = rate_case(scn, lp, seed_list)
            entry[name]["encoder"] = _encoder_note(scn, lp, entry[name])
            say(f"{law} {name}: {entry[name]['verdict']['text']}")
        if noise:
            entry["noise_study"] = _noise_study(scn, ideal_loop(loop), seed)
            say(f"{law}: noise study done")
        out["controllers"][law] = entry
    return out


def _encoder_note(scn: Scenario, loop: SampledData, case: dict[str, Any]) -> dict[str, Any] | None:
    """The quantum check at the minimum and at each failing rate above it (encoders only)."""
    m = case["bisection"]["min_rate_hz"]
    at_min = quantum_check(scn, loop.encoder_cpr, m) if m is not None else None
    if at_min is None:
        return None
    failing = [quantum_check(scn, loop.encoder_cpr, r) for r in case["verdict"]["failing_above_hz"]]
    return {"at_min": at_min, "warn_rate_hz": at_min["warn_rate_hz"],
            "failing": [{"rate_hz": r, "ratio": f["ratio"]} for r, f in zip(case["verdict"]["failing_above_hz"],
                                                                          failing) if f is not None]}


def _noise_study(scn: Scenario, loop: SampledData, seed: int) -> dict[str, Any]:
    study = []
    for level in NOISE_LEVELS:
        res = simulate_sampled(scn, dataclasses.replace(with_noise(loop, level), rate_hz=NOISE_STUDY_RATE, seed=seed))
        t_end = float(res.t[-1]) if len(res.t) else 0.0
        w = window_metrics(res, 0.0, t_end, closed=True)
        study.append({"noise_scale": level, "status": res.status, "t_end": t_end, "violated": res.violated_constraint,
                      "u_tv_per_s": w["u_tv_per_s"], "u_peak": w["u_peak"], "margin": envelope_margin(res)})
    return {"rate_hz": NOISE_STUDY_RATE, "seed": seed, "levels": study}


# ----------------------------------------------------------------------------- the report
def _fmt_rate(found: dict[str, Any]) -> str:
    m = found["min_rate_hz"]
    if m is None:
        return f"> {found['max_failing_hz']:g} (fails at {found['max_failing_hz']:g})"
    if found["bracket"] == "holds_at_low":
        return f"<= {m:g}"
    return f"{m:.1f} (fails at {found['max_failing_hz']:.1f})"


def _seeds_text(info: dict[str, Any]) -> str:
    seeds = info["seeds"]
    if not info["noisy"]:
        return "noise-free: one run per tested rate is the run (the loop is deterministic)"
    n = len(seeds)
    return (f"noisy: each tested rate is run with {n} noise realisation{'s' if n > 1 else ''} (seeds "
            f"{seeds[0]}–{seeds[-1]}) and holds when all {n} kept every envelope. That is a claim about these "
            f"seeded realisations, not a probability: {n}/{n} held bounds the per-run held probability below only "
            f"by {100 * wilson_low(n, n):.0f} % (95 % Wilson); `--seeds N` for more")


def _upper_first(text: str) -> str:
    return text[:1].upper() + text[1:]


def report_markdown(study: dict[str, Any]) -> str:
    """``rate.md``: the loop, the minimum rates, what the tested rates show, the margin sweep."""
    cases = study["cases"]
    fault = ("no fault in this scenario: fault-free rates" if study.get("first_fault_s") is None
             else f"first fault at {study['first_fault_s']:g} s")
    lines = [f"# Minimum control rate (scenario `{study['scenario']}`, sampled-data control)", "",
             f"Horizon {study['horizon_s']:g} s ({fault}). A rate holds when the TRUE state keeps every envelope "
             "(6), (11), (18) (a whole controller: its performance spec) for the whole run; the scenario's own "
             "actuator saturation (`faults.tau_max`) applies in every loop.", ""]
    for name in cases:
        info = study["loops"][name]
        lines += [f"**Loop `{name}`**: {info['text']} {_upper_first(_seeds_text(info))}.", ""]
    lines += [f"Method: the margin sweep ({len(study['sweep_rates_hz'])} rates, {study['sweep_rates_hz'][0]:g}–"
              f"{study['sweep_rates_hz'][-1]:g} Hz, ratio {study['sweep_rates_hz'][1] / study['sweep_rates_hz'][0]:.3g}"
              f"), a geometric bisection to {100 * REL_TOL:g} % below the lowest sweep rate that holds, then a "
              f"verification at {100 * (study['verify_ratio'] - 1):g} % steps up to {study['verify_span']:g}× the "
              "minimum (the narrowest failure window above a bisected minimum seen in independent checks spans 6 %). "
              "Every tested rate at or above the minimum is checked; a failure window narrower than the grid "
              "between tested rates can be missed.", ""]
    lines += ["| controller | loop | min rate (Hz) | what the tested rates show |", "|---|---|---|---|"]
    for law, entry in study["controllers"].items():
        for name in cases:
            e = entry[name]
            lines.append(f"| {law} | {name} | {_fmt_rate(e['bisection'])} | {e['verdict']['text']} |")
    notes = [(law, c, entry[c]["encoder"]) for law, entry in study["controllers"].items() for c in cases
             if entry[c].get("encoder")]
    if notes:
        lines += ["", f"Encoder speed quantum (2π/cpr × rate; \"comparable\" to the wheel-speed envelopes when it "
                      f"reaches {QUANTUM_WARN_RATIO:g} × min(k3_inf, k4_inf), see docs/stress.md):", ""]
        for law, c, note in notes:
            fails = ", ".join(f"{f['rate_hz']:.4g} Hz: {f['ratio']:.2f} ×" for f in note["failing"])
            lines.append(f"- {law} ({c}): at the minimum, {note['at_min']['text']}; comparable from "
                         f"{note['warn_rate_hz']:.4g} Hz up" + (f"; at the failing rates above the minimum, {fails}"
                                                                 if fails else "") + ".")
    lines += ["", "## Envelope margin against rate", "",
              "min over t, the four envelopes" + (" and the seeds" if any(study["loops"][c]["noisy"] for c in cases)
                                                  else "") + " of 1 - |z_i|/k_i (0: the run left an envelope).", "",
              "| rate (Hz) | " + " | ".join(f"{law} ({c})" for law in study["controllers"] for c in cases) + " |",
              "|---|" + "---|" * (len(study["controllers"]) * len(cases))]
    for i, rate in enumerate(study["controllers"][next(iter(study["controllers"]))][cases[0]]["sweep"]):
        cells = []
        for entry in study["controllers"].values():
            for c in cases:
                s = entry[c]["sweep"][i]
                cells.append(f"{s['margin']:.3f}" if s["held"] else
                             f"fails {s['violation_time']:.1f} s" if s["violation_time"] is not None else s["status"])
        lines.append(f"| {rate['rate_hz']:g} | " + " | ".join(cells) + " |")
    if any("noise_study" in e for e in study["controllers"].values()):
        lines += ["", f"## Control fluctuation against noise level ({NOISE_STUDY_RATE:g} Hz, ideal loop)", "",
                  "Total variation of u per second (right, left), N·m/s, over the run (up to a violation); noise in "
                  "multiples of `NOISE` (std: x, y 1e-05 m, theta 1e-04 rad, wheel speeds 0.01 rad/s), one seeded "
                  "realisation per level.", "",
                  "| controller | noise x | TV u1 | TV u2 | status |", "|---|---|---|---|---|"]
        for law, entry in study["controllers"].items():
            for lv in entry["noise_study"]["levels"]:
                tv = lv["u_tv_per_s"]
                status = lv["status"] if lv["status"] == "success" else f"{lv['violated']} at {lv['t_end']:.1f} s"
                lines.append(f"| {law} | {lv['noise_scale']:g} | {tv[0]:.3g} | {tv[1]:.3g} | {status} |")
    return "\n".join(lines) + "\n"


def figures(study: dict[str, Any]) -> dict[str, Any]:
    """``{"rate_margin": Figure, "rate_noise": Figure (with noise)}`` (matplotlib Figure, no pyplot)."""
    from matplotlib.figure import Figure

    figs = {}
    fig = Figure(figsize=(7, 4.5), layout="constrained")
    ax = fig.add_subplot()
    styles = ("-o", "--s", ":^")
    every = []
    for law, entry in study["controllers"].items():
        for c, style in zip(study["cases"], styles):
            rows = entry[c].get("tested") or entry[c]["sweep"]
            rates = [s["rate_hz"] for s in rows]
            every += rates
            margins = [s["margin"] if s["held"] else 0.0 for s in rows]
            (line,) = ax.semilogx(rates, margins, style, label=f"{law} ({c})", markersize=3)
            failed = [s["rate_hz"] for s in rows if not s["held"]]
            if failed:
                ax.plot(failed, [0.0] * len(failed), "x", color=line.get_color(), markersize=8,
                        label=f"{law} ({c}): violated")
    if every:
        ax.set_xlim(min(every) / 1.25, max(every) * 1.25)
    ax.axhline(0.0, color="black", linewidth=0.8)
    ax.set_xlabel("control rate (Hz)")
    ax.set_ylabel("min envelope margin  1 - |z|/k  (0 = violated)")
    ax.set_title(f"Envelope margin at every tested rate (scenario {study['scenario']})")
    ax.grid(True, which="both", alpha=0.3)
    ax.legend(fontsize=8)
    figs["rate_margin"] = fig
    if any("noise_study" in e for e in study["controllers"].values()):
        fig = Figure(figsize=(7, 4.5), layout="constrained")
        ax = fig.add_subplot()
        for law, entry in study["controllers"].items():
            levels = entry["noise_study"]["levels"]
            x = [max(lv["noise_scale"], 0.1) for lv in levels]
            for wheel, style in ((0, "-o"), (1, "--s")):
                ax.loglog(x, [lv["u_tv_per_s"][wheel] for lv in levels], style, markersize=4,
                          label=f"{law} u{wheel + 1}")
            for xi, lv in zip(x, levels):
                if lv["status"] != "success":
                    ax.plot([xi], [lv["u_tv_per_s"][0]], "kx", markersize=8)
        ax.set_xlabel("noise level (multiple of the base noise; 0 drawn at 0.1)")
        ax.set_ylabel("total variation of u per second (N·m/s)")
        ax.set_title(f"Control fluctuation against sensor noise at {NOISE_STUDY_RATE:g} Hz (x: run violated)")
        ax.grid(True, which="both", alpha=0.3)
        ax.legend(fontsize=7, ncol=2)
        figs["rate_noise"] = fig
    return figs


__all__ = ["NOISE", "QUANTUM_WARN_RATIO", "encoder_quantum", "quantum_check", "RateProbe", "minimum_rate", "verify_rates", "rate_verdict", "rate_case", "rate_study",
           "report_markdown", "figures", "study_horizon", "ideal_loop", "loop_of"]
