"""The scipy reference integrator (`solve_ivp` + terminal events + restarts) against the
exact map. scipy loops over points in Python, so point counts are small."""

from __future__ import annotations

import numpy as np
import pytest
from helpers import random_points

from tumbler_ode import exact, reference

THETA = 5.0


def _err(a, b):
    return np.linalg.norm(np.asarray(a) - np.asarray(b), axis=-1)


@pytest.mark.parametrize("axis,eps", [("z", 0.15), ("x", 0.05)])
def test_dop853_agrees_with_exact_at_rtol_1e12(axis, eps):
    pts = random_points(12, seed=21)
    out, st = reference.rotate(pts, axis, eps, THETA, method="DOP853", rtol=1e-12, atol=1e-14,
                               return_stats=True)
    assert _err(out, exact.rotate(pts, axis, eps, THETA)).max() <= 1e-9
    assert st.success.all()
    np.testing.assert_array_equal(st.crossings, exact.crossings(pts, axis, eps, THETA))
    # located crossings lie on the boundary (scipy's event tolerance is ~4 ulp in time)
    assert st.crossing_residual.max() <= 1e-12


@pytest.mark.parametrize("method,rtol,C", [("RK45", 1e-9, 500.0), ("Radau", 1e-8, 1e4),
                                           ("LSODA", 1e-9, 1e4), ("DOP853", 1e-9, 500.0)])
def test_methods_error_scales_with_rtol(method, rtol, C):
    pts = random_points(6, seed=22)
    out, st = reference.rotate(pts, "z", 0.15, THETA, method=method, rtol=rtol,
                               atol=rtol * 1e-2, return_stats=True)
    assert _err(out, exact.rotate(pts, "z", 0.15, THETA)).max() <= C * rtol
    np.testing.assert_array_equal(st.crossings, exact.crossings(pts, "z", 0.15, THETA))
    assert (st.nfev > 0).all()
    if method == "Radau":
        assert (st.njev > 0).all()


def test_period_map_and_boundary_points():
    eps, w = 0.15, 0.3
    L = np.sqrt(1 - w * w)
    u = np.array([-0.6, 0.6])
    on = np.stack([u, -eps * np.sqrt(L * L - u * u), np.full(2, w)], axis=-1)
    pts = np.concatenate([random_points(4, seed=23), on])
    args = (eps, 0.05, np.deg2rad(45), np.deg2rad(65))
    out, st = reference.period_map(pts, *args, 2, rtol=1e-12, atol=1e-14, return_stats=True)
    assert _err(out, exact.period_map(pts, *args, 2)).max() <= 1e-9
    assert st.success.all() and (st.crossings > 0).all()
    # a single rotation of the boundary points: same crossing count as the exact map
    _, st1 = reference.rotate(on, "z", eps, 1.0, rtol=1e-12, atol=1e-14, return_stats=True)
    np.testing.assert_array_equal(st1.crossings, exact.crossings(on, "z", eps, 1.0))


def test_failure_is_reported(monkeypatch):
    pts = random_points(3, seed=24)
    monkeypatch.setattr(reference, "MAX_SEGMENTS", 1)
    with pytest.raises(RuntimeError, match="region segments"):
        reference.rotate(pts, "z", 0.15, 30.0)
    out, st = reference.rotate(pts, "z", 0.15, 30.0, return_stats=True)
    assert not st.success.any()
    assert np.isnan(out).all()
    assert len(st.messages) == 3


def test_bad_input_raises():
    with pytest.raises(ValueError, match="eps"):
        reference.rotate(random_points(2), "z", 0.0, 1.0)
    with pytest.raises(ValueError, match="method"):
        reference.rotate(random_points(2), "z", 0.15, 1.0, method="Euler")
    with pytest.raises(ValueError, match="axis"):
        reference.rotate(random_points(2), "y", 0.15, 1.0)
