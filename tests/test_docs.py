"""The documentation site: ``mkdocs build --strict`` passes, every Python code block of
docs/ runs (the blocks of a page in order, in one namespace, in a temporary directory),
and the scenario-format page lists exactly what the loader accepts."""

from __future__ import annotations

import html
import importlib.util
import os
import re
import shutil
import subprocess
import sys
from pathlib import Path

import pytest

from wmr_ftc.scenario_reference import key_label, key_unit, scenario_keys_markdown

ROOT = Path(__file__).resolve().parents[1]
DOCS = ROOT / "docs"
PAGES = sorted(DOCS.glob("*.md")) if DOCS.is_dir() else []
BLOCK = re.compile(r"^```python\n(.*?)^```", re.S | re.M)


HOOKS = ROOT / "docs" / "hooks"
CHROMIUM = next((p for p in (os.environ.get("WMR_FTC_CHROMIUM"), "/usr/bin/chromium", shutil.which("chromium"),
                             shutil.which("chromium-browser")) if p and Path(p).exists()), None)
# what must not survive the build: reST roles, reST literals, TeX that no hook rendered
RAW_MARKUP = re.compile(r":(?:func|class|meth|attr|data|mod|exc|obj):`?|``|\\\[|\\\(|\$\$")


def hook(name: str):
    """A module of docs/hooks/, imported from its file (the hooks are no package)."""
    spec = importlib.util.spec_from_file_location(f"docs_hook_{name}", HOOKS / f"{name}.py")
    module = importlib.util.module_from_spec(spec)
    spec.loader.exec_module(module)
    return module


@pytest.fixture(scope="module")
def site(tmp_path_factory):
    """The site as the README builds it: ``mkdocs build --strict``, without -q."""
    if not (ROOT / "mkdocs.yml").exists():
        pytest.skip("no mkdocs.yml in this checkout")
    for module in ("mkdocs", "material", "mkdocstrings", "latex2mathml"):
        pytest.importorskip(module)
    out = tmp_path_factory.mktemp("site") / "site"
    env = {**os.environ, "NO_MKDOCS_2_WARNING": "1", "MPLBACKEND": "Agg"}
    # without -q, as the README writes it: -q hides the warnings that --strict turns into a failure
    proc = subprocess.run([sys.executable, "-m", "mkdocs", "build", "--strict", "-d", str(out)],
                          cwd=ROOT, env=env, capture_output=True, text=True, timeout=300)
    assert proc.returncode == 0, proc.stderr[-3000:]
    warnings = [line for line in proc.stderr.splitlines() if line.startswith(("WARNING", "ERROR"))]
    assert not warnings, "\n".join(warnings)
    return out


def test_mkdocs_build_strict(site):
    api = (site / "api" / "index.html").read_text(encoding="utf-8")
    assert "SimulationResult" in api and "to_xarray" in api            # mkdocstrings rendered the API
    for name in ("run_campaign", "read_store", "control_law", "register_law", "RealTimeController",
                 "WmrFtcEnv", "write_csv", "scenario_from_dict"):
        assert f'id="wmr_ftc.' in api and name in api, name
    keys = (site / "scenario-format" / "index.html").read_text(encoding="utf-8")
    assert "scenario-keys" not in keys and "faults.right.onset" in keys  # the generated table is in


def page_text(path: Path) -> str:
    """What a reader sees of a built page: its text, with scripts, styles and code blocks left
    out (a code block may show markup on purpose)."""
    text = re.sub(r"<(script|style|pre)\b.*?</\1>", "", path.read_text(encoding="utf-8"), flags=re.S)
    return html.unescape(re.sub(r"<[^>]+>", "", text))


def test_no_page_shows_raw_markup(site):
    pages = sorted(site.rglob("*.html"))
    assert len(pages) >= len(PAGES)
    found = {str(p.relative_to(site)): m.group(0) for p in pages for m in [RAW_MARKUP.search(page_text(p))] if m}
    assert found == {}
    model = (site / "model" / "index.html").read_text(encoding="utf-8")
    assert model.count("<math ") >= 40 and 'class="arithmatex"' not in model   # TeX became MathML


def test_no_page_names_another_host(site):
    """Nothing a page loads comes from elsewhere: no CDN script, no web font."""
    loads = re.compile(r"<(?:script|link|img)\b[^>]*?(?:src|href)=\"(https?:)?//", re.I)
    assert [str(p.relative_to(site)) for p in site.rglob("*.html") if loads.search(p.read_text(encoding="utf-8"))] == []


@pytest.fixture(scope="module")
def browser():
    sync_api = pytest.importorskip("playwright.sync_api")
    if CHROMIUM is None:
        pytest.skip("no chromium executable (apt-get install chromium)")
    with sync_api.sync_playwright() as p:
        b = p.chromium.launch(executable_path=CHROMIUM, headless=True, args=["--no-sandbox"])
        yield b
        b.close()


def test_math_renders_offline_in_chromium(site, browser):
    """The model page in Chromium with every request to another host refused: none is made,
    and each formula is laid out as MathML (a box of its own, wider than one character)."""
    page = browser.new_page(viewport={"width": 1200, "height": 900})
    remote: list[str] = []
    errors: list[str] = []
    page.on("console", lambda m: errors.append(m.text) if m.type == "error" else None)
    page.route("**/*", lambda r: r.continue_() if r.request.url.startswith(("file:", "data:", "blob:"))
               else (remote.append(r.request.url), r.abort()))
    page.goto((site / "model" / "index.html").as_uri())
    widths = page.evaluate("Array.from(document.querySelectorAll('.math-display math'))"
                           ".map(m => m.getBoundingClientRect().width)")
    tags = page.evaluate("Array.from(document.querySelectorAll('.math-tag')).map(t => t.textContent)")
    page.close()
    assert remote == [] and errors == []
    assert len(widths) >= 15 and min(widths) > 50           # px: even "(4)"-sized formulas are wider
    assert "(1)" in tags and "(2)" in tags


def test_math_hook_renders_and_refuses_merged_blocks():
    math = hook("math")
    out = math.render('<p><span class="arithmatex">\\(a &lt; b\\)</span></p>'
                      '<div class="arithmatex">\\[x = 1 \\tag{4}\\]</div>', "page.md")
    assert '<math xmlns="http://www.w3.org/1998/Math/MathML" display="inline">' in out
    assert "<mo>&#x0003C;</mo>" in out and '<span class="math-tag">(4)</span>' in out
    assert 'display="block"' in out and "tag" not in out.split("math-tag")[0]
    with pytest.raises(math.MathError, match=r"page\.md: a display formula holds '\$\$'"):
        math.render('<div class="arithmatex">\\[a\n$$\n$$\nb\\]</div>', "page.md")


def test_docstring_extension_converts_roles_and_entries():
    ext = hook("griffe_docstrings")
    assert ext.is_type("ndarray, shape (n, 5), N·m") and ext.is_type("Scenario, Controller or law name")
    assert not ext.is_type("half axle length, m.") and not ext.is_type("override ``x``")
    assert not ext.is_type("MODE_STATES (states into t_out)") and ext.split_type("float, s — when") == ("float, s", "when")
    doc = ("Run it.\n\nParameters\n----------\nb : half axle length, m.   d : ahead, m.\n"
           "t : ndarray, shape (n,), s — the grid.\n    More.\nengine : ``\"compiled\"``; or x\n\n"
           "A run that fails\nis data.\n\nSee::\n\n    code ``here``\n")
    converted = ext.convert(doc, None)
    assert converted.splitlines()[4:13] == [
        "b", "    half axle length, m.", "d", "    ahead, m.",
        "t : ndarray", "    shape (n,), s — the grid.", "    More.", "engine", '    `"compiled"`; or x']
    assert "Notes\n-----\n\nA run that fails\nis data." in converted          # no phantom parameter "A"
    assert "See:\n\n```\ncode ``here``\n```" in converted                    # code is left as written
    table = ext.convert("Args:\n\n=====  ========\n``t``  float, s\n``x``  the state,\n       and more\n=====  ========\n",
                        None)
    assert "- `t`: float, s\n- `x`: the state, and more" in table and "====" not in table
    headed = ext.convert("=  =\na  b\n=  =\n1  2\n=  =\n", None)
    assert "| a | b |\n|---|---|\n| 1 | 2 |" in headed
    roles = ext.convert("Use :func:`~wmr_ftc.simulate` or :class:`xarray.Dataset`.", None)
    assert roles == ('Use <autoref identifier="wmr_ftc.simulate" optional><code>simulate</code></autoref> or '
                     '<autoref identifier="xarray.Dataset" optional><code>xarray.Dataset</code></autoref>.')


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


def test_scenario_format_page_is_the_scenario_keys_catalogue():
    """Every section, kind and key of ``wmr-ftc scenario keys`` is on the generated page,
    with its unit and default."""
    from wmr_ftc.scenario_keys import SECTIONS, format_value, keys

    page = scenario_keys_markdown()
    for section, target in SECTIONS.items():
        for name in ([f"{section}.{k}" for k in target] if isinstance(target, dict) else [section]):
            for k in keys(name):
                if k.name == "kind" or k.type == "table":
                    continue
                path = f"{section}.{k.name}" if section else k.name
                row = next((line for line in page.splitlines() if line.startswith(f"| `{path}` |")
                            and (k.default is None or f"`{format_value(k.default)}`" in line)), None)
                assert row is not None, (name, k)
                assert f"| {k.unit} |" in row if k.unit else True
        if isinstance(target, dict):
            for kind in target:
                assert f'`kind = "{kind}"`' in page
    assert key_unit("faults.left.onset") == "s" and key_label("initial.theta") == "initial.theta (rad)"
    assert key_unit("solver.method") == "" and key_unit("no.such.key") == ""
