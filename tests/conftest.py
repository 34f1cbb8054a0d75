from __future__ import annotations

import os

import matplotlib
import pytest

matplotlib.use("Agg")
os.environ.setdefault("MPLBACKEND", "Agg")


@pytest.fixture(scope="session")
def paper_results():
    """The paper scenario (60 s) for every law on the reference engine, simulated once."""
    import wmr_ftc

    laws = ("mixed_gain", "variable_gain", "fixed_gain", "variable_gain_printed")
    return {law: wmr_ftc.simulate(wmr_ftc.paper_scenario(law)) for law in laws}
