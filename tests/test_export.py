"""Result files and exports: named, compressed .npz (and the format-1 file still read),
CSV / NetCDF / MAT with named columns and units, the campaign store as a pyarrow dataset."""

from __future__ import annotations

import csv
from pathlib import Path

import numpy as np
import pytest

import wmr_ftc
from wmr_ftc import export, laws
from wmr_ftc.cli import main
from wmr_ftc.errors import ConfigError
from wmr_ftc.results import STATE_NAMES, SimulationResult

DATA = Path(__file__).resolve().parent / "data"
NAMES = ("t",) + STATE_NAMES + laws.SIGNAL_NAMES


@pytest.fixture(scope="module")
def result():
    """A short run with a step fault on the right wheel at 0.2 s."""
    scn = wmr_ftc.paper_scenario(horizon=0.5)
    from dataclasses import replace

    scn = replace(scn, faults=replace(scn.faults, right=wmr_ftc.Step(onset=0.2, level=0.5)))
    return wmr_ftc.simulate(scn)


def same(a: SimulationResult, b: SimulationResult) -> None:
    np.testing.assert_array_equal(a.t, b.t)
    np.testing.assert_array_equal(a.states, b.states)
    np.testing.assert_array_equal(a.signals, b.signals)
    assert (a.status, a.message, a.scenario, a.provenance) == (b.status, b.message, b.scenario, b.provenance)


def test_npz_has_one_named_array_per_series(result, tmp_path):
    path = result.save(tmp_path / "r.npz")
    with np.load(path, allow_pickle=False) as data:
        assert set(NAMES) <= set(data.files) and "states" not in data.files
        np.testing.assert_array_equal(data["u1"], result["u1"])
        np.testing.assert_array_equal(data["theta"], result["theta"])
    same(SimulationResult.load(path), result)
    # compact: t and states only, signals recomputed on load (bit for bit: same laws)
    small = result.save(tmp_path / "small.npz", compact=True)
    with np.load(small) as data:
        assert "u1" not in data.files and "x" in data.files
    assert small.stat().st_size < 0.4 * path.stat().st_size
    same(SimulationResult.load(small), result)


def test_format_1_file_still_loads():
    """tests/data/result-format1.npz: written by the format-1 code (t, states, signals matrices)."""
    old = SimulationResult.load(DATA / "result-format1.npz")
    with np.load(DATA / "result-format1.npz") as data:
        assert {"states", "signals"} <= set(data.files) and "u1" not in data.files
        np.testing.assert_array_equal(old["u1"], data["signals"][:, laws.SIGNAL_NAMES.index("u1")])
    assert old.status == "success" and old.scenario.name == "paper" and len(old.t) == 201
    assert old.t[-1] == pytest.approx(0.2)


def test_load_errors_name_the_file(tmp_path):
    bad = tmp_path / "x.npz"
    np.savez(bad, a=np.zeros(3))
    with pytest.raises(ConfigError, match=r"`.*x\.npz`: not a wmr-ftc result \(expected t, meta"):
        SimulationResult.load(bad)
    (tmp_path / "y.npz").write_text("not a zip")
    with pytest.raises(ConfigError, match=r"`.*y\.npz`: cannot read a result file"):
        SimulationResult.load(tmp_path / "y.npz")


def test_csv_has_named_columns_exactly(result, tmp_path):
    path = export.write_csv(result, tmp_path / "r.csv")
    with open(path, newline="") as fh:
        rows = list(csv.reader(fh))
    assert tuple(rows[0]) == NAMES and len(rows) == len(result.t) + 1
    col = rows[0].index("tau1")
    assert [float(r[col]) for r in rows[1:]] == result["tau1"].tolist()   # %.17g: exact


def test_to_xarray_names_units_and_scenario(result):
    pytest.importorskip("xarray")
    ds = result.to_xarray()
    assert set(ds.data_vars) == set(NAMES[1:]) and ds["t"].attrs["units"] == "s"
    np.testing.assert_array_equal(ds["t"].values, result.t)
    np.testing.assert_array_equal(ds["tau1"].values, result["tau1"])
    assert ds["tau1"].attrs["units"] == "N m" and ds["z3"].attrs["units"] == "rad/s"
    assert ds["theta"].attrs["units"] == "rad" and "eq 16" in ds["z3"].attrs["long_name"]
    assert wmr_ftc.scenario_from_toml(ds.attrs["scenario_toml"]) == result.scenario
    assert ds.attrs["status"] == "success" and ds.attrs["controller"] == "mixed_gain"


def test_cli_export_netcdf_and_mat(result, tmp_path, capsys):
    pytest.importorskip("xarray")
    import xarray as xr
    from scipy.io import loadmat

    npz = result.save(tmp_path / "result.npz")
    assert main(["export", str(npz), "--format", "netcdf"]) == 0
    with xr.open_dataset(tmp_path / "result.nc") as ds:
        np.testing.assert_array_equal(ds["u2"].values, result["u2"])
        assert ds["u2"].attrs["units"] == "N m"
        assert wmr_ftc.scenario_from_toml(ds.attrs["scenario_toml"]) == result.scenario
    assert main(["export", str(npz), "--format", "mat", "--out", str(tmp_path / "m.mat")]) == 0
    mat = loadmat(tmp_path / "m.mat")
    np.testing.assert_array_equal(mat["tau1"][:, 0], result["tau1"])
    assert mat["tau1"].shape == (len(result.t), 1) and str(mat["status"][0]) == "success"
    assert main(["export", str(npz), "--format", "csv", "--out", str(tmp_path / "c.csv")]) == 0
    assert (tmp_path / "c.csv").read_text().startswith("t,x,y,theta,v1,v2,x_d,")
    assert "wrote" in capsys.readouterr().out


@pytest.mark.parametrize("argv, message", [
    (["export", "{tmp}/none.npz", "--format", "csv"], r"`.*none\.npz`: cannot read a result file"),
    (["export", "{tmp}/r.npz", "--format", "xlsx"], r"argument --format: invalid choice: 'xlsx'"),
])


def test_cli_export_bad_input(result, tmp_path, capsys, argv, message):
    import re

    result.save(tmp_path / "r.npz")
    assert main([a.format(tmp=tmp_path) for a in argv]) == 2
    err = capsys.readouterr().err
    assert re.search(message, err) and "Traceback" not in err


def test_campaign_store_as_dataset_and_pandas(tmp_path):
    pytest.importorskip("pyarrow")
    pytest.importorskip("pandas")
    import pyarrow as pa
    import pyarrow.parquet as pq

    runs = tmp_path / "store" / "runs"
    runs.mkdir(parents=True)
    pq.write_table(pa.table({"run": [0, 0], "controller": ["a", "b"], "u_peak": [1.0, 2.0]}),
                   runs / "chunk-000000.parquet")
    # a later chunk with an extra column, and a writer's temporary file (not part of the store)
    pq.write_table(pa.table({"run": [1, 1], "controller": ["a", "b"], "u_peak": [3.0, 4.0],
                             "violation_time": [0.5, None]}), runs / "chunk-000001.parquet")
    (runs / ".chunk-000002.parquet.tmp-123").write_bytes(b"partial")
    dataset = export.campaign_dataset(tmp_path / "store")
    table = dataset.to_table()
    assert table.num_rows == 4 and "violation_time" in table.column_names
    frame = table.to_pandas()
    assert frame.groupby("controller")["u_peak"].max().to_dict() == {"a": 3.0, "b": 4.0}
    import pyarrow.dataset as ds

    assert dataset.to_table(filter=ds.field("u_peak") > 2.5).num_rows == 2
    with pytest.raises(ConfigError, match=r"no trajectories stored"):
        export.campaign_dataset(tmp_path / "store", what="trajectories")


@pytest.mark.parametrize("argv, modules, extra", [
    (["export", "{npz}", "--format", "netcdf"], ("xarray",), "export"),
    (["report", "{npz}", "--html"], ("plotly", "plotly.graph_objects", "plotly.io"), "html"),
])


def test_missing_extra_is_one_message_naming_it(result, tmp_path, capsys, monkeypatch, argv, modules, extra):
    import sys

    npz = result.save(tmp_path / "r.npz")
    for name in modules:
        monkeypatch.setitem(sys.modules, name, None)     # import raises ImportError
    assert main([a.format(npz=npz) for a in argv]) == 2
    err = capsys.readouterr().err
    assert f"pip install 'wmr-ftc[{extra}]'" in err and "Traceback" not in err and len(err.splitlines()) == 1


# ----------------------------------------------------------------------------- a result without its law
GONE_LAW = '''
import math
from wmr_ftc.user_laws import control_law


@control_law(gains={"lambda3": 10.0}, structure="whole")
def my_whole_law(t, state, ref, env, ppc, robot, gains):
    phi3 = ppc[11]
    phi4 = ppc[12]
    g = gains[0] * math.sqrt(phi3 * phi3 + phi4 * phi4)
    return g * ppc[13] * phi3, g * ppc[14] * phi4
'''


@pytest.fixture()
def saved_without_law(tmp_path, monkeypatch):
    """A whole controller's run saved by a law module that is then deleted: its module
    directory is removed from the disk, sys.path and sys.modules, and the process forgets
    having resolved it."""
    import shutil
    import sys
    from dataclasses import replace

    from wmr_ftc import user_laws

    package = tmp_path / "lawdir" / "gone_law_pkg"
    package.mkdir(parents=True)
    (package / "__init__.py").write_text("")
    (package / "laws.py").write_text(GONE_LAW)
    law = "gone_law_pkg.laws:my_whole_law"
    monkeypatch.syspath_prepend(str(package.parent))
    scn = wmr_ftc.paper_scenario(horizon=0.5)
    scn = replace(scn, controller=wmr_ftc.Controller(law=law, gains={"lambda3": 9.0}))
    result = wmr_ftc.simulate(scn, engine="compiled")
    assert result.success and result.whole_controller
    full = result.save(tmp_path / "result.npz")
    compact = result.save(tmp_path / "compact.npz", compact=True)
    names = result.names                        # (a law's structure is asked of the law: ask it now)
    shutil.rmtree(package.parent)
    sys.path.remove(str(package.parent))
    for name in ("gone_law_pkg", "gone_law_pkg.laws"):
        sys.modules.pop(name, None)
    user_laws.unregister_law(law)
    return result, full, compact, law, names


def test_a_saved_result_loads_exports_and_reports_without_its_law(saved_without_law, capsys):
    from wmr_ftc.scenario_format import laws_as_recorded

    result, path, _, law, names = saved_without_law
    with pytest.raises(ConfigError, match=r"importing 'gone_law_pkg\.laws' failed: ModuleNotFoundError"):
        SimulationResult.load(path)                              # outside the block: the law is imported
    with laws_as_recorded(path) as record:
        loaded = SimulationResult.load(path)
        assert loaded.whole_controller and "z2" not in loaded.names   # the recorded structure
        assert loaded.names == names                             # every series it shows, as simulated
        for name in ("t", *names):
            np.testing.assert_array_equal(getattr(loaded, name) if name == "t" else loaded[name],
                                          getattr(result, name) if name == "t" else result[name])
        assert (loaded.status, loaded.message, loaded.scenario, loaded.provenance) == (
            result.status, result.message, result.scenario, result.provenance)
        assert loaded.scenario.controller.law == law and loaded.scenario.controller.gains == {"lambda3": 9.0}
        assert list(record.stood_in) == [law]
        stand_in = wmr_ftc.simulate(loaded.scenario, engine="compiled")
        # the stand-in is no law: a run with it fails at its first step, loudly
        assert stand_in.status == "integration_failure" and len(stand_in.t) <= 1
        assert f"the control law {law} returned a non-finite u = (nan, nan)" in stand_in.message
    with pytest.raises(ConfigError, match=r"ModuleNotFoundError"):
        wmr_ftc.simulate(loaded.scenario, engine="compiled")    # after the block: the law itself, or an error
    capsys.readouterr()
    assert main(["export", str(path), "--format", "csv"]) == 0
    captured = capsys.readouterr()
    assert captured.err.startswith(f"wmr-ftc: note: `controller.law` = {law!r} is not available here (importing")
    assert f"wrote {path.with_suffix('.csv')} ({len(result.t)} samples, {len(names) + 1} columns)" in captured.out
    with open(path.with_suffix(".csv"), newline="") as fh:
        assert next(csv.reader(fh)) == ["t", *names]
    pytest.importorskip("plotly")
    assert main(["report", str(path), "--html"]) == 0
    page = path.with_suffix(".html").read_text(encoding="utf-8")
    assert f"<h1>wmr-ftc run: paper, {law}</h1>" in page             # the name exactly, underscores kept
    assert "lambda3 = 9.0" in page                                   # the gains, as provenance


def test_a_compact_result_still_needs_its_law(saved_without_law, capsys):
    _, _, compact, law, _ = saved_without_law
    assert main(["export", str(compact), "--format", "csv"]) == 2
    err = capsys.readouterr().err
    assert err.startswith(f"wmr-ftc: error: `{compact}`: a compact result's signals are recomputed with its law, "
                          f"and `controller.law` = {law!r} cannot be used here (importing 'gone_law_pkg.laws' failed")
    assert "Traceback" not in err


def test_a_registered_law_with_list_gains_is_stood_in_by_name(tmp_path, capsys):
    """A law named by ``register_law`` in the process that simulated, absent in the one that
    loads; its gains given as a list: both are kept as recorded."""
    from dataclasses import replace

    from user_law_examples import mixed_copy  # noqa: E402 - tests/ is on sys.path (conftest)
    from wmr_ftc import user_laws
    from wmr_ftc.scenario_format import laws_as_recorded

    user_laws.register_law("lab_mixed_copy", mixed_copy)
    try:
        scn = wmr_ftc.paper_scenario(horizon=0.3)
        scn = replace(scn, controller=wmr_ftc.Controller(law="lab_mixed_copy", gains=[9.0]))
        result = wmr_ftc.simulate(scn, engine="compiled")
        names = result.names
        path = result.save(tmp_path / "r.npz")
    finally:
        user_laws.unregister_law("lab_mixed_copy")
    with pytest.raises(ConfigError, match=r"`controller.law`: expected one of .*got 'lab_mixed_copy'"):
        SimulationResult.load(path)
    with laws_as_recorded(path) as record:
        loaded = SimulationResult.load(path)
        assert loaded.names == names and not loaded.whole_controller      # a PPC-structure law: z2 shown
        np.testing.assert_array_equal(loaded["z2"], result["z2"])
        assert loaded.scenario.controller.gains == [9.0]
        assert record.stood_in == {"lab_mixed_copy": "no law of that name is registered in this process"}
    assert "lab_mixed_copy" not in user_laws.registered()
