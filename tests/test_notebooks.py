"""Notebooks (`notebooks/`): paired with their jupytext sources, committed without outputs,
public API only, and executed with small parameters (`TUMBLER_QUICK=1`, nbmake).

The execution test is marked slow (about 30-60 s on 2 cores); CI runs it with
`TUMBLER_QUICK=1 python -m pytest --nbmake notebooks/ -q` (or `pytest -m slow
tests/test_notebooks.py`).
"""

from __future__ import annotations

import ast
import importlib
import json
import os
import subprocess
import sys
from pathlib import Path

import pytest

ROOT = Path(__file__).resolve().parents[1]
NB = ROOT / "notebooks"
SOURCES = sorted(NB.glob("*.py"))


def test_at_least_three_notebooks_each_paired():
    assert len(SOURCES) >= 3
    for py in SOURCES:
        assert py.with_suffix(".ipynb").exists(), f"{py.name} has no paired .ipynb"
    assert {p.stem for p in NB.glob("*.ipynb")} == {p.stem for p in SOURCES}


@pytest.mark.parametrize("py", SOURCES, ids=[p.stem for p in SOURCES])
def test_notebook_matches_source_and_has_no_outputs(py):
    jupytext = pytest.importorskip("jupytext")
    nb = json.loads(py.with_suffix(".ipynb").read_text())
    for cell in nb["cells"]:
        assert not cell.get("outputs"), f"{py.stem}.ipynb is committed with outputs"
        assert cell.get("execution_count") is None
    src = jupytext.read(py)
    ipy = jupytext.read(py.with_suffix(".ipynb"))
    a = [(c.cell_type, c.source) for c in src.cells]
    b = [(c.cell_type, c.source) for c in ipy.cells]
    assert a == b, f"{py.stem}: .ipynb out of sync with .py (run jupytext --sync)"
    assert "TUMBLER_QUICK" in py.read_text()


@pytest.mark.parametrize("py", SOURCES, ids=[p.stem for p in SOURCES])
def test_notebook_uses_public_api_only(py):
    tree = ast.parse(py.read_text())
    mods = {}
    for node in ast.walk(tree):
        if isinstance(node, ast.ImportFrom) and (node.module or "").startswith("tumbler_ode"):
            for a in node.names:
                name = f"{node.module}.{a.name}"
                try:
                    mods[a.asname or a.name] = importlib.import_module(name)
                except ModuleNotFoundError:  # a name (e.g. Protocol), not a module
                    assert a.name in importlib.import_module(node.module).__all__, name
    assert mods
    for node in ast.walk(tree):
        if (isinstance(node, ast.Attribute) and isinstance(node.value, ast.Name)
                and node.value.id in mods):
            m = mods[node.value.id]
            assert node.attr in m.__all__, f"{py.stem}: {m.__name__}.{node.attr} is not public"


@pytest.mark.slow
def test_notebooks_execute_quick():
    pytest.importorskip("nbmake")
    env = dict(os.environ, TUMBLER_QUICK="1", MPLBACKEND="Agg")
    r = subprocess.run([sys.executable, "-m", "pytest", "--nbmake", str(NB), "-q",
                        "-p", "no:cacheprovider", "-o", "addopts="],
                       cwd=ROOT, env=env, capture_output=True, text=True, timeout=900)
    assert r.returncode == 0, r.stdout[-4000:] + r.stderr[-2000:]
