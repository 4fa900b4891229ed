"""Jacobians, Lyapunov exponents, FTLE and periodic points (`tumbler_ode.analysis.dynamics`).

References: central finite differences of the exact map, the integrated variational
equations of the model's velocity field (scipy), the determinant rules of MODEL.md,
area preservation on shells, rigid rotations, and the behaviour of tracers near the
periodic points found (Poincare-section behaviour).
"""

from __future__ import annotations

import jax
import jax.numpy as jnp
import numpy as np
import pytest
from helpers import random_points, region_points
from scipy.integrate import solve_ivp

from tumbler_ode.analysis import dynamics, periodic_orbits, stability
from tumbler_ode.core import exact, model, shells
from tumbler_ode.core.protocol import Protocol

DEG = np.pi / 180
#: One batch size for the tangent-dynamics and Jacobian kernels (one compilation each).
NPTS = 60


def _fd_jacobian(f, p, h):
    cols = []
    for j in range(3):
        e = np.zeros(3)
        e[j] = h
        cols.append((f(p + e) - f(p - e)) / (2 * h))
    return np.stack(cols, axis=-1)


def _signature(p, eps, tz, tx):
    """Region at the start of each rotation and number of boundary crossings: the map is
    smooth where this does not change."""
    q = np.asarray(exact.rotate(p, "z", eps, tz))
    return np.stack([
        np.asarray(model.in_layer(p, "z", eps)), np.asarray(exact.crossings(p, "z", eps, tz)),
        np.asarray(model.in_layer(q, "x", eps)), np.asarray(exact.crossings(q, "x", eps, tx)),
    ], axis=-1)


def test_period_map_jacobian_against_finite_differences():
    eps, tz, tx = 0.15, 45 * DEG, 65 * DEG
    p = random_points(NPTS, seed=3) * 0.98
    p[:, 1] = np.minimum(p[:, 1], -1e-3)
    J = np.asarray(dynamics.period_map_jacobian(p, Protocol(eps, eps, tz, tx), 1))
    f = lambda q: np.asarray(exact.period_map(q, Protocol(eps, eps, tz, tx), 1))
    h = 1e-6
    Jfd = _fd_jacobian(f, p, h)
    # keep points whose stencil stays in one smooth piece of the map
    sig = _signature(p, eps, tz, tx)
    smooth = np.ones(len(p), bool)
    for j in range(3):
        for s in (-h, h):
            e = np.zeros(3)
            e[j] = s
            smooth &= (_signature(p + e, eps, tz, tx) == sig).all(axis=1)
    assert smooth.sum() >= 50
    err = np.linalg.norm(J - Jfd, axis=(1, 2)) / np.linalg.norm(J, axis=(1, 2))
    assert np.all(np.isfinite(J))
    assert err[smooth].max() < 1e-6


@pytest.mark.parametrize("axis", ["z", "x"])
def test_rotation_jacobian_determinant_rules(axis):
    """det J = 1 bulk->bulk, 1 - eps^2 layer->bulk, 1/(1 - eps^2) bulk->layer (MODEL.md)."""
    eps, th = 0.15, 0.7
    p = np.concatenate([random_points(300, seed=5),
                        region_points(100, axis, eps, layer=True, seed=6)])
    q = np.asarray(exact.rotate(p, axis, eps, th))
    det = np.linalg.det(np.asarray(dynamics.rotation_jacobian(p, axis, eps, th)))
    l0 = np.asarray(model.in_layer(p, axis, eps))
    l1 = np.asarray(model.in_layer(q, axis, eps))
    cases = {(False, False): 1.0, (True, False): 1 - eps**2, (False, True): 1 / (1 - eps**2)}
    for (a, b), want in cases.items():
        m = (l0 == a) & (l1 == b)
        assert m.sum() >= 10
        np.testing.assert_allclose(det[m], want, rtol=0, atol=1e-8)


def test_rotation_jacobian_against_variational_equations():
    """Inside one region (no crossing during the rotation) the Jacobian solves
    `dJ/dt = Dv(x) J` with the model's velocity field (scipy DOP853, rtol 1e-12)."""
    eps = 0.15

    def rhs(layer):
        dv = jax.jit(jax.jacfwd(lambda q: model.velocity(q, "z", eps, layer=jnp.bool_(layer))))

        def f(t, s):
            x = s[:3]
            v = np.asarray(model.velocity(x, "z", eps, layer=layer))
            return np.concatenate([v, (np.asarray(dv(jnp.asarray(x))) @ s[3:].reshape(3, 3))
                                   .ravel()])
        return f

    cases = [(True, np.array([-0.3, -0.5 * 0.15 * np.sqrt(1 - 0.09 - 0.04), 0.2]), 0.02),
             (False, np.array([0.3, -0.7, 0.2]), 0.3)]
    for layer, p, th in cases:
        assert bool(model.in_layer(p, "z", eps)) == layer
        assert int(exact.crossings(p, "z", eps, th)) == 0
        sol = solve_ivp(rhs(layer), (0, th), np.concatenate([p, np.eye(3).ravel()]),
                        method="DOP853", rtol=1e-12, atol=1e-14)
        Jv = sol.y[3:, -1].reshape(3, 3)
        J = np.asarray(dynamics.rotation_jacobian(p, "z", eps, th))
        np.testing.assert_allclose(J, Jv, rtol=0, atol=1e-9 * np.abs(Jv).max())


def test_shell_map_preserves_area_in_the_binning_chart():
    """Bulk zone to bulk zone, the shell map has Jacobian determinant 1 in the equal-area
    chart `(phi, y)` (MODEL.md)."""
    rbar, eps, tz, tx = 0.62, 0.15, 180 * DEG, 180 * DEG
    rng = np.random.default_rng(2)
    phi = rng.uniform(-3, 3, 40)
    y = -rbar + rng.uniform(0.02, 0.98, 40) * (float(shells.y_c(rbar, eps)) + rbar)

    def chart_map(a):
        q = exact.period_map_unchecked(shells.shell_point(a[0], a[1], rbar), Protocol(eps, eps,
                                                                                      tz, tx), 1)
        return jnp.stack(shells.shell_coords(q))

    a = jnp.stack([phi, y], axis=1)
    J, img = jax.jit(lambda a: (jax.vmap(jax.jacfwd(chart_map))(a), jax.vmap(chart_map)(a)))(a)
    img = np.asarray(img)
    bulk = img[:, 1] <= float(shells.y_c(rbar, eps))
    assert bulk.sum() >= 20
    np.testing.assert_allclose(np.linalg.det(np.asarray(J))[bulk], 1.0, atol=1e-8)


def test_lyapunov_of_rigid_rotation_is_zero():
    """The solid-body part of the flow (no layer): a rotation about z then about x."""

    def rot(a, axis):
        c, s = jnp.cos(a), jnp.sin(a)
        if axis == "z":
            return jnp.array([[c, s, 0.0], [-s, c, 0.0], [0.0, 0.0, 1.0]])
        return jnp.array([[1.0, 0.0, 0.0], [0.0, c, -s], [0.0, s, c]])

    M = rot(65 * DEG, "x") @ rot(45 * DEG, "z")
    lam = dynamics.lyapunov_of_map(lambda p: M @ p, np.array([0.1, -0.5, 0.2]), 2000)
    np.testing.assert_allclose(lam, 0.0, atol=1e-12)


def _chaotic_points(n=NPTS):
    rbar = 0.23
    rng = np.random.default_rng(4)
    return np.asarray(shells.shell_point(rng.uniform(-3, 3, n), -rbar * rng.uniform(0.5, 0.95, n),
                                         rbar))


def test_lyapunov_chaotic_case_converges():
    """(305, 55) deg, Rbar 0.23, eps 0.05 (paper Fig. 4b, fully chaotic): a positive
    largest exponent that settles as the period count grows, the same for every starting
    point of the chaotic sea, and lambda_1 + lambda_2 = 0 (area preservation)."""
    eps, tz, tx = 0.05, 305 * DEG, 55 * DEG
    pts = _chaotic_points()
    lam = {n: dynamics.lyapunov(pts, Protocol.symmetric(eps, tz, tx),
                                n).exponents for n in (250, 1000, 4000)}
    m = {n: lam[n][:, 0].mean() for n in lam}
    assert m[4000] > 0.3
    assert abs(m[4000] - m[1000]) < 0.03 * m[4000]
    assert lam[4000][:, 0].std() < lam[1000][:, 0].std() < lam[250][:, 0].std()
    assert lam[4000][:, 0].std() < 0.05 * m[4000]
    assert np.median(np.abs(lam[4000].sum(axis=1))) < 1e-3


@pytest.mark.slow
def test_lyapunov_3d_symmetric_has_zero_exponent_across_shells():
    """In the volume the exponent across shells is zero, the other two are the shell's."""
    eps, tz, tx = 0.05, 305 * DEG, 55 * DEG
    pts = _chaotic_points()
    l2 = dynamics.lyapunov(pts, Protocol.symmetric(eps, tz, tx), 2000).exponents
    l3 = dynamics.lyapunov_3d(pts, Protocol(eps, eps, tz, tx), 2000).exponents
    # the middle exponent (across shells) converges like 1/n: |.| ~ 3e-3 at 2000 periods
    np.testing.assert_allclose(np.sort(l3, axis=1)[:, 1], 0.0, atol=1e-2)
    np.testing.assert_allclose(l3[:, 0], l2[:, 0], rtol=0.03)
    np.testing.assert_allclose(l3[:, 2], l2[:, 1], rtol=0.03)


def test_ftle_matches_direct_jacobian_product():
    rbar, eps, tz, tx, n = 0.5, 0.15, 45 * DEG, 65 * DEG, 4
    rng = np.random.default_rng(8)
    pts = np.asarray(shells.shell_point(rng.uniform(-3, 3, NPTS),
                                        -rbar * rng.uniform(0.4, 0.95, NPTS), rbar))
    f = dynamics.ftle(pts, Protocol.symmetric(eps, tz, tx), n)
    J = np.asarray(dynamics.period_map_jacobian(pts, Protocol(eps, eps, tz, tx), n))
    E = np.asarray(jax.jit(jax.vmap(lambda p: shells.tangent_frame(p, eps)))(pts))
    np.testing.assert_allclose(np.einsum("bij,bjk->bik", np.swapaxes(E, 1, 2), E),
                               np.broadcast_to(np.eye(2), (NPTS, 2, 2)), atol=1e-14)
    s = np.linalg.svd(J @ E, compute_uv=False)[:, 0]
    np.testing.assert_allclose(f, np.log(s) / n, rtol=1e-9)


def _spread(orbit, rbar, eps, tz, tx, r0, periods):
    """Max distance of 8 tracers started at distance `r0` from the periodic point
    `center = orbit[0]` (period `k = len(orbit)`) on the shell from its orbit point at the
    same phase (`P^n(center) = orbit[n mod k]`), over `periods` periods."""
    center = orbit[0]
    B = np.asarray(shells.tangent_frame(jnp.asarray(center), eps))
    a = np.linspace(0, 2 * np.pi, 8, endpoint=False)
    p = center + r0 * (B[:, :1] * np.cos(a) + B[:, 1:] * np.sin(a)).T
    p *= rbar / np.linalg.norm(p, axis=1, keepdims=True)  # back on the sphere
    traj = np.asarray(exact.trajectory(p, Protocol(eps, eps, tz, tx), periods))
    ref = orbit[np.arange(periods + 1) % len(orbit)][:, None, :]
    return np.linalg.norm(traj - ref, axis=-1).max()


def test_regular_near_the_elliptic_fixed_point_180_180():
    """(180, 180) deg, Rbar 0.62, eps 0.15 (paper Fig. 3a): tracers near an elliptic fixed
    point (`periodic_orbits`) stay near with Lyapunov exponents ~ 0; tracers near a
    hyperbolic one leave."""
    rbar, eps, tz, tx = 0.62, 0.15, 180 * DEG, 180 * DEG
    pr = Protocol.symmetric(eps, tz, tx)
    orbs = periodic_orbits.periodic_orbits(rbar, pr, 1, seeds=12)
    yc = float(shells.y_c(rbar, eps))
    ell = [o for o in orbs if o.kind == "elliptic" and not o.in_layer[0]]
    hyp = [o for o in orbs if o.kind == "hyperbolic" and not o.in_layer[0]]
    assert ell and hyp
    for o in orbs:
        img = np.asarray(exact.period_map(o.points, pr, 1))
        assert np.linalg.norm(img - o.points, axis=1).max() < 1e-10
        assert abs(o.det - 1.0) < 1e-8
    e = ell[0].points[0]
    assert e[1] <= yc
    assert _spread(ell[0].points, rbar, eps, tz, tx, 1e-3, 200) < 1e-2
    # orbits near an elliptic point are regular: Lyapunov exponents ~ 0 (like log(n)/n)
    B = np.asarray(shells.tangent_frame(jnp.asarray(e), eps))
    a = np.linspace(0, 2 * np.pi, NPTS, endpoint=False)
    ring = e + 2e-3 * (B[:, :1] * np.cos(a) + B[:, 1:] * np.sin(a)).T
    ring *= rbar / np.linalg.norm(ring, axis=1, keepdims=True)
    assert np.abs(dynamics.lyapunov(ring, pr, 2000).exponents).max() < 1e-2
    assert _spread(hyp[0].points, rbar, eps, tz, tx, 1e-3, 200) > 5e-2


def test_regular_near_the_elliptic_period_two_orbit_85_85():
    """(85, 85) deg, Rbar 0.4, eps 0.05 (paper Fig. 5a): an elliptic orbit of least period
    2, its neighbours stay near, its Jacobian's eigenvalues on the unit circle."""
    rbar, eps, tz, tx = 0.4, 0.05, 85 * DEG, 85 * DEG
    pr = Protocol.symmetric(eps, tz, tx)
    ell = [o for o in periodic_orbits.periodic_orbits(rbar, pr, 2, seeds=12)
           if o.period == 2 and o.kind == "elliptic"]
    assert ell
    o = ell[0]
    img2 = np.asarray(exact.period_map(o.points, pr, 2))
    img1 = np.asarray(exact.period_map(o.points, pr, 1))
    assert np.linalg.norm(img2 - o.points, axis=1).max() < 1e-10
    assert np.linalg.norm(img1 - o.points, axis=1).min() > 1e-6  # least period 2
    assert _spread(o.points, rbar, eps, tz, tx, 1e-3, 200) < 2e-2
    J = periodic_orbits.tangent_jacobian(o.points[0], rbar, pr, 2)
    np.testing.assert_allclose(np.abs(np.linalg.eigvals(J)), 1.0, atol=1e-8)


def test_classify_and_input_checks():
    assert stability.classify_trace(1.0) == "elliptic"
    assert stability.classify_trace(-2.5) == "reflection-hyperbolic"
    assert stability.classify_trace(2.5) == "hyperbolic"
    assert stability.classify_trace(2.0) == "parabolic"
    assert stability.classify_trace(-2.0 - 0.5 * stability.PARABOLIC_TOL) == "parabolic"
    assert list(stability.classify_trace([1.9, -3.0])) == ["elliptic", "reflection-hyperbolic"]
    with pytest.raises(ValueError):
        periodic_orbits.periodic_orbits(0.1, Protocol.symmetric(0.15, 1.0, 1.0))
    with pytest.raises(ValueError):
        dynamics.lyapunov(np.array([0.0, 0.5, 0.0]), Protocol.symmetric(0.15, 1.0, 1.0), 10)
    with pytest.raises(ValueError):
        dynamics.ftle(np.array([0.0, -0.5, 0.0]), Protocol.symmetric(0.15, 1.0, 1.0), 0)


def test_cli_commands(capsys, tmp_path):
    from tumbler_ode import cli

    assert cli.main(["periodic-points", "--period", "1", "--seeds", "12"]) == 0
    out = capsys.readouterr().out
    assert "elliptic" in out and "hyperbolic" in out
    assert cli.main(["lyapunov", "--periods", "200", "--seeds", str(NPTS)]) == 0
    out = capsys.readouterr().out
    assert "lambda_1" in out and "largest exponent" in out
    f = tmp_path / "f.npz"
    assert cli.main(["ftle", "--periods", "10", "--n-phi", "12", "--n-y", "5",
                     "--out", str(f)]) == 0
    assert np.load(f)["ftle"].shape == (5, 12)
    assert cli.main(["ftle", "--out", "x.txt"]) == 2
    assert cli.main(["lyapunov", "--eps", "1.5"]) == 2
    assert cli.main(["periodic-points", "--rbar", "0.05"]) == 2
    assert "error" in capsys.readouterr().err


def test_side_exchange():
    """theta_z = 0: the x-rotation keeps x, so no tracer changes side of x = 0; a mixing
    protocol exchanges a good fraction in one period."""
    assert dynamics.side_exchange(0.62, Protocol.symmetric(0.15, 0.0, 130 * DEG), 3, N=14,
                                  M=2) == 0.0
    f = dynamics.side_exchange(0.5, Protocol.symmetric(0.15, 45 * DEG, 65 * DEG), 1, N=14, M=2)
    assert 0.1 < min(f, 1 - f) <= 0.5
