"""The fuzz loops of tests/test_fuzz.py at benchmark sizes, with counts (issue 29, item 5).

    python benchmarks/fuzz_inputs.py [SCENARIOS] [CAMPAIGN_SPECS] [TUNE_SPECS] [REALTIME_EXAMPLES]

Mutated scenario files through ``wmr-ftc scenario check`` (in-process), mutated campaign and
tune specs through their loaders, and hypothesis examples of arbitrary measurements through
``RealTimeController.step`` and ``step_arrays``. A mutant must load or be refused in one line
(exit 2, a ConfigError of at most 2,000 characters); a step must return two finite floats.
Prints one count line per kind and exits 1 on any crash. The suite runs the same loops
smaller (tests/test_fuzz.py: 406 scenario files, 150 campaign specs, 300 examples).
"""

from __future__ import annotations

import contextlib
import io
import math
import random
import sys
import tempfile
from pathlib import Path

ROOT = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(ROOT / "tests"))

import test_fuzz  # noqa: E402 - the suite's own mutator and seed files

from wmr_ftc.cli import main as cli  # noqa: E402
from wmr_ftc.errors import ConfigError  # noqa: E402

DEFAULTS = (2000, 1000, 500, 1650)
MAX_MESSAGE = 2000


def scenario_files(n: int) -> tuple[str, int]:
    path = Path(tempfile.mkdtemp()) / "mutant.toml"
    outcomes, crashes = {0: 0, 2: 0}, []
    for text in test_fuzz._cases(n, seed=424242):
        path.write_text(text, encoding="utf-8")
        err = io.StringIO()
        try:
            with contextlib.redirect_stderr(err), contextlib.redirect_stdout(io.StringIO()):
                code = cli(["scenario", "check", str(path)])
        except BaseException as exc:  # noqa: BLE001 - any escape is a crash
            crashes.append(repr(exc)[:200])
            continue
        line = err.getvalue()
        one_line = line.startswith("wmr-ftc: error: ") and line.count("\n") == 1 and "Traceback" not in line
        if code not in (0, 2) or (code == 2 and not one_line):
            crashes.append(f"exit {code}: {line[:200]!r}")
            continue
        outcomes[code] += 1
    return (f"{n} scenario-file mutants: {outcomes[0]} loaded, {outcomes[2]} refused in one line, "
            f"{len(crashes)} crashes {crashes[:2]}"), len(crashes)


def spec_mutants(kind: str, n: int, seeds: list[Path], load, seed: int) -> tuple[str, int]:
    rng = random.Random(seed)
    texts = [p.read_text() for p in seeds]
    loaded = refused = 0
    crashes: list[str] = []
    for i in range(n):
        try:
            load(test_fuzz.mutate(rng.choice(texts), rng), i)
            loaded += 1
        except ConfigError as exc:
            refused += 1
            if len(str(exc)) > MAX_MESSAGE or "\n" in str(exc):
                crashes.append(f"a message of {len(str(exc))} characters")
        except BaseException as exc:  # noqa: BLE001 - anything else is a crash
            crashes.append(repr(exc)[:200])
    return f"{n} {kind} mutants: {loaded} loaded, {refused} refused, {len(crashes)} crashes {crashes[:2]}", len(crashes)


def campaign_specs(n: int) -> tuple[str, int]:
    from wmr_ftc.campaign.spec import spec_from_toml

    seeds = sorted(test_fuzz.CAMPAIGNS.glob("*.toml"))
    return spec_mutants("campaign-spec", n, seeds,
                        lambda text, i: spec_from_toml(text, base_dir=test_fuzz.CAMPAIGNS, source=f"mutant-{i}.toml"),
                        seed=77)


def tune_specs(n: int) -> tuple[str, int]:
    from wmr_ftc.studies.tune.spec import load_tune_spec

    folder = ROOT / "examples" / "tune"
    scratch = Path(tempfile.mkdtemp())

    def load(text: str, i: int) -> None:
        # the examples name a preset as their base: a scratch folder serves
        path = scratch / f"mutant-{i}.toml"
        path.write_text(text, encoding="utf-8")
        load_tune_spec(path)

    return spec_mutants("tune-spec", n, sorted(folder.glob("*.toml")), load, seed=78)


def realtime(n: int) -> tuple[str, int]:
    from hypothesis import HealthCheck, given, seed, settings
    from hypothesis import strategies as st

    import wmr_ftc

    ctrl = wmr_ftc.RealTimeController(wmr_ftc.paper_scenario())
    scalar = st.one_of(st.floats(allow_nan=True, allow_infinity=True),
                       st.integers(min_value=-10**400, max_value=10**400), st.booleans(), st.none(),
                       st.text(max_size=5), st.just(0.1))
    container = st.one_of(st.lists(scalar, max_size=4), st.tuples(scalar, scalar, scalar),
                          st.tuples(scalar, scalar), scalar)
    steps, bad = [0], []

    @seed(2929)
    @settings(max_examples=n, deadline=None, suppress_health_check=list(HealthCheck), database=None)
    @given(t=scalar, pose=container, speeds=container, six=st.tuples(*[scalar] * 6))
    def check(t, pose, speeds, six):
        for call in (lambda: ctrl.step(t, pose, speeds), lambda: ctrl.step_arrays(*six)):
            steps[0] += 1
            try:
                u = call()
            except BaseException as exc:  # noqa: BLE001
                bad.append(repr(exc)[:200])
                continue
            if not (len(u) == 2 and all(isinstance(v, float) and math.isfinite(v) for v in u)):
                bad.append(repr(u)[:200])

    check()
    return f"{steps[0]} real-time steps ({n} examples): {len(bad)} raised or not two finite floats {bad[:2]}", len(bad)


def main() -> int:
    sizes = [int(sys.argv[i + 1]) if len(sys.argv) > i + 1 else d for i, d in enumerate(DEFAULTS)]
    failures = 0
    for run, n in zip((scenario_files, campaign_specs, tune_specs, realtime), sizes):
        line, crashed = run(n)
        failures += crashed
        print(line, flush=True)
    return 1 if failures else 0


if __name__ == "__main__":
    sys.exit(main())
