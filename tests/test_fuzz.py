"""Fuzz the scenario loader and the CLI: seeded random mutations of valid scenario TOML files.

Every mutant must either load (exit 0) or be rejected with exit 2 and one message — never a
traceback, never a hang. Mutations: wrong types, deleted sections and keys, huge / NaN / inf
numbers, unknown keys, empty strings, syntax damage.
"""

from __future__ import annotations

import math
import random
import subprocess
import sys
import tomllib
from pathlib import Path

import tomli_w

from wmr_ftc.cli import main
from wmr_ftc.presets import get_preset
from wmr_ftc.scenario_format import scenario_to_toml

ROOT = Path(__file__).resolve().parents[1]
SEEDS = [
    scenario_to_toml(get_preset("paper")),
    scenario_to_toml(get_preset("figure-eight")),
    *(p.read_text() for p in sorted((ROOT / "examples" / "scenarios").glob("*.toml"))),
]
N_IN_PROCESS = 400
N_SUBPROCESS = 6
WEIRD_VALUES = [None, "", "x", True, 0, -1, 1e308, -1e308, 10**30, math.nan, math.inf, -math.inf, 1e-320,
                [], [1.0, 2.0], {}, {"kind": "circle"}]


def _paths(data, prefix=()):
    for key, value in data.items():
        yield prefix + (key,), value
        if isinstance(value, dict):
            yield from _paths(value, prefix + (key,))


def mutate(text: str, rng: random.Random) -> str:
    data = tomllib.loads(text)
    for _ in range(rng.randint(1, 3)):
        paths = list(_paths(data))
        path, _ = rng.choice(paths)
        parent = data
        for key in path[:-1]:
            parent = parent[key]
        op = rng.choice(("value", "value", "delete", "unknown", "empty", "scale"))
        if op == "delete":
            del parent[path[-1]]
        elif op == "unknown":
            parent["zz_" + rng.choice(("speed", "gain", "kind2"))] = rng.choice((1, "a", 2.5))
        elif op == "empty":
            parent[path[-1]] = ""
        elif op == "scale" and isinstance(parent[path[-1]], float):
            parent[path[-1]] *= rng.choice((-1.0, 0.0, 1e-12, 1e12, 1e300))
        else:
            value = rng.choice(WEIRD_VALUES)
            if value is None:
                del parent[path[-1]]
            else:
                parent[path[-1]] = value
    out = tomli_w.dumps(data)
    if rng.random() < 0.1:  # syntax damage
        i = rng.randrange(len(out))
        out = out[:i] + rng.choice(("=", "[", '"', "\n[[", "\x00")) + out[i:]
    return out


def _cases(n, seed):
    rng = random.Random(seed)
    return [mutate(rng.choice(SEEDS), rng) for _ in range(n)]


def test_fuzz_scenario_check_in_process(tmp_path, capsys):
    path = tmp_path / "mutant.toml"
    crashes = []
    outcomes = {0: 0, 2: 0}
    for i, text in enumerate(_cases(N_IN_PROCESS, seed=20240501)):
        path.write_text(text, encoding="utf-8")
        try:
            rc = main(["scenario", "check", str(path)])
        except BaseException as exc:  # noqa: BLE001 - any escape is a loader crash
            crashes.append((i, repr(exc), text))
            continue
        err = capsys.readouterr().err
        assert rc in (0, 2), (rc, text)
        outcomes[rc] += 1
        if rc == 2:
            assert err.startswith("wmr-ftc: error: ") and "Traceback" not in err, err
    assert not crashes, "loader crashes:\n" + "\n\n".join(f"case {i}: {e}\n{t}" for i, e, t in crashes[:3])
    assert outcomes[2] > N_IN_PROCESS // 2  # most mutants are bad input


def test_fuzz_scenario_check_subprocess(tmp_path):
    for i, text in enumerate(_cases(N_SUBPROCESS, seed=7)):
        path = tmp_path / f"m{i}.toml"
        path.write_text(text, encoding="utf-8")
        proc = subprocess.run([sys.executable, "-m", "wmr_ftc.cli", "scenario", "check", str(path)],
                              capture_output=True, text=True, timeout=60)
        assert "Traceback" not in proc.stderr, proc.stderr
        assert proc.returncode in (0, 2)
        if proc.returncode == 2:
            assert proc.stderr.strip().startswith("wmr-ftc: error:")


# ----------------------------------------------------------------------------- campaign specs (issue 14)
CAMPAIGNS = ROOT / "examples" / "campaigns"
N_SPECS = 150


def test_fuzz_campaign_specs_in_process():
    """Mutated campaign specs: each loads or is one ConfigError line of bounded length."""
    pytest = __import__("pytest")
    pytest.importorskip("pyarrow")
    from wmr_ftc.campaign.spec import spec_from_toml
    from wmr_ftc.errors import ConfigError

    seeds = [p.read_text() for p in sorted(CAMPAIGNS.glob("*.toml"))]
    rng = random.Random(20261214)
    crashes, rejected = [], 0
    for i in range(N_SPECS):
        text = mutate(rng.choice(seeds), rng)
        try:
            spec_from_toml(text, base_dir=CAMPAIGNS, source=f"mutant-{i}.toml")
        except ConfigError as exc:
            rejected += 1
            message = str(exc)
            if len(message) > 2000:
                crashes.append((i, f"message of {len(message)} characters", text))
        except Exception as exc:  # noqa: BLE001 - anything else escaping is a crash
            crashes.append((i, repr(exc), text))
    assert not crashes, "\n\n".join(f"case {i}: {e}\n{t}" for i, e, t in crashes[:3])
    assert rejected > N_SPECS // 3


# ----------------------------------------------------------------------------- the real-time controller
def test_fuzz_realtime_step_never_raises():
    """Arbitrary Python objects as the measurement: step and step_arrays return two finite
    floats and never raise (hypothesis, seeded, 300 cases)."""
    from hypothesis import HealthCheck, given, seed, settings
    from hypothesis import strategies as st

    import wmr_ftc

    ctrl = wmr_ftc.RealTimeController(wmr_ftc.paper_scenario())
    scalar = st.one_of(st.floats(allow_nan=True, allow_infinity=True), st.integers(min_value=-10**400,
                       max_value=10**400), st.booleans(), st.none(), st.text(max_size=5), st.just(0.1))
    container = st.one_of(st.lists(scalar, max_size=4), st.tuples(scalar, scalar, scalar), st.tuples(scalar, scalar),
                          scalar)

    @seed(14)
    @settings(max_examples=300, deadline=None, suppress_health_check=list(HealthCheck), database=None)
    @given(t=scalar, pose=container, speeds=container, six=st.tuples(*[scalar] * 6))
    def check(t, pose, speeds, six):
        for u in (ctrl.step(t, pose, speeds), ctrl.step_arrays(*six)):
            assert len(u) == 2 and all(isinstance(v, float) and math.isfinite(v) for v in u)

    check()
