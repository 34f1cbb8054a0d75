"""The documentation site: ``mkdocs build --strict`` passes, every Python code block of
docs/ runs (the blocks of a page in order, in one namespace, in a temporary directory),
and the scenario-format page lists exactly what the loader accepts."""

from __future__ import annotations

import os
import re
import subprocess
import sys
from pathlib import Path

import pytest

import wmr_ftc
from wmr_ftc.scenario_reference import key_unit, scenario_keys

ROOT = Path(__file__).resolve().parents[1]
DOCS = ROOT / "docs"
PAGES = sorted(DOCS.glob("*.md")) if DOCS.is_dir() else []
BLOCK = re.compile(r"^```python\n(.*?)^```", re.S | re.M)


@pytest.mark.skipif(not (ROOT / "mkdocs.yml").exists(), reason="no mkdocs.yml in this checkout")
def test_mkdocs_build_strict(tmp_path):
    pytest.importorskip("mkdocs")
    pytest.importorskip("material")
    pytest.importorskip("mkdocstrings")
    env = {**os.environ, "NO_MKDOCS_2_WARNING": "1", "MPLBACKEND": "Agg"}
    proc = subprocess.run([sys.executable, "-m", "mkdocs", "build", "--strict", "-q", "-d", str(tmp_path / "site")],
                          cwd=ROOT, env=env, capture_output=True, text=True, timeout=300)
    assert proc.returncode == 0, proc.stderr[-3000:]
    site = tmp_path / "site"
    api = (site / "api" / "index.html").read_text(encoding="utf-8")
    assert "SimulationResult" in api and "to_xarray" in api            # mkdocstrings rendered the API
    keys = (site / "scenario-format" / "index.html").read_text(encoding="utf-8")
    assert "scenario-keys" not in keys and "faults.right.onset" in keys  # the generated table is in


def blocks(page: Path) -> list[str]:
    return BLOCK.findall(page.read_text(encoding="utf-8"))


@pytest.mark.parametrize("page", [p for p in PAGES if blocks(p)], ids=lambda p: p.name)
def test_docs_code_blocks_run(page, tmp_path, monkeypatch):
    monkeypatch.chdir(tmp_path)
    namespace: dict = {"__name__": f"docs_{page.stem}"}
    for i, code in enumerate(blocks(page)):
        try:
            exec(compile(code, f"{page.name} block {i + 1}", "exec"), namespace)
        except ModuleNotFoundError as exc:   # an optional extra the page says to install
            pytest.skip(f"{page.name}: needs {exc.name}")


def test_every_page_is_in_the_nav():
    if not (ROOT / "mkdocs.yml").exists():
        pytest.skip("no mkdocs.yml")
    nav = (ROOT / "mkdocs.yml").read_text(encoding="utf-8")
    assert {p.name for p in PAGES} == set(re.findall(r":\s*([\w-]+\.md)\s*$", nav, re.M))


def _flatten(data: dict, prefix: str = "") -> dict:
    out = {}
    for k, v in data.items():
        if isinstance(v, dict):
            out |= _flatten(v, f"{prefix}{k}.")
        else:
            out[f"{prefix}{k}"] = v
    return out


def test_scenario_key_table_is_what_the_loader_accepts():
    from dataclasses import replace

    from wmr_ftc.scenarios import PRESETS, get_preset, scenario_from_dict, scenario_to_dict

    table = {(k.key, k.kind) for k in scenario_keys()}
    keys = {k.key for k in scenario_keys()}
    for name in PRESETS:
        scn = get_preset(name)
        scn = replace(scn, sampled=wmr_ftc.SampledData())
        data = scenario_to_dict(scn)
        for key in _flatten(data):
            assert key in keys, key
    # every kind of every section, with every key of that kind at its listed default, loads
    by_kind: dict[tuple[str, str], dict] = {}
    for k in scenario_keys():
        if k.kind and not k.key.endswith(".kind"):
            by_kind.setdefault((k.section, k.kind), {})[k.key.rsplit(".", 1)[1]] = k.default
    assert {kind for section, kind in by_kind if section == "faults.right"} >= {"step", "ramp", "sinusoid", "stuck"}
    for (section, kind), fields in by_kind.items():
        data = scenario_to_dict(wmr_ftc.paper_scenario(horizon=1.0))
        data["faults"]["allow_beyond_assumptions"] = True
        node = data
        for part in section.split(".")[:-1]:
            node = node[part]
        node[section.split(".")[-1]] = {"kind": kind, **fields}
        try:
            scenario_from_dict(data)
        except wmr_ftc.InfeasibleInitialState:
            pass                                   # valid data; this kind's defaults start outside an envelope
    assert ("faults.right.onset", "step") in table and key_unit("faults.left.onset") == "s"
    assert key_unit("envelopes.k3.k0") == "rad/s" and key_unit("solver.method") == ""
    assert all(k.unit or k.type in ("string", "bool") or k.key.endswith(("seed", ".kind")) or "one of" in k.type
               for k in scenario_keys()), [k.key for k in scenario_keys() if not k.unit]
