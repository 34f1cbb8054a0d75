"""The README's scenario example is a valid scenario equal to the paper preset."""

from __future__ import annotations

import re
from pathlib import Path

import pytest

import wmr_ftc

README = Path(__file__).resolve().parents[1] / "README.md"


@pytest.mark.skipif(not README.exists(), reason="README not in this checkout")
def test_readme_toml_is_the_paper_preset():
    block = re.search(r"```toml\n(.*?)```", README.read_text(encoding="utf-8"), re.S).group(1)
    assert wmr_ftc.scenario_from_toml(block) == wmr_ftc.paper_scenario()
