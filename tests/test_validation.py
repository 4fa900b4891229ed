"""The validation suite (`validation/harness.py`, `validation/val_*.py`): runner logic, the
script contract, the CLI's `--suite`, hard-case catalogue, and regression of the committed
quick-mode numbers (`validation/regression/`).

The cheap pieces (hard-case catalogue, exact map at the hard cases against 50 digits, the
eight example cases of the paper) run in the default suite; the whole quick mode against
the committed regression data is `@pytest.mark.slow` (several minutes on two cores).
"""

from __future__ import annotations

import ast
import inspect
import json
import os
import subprocess
import sys
from pathlib import Path

import harness as V  # validation/ is on sys.path (tests/conftest.py)
import numpy as np
import pytest

from tumbler_ode import cli
from tumbler_ode.core import exact, hard_places, model, mpref

REG_DIR = V.committed("regression")
REPORT_DIR = V.committed("report")


def _committed(name):
    path = REG_DIR / f"{name}.json"
    if not path.exists():
        pytest.skip(f"{path} not committed yet")
    return json.loads(path.read_text())["regression"]


# --------------------------------------------------------------------------------------
# Runner logic
# --------------------------------------------------------------------------------------


def test_compare_regression_kinds():
    ref = {"e": V.regression(1e-8, "upper", 10.0, 1e-14), "t": V.regression(5.0, "rel", 0.1),
           "s": V.regression(1.0, "abs", 0.3), "n": V.regression(3, "equal")}
    ok = {"e": V.regression(5e-8, "upper"), "t": V.regression(5.4, "rel"),
          "s": V.regression(1.25, "abs"), "n": V.regression(3, "equal")}
    assert V.compare_regression(ok, ref) == []
    bad = {"e": V.regression(2e-7, "upper"), "t": V.regression(5.6, "rel"),
           "s": V.regression(0.6, "abs")}
    msgs = V.compare_regression(bad, ref)
    assert len(msgs) == 4  # three out of tolerance, one missing
    assert any(m.startswith("n: missing") for m in msgs)
    with pytest.raises(ValueError):
        V.regression(1.0, "roughly")


def test_known_limitation_needs_a_ceiling_and_fails_above_it():
    c = V.check("case", False, 1.0, "< 1", known="documented limit", ceiling=2.0)
    assert not c["passed"] and c["known"] and not V.failed(c)
    # a known limitation is not a pass: without a ceiling, or above it, it fails
    assert V.failed(V.check("case", False, 1.0, "< 1", known="documented limit"))
    above = V.check("case", False, 3.0, "< 1", known="documented limit", ceiling=2.0)
    assert V.failed(above) and "above its ceiling" in above["criterion"]
    assert V.failed(V.check("case", False, float("nan"), "< 1", known="x", ceiling=2.0))
    assert V.failed(V.check("case", False, 1.0, "< 1"))
    assert V.check("case", True, 0.5, "< 1", known="x")["known"] is None


def test_bad_mode_and_script_names_are_rejected(tmp_path):
    with pytest.raises(ValueError, match="mode"):
        V.run_validation("medium", tmp_path)
    with pytest.raises(ValueError, match="unknown validation script"):
        V.run_validation("quick", tmp_path, only=["nonsense"])
    assert cli.main(["validate", "--quick", "--full", "--out", str(tmp_path)]) == 2
    assert cli.main(["validate", "--only", "nonsense", "--out", str(tmp_path)]) == 2


def test_harness_is_outside_the_package():
    """The harness is `validation/harness.py`; nothing in the installed package looks for
    the suite next to itself (`Path(__file__).parents[...] / "validation"`)."""
    import tumbler_ode

    pkg = Path(tumbler_ode.__file__).resolve().parent
    assert Path(V.__file__).resolve().parent == V.VALIDATION_DIR
    assert pkg not in Path(V.__file__).resolve().parents
    assert not (pkg / "validate.py").exists()
    for path in pkg.rglob("*.py"):
        text = path.read_text()
        assert not ("__file__" in text and '"validation"' in text), path


def test_cli_finds_the_suite_only_where_told(tmp_path, capsys):
    """`validate` loads DIR/harness.py (default ./validation); without one it says so in
    one line, exit code 2, and creates nothing."""
    (tmp_path / "empty").mkdir()
    for suite in (tmp_path / "none", tmp_path / "empty"):
        assert cli.main(["validate", "--suite", str(suite), "--out", str(tmp_path / "o")]) == 2
        err = capsys.readouterr().err.strip().splitlines()
        assert len(err) == 1 and f"no validation suite at {suite}" in err[0], err
        assert "--suite DIR" in err[0]
    # the default is ./validation of the current folder: none in tmp_path
    p = subprocess.run([sys.executable, "-m", "tumbler_ode.cli", "validate", "--only", "chaos"],
                       cwd=tmp_path, capture_output=True, text=True, timeout=120,
                       env={**os.environ, "JAX_PLATFORMS": "cpu"})
    assert p.returncode == 2 and p.stderr.strip() == (
        "tumbler-ode: error: no validation suite at ./validation (no such folder): run from "
        "the repository root or give --suite DIR (a folder with harness.py)"), p.stderr
    assert [q.name for q in tmp_path.iterdir()] == ["empty"]


def _scripts():
    return sorted(p for p in V.VALIDATION_DIR.glob("*.py")
                  if p.name.startswith(("val_", "bench_", "fig_")))


@pytest.mark.parametrize("path", _scripts(), ids=lambda p: p.name)
def test_every_script_follows_the_contract(path):
    """`run(mode, out) -> dict` and a `main(argv)`; `import harness as V` (not the package);
    no module-level path or degree constants (ROOT, HERE, DEG, `Path(__file__)`)."""
    src = path.read_text()
    tree = ast.parse(src)
    funcs = {n.name: n for n in tree.body if isinstance(n, ast.FunctionDef)}
    assert "run" in funcs and "main" in funcs, path.name
    args = [a.arg for a in funcs["run"].args.args]
    assert args[:2] == ["mode", "out"], (path.name, args)
    assert "tumbler_ode.validate" not in src and "from tumbler_ode import validate" not in src
    for node in tree.body:
        targets = node.targets if isinstance(node, ast.Assign) else (
            [node.target] if isinstance(node, ast.AnnAssign) else [])
        for t in targets:
            if isinstance(t, ast.Name):
                assert t.id not in ("ROOT", "HERE", "DEG", "OUT", "FIG", "FIGURES", "RES",
                                    "RESULTS"), (path.name, t.id)
        if isinstance(node, (ast.Assign, ast.AnnAssign)):
            assert "__file__" not in ast.unparse(node), (path.name, ast.unparse(node))


def test_script_run_signature_is_mode_then_out():
    for name in V.SCRIPTS:
        sig = inspect.signature(V.load_script(name).run)
        assert list(sig.parameters)[:2] == ["mode", "out"], name


# --------------------------------------------------------------------------------------
# Hard cases
# --------------------------------------------------------------------------------------


@pytest.mark.parametrize("eps", [0.5, 0.15, 1e-3])
@pytest.mark.parametrize("axis", ["z", "x"])
def test_hard_cases_are_what_they_claim(eps, axis):
    hc = hard_places.fixed(eps, axis)
    assert {"layer ends", "poles", "orbit centre", "on y=-delta", "on y=0", "grazing orbit",
            "near boundary", "wall circle"} <= set(hc)
    for name, p in hc.items():
        assert p.ndim == 2 and p.shape[1] == 3 and model.in_domain(p, 1e-12).all(), name
    u, y, w = model.to_plane(hc["on y=-delta"], axis)
    np.testing.assert_array_equal(y, -np.asarray(model.delta_plane(u, w, eps)))
    assert not np.asarray(model.in_layer(hc["on y=-delta"], axis, eps)).any()  # bulk: y <= -delta
    np.testing.assert_array_equal(hc["on y=0"][:, 1], 0.0)
    o = exact.orbit(hc["orbit centre"], axis, eps)
    assert np.all(np.asarray(o.r) < 1e-7)  # r = 0 up to the sqrt-conditioned rounding
    o = exact.orbit(hc["wall circle"], axis, eps)
    np.testing.assert_allclose(np.asarray(o.rho), np.asarray(o.L), rtol=1e-14)


def test_exact_map_at_hard_cases_within_stated_bound():
    hcv = V.load_script("val_hard_cases")
    for eps in (0.15, 1e-3):
        for name, p in hard_places.fixed(eps, "z").items():
            for theta in (0.5, 3.0):
                q = np.asarray(exact.rotate(p, "z", eps, theta))
                assert np.isfinite(q).all() and model.in_domain(q, 1e-9).all(), name
                ref = mpref.rotate(p[:3], "z", eps, theta)
                err = np.linalg.norm(q[:3] - ref, axis=1)
                assert (err <= hcv.exact_bound(theta, eps, name)).all(), (name, eps, theta, err)


# --------------------------------------------------------------------------------------
# Regression against the committed quick-mode numbers
# --------------------------------------------------------------------------------------


def test_eight_cases_match_regression():
    ref = {k: v for k, v in _committed("val_paper").items() if k.startswith("case|")}
    paper = V.load_script("val_paper")
    I, left, fit, _ = paper.eight_cases()
    new = {}
    for i, c in enumerate(paper.CASES):
        new[f"case|{c[4]}|I[0:4]"] = V.regression(float(np.sum(I[i, :4])), "rel")
        new[f"case|{c[4]}|tau"] = V.regression(fit.tau[i], "rel")
        new[f"case|{c[4]}|bias"] = V.regression(fit.bias[i], "rel")
    assert V.compare_regression(new, ref) == []


def test_committed_report_is_complete_and_consistent():
    path = REPORT_DIR / "results.json"
    if not path.exists():
        pytest.skip("validation/report/results.json not committed yet")
    data = json.loads(path.read_text())
    assert data["mode"] == "full"
    names = {r["name"] for r in data["results"]}
    assert set(V.SCRIPTS) <= names
    report = (REPORT_DIR / "report.md").read_text()
    for r in data["results"]:
        # no script crashed; every failed check is listed by name in the report
        assert not any(c["name"].endswith(" runs") and V.failed(c) for c in r["checks"])
        for c in r["checks"]:
            if not c["passed"]:
                assert c["name"] in report
        for f in r.get("figures", []):
            assert (REPORT_DIR / f).exists(), f


@pytest.mark.slow
@pytest.mark.parametrize("name", V.SCRIPTS)
def test_quick_mode_matches_committed_regression(name, tmp_path):
    ref = _committed(name)
    res = V.run_script(name, "quick", tmp_path)
    assert [c["name"] for c in res["checks"] if V.failed(c)] == []
    assert V.compare_regression(res["regression"], ref) == []
