"""The interface rule when `0 < D_B != D_L` (`boundaries.skew_step`, `slab_step`,
`Split(D_bulk=...)`; `docs/MODEL.md`, "The interface rule when `0 < D_B != D_L`").

Asserted, statistically (large samples, each check tried once on a broken rule, which it
fails; the broken rules are built here from the same pieces, as controls):

- (a) pure diffusion with `D_L != D_B` (no advection) keeps a uniform start uniform: the
  fractions in the layers, radial bands and octants within 3 binomial sd (2e4 tracers here,
  2e5 in the slow set); plain transmission (the start region's Gaussian, folded, no
  acceptance: the Itô reading) fails it;
- (b) the 1-D two-layer slab with reflecting ends: `E phi_1(X_t) = exp(-lambda_1 t)
  phi_1(x_0)` for the slowest mode, `lambda_1` the smallest root of
  `sqrt(D_L) tan(a sqrt(lambda/D_L)) + sqrt(D_B) tan(b sqrt(lambda/D_B)) = 0`, from a point
  start on either side and for `D_B` below and above `D_L`; plain reflection and plain
  transmission fail it; and the stationary occupation of the layer `a / (a + b)`;
- (c) the flux condition at the scale of one step: from the uniform state the fraction
  crossing the interface per step, `2 sigma_L sigma_B / ((sigma_L + sigma_B) sqrt(2 pi))`
  per unit interface area (the same both ways), in the slab and in the half ball (from the
  columns `rho < 0.8`, against the interface's area there); plain transmission fails it.
"""

from __future__ import annotations

import functools
import math

import jax
import jax.numpy as jnp
import numpy as np
import pytest
import scipy.optimize as so
from helpers import random_points

from tumbler_ode import Protocol, exact
from tumbler_ode.analysis import volume
from tumbler_ode.core import model
from tumbler_ode.effects import boundaries, noise, splitting
from tumbler_ode.methods import Split

EPS = 0.15
PURE = Protocol(EPS, EPS, 0.0, 0.0)     # the layers of the region shares (no rotation)


# --------------------------------------------------------------------------------------
# (a) the uniform state under pure two-region diffusion
# --------------------------------------------------------------------------------------


def _bad_shares(points):
    z = {k: v[2] for k, v in volume.region_fractions(points, PURE).items()}
    return {k: round(v, 2) for k, v in z.items() if abs(v) > 3.0}


@functools.partial(jax.jit, static_argnames=("n",))
def _transmit_plainly(p, seeds, sL, sB, *, n):
    """The broken rule of (a): each step the start region's Gaussian, folded into the half
    ball, no acceptance (the interface transmits plainly)."""
    def step(c, k):
        x, y, z = c
        xi, _ = noise.normals3(seeds, k)
        s = jnp.where(model.in_layer_plane(x, y, z, EPS), sL, sB)
        x, y, z, _ = boundaries.reflect_half_ball(x + s * xi[:, 0], y + s * xi[:, 1],
                                                  z + s * xi[:, 2])
        return (x, y, z), None

    (x, y, z), _ = jax.lax.scan(step, (p[:, 0], p[:, 1], p[:, 2]),
                                jnp.arange(n, dtype=jnp.uint64))
    return jnp.stack((x, y, z), -1)


@pytest.mark.parametrize("n,DB", [(20_000, 0.002),
                                  pytest.param(200_000, 0.002, marks=pytest.mark.slow),
                                  pytest.param(200_000, 0.05, marks=pytest.mark.slow)])
def test_pure_two_region_diffusion_keeps_the_uniform_state(n, DB):
    p = random_points(n, 21)
    assert not _bad_shares(p)
    r = splitting.diffuse(p, 0.4, D=0.01, D_bulk=DB, eps=EPS, dt=0.01, key=4)
    assert np.all(model.in_domain(r.points, 0.0)) and int(r.outside.sum()) == 0
    assert not _bad_shares(r.points), f"D_B {DB:g}: {_bad_shares(r.points)}"
    # the proposal is nearly symmetric: few refusals
    assert r.refused.sum() < 1e-2 * n * r.steps


def test_the_uniform_check_fails_on_plain_transmission():
    p = random_points(20_000, 21)
    seeds = noise.stream_keys(jax.random.key(4), len(p))
    h = 0.01
    q = _transmit_plainly(jnp.asarray(p), seeds, math.sqrt(2 * 0.01 * h),
                          math.sqrt(2 * 0.002 * h), n=40)
    bad = _bad_shares(np.asarray(q))
    assert bad, "plain transmission should drain the layer into the bulk"


# --------------------------------------------------------------------------------------
# (b), (c) the rule alone: the 1-D two-layer slab
# --------------------------------------------------------------------------------------

A, B = 0.4, 0.6      # the layer (0, A], the bulk [-B, 0]


def _lambda1(DL, DB):
    """The slowest mode's rate: the smallest positive root of the eigenvalue equation
    (multiplied out by the cosines: no poles)."""
    def f(lam):
        kL, kB = math.sqrt(lam / DL), math.sqrt(lam / DB)
        return (math.sqrt(DL) * math.sin(kL * A) * math.cos(kB * B)
                + math.sqrt(DB) * math.sin(kB * B) * math.cos(kL * A))

    grid = np.linspace(1e-9, 200.0, 200_001)
    v = np.array([f(x) for x in grid])
    i = int(np.nonzero(np.sign(v[:-1]) != np.sign(v[1:]))[0][0])
    return so.brentq(f, grid[i], grid[i + 1], xtol=1e-14)


def _phi1(x, lam, DL, DB):
    """The slowest mode: continuous at 0, `D_L phi'(0+) = D_B phi'(0-)`, `phi' = 0` at the
    ends."""
    kL, kB = math.sqrt(lam / DL), math.sqrt(lam / DB)
    return np.where(x > 0, math.cos(kB * B) * np.cos(kL * (A - x)),
                    math.cos(kL * A) * np.cos(kB * (x + B)))


@functools.partial(jax.jit, static_argnames=("n", "rule"))
def _slab(x, seeds, sL, sB, *, n, rule):
    """`n` steps in the slab: the rule (`slab_step`) or a broken one (no acceptance):
    `reflect` (the interface reflects both ways), `transmit` (free steps of the start
    side's sigma). **Returns:** `(x, crossings L -> B, crossings B -> L)` per tracer."""
    def step(c, k):
        x, nLB, nBL = c
        xi, u = noise.normals3(seeds, k)
        v = noise.second_uniform(seeds, k)
        lay = x > 0.0
        if rule == "skew":
            z, _ = boundaries.slab_step(x, xi[:, 0], u, v, sL, sB, A, B)
        else:
            si = jnp.where(lay, sL, sB)
            sj = jnp.where(lay, sB, sL) if rule == "reflect" else si
            r, sw = boundaries.skew_normal_sample(jnp.abs(x), xi[:, 0],
                                                  jnp.ones_like(v) if rule == "reflect"
                                                  else v, si, sj)
            z = jnp.where(lay != sw, r, -r)
            z = jnp.clip(jnp.where(z > A, 2 * A - z, jnp.where(z < -B, -2 * B - z, z)), -B, A)
        return (z, nLB + (lay & (z <= 0)), nBL + (~lay & (z > 0))), None

    zero = jnp.zeros(x.shape, jnp.int64)
    (x, nLB, nBL), _ = jax.lax.scan(step, (x, zero, zero), jnp.arange(n, dtype=jnp.uint64))
    return x, nLB, nBL


def _slowest_mode_z(rule, DL, DB, x0, n_tr=20_000, h=2e-3, t=0.3, seed=5):
    lam = _lambda1(DL, DB)
    seeds = noise.stream_keys(jax.random.key(seed), n_tr)
    x, _, _ = _slab(jnp.full(n_tr, x0), seeds, math.sqrt(2 * DL * h), math.sqrt(2 * DB * h),
                    n=int(round(t / h)), rule=rule)
    f = _phi1(np.asarray(x), lam, DL, DB)
    want = math.exp(-lam * t) * float(_phi1(np.array(x0), lam, DL, DB))
    return (f.mean() - want) / (f.std(ddof=1) / math.sqrt(n_tr))


@pytest.mark.parametrize("DL,DB,x0", [(1.0, 0.1, 0.2), (1.0, 0.1, -0.3), (0.1, 1.0, 0.2),
                                      pytest.param(1.0, 0.01, 0.1, marks=pytest.mark.slow)])
def test_the_slab_slowest_mode_decays_at_its_eigenvalue(DL, DB, x0):
    z = _slowest_mode_z("skew", DL, DB, x0)
    assert abs(z) < 3.0, f"E phi_1 off exp(-lambda_1 t) phi_1(x0) by {z:.2f} sd"


@pytest.mark.slow
def test_the_slab_slowest_mode_2e5():
    z = _slowest_mode_z("skew", 1.0, 0.1, 0.2, n_tr=200_000, h=1e-3, seed=6)
    assert abs(z) < 3.0, f"E phi_1 off exp(-lambda_1 t) phi_1(x0) by {z:.2f} sd"


@pytest.mark.parametrize("rule", ["reflect", "transmit"])
def test_the_slowest_mode_check_fails_on_broken_rules(rule):
    assert abs(_slowest_mode_z(rule, 1.0, 0.1, 0.2)) > 10.0


def _slab_flux(rule, DL, DB, n_tr=100_000, h=2e-3, steps=5):
    rng = np.random.default_rng(8)
    x0 = jnp.asarray(rng.uniform(-B, A, n_tr))
    seeds = noise.stream_keys(jax.random.key(9), n_tr)
    sL, sB = math.sqrt(2 * DL * h), math.sqrt(2 * DB * h)
    x, nLB, nBL = _slab(x0, seeds, sL, sB, n=steps, rule=rule)
    want = steps * n_tr / (A + B) * 2 * sL * sB / ((sL + sB) * math.sqrt(2 * math.pi))
    return int(nLB.sum()), int(nBL.sum()), want, np.asarray(x)


@pytest.mark.parametrize("DL,DB", [(1.0, 0.1), (0.1, 1.0)])
def test_the_slab_flux_per_step_and_occupation(DL, DB):
    nLB, nBL, want, x = _slab_flux("skew", DL, DB)
    sd = math.sqrt(want)      # Poisson counts (the steps' crossings nearly independent)
    assert abs(nLB - want) < 3 * sd and abs(nBL - want) < 3 * sd, (nLB, nBL, want)
    occ = (x > 0).mean()
    p = A / (A + B)
    assert abs(occ - p) < 3 * math.sqrt(p * (1 - p) / len(x)), occ


def test_the_flux_check_fails_on_plain_transmission():
    nLB, nBL, want, _ = _slab_flux("transmit", 1.0, 0.1)
    assert abs(nLB - want) > 5 * math.sqrt(want)


# --------------------------------------------------------------------------------------
# (c) in the half ball: crossings per step against the interface's area
# --------------------------------------------------------------------------------------


RHO0 = 0.8     # crossings counted from columns rho < RHO0 (the rim, where the interface
               # bends on the scale eps^2 of the step, has its own, curved, rate)


@functools.partial(jax.jit, static_argnames=("rule",))
def _ball_crossings(p, seeds, k, sL, sB, *, rule):
    xi, u = noise.normals3(seeds, k)
    v = noise.second_uniform(seeds, k)
    x, y, z = p[:, 0], p[:, 1], p[:, 2]
    if rule == "skew":
        x1, y1, z1, _ = boundaries.skew_step(x, y, z, xi, u, v, sL, sB, EPS)
    else:
        s = jnp.where(model.in_layer_plane(x, y, z, EPS), sL, sB)
        x1, y1, z1, _ = boundaries.reflect_half_ball(x + s * xi[:, 0], y + s * xi[:, 1],
                                                     z + s * xi[:, 2])
    inner = x * x + z * z < RHO0 ** 2
    l0 = model.in_layer_plane(x, y, z, EPS)
    l1 = model.in_layer_plane(x1, y1, z1, EPS)
    return jnp.sum(inner & l0 & ~l1), jnp.sum(inner & ~l0 & l1)


def _ball_flux(rule, n_tr, sL=0.02, sB=0.01, steps=4):
    """Crossings per step from the columns `rho < RHO0` of uniform tracers, and their
    expected number: density times the interface's area over those columns,
    `int 2 pi rho sqrt(1 + |grad delta|^2) d rho`, times the flat rate."""
    p = jnp.asarray(random_points(n_tr, 31))
    seeds = noise.stream_keys(jax.random.key(3), n_tr)
    r = np.linspace(0.0, RHO0, 20_001)
    f = 2 * np.pi * r * np.sqrt(1 + (EPS * r) ** 2 / (1 - r ** 2))
    area = float(np.sum(0.5 * (f[1:] + f[:-1]) * np.diff(r)))
    want = steps * n_tr / (2 * math.pi / 3) * area * 2 * sL * sB / (
        (sL + sB) * math.sqrt(2 * math.pi))
    out = [_ball_crossings(p, seeds, jnp.uint64(k), sL, sB, rule=rule) for k in range(steps)]
    return sum(int(a) for a, _ in out), sum(int(b) for _, b in out), want


@pytest.mark.parametrize("n_tr", [50_000, pytest.param(400_000, marks=pytest.mark.slow)])
def test_the_ball_flux_per_step(n_tr):
    nLB, nBL, want = _ball_flux("skew", n_tr)
    sd = math.sqrt(want)
    assert abs(nLB - want) < 3 * sd and abs(nBL - want) < 3 * sd, (nLB, nBL, want)


def test_the_ball_flux_check_fails_on_plain_transmission():
    nLB, _, want = _ball_flux("transmit", 50_000)
    assert abs(nLB - want) > 5 * math.sqrt(want)


# --------------------------------------------------------------------------------------
# The method
# --------------------------------------------------------------------------------------


def test_split_with_a_bulk_value_runs_keeps_the_half_ball_and_is_reproducible():
    pr = Protocol.symmetric_deg(EPS, 45.0, 65.0)
    p = random_points(3_000, 41)
    m = Split(D=0.01, D_bulk=0.001, seed=2)
    a = m.period_map(p, pr, 2)
    b = m.period_map(p, pr, 2)
    assert np.array_equal(a.points, b.points)
    assert np.all(model.in_domain(a.points, 0.0)) and int(a.outside.sum()) == 0
    # streamed period by period: bitwise one call
    c = m.period_map(m.period_map(p, pr, 1).points, pr, 1, first_period=1)
    assert np.array_equal(a.points, c.points)
    # the bulk diffuses: deep in the bulk (solid-body rotation, far from the layer and the
    # wall over 0.3 rad) the displacement from the exact map has E|d|^2 = 6 D_B t
    deep = p[(np.linalg.norm(p, axis=-1) < 0.75) & (p[:, 1] < -0.45)]
    one = Protocol(EPS, EPS, 0.3, 0.0)
    dd = Split(D=0.01, D_bulk=0.001, seed=2).period_map(deep, one, 1).points - np.asarray(
        exact.period_map(deep, one, 1))
    msd = (dd ** 2).sum(-1)
    want = 6 * 0.001 * 0.3
    assert abs(msd.mean() - want) < 4 * msd.std() / math.sqrt(len(msd)), (msd.mean(), want)
    assert "D_bulk=0.001" in m.describe()
    # the shorthand: D_bulk = D is the one-value step, bitwise
    e1 = Split(D=0.01, D_bulk=0.01, seed=2).period_map(p[:200], pr, 1).points
    e2 = Split(D=0.01, where="everywhere", seed=2).period_map(p[:200], pr, 1).points
    assert np.array_equal(e1, e2)
    assert Split(D=0.01, D_bulk=0.001).with_diffusion(0.1).D_bulk == pytest.approx(0.01)


@pytest.mark.parametrize("kw,word", [
    (dict(D=0.01, D_bulk=-1e-3), "D_bulk"), (dict(D=0.01, D_bulk=math.nan), "D_bulk"),
    (dict(D=0.01, D_bulk=math.inf), "D_bulk"), (dict(D=0.01, D_bulk=True), "D_bulk"),
    (dict(D=0.0, D_bulk=1e-3), "needs D > 0"),
    (dict(D=0.01, D_bulk=1e-3, where="everywhere"), "conflicts")])
def test_bad_bulk_values_are_refused_in_one_line(kw, word):
    with pytest.raises(ValueError, match=word) as e:
        Split(**kw)
    assert "\n" not in str(e.value)


@pytest.mark.slow
def test_the_sde_takes_the_same_bulk_value_and_agrees_with_split():
    from tumbler_ode.methods import SDE

    pr = Protocol.symmetric_deg(EPS, 45.0, 65.0)
    p = random_points(4_000, 3)
    a = SDE(D=0.01, D_bulk=0.002, dt=0.02, seed=1).period_map(p, pr, 1).points
    b = Split(D=0.01, D_bulk=0.002, dt=0.05, seed=1).period_map(p, pr, 1).points
    assert np.all(model.in_domain(a, 0.0))
    fa, fb = volume.region_fractions(a, pr), volume.region_fractions(b, pr)
    for k in fa:
        q = 0.5 * (fa[k][0] + fb[k][0])
        z = (fa[k][0] - fb[k][0]) / math.sqrt(2 * q * (1 - q) / len(p))
        assert abs(z) < 3.0, (k, fa[k][0], fb[k][0])
    # both diffuse the bulk: the mean square distance from the exact map agrees within 10 %
    q = np.asarray(exact.period_map(p, pr, 1))
    ma, mb = ((a - q) ** 2).sum(-1).mean(), ((b - q) ** 2).sum(-1).mean()
    assert abs(ma / mb - 1) < 0.1, (ma, mb)
