"""Studies of a list of protocols (`study_params(protocols_deg=...)`, `study --protocols`,
`--protocols-file`, `--diagonal`, `--line`): the same store layout over the values that
occur, only the listed runs computed, resumable and extendable, read by `study_table`,
`study-plot` and the findings; every listed run equals its grid cell bit for bit.

Tiny runs (1 eps, angles {5, 30}, 2 shells, 5 periods, N = 4, M = 3) in process.
"""

from __future__ import annotations

import numpy as np
import pytest

xr = pytest.importorskip("xarray")
pytest.importorskip("zarr")
pytest.importorskip("dask")

from tumbler_ode import cli, guard, study  # noqa: E402
from tumbler_ode.study import plots as study_plots  # noqa: E402
from tumbler_ode.study import store  # noqa: E402
from tumbler_ode.study.estimate import store_done_runs  # noqa: E402

KW = dict(eps=[0.15], n_shells=2, periods=5, N=4, M=3)
ANGLES = [5.0, 30.0]
ARRAYS = ("I", "left_out", "tau", "bias", "r2", "rmse", "fit_status")
#: The diagonal of ANGLES and one point off it (a swap of the axes would show).
LISTED = [*study.diagonal(ANGLES), (5.0, 30.0)]


@pytest.fixture(scope="module")
def grid_store(tmp_path_factory):
    """The 2 x 2 grid of ANGLES at eps 0.15, in process."""
    path = tmp_path_factory.mktemp("grid") / "grid.zarr"
    s = study.run_study(path, study.study_params(theta_z_deg=ANGLES, **KW),
                        scheduler="none", progress=False)
    assert s.complete and s.runs_computed == 8
    return path


@pytest.fixture(scope="module")
def diagonal_store(tmp_path_factory):
    path = tmp_path_factory.mktemp("diag") / "diag.zarr"
    p = study.study_params(protocols_deg=LISTED, **KW)
    s = study.run_study(path, p, scheduler="none", progress=False)
    assert s.complete and s.runs_total == s.runs_computed == 6  # 3 protocols x 2 shells
    return path


def test_diagonal_equals_the_grid_cells_bitwise(grid_store, diagonal_store):
    g, d = study.load_study(grid_store).load(), study.load_study(diagonal_store).load()
    assert d["I"].dims == g["I"].dims  # the same layout
    np.testing.assert_array_equal(d["done"].values[0], [[True, True], [False, True]])
    for tz, tx in LISTED:
        for name in ARRAYS:
            a = g[name].sel(eps=0.15, theta_z_deg=tz, theta_x_deg=tx).values
            b = d[name].sel(eps=0.15, theta_z_deg=tz, theta_x_deg=tx).values
            np.testing.assert_array_equal(b, a, err_msg=f"{name} at ({tz}, {tx})")
    assert not np.allclose(d["I"].values[0, 1, 1, :, 1:], 1.0)  # the runs really mix
    # the cell off the list, (30, 5), was never run
    assert (d["fit_status"].values[0, 1, 0] == -1).all()
    assert np.isnan(d["I"].values[0, 1, 0]).all()


def test_table_findings_and_plot_read_the_listed_runs(diagonal_store, tmp_path, capsys):
    table = study_plots.study_table(diagonal_store)
    assert len(table) == 6 and (table.theta_z_deg == table.theta_x_deg).sum() == 4
    assert set(zip(table.theta_z_deg, table.theta_x_deg, strict=True)) == set(LISTED)
    text = study_plots.findings(diagonal_store)
    assert "PARTIAL" not in text and "6 runs" in text and "(list of 3 protocols)" in text
    out = tmp_path / "report"
    assert cli.main(["study-plot", str(diagonal_store), "--out", str(out)]) == 0
    for name in ("runs.csv", "scatter.png", "statistics.png", "findings.md"):
        assert (out / name).stat().st_size > 0
    rep = store.verify_store(diagonal_store)
    assert rep.n_tasks == 3 and len(rep.ok) == 3 and not rep.missing


def test_resume_after_an_interrupt(diagonal_store, tmp_path, monkeypatch):
    """Interrupted after its first task, a list study keeps that task; the rerun computes
    only the rest and ends bit for bit as the uninterrupted one."""
    p = study.study_params(protocols_deg=LISTED, **KW)
    path = tmp_path / "cut.zarr"
    write = store.write_task
    calls = []

    def write_then_interrupt(*a, **k):
        write(*a, **k)
        calls.append(1)
        raise KeyboardInterrupt

    monkeypatch.setattr(store, "write_task", write_then_interrupt)
    with pytest.raises(guard.Interrupted, match="after 2 of 6 runs"):
        study.run_study(path, p, scheduler="none", progress=False)
    monkeypatch.setattr(store, "write_task", write)
    assert len(calls) == 1
    s = study.run_study(path, p, scheduler="none", progress=False)
    assert s.complete and s.runs_skipped == 2 and s.runs_computed == 4
    a, b = study.load_study(path).load(), study.load_study(diagonal_store).load()
    for name in ARRAYS:
        np.testing.assert_array_equal(a[name].values, b[name].values)


def test_extend_a_list_and_refuse_to_drop_a_protocol(grid_store, diagonal_store, tmp_path):
    import shutil

    path = tmp_path / "grow.zarr"
    shutil.copytree(diagonal_store, path)
    with pytest.raises(ValueError, match=r"cannot extend: the protocol \(eps 0.15, theta_z "
                                         r"30, theta_x 30\)"):
        study.run_study(path, study.study_params(protocols_deg=[(5, 5), (5, 30), (30, 5)], **KW),
                        scheduler="none", progress=False, extend=True)
    done, _ = store_done_runs(path, study.study_params(theta_z_deg=ANGLES, **KW), extend=True)
    assert done == 6  # nothing changed by the refusal or the check
    # the missing protocol (30, 5) makes the list its grid: the grid study's store, bit for bit
    full = study.study_params(protocols_deg=[*LISTED, (30.0, 5.0)], **KW)
    assert full == study.study_params(theta_z_deg=ANGLES, **KW)
    s = study.run_study(path, full, scheduler="none", progress=False, extend=True)
    assert s.complete and s.runs_skipped == 6 and s.runs_computed == 2 and s.runs_total == 8
    a, b = study.load_study(path).load(), study.load_study(grid_store).load()
    for name in (*ARRAYS, "done", "checksum"):
        np.testing.assert_array_equal(a[name].values, b[name].values, err_msg=name)


def test_cli_list_forms_and_dry_run(tmp_path, capsys):
    base = ["--eps", "0.15", "--shells", "2", "--periods", "5", "--N", "4", "--M", "3",
            "--dry-run"]
    (tmp_path / "p.toml").write_text("[[protocol]]\ntheta_z_deg = 5\ntheta_x_deg = 5\n\n"
                                     "[[protocol]]\ntheta_z_deg = 30\ntheta_x_deg = 30\n"
                                     "eps = 0.15\n")
    (tmp_path / "p.csv").write_text("# the diagonal\ntheta_z_deg,theta_x_deg,eps\n5,5,\n"
                                    "30,30,0.15\n")
    forms = [["--diagonal", "--theta-z", "5,30"], ["--protocols", "5,5; 30,30,0.15"],
             ["--protocols-file", str(tmp_path / "p.toml")],
             ["--protocols-file", str(tmp_path / "p.csv")], ["--line", "5,5,30,30,2"]]
    for form in forms:
        assert cli.main(["study", str(tmp_path / "s.zarr"), *form, *base]) == 0, form
        out = capsys.readouterr().out
        assert "list: 2 protocols" in out and "runs: 4 in 2 tasks; 0 done, 4 to run" in out, out
        assert "estimate: 5.76e+03 maps" in out, out  # 4 runs x 4^2 3^2 tracers x 5 x 2
    assert not (tmp_path / "s.zarr").exists()
    assert study.read_protocols(tmp_path / "p.csv") == [(5.0, 5.0), (30.0, 30.0, 0.15)]


@pytest.mark.parametrize("args, match", [
    (["--protocols", "30"], "--protocols item 1 '30': expected theta_z_deg,theta_x_deg"),
    (["--protocols", "30,x"], "--protocols item 1 '30,x': expected numbers"),
    (["--protocols", "30,30; 30,30"], "listed twice"),
    (["--protocols", "-5,30"], "theta_z_deg"),
    (["--protocols", "30,30,1.5"], "eps"),
    (["--protocols", " ; "], "expected items"),
    (["--protocols", "5,5", "--diagonal"], "--protocols and --diagonal: give one list"),
    (["--diagonal", "--theta-x", "5"], "--theta-x is a grid option"),
    (["--line", "5,5,30,30"], "--line '5,5,30,30': expected 'TZ0,TX0,TZ1,TX1,N'"),
    (["--line", "5,5,30,30,1"], "n >= 2"),
    (["--protocols-file", "missing.toml"], "no such file"),
    (["--protocols-file", "FILE.toml"], "[[protocol]] 1: missing theta_x_deg"),
    (["--protocols-file", "FILE.csv"], "line 1: the header must be"),
    (["--protocols-file", "FILE.txt"], "expected a .toml or .csv file"),
])
def test_bad_list_input_is_one_line(args, match, tmp_path, capsys):
    (tmp_path / "FILE.toml").write_text("[[protocol]]\ntheta_z_deg = 5\n")
    (tmp_path / "FILE.csv").write_text("theta_z,theta_x\n5,5\n")
    (tmp_path / "FILE.txt").write_text("5,5\n")
    args = [a.replace("FILE", str(tmp_path / "FILE")) for a in args]
    assert cli.main(["study", str(tmp_path / "s.zarr"), *args, "--dry-run"]) == 2
    err = capsys.readouterr().err.strip()
    assert len(err.splitlines()) == 1 and match in err, err
    assert "Traceback" not in err and not (tmp_path / "s.zarr").exists()


def test_python_list_and_grid_forms():
    p = study.study_params(protocols_deg=[(30, 30), (5, 55, 0.05)], eps=[0.15, 0.1],
                           n_shells=2, periods=5, N=4, M=3)
    assert p.protocols_deg == ((0.15, 30.0, 30.0), (0.1, 30.0, 30.0), (0.05, 5.0, 55.0))
    assert p.eps == (0.15, 0.1, 0.05) and p.shape == (3, 2, 2, 2)
    assert p.n_tasks == 3 and p.n_runs == 6 and len(p.tasks()) == 3
    assert study.parameters.params_from_dict(p.to_dict()) == p
    # a list that fills its grid is that grid (the same store, the same hash)
    full = study.study_params(protocols_deg=[(a, b) for a in ANGLES for b in ANGLES], **KW)
    assert full == study.study_params(theta_z_deg=ANGLES, **KW)
    assert study.line((0, 10), (20, 30), 3) == [(0.0, 10.0), (10.0, 20.0), (20.0, 30.0)]
    with pytest.raises(ValueError, match="protocols_deg must be a list"):
        study.study_params(protocols_deg="30,30")
