"""Targeted periodic-orbit search on a shell (`tumbler_ode.analysis.periodic_orbits`).

Checked against invariants and an independent grid Newton: residuals, area preservation
(det 1), the reversing symmetry of the map, orbit structure, dedup, hard places (a fixed
point in the layer cap, the bottom pole, points on the free surface), bad input.
"""

from __future__ import annotations

import jax
import jax.numpy as jnp
import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st

import tumbler_ode  # noqa: F401
from tumbler_ode import Protocol
from tumbler_ode.analysis import ftle, islands, stability
from tumbler_ode.analysis import periodic_orbits as po
from tumbler_ode.core import exact, shells

EPS, RBAR = 0.15, 0.7
P90 = Protocol.symmetric_deg(EPS, 90.0, 90.0)


@pytest.fixture(scope="module")
def orbits():
    return po.periodic_orbits(RBAR, P90, 2, seeds=8, iterations=30, betas=(1.0,))


def _chart_map(c, rbar, p, k):
    q = jnp.stack((c[0], -jnp.sqrt(rbar**2 - c[0]**2 - c[1]**2), c[1]))
    f = exact.period_map_unchecked(q, p, k)
    return jnp.stack((f[0], f[2])) - c


@jax.jit
def _chart_newton(c, rbar, p, k):
    def one(c):
        def body(_, c):
            return c - jnp.linalg.solve(jax.jacfwd(_chart_map)(c, rbar, p, k),
                                        _chart_map(c, rbar, p, k))
        return jax.lax.fori_loop(0, 30, body, c)

    return jax.vmap(one)(c)


def _grid_newton(rbar, p, k, n=6):
    """An independent reference: plain Newton in the bowl chart (x, z) of the bulk zone,
    y = -sqrt(rbar^2 - x^2 - z^2), from an n x n grid (its own Jacobian, no shell
    constraint, no stabilisation); solutions whose image leaves the bulk zone are dropped."""
    hm = float(shells.h_max(rbar, float(p.eps)))
    g = (np.arange(n) + 0.5) / n * 2 * hm - hm
    xx, zz = np.meshgrid(g, g, indexing="ij")
    m = xx**2 + zz**2 < hm**2
    c = np.asarray(_chart_newton(jnp.stack((xx[m], zz[m]), -1), rbar, p, k))
    ok = np.all(np.isfinite(c), axis=1) & (np.sum(c**2, axis=1) < hm**2)
    c = c[ok]
    q = np.stack((c[:, 0], -np.sqrt(rbar**2 - c[:, 0]**2 - c[:, 1]**2), c[:, 1]), -1)
    res = np.linalg.norm(np.asarray(exact.period_map(q, p, k)) - q, axis=1)
    return q[res <= 1e-12]


def test_orbits_are_periodic_area_preserving_and_listed_once(orbits):
    assert {o.period for o in orbits} == {1, 2}
    for o in orbits:
        assert o.residual <= 1e-12
        assert abs(o.det - 1.0) < 1e-9
        assert np.allclose(shells.shell_label(o.points, EPS), RBAR, atol=1e-12)
        # the orbit's points are the successive images
        img = np.asarray(exact.period_map(o.points, P90, 1))
        assert np.allclose(img, np.roll(o.points, -1, axis=0), atol=1e-12)
        assert o.kind == stability.classify_trace(o.trace)
    pts = np.concatenate([o.points for o in orbits])
    d = np.linalg.norm(pts[:, None] - pts[None], axis=-1) + np.eye(len(pts))
    assert d.min() > 1e-6  # each orbit once, each point once


def test_targeted_search_finds_every_grid_newton_orbit(orbits):
    for k in (1, 2):
        ref = _grid_newton(RBAR, P90, k)
        assert len(ref)
        for q in ref:
            if np.linalg.norm(np.asarray(exact.period_map(q, P90, 1)) - q) < 1e-9 and k == 2:
                continue  # a fixed point found by the period-2 Newton
            assert any(o.period == k and np.min(np.linalg.norm(o.points - q, axis=1)) < 1e-7
                       for o in orbits), q


def test_hard_place_fixed_point_in_the_layer_cap(orbits):
    cap = [o for o in orbits if o.in_layer.any()]
    assert cap, "the (90, 90) fixed point in the layer cap is found (chart-free Newton)"
    yc = float(shells.y_c(RBAR, EPS))
    assert all(o.points[o.in_layer, 1].min() > yc for o in cap)


def test_reversor_maps_orbits_to_orbits(orbits):
    for o in orbits:
        r = po.reversor(o.points, P90)
        assert np.allclose(shells.shell_label(r, EPS), RBAR, atol=1e-12)
        back = np.asarray(exact.period_map(r, P90, o.period))
        assert np.allclose(back, r, atol=1e-10)
        # R reverses time: P(R(q_j)) = R(q_{j-1})
        img = np.asarray(exact.period_map(r, P90, 1))
        assert np.allclose(img, np.roll(r, 1, axis=0), atol=1e-11)
        assert abs(np.trace(po.tangent_jacobian(r[0], RBAR, P90, o.period)) - o.trace) < 1e-8


def test_elliptic_rotation_number(orbits):
    ell = [o for o in orbits if o.kind == "elliptic"]
    assert ell
    for o in ell:
        assert 0 < o.rotation_number < 0.5
        assert np.isclose(np.cos(2 * np.pi * o.rotation_number), o.trace / 2)


_hard = st.sampled_from([
    np.array([0.0, -RBAR, 0.0]),  # bottom pole
    np.array([0.3, 0.0, 0.2]),  # free surface
    np.array([0.0, -0.999, 0.0]),  # near the wall
    np.array([0.5, -0.4, 0.0]),
])
_rand = st.tuples(st.floats(-0.6, 0.6), st.floats(-0.95, -0.01), st.floats(-0.6, 0.6)).map(
    np.array).filter(lambda p: p @ p < 0.98)


@settings(max_examples=10, deadline=None)
@given(st.one_of(_hard, _rand), st.floats(0.0, 6.0), st.floats(0.0, 6.0),
       st.sampled_from([0.05, 0.15, 0.5]), st.sampled_from(["zx", "xz"]))
def test_reversing_symmetry_and_inverse(p, tz, tx, eps, order):
    prot = Protocol.symmetric(eps, tz, tx, order)
    R = lambda a: po.reversor(a, prot)  # noqa: E731
    assert np.allclose(R(R(p)), p, atol=1e-12)
    lhs = R(np.asarray(exact.period_map(R(p), prot, 1)))
    assert np.allclose(lhs, po.inverse_period_map(p, prot, 1), atol=1e-10)
    q = np.asarray(exact.period_map(p, prot, 3))
    assert np.allclose(po.inverse_period_map(q, prot, 3), p, atol=1e-9)


@settings(max_examples=10, deadline=None)
@given(st.one_of(_hard, _rand), st.floats(0.0, 6.0), st.sampled_from([0.05, 0.15]),
       st.sampled_from(["zx", "xz"]))
def test_reflection_reversor_for_equal_angles(p, th, eps, order):
    prot = Protocol.symmetric(eps, th, th, order)
    G = po.reflection_reversor
    assert np.allclose(G(G(p)), p, atol=0)
    lhs = G(np.asarray(exact.period_map(G(p), prot, 1)))
    assert np.allclose(lhs, po.inverse_period_map(p, prot, 1), atol=1e-10)


def test_symmetry_line_orbits_are_among_the_targeted_ones(orbits):
    sym = po.symmetry_line_orbits(RBAR, P90, 2)
    assert sym
    for s in sym:
        assert s.residual <= 1e-12
        # an orbit point on the line x = -z (the fixed set of the reflection)
        assert np.min(np.abs(s.points[:, 0] + s.points[:, 2])) < 1e-9
        assert any(o.period == s.period and np.min(np.linalg.norm(o.points - s.points[0],
                                                                   axis=1)) < 1e-7
                   for o in orbits)
    with pytest.raises(ValueError, match="theta_z == theta_x"):
        po.symmetry_line_orbits(RBAR, Protocol.symmetric_deg(EPS, 90.0, 80.0), 2)


def test_shell_newton_at_the_bottom_pole_is_finite_or_nan():
    q, r = po.shell_newton(np.array([0.0, -RBAR, 0.0]), RBAR, P90, 1)
    assert q.shape == (3,) and (np.isnan(r) or np.isfinite(q).all())


@pytest.mark.slow
def test_island_of_the_elliptic_orbit(orbits):  # ~6-9 s: compiles the FTLE grid
    f = ftle.ftle_field(RBAR, P90, 30, 16, 16)
    ell = [o for o in orbits if o.kind == "elliptic"]
    (a, mask), (b, mask_b) = islands.orbit_islands(f, ell[:2], P90)
    assert 0 < a < 1 and a == pytest.approx(mask.mean())
    assert mask[f.ftle >= 2 * np.log(30) / 30].sum() == 0  # regular cells only
    # the cell nearest to a bulk point of the orbit winds about it: it is in its island
    q = next(p for p, lay in zip(ell[0].points, ell[0].in_layer, strict=True) if not lay)
    d = np.linalg.norm(f.points - q, axis=-1)
    assert mask.ravel()[np.argmin(d)]
    fa, fm = islands.orbit_island(f, ell[0], P90)
    assert fa == a and (fm == mask).all()
    assert (a, b) != (0, 0) and not (mask & mask_b).all()


@pytest.mark.parametrize("call, match", [
    (lambda: po.periodic_orbits(0.7, Protocol(0.15, 0.1, 1.0, 1.0), 2), "equal layer depths"),
    (lambda: po.periodic_orbits(0.1, P90, 2), "rbar"),
    (lambda: po.periodic_orbits(0.7, P90, 0), "max_period"),
    (lambda: po.periodic_orbits(0.7, P90, 2, tol=-1.0), "tol"),
    (lambda: po.shell_newton(np.zeros(2), 0.7, P90, 1), "q0"),
    (lambda: po.orbit_report(np.array([0.0, -0.7, 0.0]), 0.7, P90, 0), "period"),
])
def test_bad_input(call, match):
    with pytest.raises(ValueError, match=match):
        call()
