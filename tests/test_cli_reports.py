"""Results carry their caveats (issue 13): sorted Lyapunov exponents with the area check,
"n/a" for study claims the grid cannot test, true worker counts."""

from __future__ import annotations

import numpy as np
import pytest

from tumbler_ode import cli
from tumbler_ode.analysis import dynamics
from tumbler_ode.core import shells
from tumbler_ode.core.protocol import Protocol


def test_lyapunov_sorted_and_area_check_flags(capsys):
    pts = shells.spread_points(0.62, 0.15, 16)
    res = dynamics.lyapunov(pts, Protocol.symmetric(0.15, np.pi, np.pi), 200)
    lam = res.exponents
    assert np.all(lam[:, 0] >= lam[:, 1])  # largest first, for every point
    chk = dynamics.area_check(res)
    assert chk.tol == dynamics.AREA_TOL
    np.testing.assert_array_equal(chk.ok, np.abs(lam.sum(-1)) <= dynamics.AREA_TOL)
    assert not chk.passed  # some end points lie in the layer after 200 periods (measured)
    assert "FLAGGED" in chk.text() and "tolerance 1.0e-03 per period" in chk.text()
    assert dynamics.area_check(res, tol=1.0).passed
    assert cli.main(["lyapunov", "--theta-z-deg", "180", "--theta-x-deg", "180", "--rbar",
                     "0.62", "--eps", "0.15", "--periods", "200", "--seeds", "16"]) == 0
    out = capsys.readouterr().out
    assert "largest first" in out and "area check (lambda_1 + lambda_2 = 0" in out
    assert out.count("<- |sum| above tolerance") == int((~chk.ok).sum()) > 0
    rows = [ln.split() for ln in out.splitlines() if ln[:5].strip().isdigit()]
    assert all(float(r[4]) >= float(r[5]) for r in rows)


def test_one_protocol_study_claims_are_not_applicable(tmp_path):
    pytest.importorskip("zarr")
    from tumbler_ode import study
    from tumbler_ode.study import plots as study_plots

    p = study.study_params(eps=[0.15], theta_z_deg=[30], theta_x_deg=[55], n_shells=2,
                           periods=5, N=4, M=3)
    s = study.run_study(tmp_path / "one.zarr", p, scheduler="none", progress=False)
    assert s.in_process and "0 worker" not in s.text()
    text = study_plots.findings(tmp_path / "one.zarr")
    rows = [ln for ln in text.splitlines() if ln.startswith("| ") and "claim (paper)" not in ln]
    assert len(rows) == 3 and all(r.endswith("| n/a |") for r in rows), rows
    assert "one eps" in rows[0] and "2 shell(s)" in rows[1] and "angle pair" in rows[2]
    # a bad refit window is refused before --out is created
    assert cli.main(["study-plot", str(tmp_path / "one.zarr"), "--fit-periods", "9",
                     "--out", str(tmp_path / "rep")]) == 2
    assert not (tmp_path / "rep").exists()
