"""The package root: its public names are imported on first use (PEP 562), each from the
module the ``TYPE_CHECKING`` block names, so that ``import wmr_ftc.cli`` (the command's
entry point) loads nothing heavy before it can handle Ctrl-C (tests/cli/test_early_interrupt.py)."""

from __future__ import annotations

import ast
import importlib
import subprocess
import sys
from pathlib import Path

import wmr_ftc

INIT = Path(wmr_ftc.__file__)
HEAVY = ("numpy", "numba", "llvmlite", "scipy", "wmr_ftc.simulation", "wmr_ftc.cli.app")


def _type_checking_imports() -> dict[str, str]:
    tree = ast.parse(INIT.read_text(encoding="utf-8"))
    found: dict[str, str] = {}
    for node in tree.body:
        if isinstance(node, ast.If) and "TYPE_CHECKING" in ast.unparse(node.test):
            for stmt in node.body:
                assert isinstance(stmt, ast.ImportFrom) and stmt.level == 1, ast.unparse(stmt)
                found.update({alias.name: stmt.module for alias in stmt.names})
    return found


def test_the_lazy_names_are_the_declared_ones_and_resolve_to_their_modules():
    exports = wmr_ftc._EXPORTS
    assert set(exports) == set(wmr_ftc.__all__)
    assert _type_checking_imports() == exports
    for name, module in exports.items():
        assert getattr(wmr_ftc, name) is getattr(importlib.import_module(f"wmr_ftc.{module}"), name), name
    assert set(wmr_ftc.__all__) | {"__version__"} <= set(dir(wmr_ftc))
    assert wmr_ftc.__version__ == importlib.import_module("wmr_ftc._version").package_version()


def test_an_unknown_name_is_an_attribute_error():
    import pytest

    with pytest.raises(AttributeError, match="module 'wmr_ftc' has no attribute 'simulat'"):
        wmr_ftc.simulat  # noqa: B018


def test_importing_the_entry_point_loads_nothing_heavy():
    code = "import sys, wmr_ftc.cli; print(sorted(m for m in sys.argv[1:] if m in sys.modules))"
    proc = subprocess.run([sys.executable, "-c", code, *HEAVY], capture_output=True, text=True, timeout=120)
    assert proc.returncode == 0, proc.stderr
    assert proc.stdout.strip() == "[]"
