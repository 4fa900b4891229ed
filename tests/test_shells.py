"""Invariant shells, equal-area bins and the paper's tracer seeding (`tumbler_ode.core.shells`)."""

from __future__ import annotations

import jax
import jax.numpy as jnp
import numpy as np
import pytest

from tumbler_ode.core import exact, model, shells
from tumbler_ode.core.protocol import Protocol

CASES = [(0.5, 0.15), (0.9, 0.15), (0.25, 0.05), (0.88, 0.05), (0.6, 0.5)]


def _shell_sample(rbar, n, seed):
    """`n` points uniform in area on the whole sphere of radius `rbar`."""
    rng = np.random.default_rng(seed)
    p = rng.normal(size=(n, 3))
    return rbar * p / np.linalg.norm(p, axis=1, keepdims=True)


@pytest.mark.parametrize("rbar,eps", CASES)
def test_bulk_zone_meets_layer_cap(rbar, eps):
    yc, hm = float(shells.y_c(rbar, eps)), float(shells.h_max(rbar, eps))
    # The top circle of the bulk zone is on the sphere, on the layer boundary y = -delta,
    # and is the rim of the layer cap.
    np.testing.assert_allclose(hm * hm + yc * yc, rbar * rbar, rtol=1e-14)
    np.testing.assert_allclose(yc, -float(model.delta_plane(hm, 0.0, eps)), rtol=1e-13)
    np.testing.assert_allclose(float(shells.cap_height(hm, rbar, eps)), yc, rtol=1e-13)
    # The cap's top is its intersection with the axis h = 0.
    np.testing.assert_allclose(
        float(shells.cap_height(0.0, rbar, eps)), eps * (hm - 1.0), rtol=1e-14
    )


@pytest.mark.parametrize("rbar,eps", CASES)
def test_shell_label_on_bulk_zone_and_cap(rbar, eps):
    rng = np.random.default_rng(1)
    # bulk zone: points on the sphere below y_c
    yc = float(shells.y_c(rbar, eps))
    phi = rng.uniform(-np.pi, np.pi, 500)
    y = rng.uniform(-rbar, yc, 500)
    bulk = np.asarray(shells.shell_point(phi, y, rbar))
    np.testing.assert_allclose(np.asarray(shells.shell_label(bulk, eps)), rbar, rtol=1e-14)
    assert not np.asarray(model.in_layer(bulk[y < yc - 1e-9], "z", eps)).any()
    # layer cap: points of the cap surface inside the rim
    h = float(shells.h_max(rbar, eps)) * np.sqrt(rng.uniform(0.0, 0.999, 500))
    a = rng.uniform(-np.pi, np.pi, 500)
    yy = np.asarray(shells.cap_height(h, rbar, eps))
    cap = np.stack([h * np.sin(a), yy, h * np.cos(a)], axis=1)
    assert np.asarray(model.in_layer(cap, "z", eps)).all()
    assert np.asarray(model.in_layer(cap, "x", eps)).all()
    np.testing.assert_allclose(np.asarray(shells.shell_label(cap, eps)), rbar, rtol=1e-12)
    assert (np.asarray(shells.bin_index(cap, rbar, eps, 14)) == -1).all()
    assert not np.asarray(shells.in_bulk_zone(cap, rbar, eps)).any()


@pytest.mark.parametrize("rbar,eps", CASES)
def test_onto_shell_lands_on_the_shell_near_the_point(rbar, eps):
    """Points 1e-4 off the shell (bulk zone and layer cap, the sizes a tangent-line
    approximation leaves) land on it to round-off, moved by about the offset."""
    rng = np.random.default_rng(4)
    yc = float(shells.y_c(rbar, eps))
    bulk = np.asarray(shells.shell_point(rng.uniform(-np.pi, np.pi, 200),
                                         rng.uniform(-rbar + 1e-3, yc - 1e-3, 200), rbar))
    h = float(shells.h_max(rbar, eps)) * np.sqrt(rng.uniform(0.0, 0.95, 200))
    a = rng.uniform(-np.pi, np.pi, 200)
    cap = np.stack([h * np.sin(a), np.asarray(shells.cap_height(h, rbar, eps)),
                    h * np.cos(a)], axis=1)
    for on in (bulk, cap):
        off = on + 1e-4 * rng.normal(size=on.shape) / np.sqrt(3)
        got = np.asarray(shells.onto_shell(off, rbar, eps))
        lab = np.asarray(shells.shell_label(got, eps))
        assert np.max(np.abs(lab - rbar)) < 4 * np.spacing(rbar)
        assert np.max(np.linalg.norm(got - off, axis=1)) < 3e-4
    # in the bulk one step is the radial projection
    one = np.asarray(shells.onto_shell(1.001 * bulk, rbar, eps, steps=1))
    np.testing.assert_allclose(one, bulk, rtol=0, atol=4e-16)


@pytest.mark.parametrize("rbar,eps", CASES[:3])
def test_shell_label_invariant_under_symmetric_protocol(rbar, eps):
    pts, _ = shells.seed_tracers(rbar, eps, N=6, M=5)
    out = exact.trajectory(pts, Protocol(eps, eps, np.deg2rad(45.0), np.deg2rad(65.0)), 20)
    lab = np.asarray(shells.shell_label(out, eps))
    np.testing.assert_allclose(lab, rbar, atol=1e-12)
    # in the bulk zone (below y_c) exactly when not in the flowing layer
    layer = np.asarray(model.in_layer(out, "z", eps))
    bz = np.asarray(shells.in_bulk_zone(out, rbar, eps))
    yc = float(shells.y_c(rbar, eps))
    clear = np.abs(np.asarray(out)[..., 1] - yc) > 1e-9
    assert (layer[clear] != bz[clear]).all()
    assert layer.any() and bz.any()


@pytest.mark.parametrize("rbar,eps", CASES)
def test_seed_tracers_paper_layout(rbar, eps):
    N, M = 14, 10
    pts, gray = shells.seed_tracers(rbar, eps, N, M)
    pts, gray = np.asarray(pts), np.asarray(gray)
    assert pts.shape == (N * N * M * M, 3) and gray.shape == (N * N * M * M,)
    np.testing.assert_allclose(np.linalg.norm(pts, axis=1), rbar, rtol=1e-14)
    assert np.asarray(shells.in_bulk_zone(pts, rbar, eps)).all()
    assert gray.sum() == pts.shape[0] // 2
    assert (gray == (pts[:, 0] >= 0)).all()
    b = np.asarray(shells.bin_index(pts, rbar, eps, N))
    counts = np.bincount(b, minlength=N * N)
    assert b.min() >= 0 and (counts == M * M).all()
    # every bin is all gray or all black (x = 0 is a bin boundary for even N): I(0) = 1
    g = np.bincount(b, weights=gray, minlength=N * N)
    assert set(np.unique(g)) == {0.0, float(M * M)}


@pytest.mark.parametrize("rbar,eps", [(0.5, 0.15), (0.88, 0.05)])
def test_bins_have_equal_area(rbar, eps):
    N = 14
    # analytic: a zone of the sphere between two heights has area 2 pi R dy
    yc = float(shells.y_c(rbar, eps))
    np.testing.assert_allclose(
        float(shells.bulk_area(rbar, eps)), 2 * np.pi * rbar * (rbar + yc), rtol=1e-15
    )
    np.testing.assert_allclose(
        float(shells.bin_area(rbar, eps, N)) * N * N, float(shells.bulk_area(rbar, eps)),
        rtol=1e-14,
    )
    # Monte Carlo: a dense sample uniform in area on the sphere falls evenly into the bins,
    # and the bulk-zone fraction is bulk_area / (4 pi R^2).
    n = 600_000
    p = _shell_sample(rbar, n, seed=7)
    b = np.asarray(shells.bin_index(p, rbar, eps, N))
    inside = b >= 0
    frac = float(shells.bulk_area(rbar, eps)) / (4 * np.pi * rbar**2)
    assert abs(inside.mean() - frac) < 5 * np.sqrt(frac * (1 - frac) / n)
    counts = np.bincount(b[inside], minlength=N * N)
    expected = inside.sum() / (N * N)
    chi2 = np.sum((counts - expected) ** 2 / expected)
    dof = N * N - 1
    assert chi2 < dof + 6 * np.sqrt(2 * dof)  # ~6 sigma of the chi-square distribution
    assert np.abs(counts / expected - 1).max() < 6 / np.sqrt(expected)


def test_bin_index_edges():
    rbar, eps, N = 0.5, 0.15, 14
    yc = float(shells.y_c(rbar, eps))
    y = 0.5 * (yc - rbar)
    # phi = +pi and phi = -pi (z < 0 on x = 0) are the same longitude: bin column 0
    p = np.array([[0.0, y, -np.sqrt(rbar**2 - y**2)], [-0.0, y, -np.sqrt(rbar**2 - y**2)]])
    j = np.asarray(shells.bin_index(p, rbar, eps, N)) % N
    assert (j == 0).all()
    # bottom pole goes to the bottom row, the rim y = y_c to the top row, above it -1
    pts = np.asarray(shells.shell_point(np.array([0.1, 0.1, 0.1]),
                                        np.array([-rbar, yc, yc + 1e-6]), rbar))
    b = np.asarray(shells.bin_index(pts, rbar, eps, N))
    assert b[0] // N == 0 and b[1] // N == N - 1 and b[2] == -1
    np.testing.assert_allclose(np.asarray(shells.shell_coords(pts[1:2]))[:, 0], [0.1, yc])


def test_traceable_in_rbar_and_eps():
    f = jax.jit(shells.seed_tracers, static_argnums=(2, 3))
    p1, g1 = f(0.62, 0.15, 6, 4)
    p0, g0 = shells.seed_tracers(0.62, 0.15, 6, 4)
    np.testing.assert_array_equal(np.asarray(g1), np.asarray(g0))
    np.testing.assert_allclose(np.asarray(p1), np.asarray(p0), rtol=0, atol=1e-15)
    rb = jnp.array([0.3, 0.6, 0.9])
    ep = jnp.array([0.15, 0.05, 0.15])
    pts = jax.vmap(lambda r, e: shells.seed_tracers(r, e, 4, 3)[0])(rb, ep)
    bins = jax.vmap(lambda p, r, e: shells.bin_index(p, r, e, 4))(pts, rb, ep)
    assert pts.shape == (3, 144, 3)
    for i in range(3):
        counts = np.bincount(np.asarray(bins[i]), minlength=16)
        assert (counts == 9).all()
    lab = jax.jit(shells.shell_label)(pts, 0.15)
    np.testing.assert_allclose(np.asarray(lab[0]), 0.3, rtol=1e-14)


@pytest.mark.parametrize("rbar,eps", [(0.1, 0.15), (0.15, 0.15), (1.0, 0.15), (np.nan, 0.1),
                                      (0.5, 1.0), (0.5, 0.0)])
def test_seed_tracers_rejects_bad_shell(rbar, eps):
    with pytest.raises(ValueError):
        shells.seed_tracers(rbar, eps)
