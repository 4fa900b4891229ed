"""A table of bad inputs (issue 13): every one is refused with exit code 2 and one line.

Each CLI case runs in a fresh folder and asserts: exit code 2, exactly one line on stderr
(`tumbler-ode: error: ...`, naming the option as typed, in the user's units), no
"Traceback", and no file left behind (nothing created, no probe file, no partial folder).
Cases marked `SUB` run as real subprocesses (`python -m tumbler_ode.cli`); the others call
`cli.main` in this process, which is the same code path without the interpreter start-up.
API cases assert a `ValueError` with a clear message. Bad input is refused before JAX
compiles anything, so every case takes well under a second (subprocesses: start-up).
"""

from __future__ import annotations

import os
import subprocess
import sys
from pathlib import Path

import numpy as np
import pytest
from helpers import file_tree

from tumbler_ode import cli, guard
from tumbler_ode.analysis import mixing
from tumbler_ode.core import exact, model
from tumbler_ode.core.protocol import Protocol

ROOT = Path(__file__).resolve().parents[1]
SCENE = str(ROOT / "scenes" / "fig2b.toml")
SUITE = str(ROOT / "validation")
P = "0.3,-0.5,0.2"
SUB = "sub"

#: (id, argv, text the error line must contain, how): `{tmp}` is the case's folder,
#: `{file}` an existing regular file in it.
CASES = [
    # map
    ("map-theta-deg-negative", ["map", "--point", P, "--theta-z-deg", "-30"],
     ["--theta-z-deg", "(degrees)", "-30"], SUB),
    ("map-theta-huge", ["map", "--point", P, "--theta-x-deg", "1e300"],
     ["--theta-x-deg", "at most"], ""),
    ("map-theta-nan", ["map", "--point", P, "--theta-z-deg", "nan"], ["--theta-z-deg"], ""),
    ("map-eps-range", ["map", "--point", P, "--eps", "1.5"], ["--eps must lie"], ""),
    ("map-eps-and-eps-z", ["map", "--point", P, "--eps", "0.1", "--eps-z", "0.2"],
     ["--eps", "--eps-z", "not"], SUB),
    ("map-eps-x-zero", ["map", "--point", P, "--eps-x", "0"], ["--eps-x must lie"], ""),
    ("map-periods-negative", ["map", "--point", P, "--periods", "-1"], ["--periods"], ""),
    ("map-periods-fraction", ["map", "--point", P, "--periods", "2.5"], ["whole number"], ""),
    ("map-periods-text", ["map", "--point", P, "--periods", "abc"], ["whole number"], ""),
    ("map-every-zero", ["map", "--point", P, "--every", "0"], ["--every"], ""),
    ("map-point-outside", ["map", "--point", "0.9,-0.5,0.2"], ["outside the tumbler"], ""),
    ("map-point-above", ["map", "--point", "0.3,0.5,0.2"], ["above the free surface"], ""),
    ("map-point-format", ["map", "--point", "a,b,c"], ["expected three numbers"], ""),
    ("map-unknown-option", ["map", "--bogus"], ["No such option"], ""),
    # mix
    ("mix-periods-1", ["mix", "--periods", "1"], ["--periods", ">= 2"], SUB),
    ("mix-periods-1e12", ["mix", "--periods", "1e12", "--no-plot"],
     ["--periods", "refused", "memory"], SUB),
    ("mix-rbar", ["mix", "--rbar", "0.1"], ["--rbar", "(--eps, 1)"], ""),
    ("mix-eps", ["mix", "--eps", "0"], ["--eps"], ""),
    ("mix-N", ["mix", "--N", "0"], ["--N"], ""),
    ("mix-M", ["mix", "--M", "-1"], ["--M"], ""),
    ("mix-method", ["mix", "--method", "rk4"], ["--method"], ""),
    ("mix-rtol-negative", ["mix", "--method", "diffrax", "--rtol", "-1"], ["--rtol"], ""),
    ("mix-rtol-exact", ["mix", "--rtol", "1e-8"], ["integrated --method"], ""),
    ("mix-poincare-periods", ["mix", "--poincare-periods", "0"], ["--poincare-periods"], ""),
    ("mix-out-proc", ["mix", "--out", "/proc/nonexistent/panel"], ["--out", "/proc"], ""),
    ("mix-out-in-file", ["mix", "--out", "{file}/panel"], ["--out", "is not a folder"], SUB),
    # study, study-plot
    ("study-periods-1", ["study", "{tmp}/s.zarr", "--periods", "1"], ["--periods", ">= 2"],
     SUB),
    ("study-periods-1e12", ["study", "{tmp}/s.zarr", "--periods", "1e12", "--scheduler",
                            "none"], ["refused", "memory"], ""),
    ("study-eps-text", ["study", "{tmp}/s.zarr", "--eps", "0.15,abc"], ["comma-separated"], ""),
    ("study-eps-range", ["study", "{tmp}/s.zarr", "--eps", "1.2"], ["--eps must lie"], ""),
    ("study-theta-negative", ["study", "{tmp}/s.zarr", "--theta-z", "-5"],
     ["--theta-z", "(degrees)"], ""),
    ("study-theta-step", ["study", "{tmp}/s.zarr", "--theta-step", "0"], ["--theta-step"], ""),
    ("study-workers", ["study", "{tmp}/s.zarr", "--workers", "0"], ["--workers"], ""),
    ("study-threads", ["study", "{tmp}/s.zarr", "--threads", "0"], ["--threads"], ""),
    ("study-memory-limit", ["study", "{tmp}/s.zarr", "--memory-limit", "lots"],
     ["--memory-limit"], ""),
    ("study-max-runs", ["study", "{tmp}/s.zarr", "--max-runs", "-1"], ["--max-runs"], ""),
    ("study-rtol-exact", ["study", "{tmp}/s.zarr", "--rtol", "1e-8"], ["integrated"], ""),
    ("study-scheduler", ["study", "{tmp}/s.zarr", "--scheduler", "bogus", "--N", "2",
                         "--M", "1", "--periods", "2"], ["scheduler"], ""),
    ("study-store-is-file", ["study", "{file}"], ["STORE", "not a folder"], ""),
    ("study-plot-fit-periods-0", ["study-plot", "{tmp}/none.zarr", "--fit-periods", "0",
                                  "--out", "{tmp}/report"], ["--fit-periods"], SUB),
    ("study-plot-no-store", ["study-plot", "{tmp}/none.zarr", "--out", "{tmp}/report"],
     ["no study store"], ""),
    # lyapunov, periodic-points, ftle
    ("lyapunov-eps-and-eps-z", ["lyapunov", "--eps", "0.1", "--eps-z", "0.2"],
     ["--eps", "--eps-z"], ""),
    ("lyapunov-seeds", ["lyapunov", "--seeds", "0"], ["--seeds"], ""),
    ("lyapunov-periods", ["lyapunov", "--periods", "0"], ["--periods"], ""),
    ("lyapunov-transient", ["lyapunov", "--transient", "-1"], ["--transient"], ""),
    ("periodic-tol-negative", ["periodic-points", "--tol", "-1"], ["--tol", "> 0"], SUB),
    ("periodic-period-0", ["periodic-points", "--period", "0"], ["--period"], ""),
    ("periodic-seeds-0", ["periodic-points", "--seeds", "0"], ["--seeds"], ""),
    ("periodic-rbar", ["periodic-points", "--rbar", "0.05"], ["--rbar"], ""),
    ("ftle-out-suffix", ["ftle", "--out", "x.txt"], [".npz"], ""),
    ("ftle-out-proc", ["ftle", "--out", "/proc/nonexistent/x.npz"], ["--out"], SUB),
    ("ftle-figure-in-file", ["ftle", "--figure", "{file}/x.png"], ["--figure", "not a folder"],
     ""),
    ("ftle-periods", ["ftle", "--periods", "0"], ["--periods"], ""),
    ("ftle-n-phi", ["ftle", "--n-phi", "0"], ["--n-phi"], ""),
    # run
    ("run-out-is-file", ["run", SCENE, "--out", "{file}"], ["--out", "not a folder"], SUB),
    ("run-out-in-file", ["run", SCENE, "--out", "{file}/sub"], ["--out", "is not a folder"],
     ""),
    ("run-out-proc", ["run", SCENE, "--out", "/proc/x"], ["--out", "cannot write"], ""),
    ("run-periods-1e12", ["run", SCENE, "--out", "{tmp}/o", "--set",
                          "protocol.periods=1000000000000"], ["refused", "memory"], SUB),
    ("run-missing-scene", ["run", "{tmp}/missing.toml"], ["cannot read"], ""),
    ("run-bad-angle", ["run", SCENE, "--set", "protocol.theta_z_deg=-5"], ["theta_z_deg"], ""),
    # compare
    ("compare-rtol", ["compare", "--rtol", "-1"], ["--rtol"], ""),
    ("compare-dt", ["compare", "--dt", "0"], ["--dt"], ""),
    ("compare-eps-pair", ["compare", "--eps", "0.1", "--eps-x", "0.2"], ["--eps-x"], ""),
    ("compare-points", ["compare", "--points", "0"], ["--points"], ""),
    # validate
    ("validate-out-is-file", ["validate", "--suite", SUITE, "--out", "{file}"],
     ["--out", "not a folder"], SUB),
    ("validate-only", ["validate", "--suite", SUITE, "--only", "nonsense", "--out", "{tmp}/v"],
     ["nonsense"], ""),
    ("validate-quick-full", ["validate", "--quick", "--full"], ["--quick or --full"], ""),
    ("validate-no-suite", ["validate", "--out", "{tmp}/v"],
     ["no validation suite at ./validation", "--suite DIR"], SUB),
    ("validate-suite-missing", ["validate", "--suite", "{tmp}/nosuite"],
     ["no validation suite at", "nosuite", "--suite DIR"], ""),
    # generic
    ("unknown-command", ["nosuch"], ["No such command"], SUB),
]


@pytest.fixture
def case_dir(tmp_path, monkeypatch):
    d = tmp_path / "case"
    d.mkdir()
    (d / "afile").write_text("not a folder\n")
    monkeypatch.chdir(d)
    return d


def _argv(argv, d: Path):
    return [a.replace("{tmp}", str(d)).replace("{file}", str(d / "afile")) for a in argv]


def _check(rc, err, needles, before, d):
    lines = err.strip().splitlines()
    assert rc == 2, err
    assert "Traceback" not in err
    assert len(lines) == 1, err
    assert lines[0].startswith("tumbler-ode: error: "), lines[0]
    for n in needles:
        assert n in lines[0], (n, lines[0])
    assert file_tree(d) == before, file_tree(d) ^ before  # nothing created or left behind


def test_the_table_is_big_enough():
    assert len(CASES) >= 40 and sum(c[3] == SUB for c in CASES) >= 10
    assert len({c[0] for c in CASES}) == len(CASES)


@pytest.mark.parametrize("name, argv, needles",
                         [c[:3] for c in CASES if c[3] != SUB], ids=[c[0] for c in CASES
                                                                      if c[3] != SUB])
def test_cli_bad_input_in_process(name, argv, needles, case_dir, capsys):
    before = file_tree(case_dir)
    rc = cli.main(_argv(argv, case_dir))
    out, err = capsys.readouterr()
    # estimates go first to stderr for map/mix (cost before work): drop them
    err = "\n".join(ln for ln in err.splitlines() if not ln.startswith("estimate: "))
    _check(rc, err, needles, before, case_dir)


@pytest.mark.parametrize("name, argv, needles",
                         [c[:3] for c in CASES if c[3] == SUB], ids=[c[0] for c in CASES
                                                                      if c[3] == SUB])
def test_cli_bad_input_subprocess(name, argv, needles, case_dir):
    before = file_tree(case_dir)
    p = subprocess.run([sys.executable, "-m", "tumbler_ode.cli", *_argv(argv, case_dir)],
                       capture_output=True, text=True, cwd=case_dir, timeout=120,
                       env={**os.environ, "JAX_PLATFORMS": "cpu"})
    err = "\n".join(ln for ln in p.stderr.splitlines() if not ln.startswith("estimate: "))
    _check(p.returncode, err, needles, before, case_dir)


@pytest.mark.skipif(os.geteuid() == 0, reason="root writes into read-only folders")
def test_read_only_out_folder(case_dir, capsys):
    ro = case_dir / "ro"
    ro.mkdir()
    ro.chmod(0o555)
    try:
        for argv in (["run", SCENE, "--out", str(ro / "o")],
                     ["validate", "--suite", SUITE, "--out", str(ro)],
                     ["mix", "--out", str(ro / "panel")]):
            assert cli.main(argv) == 2
            err = capsys.readouterr().err.strip().splitlines()
            assert len(err) == 1 and "cannot write" in err[0] and str(ro) in err[0]
        assert list(ro.iterdir()) == []
    finally:
        ro.chmod(0o755)


# --------------------------------------------------------------------------------------
# The API: the same validators, the same messages
# --------------------------------------------------------------------------------------

PTS = np.array([[0.3, -0.5, 0.2]])


def _api_cases(tmp: Path):
    import harness as validate  # validation/harness.py (tests/conftest.py puts it on sys.path)

    from tumbler_ode import scenes, study
    from tumbler_ode.analysis import dynamics, periodic_orbits

    (tmp / "afile").write_text("x\n")
    sc = scenes.load_scene(SCENE, ["protocol.periods=2"])
    res = dynamics.Lyapunov(np.array([[0.1, -0.1]]), 10, PTS)
    return [
        (lambda: exact.period_map(PTS, Protocol(0.15, 0.15, 1.0, 1.0), True), "periods"),
        (lambda: exact.trajectory(PTS, Protocol(0.15, 0.15, 1.0, 1.0), 2.5), "whole number"),
        (lambda: exact.period_map(PTS, Protocol(np.array([0.1, 0.2]), 0.15, 1.0, 1.0), 1),
         "eps_z must be a scalar"),
        (lambda: exact.period_map(PTS, Protocol(0.15, 0.15, np.array([1.0, 2.0]), 1.0), 1),
         "theta_z must be a scalar"),
        (lambda: exact.rotate(PTS, "z", 0.15, 1e300), "at most"),
        (lambda: exact.rotate(PTS, "z", 0.15, -1.0), "theta must be finite and >= 0"),
        (lambda: exact.period_map(PTS, Protocol(True, 0.15, 1.0, 1.0), 1),
         "eps_z must be a number"),
        (lambda: mixing.fit_tau_bias([]), "empty"),
        (lambda: mixing.fit_tau_bias("abc"), "curve of numbers"),
        (lambda: mixing.intensity_curve(0.5, Protocol.symmetric(0.15, 1.0, 1.0), periods=True),
         "periods"),
        (lambda: study.study_params(periods=1), "periods must be a whole number >= 2"),
        (lambda: study.study_params(periods=True), "periods"),
        (lambda: study.study_params(N=2.5), "N must be"),
        (lambda: study.study_params(theta_z_deg=[1e300]), "theta_z_deg"),
        (lambda: study.run_study(tmp / "s.zarr", study.study_params(periods=2, N=2, M=1),
                                 scheduler="none", memory_limit="lots"), "memory_limit"),
        (lambda: study.run_study(tmp / "afile", scheduler="none"), "not a folder"),
        (lambda: study.run_study(tmp / "s.zarr", study.study_params(periods=10**12),
                                 scheduler="none", progress=False), "refused"),
        (lambda: study.run_study(tmp / "s.zarr", max_runs=True, scheduler="none"), "max_runs"),
        (lambda: scenes.run_scene(sc, tmp / "afile"), "not a folder"),
        (lambda: scenes.run_scene(scenes.load_scene(SCENE, ["protocol.periods=1000000000000"]),
                                  tmp / "o"), "refused"),
        (lambda: dynamics.area_check(res, tol=-1), "tol"),
        (lambda: periodic_orbits.periodic_orbits(0.5, Protocol.symmetric(0.15, 1.0, 1.0),
                                                 tol=-1), "tol must be"),
        (lambda: periodic_orbits.periodic_orbits(0.5, Protocol.symmetric(0.15, 1.0, 1.0),
                                                 dedup=0.0), "dedup must be"),
        (lambda: dynamics.lyapunov(PTS, Protocol.symmetric(0.15, 1.0, 1.0), True), "periods"),
        (lambda: model.check_positive(-1e-8, "rtol"), "rtol must be a finite number > 0"),
        (lambda: model.check_int(True, "n"), "whole number"),
        (lambda: model.check_theta(-30.0, "theta_z_deg", unit="deg"), "(degrees)"),
        (lambda: guard.check_output("/proc/nonexistent/x"), "cannot write"),
        (lambda: validate.run_validation("quick", tmp / "afile"), "not a folder"),
        (lambda: validate.run_validation("quick", tmp / "v", only=["nonsense"]), "nonsense"),
    ]


def test_api_bad_inputs(tmp_path):
    cases = _api_cases(tmp_path)
    assert len(cases) >= 25
    for i, (call, needle) in enumerate(cases):
        with pytest.raises(ValueError) as e:
            call()
        msg = str(e.value)
        assert needle in msg, (i, msg)
        assert "\n" not in msg, (i, msg)
    assert sorted(p.name for p in tmp_path.iterdir()) == ["afile"]  # nothing left behind
