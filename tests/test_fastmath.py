"""The vectorised transcendentals against NumPy (correctly rounded to ~0.5 ulp) and mpmath."""

from __future__ import annotations

import jax
import jax.numpy as jnp
import mpmath as mp
import numpy as np

from tumbler_ode.core import fastmath


def _ulps(a, ref):
    return np.abs(a - ref) / np.spacing(np.maximum(np.abs(ref), np.finfo(float).tiny))


def test_atan2_within_2_ulp():
    rng = np.random.default_rng(0)
    n = 200_000
    scale = rng.choice([1e-12, 1e-4, 1.0, 1e4], n)
    y, x = rng.normal(size=n) * scale, rng.normal(size=n) * rng.choice([1e-12, 1.0, 1e4], n)
    a = np.asarray(jax.jit(fastmath.atan2)(y, x))
    assert _ulps(a, np.arctan2(y, x)).max() <= 2.0


def test_atan2_special_values_follow_numpy():
    vals = [0.0, -0.0, 1.0, -1.0, 1e-300, 0.5]
    for y in vals:
        for x in vals:
            got = float(fastmath.atan2(y, x))
            want = float(np.arctan2(y, x))
            assert got == want or abs(got - want) <= 2 * np.spacing(abs(want)), (y, x, got, want)
            assert np.signbit(got) == np.signbit(want)


def test_sincos_within_2_ulp_on_the_maps_range():
    rng = np.random.default_rng(1)
    a = np.concatenate([rng.uniform(-8, 8, 200_000), rng.uniform(-1e-6, 1e-6, 1000),
                        np.pi / 4 * np.arange(-12, 13)])
    s, c = (np.asarray(v) for v in jax.jit(fastmath.sincos)(a))
    # absolute error relative to 1 (the results' scale) within 2 ulp of 1
    assert np.abs(s - np.sin(a)).max() <= 2 * np.spacing(1.0)
    assert np.abs(c - np.cos(a)).max() <= 2 * np.spacing(1.0)
    small = np.abs(a) < 1e-3
    assert _ulps(s[small], np.sin(a[small])).max() <= 2.0


def test_against_mpmath():
    mp.mp.dps = 40
    rng = np.random.default_rng(2)
    for y, x in rng.normal(size=(50, 2)):
        ref = float(mp.atan2(mp.mpf(y), mp.mpf(x)))
        assert abs(float(fastmath.atan2(y, x)) - ref) <= 2 * np.spacing(abs(ref))
    for a in rng.uniform(-7, 7, 50):
        s, c = fastmath.sincos(a)
        assert abs(float(s) - float(mp.sin(a))) <= 2 * np.spacing(1.0)
        assert abs(float(c) - float(mp.cos(a))) <= 2 * np.spacing(1.0)


def test_derivatives_are_analytic():
    y, x = 0.3, -1.2
    gy, gx = jax.grad(fastmath.atan2, argnums=(0, 1))(y, x)
    r2 = x * x + y * y
    assert abs(gy - x / r2) < 1e-15 and abs(gx + y / r2) < 1e-15
    a = jnp.linspace(-6, 6, 101)
    ds = jax.vmap(jax.grad(lambda t: fastmath.sincos(t)[0]))(a)
    dc = jax.vmap(jax.grad(lambda t: fastmath.sincos(t)[1]))(a)
    np.testing.assert_allclose(ds, np.cos(a), atol=1e-15)
    np.testing.assert_allclose(dc, -np.sin(a), atol=1e-15)
