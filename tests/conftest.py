from __future__ import annotations

import os

import matplotlib
import pytest

matplotlib.use("Agg")
os.environ.setdefault("MPLBACKEND", "Agg")


def pytest_configure(config):
    """With several workers (pytest-xdist), compile the kernels once, before they start
    (``tests/warm_cache.py``); a worker itself, or a serial run, compiles as it goes."""
    if hasattr(config, "workerinput") or not getattr(config.option, "numprocesses", None):
        return
    if os.environ.get("NUMBA_DISABLE_JIT", "0") not in ("", "0"):
        return
    import sys

    sys.path.insert(0, os.path.dirname(__file__))
    import warm_cache

    print(warm_cache.warm(), file=sys.stderr, flush=True)


@pytest.fixture(scope="session")
def paper_results():
    """The paper scenario (60 s) for every law on the reference engine, simulated once."""
    import wmr_ftc

    laws = ("mixed_gain", "variable_gain", "fixed_gain", "variable_gain_printed")
    return {law: wmr_ftc.simulate(wmr_ftc.paper_scenario(law)) for law in laws}
