"""The scipy reference integrator (`tumbler_ode.integrators.scipy_ivp`: `solve_ivp` + terminal
events + restarts) against the exact map. scipy loops over points in Python, so point counts
are small."""

from __future__ import annotations

import numpy as np
import pytest
from helpers import SILENT_FACTOR, random_points, silent_bound

from tumbler_ode.core import exact
from tumbler_ode.core.protocol import Protocol
from tumbler_ode.integrators import scipy_ivp as reference

THETA = 5.0


def _err(a, b):
    return np.linalg.norm(np.asarray(a) - np.asarray(b), axis=-1)


@pytest.mark.parametrize("axis,eps", [("z", 0.15), ("x", 0.05)])
def test_dop853_agrees_with_exact_at_rtol_1e12(axis, eps):
    pts = random_points(12, seed=21)
    st = reference.rotate_with_stats(pts, axis, eps, THETA, method="DOP853", rtol=1e-12,
                                     atol=1e-14, raise_on_failure=False)
    out = st.points
    assert _err(out, exact.rotate(pts, axis, eps, THETA)).max() <= 1e-9
    assert st.success.all()
    np.testing.assert_array_equal(st.crossings, exact.crossings(pts, axis, eps, THETA))
    # located crossings lie on the boundary (scipy's event tolerance is ~4 ulp in time)
    assert st.crossing_residual.max() <= 1e-12


@pytest.mark.parametrize("method,rtol,C", [("RK45", 1e-9, 500.0), ("Radau", 1e-8, 1e4),
                                           ("LSODA", 1e-9, 1e4), ("DOP853", 1e-9, 500.0)])
def test_methods_error_scales_with_rtol(method, rtol, C):
    pts = random_points(6, seed=22)
    st = reference.rotate_with_stats(pts, "z", 0.15, THETA, method=method, rtol=rtol,
                               atol=rtol * 1e-2, raise_on_failure=False)
    out = st.points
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
    st = reference.period_map_with_stats(pts, Protocol(*args), 2, rtol=1e-12, atol=1e-14,
                                         raise_on_failure=False)
    out = st.points
    assert _err(out, exact.period_map(pts, Protocol(*args), 2)).max() <= 1e-9
    assert st.success.all() and (st.crossings > 0).all()
    # a single rotation of the boundary points: same crossing count as the exact map
    st1 = reference.rotate_with_stats(on, "z", eps, 1.0, rtol=1e-12, atol=1e-14,
                                      raise_on_failure=False)
    np.testing.assert_array_equal(st1.crossings, exact.crossings(on, "z", eps, 1.0))


def test_failure_is_reported(monkeypatch):
    pts = random_points(3, seed=24)
    monkeypatch.setattr(reference, "MAX_SEGMENTS", 1)
    with pytest.raises(RuntimeError, match="region segments"):
        reference.rotate(pts, "z", 0.15, 30.0)
    st = reference.rotate_with_stats(pts, "z", 0.15, 30.0, raise_on_failure=False)
    out = st.points
    assert not st.success.any()
    assert np.isnan(out).all()
    assert len(list(st.details)) == 3


def test_bad_input_raises():
    with pytest.raises(ValueError, match="eps"):
        reference.rotate(random_points(2), "z", 0.0, 1.0)
    with pytest.raises(ValueError, match="method"):
        reference.rotate(random_points(2), "z", 0.15, 1.0, method="Euler")
    with pytest.raises(ValueError, match="axis"):
        reference.rotate(random_points(2), "y", 0.15, 1.0)


# --- never silent (as `tumbler_ode.integrators.diffrax_ivp`; see tests/test_diffrax_ivp.py) ---

# A successful result lies within `helpers.silent_bound` of the exact map (the stated
# bound, as for tumbler_ode.integrators.diffrax_ivp).


def _assert_crossings(counts, pts, axis, eps, theta):
    """Counts over (0, theta] within `exact.crossing_range` (marks within 1e-9 in phase of
    either end may or may not count)."""
    lo, hi = (np.asarray(a) for a in exact.crossing_range(pts, axis, eps, theta))
    counts = np.asarray(counts)
    assert ((counts >= lo) & (counts <= hi)).all(), (counts, lo, hi)


@pytest.mark.parametrize("method", ["DOP853", "RK45"])
def test_never_silently_wrong_at_hard_places(method):
    """Every hard-place category (`tumbler_ode.core.hard_places`), eps 0.15 (z) and 0.01 (x),
    rtol 1e-6 and 1e-8 (atol = rtol): each result is flagged (NaN, message) or within
    the stated bound of the exact map; at rtol 1e-8 nothing well posed fails; crossing counts
    of the successful well-posed points lie in `exact.crossing_range` (the poles `L = 0`
    themselves are fixed points with no crossings, left out)."""
    from tumbler_ode.core import hard_places, model

    theta = 3.0
    for axis, eps in (("z", 0.15), ("x", 0.01)):
        pts = hard_places.samples(4, eps, axis, seed=7)
        cats = np.concatenate([[c] * len(v) for c, v in pts.items()])
        pts = np.concatenate(list(pts.values()))
        ex = np.asarray(exact.rotate(pts, axis, eps, theta))
        well_posed = np.isin(cats, hard_places.WELL_POSED)
        _, _, w = model.to_plane(pts, axis)
        on_pole = np.asarray(model.half_length_sq(w)) == 0.0
        for rtol in (1e-6, 1e-8):
            st = reference.rotate_with_stats(pts, axis, eps, theta, method=method, rtol=rtol,
                                       atol=rtol, raise_on_failure=False)
            out = st.points
            err = _err(out, ex)
            silent = st.success & ~(err <= silent_bound(rtol, rtol, theta, eps))
            assert not silent.any(), (axis, eps, rtol, cats[silent], err[silent])
            assert np.isnan(out[~st.success]).all()
            assert len(list(st.details)) == (~st.success).sum()
            if rtol <= 1e-8:
                bad = well_posed & ~st.success
                assert not bad.any(), (axis, eps, rtol, cats[bad], list(st.details)[:3])
            m = st.success & well_posed & ~on_pole
            _assert_crossings(st.crossings[m], pts[m], axis, eps, theta)


def test_free_surface_follows_the_bulk_rule():
    """On y = 0 the layer carries a point to the wall corner (L, 0), which belongs to the
    bulk: the point goes on down the wall circle (a point left at the corner would be off
    by ~1.7)."""
    from tumbler_ode.core import hard_places

    for eps in (0.15, 0.05):
        pts = hard_places.sample("free surface", 12, eps, seed=3)
        for rtol in (1e-6, 1e-10):
            st = reference.rotate_with_stats(pts, "z", eps, THETA, rtol=rtol, atol=rtol,
                                             raise_on_failure=False)
            out = st.points
            assert st.success.all(), list(st.details)[:3]
            err = _err(out, exact.rotate(pts, "z", eps, THETA))
            assert err.max() <= SILENT_FACTOR * np.sqrt(rtol)
            _assert_crossings(st.crossings, pts, "z", eps, THETA)


def test_orbit_centre_is_returned_as_the_fixed_point():
    """The orbit centre (0, -eps L) is a stagnation point of the layer field on the
    boundary; the orbits within a tenth of the stated bound of it are returned as they are
    (`diffrax_ivp.FIXED_FRACTION`), with no evaluations and within the bound of the exact
    map (the centre itself: exactly); before, a long rotation there ended flagged. A point
    farther off is integrated and matches the exact map within the bound."""
    eps, w = 0.01, 0.3
    L = np.sqrt(1 - w * w)
    centre = np.array([[0.0, -eps * L, w], [1e-9, -eps * L, w]])
    st = reference.rotate_with_stats(centre, "z", eps, 30.0, rtol=1e-8, atol=1e-8)
    assert st.success.all() and (st.nfev == 0).all()
    assert np.array_equal(st.points, centre)
    err = _err(st.points, exact.rotate(centre, "z", eps, 30.0))
    assert err[0] == 0.0 and err.max() <= 0.1 * silent_bound(1e-8, 1e-8, 30.0, eps)
    off = np.array([[1e-3 * L, -eps * L, w]])
    st = reference.rotate_with_stats(off, "z", eps, 3.0, rtol=1e-8, atol=1e-8)
    assert st.nfev[0] > 0
    assert _err(st.points, exact.rotate(off, "z", eps, 3.0)).max() <= silent_bound(
        1e-8, 1e-8, 3.0, eps)


def test_evaluation_cap_is_a_failure(monkeypatch):
    pts = random_points(2, seed=25)
    monkeypatch.setattr(reference, "MAX_NFEV", 50)
    st = reference.rotate_with_stats(pts, "z", 0.15, THETA, raise_on_failure=False)
    out = st.points
    assert not st.success.any() and np.isnan(out).all()
    assert all("right-hand-side evaluations" in m for m in list(st.details))
    assert (st.nfev <= 51).all()


def test_poles_are_fixed_points():
    pts = np.array([[0.0, 0.0, 1.0], [0.0, 0.0, -1.0], [1e-9, -1e-9, 1.0 - 1e-15]])
    st = reference.rotate_with_stats(pts, "z", 0.15, THETA, raise_on_failure=False)
    out = st.points
    assert st.success.all()
    np.testing.assert_array_equal(out[:2], pts[:2])
    assert _err(out, exact.rotate(pts, "z", 0.15, THETA)).max() <= 1e-12


def test_retries_are_counted(monkeypatch):
    """Grazing orbits at a loose tolerance break the layer-passage invariant; the segment
    is solved again tighter (counted in `retries`, summed by `period_map`). (At eps 0.01
    and rtol 1e-6 these orbits lie within a tenth of the bound of the orbit centre and
    would be returned as the fixed point: that shortcut is switched off here.)"""
    from tumbler_ode.core import hard_places

    monkeypatch.setattr(reference, "FIXED_FRACTION", 0.0)
    pts = hard_places.sample("grazing", 4, 0.01, seed=5)
    st = reference.rotate_with_stats(pts, "z", 0.01, 1.0, method="RK45", rtol=1e-6, atol=1e-6,
                                     raise_on_failure=False)
    out = st.points
    assert st.retries.sum() > 0
    ok = st.success
    assert (_err(out, exact.rotate(pts, "z", 0.01, 1.0))[ok] <= SILENT_FACTOR * 1e-3).all()
    sp = reference.period_map_with_stats(pts, Protocol(0.01, 0.01, 0.5, 0.5), 1, method="RK45",
                                         rtol=1e-6, atol=1e-6, raise_on_failure=False)
    assert sp.retries.shape == (4,) and sp.retries.sum() >= 0


def test_error_estimate_check_can_fail(monkeypatch):
    """The a-posteriori error estimate is checked against its share of the stated bound:
    with that share made 1e-12 every point that crosses the boundary fails with its code
    (and is NaN), never as a success; with the real share they succeed."""
    from tumbler_ode.integrators.result import CODE_ERROR_ESTIMATE

    pts = random_points(6, seed=11)
    ok = reference.rotate_with_stats(pts, "z", 0.5, 3.0, rtol=1e-8, atol=1e-8)
    assert ok.success.all()
    monkeypatch.setattr(reference, "ESTIMATE_FRACTION", 1e-12)
    st = reference.rotate_with_stats(pts, "z", 0.5, 3.0, rtol=1e-8, atol=1e-8,
                                     raise_on_failure=False)
    crossed = ok.crossings > 0
    assert crossed.sum() >= 3
    assert (st.result[crossed] == CODE_ERROR_ESTIMATE).all()
    assert np.isnan(st.points[crossed]).all()
