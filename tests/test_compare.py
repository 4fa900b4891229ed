"""Exact-versus-integrated comparison (`tumbler_ode.analysis.compare`) and the `compare`
command."""

from __future__ import annotations

import numpy as np
import pytest

from tumbler_ode import cli
from tumbler_ode.analysis import compare
from tumbler_ode.core import exact
from tumbler_ode.core.protocol import Protocol
from tumbler_ode.integrators import diffrax_ivp as integrate
from tumbler_ode.methods import Diffrax, Scipy

PROTO = (0.15, 0.05, np.deg2rad(45.0), np.deg2rad(65.0))


def test_random_points_in_tumbler():
    p = compare.random_points(500, seed=1)
    assert p.shape == (500, 3)
    assert (np.linalg.norm(p, axis=1) <= 1).all() and (p[:, 1] <= 0).all()
    with pytest.raises(ValueError):
        compare.random_points(0)


def test_compare_diffrax_errors_crossings_cost():
    pts = compare.random_points(64, seed=2)
    rtol = 1e-9
    c = compare.compare(pts, Protocol(*PROTO), 2, method=Diffrax(solver="tsit5", rtol=rtol,
                                                                 atol=rtol))
    assert c.rotation_error.shape == (4, 64) and c.period_error.shape == (2, 64)
    assert np.nanmax(c.rotation_error) <= 500 * rtol
    assert (c.crossing_mismatch == 0).all() and c.failures == 0
    # the first rotation starts from the same points in both runs
    direct = integrate.rotate(pts, "z", PROTO[0], PROTO[2], rtol=rtol, atol=rtol)
    np.testing.assert_allclose(
        c.rotation_error[0],
        np.linalg.norm(direct - np.asarray(exact.rotate(pts, "z", PROTO[0], PROTO[2])), axis=1),
        rtol=0, atol=1e-15,
    )
    # global errors: period 1 is two rotations' worth; they stay small over 2 periods
    assert np.nanmax(c.period_error[0]) <= 2 * 500 * rtol * 10
    assert np.isfinite(c.period_error).all()
    s = c.summary()
    assert len(s["rotation_max"]) == 4 and len(s["period_median"]) == 2
    assert s["nfev_mean"] > 0 and s["steps_mean"] > 0
    assert c.wall_per_trajectory > 0 and c.compile_time >= 0
    table = compare.format_table(c)
    assert "period 2" in table and "rot 4x" in table and "nfev" in table


def test_compare_scipy_backend():
    pts = compare.random_points(4, seed=3)
    c = compare.compare(pts, Protocol(*PROTO), 1, method=Scipy(method="DOP853", rtol=1e-11,
                                                               atol=1e-13))
    assert np.nanmax(c.rotation_error) <= 1e-8
    assert (c.crossing_mismatch == 0).all()
    assert c.compile_time == 0 and (c.steps > 0).all() and (c.nfev > 0).all()
    with pytest.raises(TypeError):  # the scipy baseline always locates the crossings
        compare.compare(pts, Protocol(*PROTO), 1, method=Scipy(events=False))
    with pytest.raises(ValueError, match="scipy method"):
        compare.compare(pts, Protocol(*PROTO), 1, method=Scipy(method="tsit5"))
    with pytest.raises(ValueError, match="needs an integrator"):
        compare.compare(pts, Protocol(*PROTO), 1, method="exact")


def test_measure_and_work_precision():
    pts = compare.random_points(64, seed=4)
    rows = compare.work_precision(pts, "z", 0.15, 3.0, methods=[
        Diffrax(solver="tsit5", rtol=r, atol=r * 1e-2) for r in (1e-6, 1e-9, 1e-12)])
    errs = [r.max_error for r in rows]
    nfev = [r.nfev_mean for r in rows]
    assert errs[0] > errs[1] > errs[2]
    assert nfev[0] < nfev[1] < nfev[2]
    for r in rows:
        assert r.max_error <= 500 * r.rtol and r.crossing_mismatches == 0 and r.failures == 0
        assert r.wall_per_point > 0 and r.compile_time >= 0
        assert set(r.to_dict()) >= {"backend", "solver", "rtol", "max_error", "nfev_mean"}
    sc = compare.measure(pts[:3], "z", 0.15, 3.0, method=Scipy(rtol=1e-9, atol=1e-11))
    assert sc.max_error <= 500 * 1e-9 and sc.compile_time == 0.0
    off = compare.measure(pts, "z", 0.15, 3.0, method=Diffrax(rtol=1e-9, atol=1e-11,
                                                               events=False))
    assert off.crossing_mismatches == -1 and off.max_error > 10 * rows[1].max_error


def test_cli_compare(capsys):
    rc = cli.main(["compare", "--points", "16", "--rtol", "1e-9", "--periods", "1",
                   "--solver", "tsit5", "--solver", "DOP853", "--scipy-points", "2"])
    out = capsys.readouterr().out
    assert rc == 0
    assert out.count("max error") == 2 and "scipy DOP853" in out and "diffrax tsit5" in out
    # the printed first-rotation error is the real one: below C * rtol
    line = next(ln for ln in out.splitlines() if ln.strip().startswith("rot 1z"))
    assert float(line.split()[2]) <= 500 * 1e-9


@pytest.mark.parametrize("argv", [
    ["compare", "--solver", "rk99"],
    ["compare", "--points", "0"],
    ["compare", "--eps", "1.5", "--points", "4"],
    ["compare", "--periods", "0"],
])
def test_cli_compare_bad_input(argv, capsys):
    assert cli.main(argv) == 2
    err = capsys.readouterr().err
    assert err.startswith("tumbler-ode: error:") and len(err.strip().splitlines()) == 1
