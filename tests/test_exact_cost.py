"""The exact map's cost, counted (not timed): XLA's flop count per map under a committed
ceiling, no scalar `fmod` in the loop; the lean transcendental kernels it is built from
(accuracy against NumPy and mpmath, analytic derivatives, coefficients reproducible from
their fit); the per-backend choice of the transcendentals and of the batch size.

The flop count is `cost_analysis()` of the compiled `period_map_unchecked` (a traced period
count, so XLA counts the loop body, one period, once) over `2 n` maps: it counts HLO
operations and is the same on every run of a given jaxlib. Measured with jaxlib 0.10.2 on
CPU: 938 flops per map before the lean map (Cephes kernels, `jnp.mod`, every value
recomputed in each fused loop that used it), 350 after (`validation/bench_exact.py`
prints both the count and the speed it buys).
"""

from __future__ import annotations

import re

import jax
import jax.numpy as jnp
import mpmath as mp
import numpy as np
import pytest
from helpers import random_points
from hypothesis import assume, given, settings
from hypothesis import strategies as st

from tumbler_ode.core import exact, fastmath, hard_places, model
from tumbler_ode.core.protocol import Protocol

#: Ceiling of XLA's flop count per single-rotation map on CPU (measured 350 with jaxlib
#: 0.10.2; the ceiling leaves 4% for op-count changes between XLA versions, far below the
#: 938 of the map before).
FLOPS_PER_MAP_CEILING = 365.0

_N = 4096


def _compiled(math=None, monkeypatch=None):
    if math is not None:
        monkeypatch.setenv(exact.MATH_ENV, math)
    pts = jnp.asarray(random_points(_N, seed=0))
    prot = Protocol(0.15, 0.15, np.deg2rad(45.0), np.deg2rad(65.0))
    fn = jax.jit(lambda p, pr, k: exact.period_map_unchecked(p, pr, k))  # fresh trace
    return fn.lower(pts, prot, 3).compile()


def _flops(compiled) -> float:
    c = compiled.cost_analysis()
    c = c[0] if isinstance(c, list | tuple) else c
    return float(c["flops"]) / (2 * _N)


@pytest.mark.skipif(jax.default_backend() != "cpu", reason="the ceiling is for XLA:CPU")
def test_flops_per_map_under_ceiling():
    compiled = _compiled()
    flops = _flops(compiled)
    assert flops <= FLOPS_PER_MAP_CEILING, (
        f"{flops:.1f} XLA flops per map, ceiling {FLOPS_PER_MAP_CEILING}: a change of "
        "tumbler_ode.core.exact or fastmath made the map costlier (see exact._stored)")
    txt = compiled.as_text()
    # no float remainder (a scalar fmod call per element on XLA:CPU) in the loop
    assert not re.search(r"f64\[\d+\]\{0\} remainder\(", txt)


def test_flop_count_is_deterministic():
    assert _flops(_compiled()) == _flops(_compiled())


def test_libm_backend_is_selectable_and_agrees(monkeypatch):
    """`$TUMBLER_ODE_MATH=libm` selects XLA's library calls (counted as transcendentals,
    not flops) and the map agrees with the fast kernels at round-off level."""
    p = jnp.asarray(random_points(500, seed=3))
    prot = Protocol(0.15, 0.05, 0.8, 2.1)
    fast = np.asarray(jax.jit(lambda q, pr: exact.period_map_unchecked(q, pr, 3))(p, prot))
    monkeypatch.setenv(exact.MATH_ENV, "libm")
    assert exact.default_math() is exact.MATH["libm"]
    libm = np.asarray(jax.jit(lambda q, pr: exact.period_map_unchecked(q, pr, 3))(p, prot))
    assert np.abs(fast - libm).max() <= 1e-13


def test_default_math_per_backend(monkeypatch):
    monkeypatch.delenv(exact.MATH_ENV, raising=False)
    assert exact.default_math("cpu") is exact.MATH[exact.DEFAULT_MATH["cpu"]]
    assert exact.DEFAULT_MATH["cpu"] == "fast"  # measured: bench_exact.py, fast / libm
    assert exact.default_math("gpu") is exact.MATH[exact.DEFAULT_MATH["gpu"]]
    assert exact.default_math("no such backend") is exact.MATH["fast"]
    monkeypatch.setenv(exact.MATH_ENV, "cephes")
    with pytest.raises(ValueError, match="TUMBLER_ODE_MATH must be one of"):
        exact.default_math()


def test_batch_size():
    cpu = jax.devices("cpu")[0]
    assert exact.batch_size(cpu) == 200_000
    assert exact.batch_size(cpu, n_per_item=19_600) == 10
    assert exact.batch_size(cpu, n_per_item=10**9) == 1
    assert exact.batch_size(cpu, n_per_item=100, budget=1_000) == 10
    with pytest.raises(ValueError, match="n_per_item"):
        exact.batch_size(cpu, n_per_item=0)


# --------------------------------------------------------------------------------------
# The lean kernels
# --------------------------------------------------------------------------------------


def _ulps(a, ref):
    return np.abs(a - ref) / np.spacing(np.maximum(np.abs(ref), np.finfo(float).tiny))


def test_sincos_halfpi_on_its_range():
    rng = np.random.default_rng(4)
    a = np.concatenate([rng.uniform(-np.pi / 2 - 0.02, np.pi / 2 + 0.02, 200_000),
                        rng.uniform(-1e-6, 1e-6, 1000), [0.0, -0.0, np.pi / 2, -np.pi / 2]])
    s, c = (np.asarray(v) for v in jax.jit(fastmath.sincos_halfpi)(a))
    assert np.abs(s - np.sin(a)).max() <= np.spacing(1.0)
    assert np.abs(c - np.cos(a)).max() <= np.spacing(1.0)
    small = np.abs(a) < 0.5
    assert _ulps(s[small], np.sin(a[small])).max() <= 1.0
    mp.mp.dps = 40
    for x in rng.uniform(-1.59, 1.59, 40):
        sx, cx = fastmath.sincos_halfpi(x)
        assert abs(float(sx) - float(mp.sin(x))) <= np.spacing(1.0)
        assert abs(float(cx) - float(mp.cos(x))) <= np.spacing(1.0)


def test_atan2_halfplane_against_numpy_and_mpmath():
    rng = np.random.default_rng(5)
    n = 200_000
    y = rng.normal(size=n) * rng.choice([1e-12, 1e-4, 1.0, 1e4], n)
    x = np.abs(rng.normal(size=n)) * rng.choice([1e-12, 1.0, 1e4], n)
    a = np.asarray(jax.jit(fastmath.atan2_halfplane)(y, x))
    assert _ulps(a, np.arctan2(y, x)).max() <= 2.0
    # the map's special arguments: zeros, equal magnitudes, the ratio 1/2 of the reduction
    for yy, xx in [(0.0, 0.0), (1.0, 0.0), (-1.0, 0.0), (0.0, 1.0), (1.0, 1.0), (-1.0, 1.0),
                   (0.5, 1.0), (1.0, 0.5), (np.nextafter(0.5, 1), 1.0), (1e-300, 1e-300)]:
        got = float(fastmath.atan2_halfplane(yy, xx))
        want = float(mp.atan2(mp.mpf(yy), mp.mpf(xx)))
        assert abs(got - want) <= 2 * np.spacing(abs(want)), (yy, xx, got, want)


@settings(max_examples=60, deadline=None)
@given(st.floats(-1e6, 1e6, allow_subnormal=False), st.floats(0.0, 1e6, allow_subnormal=False))
def test_atan2_halfplane_property(y, x):
    got = float(fastmath.atan2_halfplane(y, x))
    want = float(np.arctan2(y, x))
    assume(want == 0 or abs(want) > 1e-300)  # XLA:CPU flushes subnormal results to zero
    assert abs(got - want) <= 2 * np.spacing(max(abs(want), np.finfo(float).tiny))


def test_lean_kernels_have_analytic_derivatives():
    y, x = 0.3, 1.2
    gy, gx = jax.grad(fastmath.atan2_halfplane, argnums=(0, 1))(y, x)
    r2 = x * x + y * y
    assert abs(gy - x / r2) < 1e-15 and abs(gx + y / r2) < 1e-15
    a = jnp.linspace(-1.5, 1.5, 61)
    ds = jax.vmap(jax.grad(lambda t: fastmath.sincos_halfpi(t)[0]))(a)
    dc = jax.vmap(jax.grad(lambda t: fastmath.sincos_halfpi(t)[1]))(a)
    np.testing.assert_allclose(ds, np.cos(a), atol=1e-15)
    np.testing.assert_allclose(dc, -np.sin(a), atol=1e-15)


def test_coefficients_are_reproducible_from_their_fit():
    fit = fastmath.fit_coefficients()
    for key, committed in (("S", fastmath._SIN_S), ("C", fastmath._COS_C),
                           ("P", fastmath._ATAN_P)):
        np.testing.assert_allclose(fit[key], committed, rtol=4e-16, atol=0)
    # the fits' own errors are far below a float64 ulp of the results they feed
    assert max(fit["error"].values()) < 1e-16


@pytest.mark.parametrize("backend", ["jit", "numpy"])
def test_half_length_squared_is_rounded_once(backend):
    """`L^2 = 1 - w^2` within 0.75 ulp of the exact value (mean about 0.27 ulp), also at
    the poles, whatever fusion it lands in (`model.half_length_sq` under jit, as inside the
    exact map) and in NumPy (the integrators' right-hand sides and scipy's)."""
    rng = np.random.default_rng(6)
    w = np.concatenate([rng.uniform(-1, 1, 400), 1 - 10 ** rng.uniform(-16, -1, 200),
                        -(1 - 10 ** rng.uniform(-16, -1, 200)), [0.0, 1.0, -1.0, 0.5]])
    f = jax.jit(model.half_length_sq) if backend == "jit" else model.half_length_sq
    got = np.asarray(f(w))
    with mp.workdps(50):
        ref = [1 - mp.mpf(float(x)) ** 2 for x in w]
    refd = np.array([float(r) for r in ref])
    err = np.array([abs(mp.mpf(float(g)) - r) for g, r in zip(got, ref, strict=True)], float)
    ulp = np.spacing(np.maximum(refd, np.finfo(float).tiny))
    assert np.all(err <= 0.75 * ulp) and np.all(got >= 0)


# --------------------------------------------------------------------------------------
# The lean map at the hard places (property: fast and libm agree, results in the domain)
# --------------------------------------------------------------------------------------


@settings(max_examples=25, deadline=None)
@given(st.sampled_from(hard_places.CATEGORIES), st.sampled_from([0.15, 0.05, 0.01]),
       st.sampled_from(["z", "x"]), st.floats(0.0, 40.0), st.integers(0, 2**16))
def test_fast_and_libm_agree_at_hard_places(category, eps, axis, theta, seed):
    p = hard_places.sample(category, 64, eps, axis, seed=seed)
    u, y, w = exact.to_plane(jnp.asarray(p), axis)
    a = exact.rotate_plane(u, y, w, eps, theta, exact.MATH["fast"])
    b = exact.rotate_plane(u, y, w, eps, theta, exact.MATH["libm"])
    # sqrt-conditioned places move by ~sqrt(ulp) under a round-off change of the angles
    tol = 1e-6 if category in hard_places.DEGENERATE else 1e-10
    for i in range(2):
        ai, bi = np.asarray(a[i]), np.asarray(b[i])
        assert np.all(np.isfinite(ai))
        assert np.abs(ai - bi).max() <= tol * max(1.0, theta), (category, i)
    assert np.all(np.asarray(a[1]) <= 1e-12)
    assert np.all(np.asarray(a[0]) ** 2 + np.asarray(a[1]) ** 2 + np.asarray(w) ** 2
                  <= 1 + 1e-12)
