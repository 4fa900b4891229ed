"""Fickian diffusion by Strang splitting (`effects.splitting`, `methods.Split`).

Asserted: the scheme keeps what the advection keeps (fractions in the layers, radial bands
and octants equal those of the exact map from the same start within 3 sd, and their volume
shares at 1e4 tracers, at Pe 10, 100, 1000 and both
`where`; 1e4 tracers here, 1e5 in the slow set), and the Itô form fails the same check (slow);
pure diffusion with reflecting walls against the ball's series solutions (the slowest even
mode, the mean square distance from the centre); the variance of the shell-label change over
one layer passage against its formula; `D = 0` is the exact map; the same seed gives bitwise
the same numbers through every entry point and batch; bad input refused in one line.
"""

from __future__ import annotations

import re

import numpy as np
import pytest
import scipy.optimize as so
import scipy.special as sp
from helpers import random_points

from tumbler_ode import Protocol, exact
from tumbler_ode.analysis import volume
from tumbler_ode.core import model
from tumbler_ode.effects import boundaries, splitting
from tumbler_ode.methods import SDE, Split, method_from_name

PROTO = Protocol.symmetric_deg(0.15, 45.0, 65.0)


def _zscores(points, proto=PROTO):
    return {k: v[2] for k, v in volume.region_fractions(points, proto).items()}


def _assert_uniform(points, what):
    z = _zscores(points)
    bad = {k: round(v, 2) for k, v in z.items() if abs(v) > 3.0}
    assert not bad, f"{what}: fractions off their volume shares by > 3 sd: {bad}"


# --------------------------------------------------------------------------------------
# The uniform state is invariant
# --------------------------------------------------------------------------------------


def _assert_like_advection(q, q_exact, what):
    """The fractions after the split scheme equal those after the exact advection from the
    same start within 3 sd of a difference of two independent binomial samples (the
    advection's own distribution is the reference: the model's flow does not keep the
    uniform density, docs/MODEL.md "The advection's own invariant density is not
    uniform"; the diffusion step keeps any density that is constant in the layer)."""
    n = len(q)
    fs = volume.region_fractions(q, PROTO)
    fe = volume.region_fractions(q_exact, PROTO)
    z = {k: (fs[k][0] - fe[k][0]) / np.sqrt(2.0 * fs[k][1] * (1.0 - fs[k][1]) / n)
         for k in fs}
    bad = {k: round(v, 2) for k, v in z.items() if abs(v) > 3.0}
    assert not bad, f"{what}: fractions off the exact advection's by > 3 sd: {bad}"


@pytest.mark.parametrize("where", splitting.WHERE)
@pytest.mark.parametrize("pe", [10.0, 100.0, 1000.0])
def test_uniform_state_stays_uniform(pe, where):
    p = random_points(10_000, 11)
    q = Split(D=1.0 / pe, where=where, seed=5).period_map(p, PROTO, 3).points
    assert np.all(model.in_domain(q, 0.0))
    _assert_uniform(p, "start")
    # at 1e4 tracers the advection's layer deficit (about 2 %) is below 3 sd: both hold
    _assert_uniform(q, f"Pe {pe:g}, {where}, 3 periods")
    _assert_like_advection(q, np.asarray(exact.period_map(p, PROTO, 3)),
                           f"Pe {pe:g}, {where}, 3 periods")


@pytest.fixture(scope="module")
def start_and_advected_1e5():
    p = random_points(100_000, 12)
    return p, np.asarray(exact.period_map(p, PROTO, 10))


@pytest.mark.slow
def test_the_advection_alone_keeps_its_own_layer_share(start_and_advected_1e5):
    # a fact of the model, not of the diffusion scheme: after 10 periods of the exact map
    # from the uniform state the layers hold the invariant share eps (1 - eps^2)/(1 - eps^3)
    # of one rotation's flow (within 3 sd), and not their volume share eps (beyond 3 sd)
    _, qe = start_and_advected_1e5
    eps = PROTO.eps_z
    n = len(qe)
    share = eps * (1.0 - eps ** 2) / (1.0 - eps ** 3)
    for k in ("layer z", "layer x"):
        f = volume.region_fractions(qe, PROTO)[k][0]
        sd = np.sqrt(eps * (1.0 - eps) / n)
        assert abs(f - share) < 3.0 * sd, (k, f, share, sd)
        assert abs(f - eps) > 3.0 * sd, (k, f, eps, sd)


@pytest.mark.slow
@pytest.mark.parametrize("where", splitting.WHERE)
@pytest.mark.parametrize("pe", [10.0, 100.0, 1000.0])
def test_uniform_state_stays_uniform_1e5(pe, where, start_and_advected_1e5):
    p, qe = start_and_advected_1e5
    q = Split(D=1.0 / pe, where=where, seed=6).period_map(p, PROTO, 10).points
    _assert_like_advection(q, qe, f"Pe {pe:g}, {where}, 10 periods, 1e5 tracers")


def test_the_check_can_fail():
    # a map that drains the layer by 1% of the tracers is caught at 1e4 tracers
    p = random_points(10_000, 11)
    lay = np.asarray(model.in_layer(p, "z", PROTO.eps_z))
    q = p.copy()
    idx = np.flatnonzero(lay)[:300]
    q[idx, 1] = -np.sqrt(np.maximum(1.0 - q[idx, 0] ** 2 - q[idx, 2] ** 2, 0.0)) * 0.9
    with pytest.raises(AssertionError, match="layer z"):
        _assert_uniform(q, "drained")


#: The case where the first Fickian SDE showed its outward bias: four z-rotations of 90 deg.
SDE_CASE = Protocol.symmetric_deg(0.15, 90.0, 0.0)


def _sde_after(n, seed):
    p = random_points(n, seed)
    q = SDE(D=0.01, where="layer", dt=0.02, seed=1).period_map(p, SDE_CASE, 4).points
    assert np.all(model.in_domain(q, 0.0))
    return p, q


def test_the_fickian_sde_keeps_the_radial_shares():
    """The Fickian SDE (noise at grid times) keeps the shares of the layers, radial bands and
    quarters within 3 sd. The first version (the layer part of a crossing step took its
    noise at the crossing point, docs/MODEL.md "Cross-check: the Fickian SDE") moved the
    fraction with r < 0.5 of 4,000 tracers to 0.095 (-5.7 sd) on this case and fails it."""
    p, q = _sde_after(4000, 3)
    _assert_uniform(p, "start")
    _assert_uniform(q, "Fickian SDE, D 0.01, dt 0.02, 4 x 90 deg about z")


@pytest.mark.slow
def test_the_fickian_sde_keeps_the_radial_shares_4e4():
    """The ceiling of the SDE's bias on the case above: at 40,000 tracers every share
    within 3 sd of the exact advection's from the same start (a bias of 0.01 in the
    fraction r < 0.5 would be 6 sd here)."""
    p, q = _sde_after(40_000, 4)
    n = len(q)
    qe = np.asarray(exact.period_map(p, SDE_CASE, 4))
    fs, fe = volume.region_fractions(q, SDE_CASE), volume.region_fractions(qe, SDE_CASE)
    z = {k: (fs[k][0] - fe[k][0]) / np.sqrt(2.0 * fs[k][1] * (1.0 - fs[k][1]) / n)
         for k in fs}
    bad = {k: round(v, 2) for k, v in z.items() if abs(v) > 3.0}
    assert not bad, f"Fickian SDE: fractions off the exact advection's by > 3 sd: {bad}"


@pytest.mark.slow
def test_the_ito_form_fails_the_invariance_check():
    # the old reading (noise of the step's start; stationary density ~ 1/D): after 10
    # periods at Pe 100 the layer has drained and the centre filled beyond 3 sd
    p = random_points(10_000, 11)
    q = SDE(D=0.01, where="layer", dt=0.01, seed=0, form="ito").period_map(p, PROTO, 10).points
    z = _zscores(q)
    assert max(abs(v) for v in z.values()) > 3.0, z


# --------------------------------------------------------------------------------------
# Analytic checks
# --------------------------------------------------------------------------------------


def _k_mode():
    # first zero of j_1'(k): the slowest Neumann mode of the unit ball (l = 1)
    return so.brentq(lambda k: sp.spherical_jn(1, k, derivative=True), 1.5, 3.0)


def test_slowest_mode_of_the_ball_decays_at_its_eigenvalue():
    # E_x0 f(X_t) = exp(-D k^2 t) f(x0) for f = j1(k r) x / r (even in y: the half ball
    # with a reflecting free surface is the ball)
    k = _k_mode()
    assert k == pytest.approx(2.0815759778, abs=1e-9)
    D, n = 0.1, 8_000
    x0 = np.array([0.55, -0.35, 0.25])
    p = np.tile(x0, (n, 1))

    def f(q):
        r = np.linalg.norm(q, axis=-1)
        return sp.spherical_jn(1, k * r) * q[..., 0] / r

    for t in (1.0, 3.0):
        q = splitting.diffuse(p, t, D=D, key=2, dt=0.01).points
        assert np.all(model.in_domain(q, 0.0))
        v = f(q)
        want = np.exp(-D * k * k * t) * f(x0)
        se = v.std() / np.sqrt(n)
        assert abs(v.mean() - want) < 4 * se + 0.01 * abs(f(x0)), (t, v.mean(), want, se)


def _msd_series(D, t, terms=40):
    """`E r^2(t)` from the centre: `3/5 + sum_n c_n exp(-D k_n^2 t)`, `j_1(k_n) = 0`, by
    Gauss-Legendre quadrature of the coefficients (400 nodes: exact to round-off for the
    first 80 modes)."""
    ks = np.array([so.brentq(lambda x: sp.spherical_jn(1, x), (m + 0.2) * np.pi,
                             (m + 0.8) * np.pi) for m in range(1, terms + 1)])
    x, wq = np.polynomial.legendre.leggauss(400)
    r, wq = 0.5 * (x + 1), 0.5 * wq
    j0 = sp.spherical_jn(0, ks[:, None] * r[None])
    c = (j0 * r ** 4) @ wq / ((j0 ** 2 * r ** 2) @ wq)
    return 0.6 + float(np.sum(c * np.exp(-D * ks ** 2 * t)))


def test_mean_square_distance_from_the_centre_against_the_series():
    D, n = 0.1, 8_000
    p = np.zeros((n, 3))
    # the series converged (its terms fall like exp(-D k_n^2 t)) and tends to the
    # uniform value 3/5 at long times
    assert _msd_series(D, 0.2, 40) == pytest.approx(_msd_series(D, 0.2, 80), abs=1e-9)
    assert _msd_series(D, 30.0) == pytest.approx(0.6, abs=1e-6)
    for t in (0.2, 1.5):
        q = splitting.diffuse(p, t, D=D, key=3, dt=0.01).points
        r2 = np.sum(q * q, axis=1)
        want = _msd_series(D, t)
        se = r2.std() / np.sqrt(n)
        assert abs(r2.mean() - want) < 4 * se + 0.01 * want, (t, r2.mean(), want, se)
    # short times: free diffusion, 6 D t
    assert _msd_series(D, 0.05) == pytest.approx(6 * D * 0.05, rel=0.02)


def _rbar_layer(u, y, w, eps):
    L2 = 1.0 - w * w
    d = eps * np.sqrt(np.maximum(L2 - u * u, 0.0))
    c = (y + d) / eps
    return np.sqrt(w * w + eps * eps * L2 + (1 - eps * eps) * (u * u + c * c))


@pytest.mark.slow
def test_shell_label_variance_over_one_layer_passage():
    # tracers start in the bulk just before the layer entry of one orbit (plane w = 0.3,
    # layer label r = 0.5 L) and end in the bulk after the passage, where the label is |p|
    eps, D, n, w = 0.15, 1e-4, 20_000, 0.3
    L = np.sqrt(1 - w * w)
    r = 0.5 * L
    lead = 0.03
    entry = np.array([-r, -eps * np.sqrt(L * L - r * r), w])
    # the point a time `lead` before the entry: rotate back along the bulk circle
    rho = np.hypot(entry[0], entry[1])
    phi = np.arctan2(entry[1], entry[0]) + lead   # bulk flow is clockwise (phi decreases)
    x0 = np.array([rho * np.cos(phi), rho * np.sin(phi), w])
    o = exact.orbit(x0[None], "z", eps)
    assert not bool(o.layer[0])
    theta = lead + eps * np.pi + 0.3
    q = Split(D=D, dt=0.005, seed=4).rotate(np.tile(x0, (n, 1)), "z", eps, theta).points
    # all have left the layer (a kick moves the orbit, and so its exit, a little)
    assert not np.any(np.asarray(model.in_layer(q, "z", eps)))
    dR = np.linalg.norm(q, axis=1) - np.linalg.norm(x0)
    # formula: 2 D int |grad Rbar|^2 dt along the deterministic passage
    ts = np.linspace(0.0, eps * np.pi, 2001)
    start = entry + [0.0, 1e-12, 0.0]                    # just inside the layer, phase ~0
    path = np.asarray(exact.rotate(np.tile(start, (ts.size, 1)), "z", eps, ts))
    h = 1e-6
    g2 = np.zeros(ts.size)
    for i in range(3):
        e = np.zeros(3)
        e[i] = h
        a, b = path + e, path - e
        g2 += ((_rbar_layer(a[:, 0], a[:, 1], a[:, 2], eps)
                - _rbar_layer(b[:, 0], b[:, 1], b[:, 2], eps)) / (2 * h)) ** 2
    var = 2 * D * np.trapezoid(g2, ts)
    # the leading term: pi D (1 - eps^2)^2 r^2 / (eps Rbar^2)
    Rb = np.linalg.norm(x0)
    lead_term = np.pi * D * (1 - eps ** 2) ** 2 * r ** 2 / (eps * Rb ** 2)
    assert var == pytest.approx(lead_term, rel=0.05)
    # sampling error of a variance: sd sqrt(2/n) relative (Gaussian)
    assert dR.var() == pytest.approx(var, rel=3 * np.sqrt(2 / n) + 0.02)
    # and the mean: E dRbar = D int Laplacian(Rbar) dt (Ito's formula; the same order in D)
    hh = 1e-4
    lap = np.zeros(ts.size)
    for i in range(3):
        e = np.zeros(3)
        e[i] = hh
        a, b, c = path + e, path - e, path
        lap += (_rbar_layer(a[:, 0], a[:, 1], a[:, 2], eps) + _rbar_layer(b[:, 0], b[:, 1],
                b[:, 2], eps) - 2 * _rbar_layer(c[:, 0], c[:, 1], c[:, 2], eps)) / hh ** 2
    mean = D * np.trapezoid(lap, ts)
    assert abs(dR.mean() - mean) < 3 * dR.std() / np.sqrt(n) + 0.05 * abs(mean), \
        (dR.mean(), mean)


# --------------------------------------------------------------------------------------
# The method: exactness at D = 0, reproducibility, the fold
# --------------------------------------------------------------------------------------


def test_D_zero_is_the_exact_map():
    p = random_points(500, 3)
    q = Split(D=0.0).period_map(p, PROTO, 3).points
    np.testing.assert_allclose(q, np.asarray(exact.period_map(p, PROTO, 3)), atol=1e-12)


def test_same_seed_same_numbers_streamed_and_not_with_another_seed():
    p = random_points(300, 1)
    m = Split(D=0.01, seed=3)
    a = m.period_map(p, PROTO, 2).points
    np.testing.assert_array_equal(a, m.period_map(p, PROTO, 2).points)
    b = m.period_map(m.period_map(p, PROTO, 1).points, PROTO, 1, first_period=1).points
    np.testing.assert_array_equal(a, b)                    # streamed period by period
    c = Split(D=0.01, seed=4).period_map(p, PROTO, 2).points
    assert np.abs(a - c).max() > 1e-3


@pytest.mark.slow
def test_same_seed_same_numbers_through_every_entry_point():
    p = random_points(300, 1)
    m = Split(D=0.01, seed=3)
    a = m.period_map(p, PROTO, 2).points
    np.testing.assert_array_equal(a, m.trajectory(p, PROTO, 2).points[-1])
    q = p
    for i in range(4):                                     # rotation by rotation
        ax, th = ("z", PROTO.theta_z) if i % 2 == 0 else ("x", PROTO.theta_x)
        q = m.rotate(q, ax, 0.15, th, index=i).points
    np.testing.assert_array_equal(a, q)
    np.testing.assert_array_equal(a[:100], m.period_map(p[:100], PROTO, 2).points)  # batch
    np.testing.assert_array_equal(a, method_from_name("split", D=0.01, seed=3)
                                  .period_map(p, PROTO, 2).points)


def test_fold_into_layer_keeps_points_in_the_layer_and_is_the_identity_inside():
    rng = np.random.default_rng(0)
    eps = 0.15
    u, w = rng.uniform(-1.2, 1.2, (2, 5000))
    y = rng.uniform(-0.4, 0.2, 5000)
    u1, y1, w1, refl = (np.asarray(a) for a in boundaries.fold_into_layer_plane(u, y, w, eps))
    d = np.asarray(model.delta_plane(u1, w1, eps))
    assert np.all(u1 ** 2 + w1 ** 2 <= 1.0 + 1e-12)
    assert np.all((y1 <= 0) & (y1 >= -d - 1e-15))
    inside = (u * u + w * w <= 1) & (y <= 0) & (y > -np.asarray(model.delta_plane(u, w, eps)))
    assert np.array_equal(~refl, inside)
    np.testing.assert_array_equal(y1[inside], y[inside])
    # the interface mirror: y -> -2 delta - y
    u2, y2, w2, _ = boundaries.fold_into_layer_plane(np.array([0.0]), np.array([-0.16]),
                                                     np.array([0.0]), eps)
    assert float(y2[0]) == pytest.approx(-0.14, abs=1e-15)


def _uniform_in_layer(n, eps, seed):
    rng = np.random.default_rng(seed)
    u, w = rng.uniform(-1, 1, (2, 4 * n))
    a = rng.uniform(0, 1, 4 * n)
    ok = (u * u + w * w < 1) & (a < np.sqrt(np.maximum(1 - u * u - w * w, 0)))
    u, w = u[ok][:n], w[ok][:n]
    y = -rng.uniform(0, 1, n) * eps * np.sqrt(1 - u * u - w * w)
    return u, y, w


def _layer_shares_z(u, y, w, eps):
    # shares of the uniform density in the layer: the (u, w) marginal ~ delta, so
    # P(rho^2 < a) = 1 - (1 - a)^(3/2); the height t = -y/delta is uniform
    n = u.size
    r2 = u * u + w * w
    t = -y / (eps * np.sqrt(1 - r2))
    out = {"rho^2 < 0.25": ((r2 < 0.25).mean(), 1 - 0.75 ** 1.5),
           "rho^2 > 0.81": ((r2 > 0.81).mean(), 0.19 ** 1.5),
           "t < 0.2": ((t < 0.2).mean(), 0.2), "t > 0.9": ((t > 0.9).mean(), 0.1)}
    return {k: (f - s) / np.sqrt(s * (1 - s) / n) for k, (f, s) in out.items()}


@pytest.mark.parametrize("sigma", [0.1, pytest.param(0.03, marks=pytest.mark.slow)])
def test_the_layer_step_keeps_the_uniform_density_in_the_layer(sigma):
    import jax

    eps, n = 0.15, 100_000
    u, y, w = _uniform_in_layer(n, eps, 1)
    key = jax.random.key(0)
    step = jax.jit(lambda u, y, w, k: boundaries.layer_step(
        u, y, w, jax.random.normal(k, u.shape + (3,)),
        jax.random.uniform(jax.random.fold_in(k, 1), u.shape), sigma, eps))
    plain = jax.jit(lambda u, y, w, k: boundaries.fold_into_layer_plane(
        u + sigma * jax.random.normal(k, u.shape), y + sigma * jax.random.normal(
            jax.random.fold_in(k, 2), u.shape),
        w + sigma * jax.random.normal(jax.random.fold_in(k, 3), u.shape), eps))
    assert all(abs(v) < 3 for v in _layer_shares_z(u, y, w, eps).values())   # the start
    a = b = (u, y, w)
    acc = 0.0
    for i in range(30):
        k = jax.random.fold_in(key, i)
        *a, ok = step(*a, k)
        acc += float(np.mean(ok)) / 30
        *b, _ = plain(*b, k)
    assert acc > 0.9                      # the step is mostly accepted
    z = _layer_shares_z(*(np.asarray(c) for c in a), eps)
    assert all(abs(v) < 3 for v in z.values()), z
    assert np.all(np.asarray(a[1]) <= 0)
    # control: the fold without the acceptance is an oblique (vertical) reflection at the
    # tilted interface and pumps tracers to the thin rim
    zb = _layer_shares_z(*(np.asarray(c) for c in b), eps)
    assert zb["rho^2 > 0.81"] > 5, zb


def test_the_half_ball_step_keeps_the_uniform_density():
    import jax

    n, sigma = 100_000, 0.1
    p = random_points(n, 5)
    x, y, z = (p[:, i] for i in range(3))
    step = jax.jit(lambda x, y, z, k: boundaries.half_ball_step(
        x, y, z, jax.random.normal(k, x.shape + (3,)),
        jax.random.uniform(jax.random.fold_in(k, 1), x.shape), sigma))
    for i in range(30):
        x, y, z, ok = step(x, y, z, jax.random.fold_in(jax.random.key(1), i))
    q = np.stack([np.asarray(x), np.asarray(y), np.asarray(z)], -1)
    assert np.all(model.in_domain(q, 0.0))
    r = np.linalg.norm(q, axis=1)
    for f, s in (((r < 0.5).mean(), 0.125), ((r > 0.9).mean(), 1 - 0.729),
                 ((q[:, 1] > -0.1).mean(), 1.5 * (0.1 - 0.1 ** 3 / 3))):
        assert abs(f - s) < 3 * np.sqrt(s * (1 - s) / n), (f, s)


# --------------------------------------------------------------------------------------
# Bad input
# --------------------------------------------------------------------------------------


@pytest.mark.parametrize("kw, word", [
    (dict(D=-1.0), "D"), (dict(D=np.nan), "D"), (dict(D=np.inf), "D"),
    (dict(D=0.1, where="bulk"), "where"), (dict(D=0.1, dt=0.0), "dt"),
    (dict(D=0.1, dt=-0.1), "dt"), (dict(D=0.1, dt=np.nan), "dt"), (dict(D=0.1, dt=2.0), "dt"),
    (dict(D=0.1, seed=-1), "seed"),
])
def test_bad_options_are_refused_in_one_line(kw, word):
    with pytest.raises(ValueError, match=word) as e:
        Split(**kw)
    assert "\n" not in str(e.value)


def test_bad_input_of_a_run_is_refused_in_one_line():
    p = random_points(4, 0)
    with pytest.raises(ValueError, match="layer passage eps_z") as e:
        splitting.period_map(p, PROTO, 1, D=0.1, dt=0.48)          # eps*pi = 0.471
    assert "\n" not in str(e.value)
    with pytest.raises(ValueError, match="periods"):
        splitting.period_map(p, PROTO, -1, D=0.1)
    with pytest.raises(ValueError, match="above the free surface"):
        splitting.period_map(np.array([[0.0, 0.1, 0.0]]), PROTO, 1, D=0.1)
    with pytest.raises(ValueError, match="NaN"):
        splitting.period_map(np.array([[0.0, np.nan, 0.0]]), PROTO, 1, D=0.1)
    with pytest.raises(ValueError, match="time"):
        splitting.diffuse(p, -1.0, D=0.1)


def test_absurd_runs_are_refused_with_the_estimate():
    from tumbler_ode import guard

    # the count is checked from the shape, before the points are read
    with pytest.raises(guard.CostError, match="refused: 1e\\+09 tracers.*estimate") as e:
        splitting.check_count((10 ** 9, 3), PROTO, 1, 0.05)
    assert "\n" not in str(e.value)
    # a run estimated longer than max_seconds: refused with the estimate, before any work
    with pytest.raises(guard.CostError, match="would take longer.*estimate"):
        splitting.period_map(random_points(1000, 0), PROTO, 10 ** 6, D=0.1, max_seconds=60)


def test_every_run_states_its_estimate_and_progress():
    lines: list[str] = []
    splitting.period_map(random_points(50, 0), PROTO, 2, D=0.01, log_fn=lines.append)
    assert lines and lines[0].startswith("diffusion (split") and "estimate:" in lines[0]


def test_a_long_run_shows_progress_with_rate_and_time_left(monkeypatch):
    # a run estimated longer than VERBOSE_S reports done/total, the measured rate and the
    # time left through `progress.bar` (a log line to log_fn where no bar can be drawn)
    monkeypatch.setattr(splitting, "VERBOSE_S", 0.0)
    monkeypatch.setenv("TUMBLER_ODE_PROGRESS_S", "0.02")
    lines: list[str] = []
    splitting.period_map(random_points(300, 1), PROTO, 20, D=0.01, log_fn=lines.append)
    prog = [s for s in lines if s.startswith("diffusion (split): ")]
    assert prog, lines
    assert any(re.search(r"\d+/6000 tracer-periods \(\d+%\), [\d.e+-]+ tracer-periods/s", s)
               for s in prog), prog
