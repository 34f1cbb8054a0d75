"""examples/notebooks/quickstart.ipynb runs top to bottom (nbclient, the python3 kernel of
this environment) and shows what it says: a table of the three laws, a campaign DataFrame,
a figure."""

from __future__ import annotations

from pathlib import Path

import pytest

NOTEBOOK = Path(__file__).resolve().parents[1] / "examples" / "notebooks" / "quickstart.ipynb"


@pytest.mark.skipif(not NOTEBOOK.exists(), reason="notebook not in this checkout")
def test_quickstart_notebook_executes(tmp_path):
    nbformat = pytest.importorskip("nbformat")
    nbclient = pytest.importorskip("nbclient")
    pytest.importorskip("ipykernel")
    pytest.importorskip("pandas")
    pytest.importorskip("distributed")
    nb = nbformat.read(NOTEBOOK, as_version=4)
    assert all(not c.get("outputs") for c in nb.cells if c.cell_type == "code")   # stored without outputs
    nbclient.NotebookClient(nb, timeout=300, kernel_name="python3",
                            resources={"metadata": {"path": str(tmp_path)}}).execute()
    outputs = [c.outputs for c in nb.cells if c.cell_type == "code"]
    errors = [o for out in outputs for o in out if o.output_type == "error"]
    assert not errors, errors
    text = "\n".join(o.get("text", "") for out in outputs for o in out if o.output_type == "stream")
    assert "success" in text and "max e/k = 0.95" in text
    html = [o.data.get("text/html", "") for out in outputs for o in out if o.output_type == "execute_result"]
    assert any("variable_gain" in h and "fixed_gain" in h for h in html)            # the comparison table
    assert any("sample.faults.right.level" in h for h in html)                        # the campaign frame
    assert any("image/png" in o.get("data", {}) for o in outputs[-1])                # the figure
    assert (tmp_path / "nb-campaign" / "runs").is_dir()
