"""The campaign tests' shared store: the test spec run once per test module."""

from __future__ import annotations

import pytest
from campaign_setup import write_spec


@pytest.fixture(scope="module")
def baseline(tmp_path_factory):
    """The test spec run once on an in-process (threads) LocalCluster with one worker."""
    pytest.importorskip("distributed")
    pytest.importorskip("pyarrow")
    from wmr_ftc.campaign.runner import run_campaign
    from wmr_ftc.campaign.spec import load_spec

    tmp = tmp_path_factory.mktemp("baseline")
    spec_path = write_spec(tmp)
    summary = run_campaign(load_spec(spec_path), tmp / "store", workers=1, processes=False, progress=False)
    assert summary.complete and summary.chunks_run == 3
    return tmp / "store", spec_path
