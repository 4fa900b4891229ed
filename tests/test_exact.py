"""The closed-form solution against its ODE, an independent integrator, its group property,
its invariants, a 50-digit reference, and the degenerate places of MODEL.md."""

from __future__ import annotations

import jax
import jax.numpy as jnp
import numpy as np
import pytest
from helpers import (
    EPS_VALUES,
    EXACT_RTOL,
    EXACT_VS_SCIPY_ATOL,
    GROUP_ATOL,
    random_points,
    region_points,
)

from tumbler_ode.core import exact, model, mpref, shells
from tumbler_ode.core.protocol import Protocol
from tumbler_ode.integrators import scipy_ivp as reference


def _inside(p, tol=1e-12):
    p = np.asarray(p)
    return np.all(np.isfinite(p)) and np.all(np.linalg.norm(p, axis=-1) <= 1 + tol) and np.all(
        p[..., 1] <= tol
    )


# --------------------------------------------------------------------------------------
# The exact map solves the ODE of model.py
# --------------------------------------------------------------------------------------


@pytest.mark.parametrize("eps", EPS_VALUES)
@pytest.mark.parametrize("axis", ["z", "x"])
@pytest.mark.parametrize("layer", [True, False], ids=["layer", "bulk"])
def test_theta_derivative_is_the_velocity_field(eps, axis, layer):
    p = jnp.asarray(region_points(200, axis, eps, layer, seed=7))
    # d/dtheta at theta = 0 is the velocity at the start point (region known)...
    _, dp0 = jax.jvp(lambda t: exact.rotate_unchecked(p, axis, eps, t), (0.0,), (1.0,))
    v0 = model.velocity(p, axis, eps)
    scale = np.linalg.norm(np.asarray(v0), axis=-1, keepdims=True)
    err = np.abs(np.asarray(dp0 - v0)) / scale
    assert err.max() <= EXACT_RTOL, err.max()
    # ... and at theta = 1.3 it is the velocity at the rotated point.
    q, dq = jax.jvp(lambda t: exact.rotate_unchecked(p, axis, eps, t), (1.3,), (1.0,))
    vq = model.velocity(q, axis, eps)
    scale = np.linalg.norm(np.asarray(vq), axis=-1, keepdims=True)
    err = np.abs(np.asarray(dq - vq)) / scale
    assert err.max() <= EXACT_RTOL, err.max()
    assert np.asarray(model.in_layer(p, axis, eps) == layer).all()


# --------------------------------------------------------------------------------------
# Against an independent adaptive integration (scipy DOP853 + terminal events)
# --------------------------------------------------------------------------------------


@pytest.mark.parametrize(("axis", "eps", "theta"), [("z", 0.15, 2.7), ("x", 0.05, 4.0)])
def test_agrees_with_scipy_dop853_with_events(axis, eps, theta):
    p = random_points(200, seed=11)
    stats = reference.rotate_with_stats(
        p, axis, eps, theta, method="DOP853", rtol=1e-12, atol=1e-14
    )
    q = np.asarray(exact.rotate(p, axis, eps, theta))
    assert np.abs(q - stats.points).max() <= EXACT_VS_SCIPY_ATOL
    # and the number of boundary crossings is the exact one
    np.testing.assert_array_equal(stats.crossings, np.asarray(exact.crossings(p, axis, eps, theta)))


def test_period_map_agrees_with_scipy():
    p = random_points(60, seed=12)
    args = (0.15, 0.15, np.deg2rad(45.0), np.deg2rad(65.0))
    q_ref = reference.period_map(p, Protocol(*args), periods=2, method="DOP853", rtol=1e-12,
                                 atol=1e-14)
    q = np.asarray(exact.period_map(p, Protocol(*args), periods=2))
    assert np.abs(q - q_ref).max() <= EXACT_VS_SCIPY_ATOL


def test_agrees_with_50_digit_reference():
    p = random_points(40, seed=3)
    for axis, eps, theta in [("z", 0.15, 2.7), ("x", 0.01, 0.4), ("z", 0.5, 30.0)]:
        q = np.asarray(exact.rotate(p, axis, eps, theta))
        q_mp = mpref.rotate(p, axis, eps, theta)
        # phase error grows with the number of orbits travelled (theta / T ~ 5 at theta = 30)
        assert np.abs(q - q_mp).max() <= 1e-14 * max(1.0, theta)


def test_fast_and_libm_transcendentals_agree():
    p = jnp.asarray(random_points(2000, seed=5))
    u, y, w = p[:, 0], p[:, 1], p[:, 2]
    for theta in (0.3, 2.7, 30.0):
        a = exact.rotate_plane(u, y, w, 0.15, theta)
        b = exact.rotate_plane(u, y, w, 0.15, theta, exact.MATH["libm"])
        assert max(float(jnp.abs(a[i] - b[i]).max()) for i in range(2)) <= 1e-13 * max(1, theta)


# --------------------------------------------------------------------------------------
# Group property, periodicity, invariants
# --------------------------------------------------------------------------------------


@pytest.mark.parametrize("eps", [0.5, 0.15, 0.01])
@pytest.mark.parametrize("axis", ["z", "x"])
def test_group_property(axis, eps):
    p = random_points(500, seed=21)
    a, b = 0.7, 2.1
    two = exact.rotate(exact.rotate(p, axis, eps, a), axis, eps, b)
    one = exact.rotate(p, axis, eps, a + b)
    assert np.abs(np.asarray(two - one)).max() <= GROUP_ATOL


@pytest.mark.parametrize("eps", [0.5, 0.15, 0.05])
@pytest.mark.parametrize("axis", ["z", "x"])
def test_rotation_by_orbit_period_is_identity(axis, eps):
    p = random_points(500, seed=22)
    T = exact.orbit(p, axis, eps).period
    q = exact.rotate_unchecked(jnp.asarray(p), axis, eps, T)
    assert np.abs(np.asarray(q) - p).max() <= GROUP_ATOL
    q10 = exact.rotate_unchecked(jnp.asarray(p), axis, eps, 10 * T)
    assert np.abs(np.asarray(q10) - p).max() <= 10 * GROUP_ATOL


def test_axial_coordinate_is_unchanged():
    p = random_points(300, seed=23)
    qz = np.asarray(exact.rotate(p, "z", 0.15, 1.9))
    qx = np.asarray(exact.rotate(p, "x", 0.15, 1.9))
    np.testing.assert_array_equal(qz[:, 2], p[:, 2])
    np.testing.assert_array_equal(qx[:, 0], p[:, 0])


def test_orbit_period_formula():
    p = random_points(300, seed=24)
    o = exact.orbit(p, "z", 0.15)
    r, rho = np.asarray(o.r), np.asarray(o.rho)
    T = 0.15 * np.pi + 2 * np.arcsin(np.minimum(r / rho, 1.0))
    np.testing.assert_allclose(np.asarray(o.period), T, rtol=0, atol=1e-12)
    # every particle spends eps*pi in the layer: the layer phase is [0, eps*pi)
    s, layer = np.asarray(o.s), np.asarray(o.layer)
    assert (s[layer] <= 0.15 * np.pi + 1e-15).all() and (s[~layer] >= 0.15 * np.pi - 1e-15).all()


def test_shell_label_conserved_over_ten_thousand_periods():
    eps = 0.15
    p = random_points(256, seed=25)
    R0 = np.asarray(shells.shell_label(p, eps))
    q = exact.period_map(p, Protocol(eps, eps, np.deg2rad(45.0), np.deg2rad(65.0)), periods=10_000)
    R1 = np.asarray(shells.shell_label(q, eps))
    assert np.abs(R1 - R0).max() <= 1e-10
    assert _inside(q, 1e-12)


def test_trajectory_matches_period_map():
    p = random_points(50, seed=26)
    args = (0.15, 0.05, 0.5, 1.1)
    tr = np.asarray(exact.trajectory(p, Protocol(*args), periods=5))
    assert tr.shape == (6, 50, 3)
    np.testing.assert_array_equal(tr[0], p)
    for n in (1, 5):
        np.testing.assert_allclose(tr[n], np.asarray(exact.period_map(p, Protocol(*args),
                                                                      periods=n)),
                                   rtol=0, atol=1e-15)


def test_crossing_count_of_whole_orbits():
    p = random_points(100, seed=27)
    o = exact.orbit(p, "z", 0.15)
    assert (np.asarray(exact.crossings(p, "z", 0.15, 0.0)) == 0).all()
    # k whole orbits (per point) cross the boundary exactly 2k times; half an orbit more
    # adds 0, 1 or 2 crossings
    k, T = 3, np.asarray(o.period)
    c = np.asarray(exact.crossings(p, "z", 0.15, (k + 0.5) * T))
    assert ((c - 2 * k >= 0) & (c - 2 * k <= 2)).all()
    c_pm = np.asarray(exact.crossings(p, "z", 0.15, k * T + 1e-9)) - np.asarray(
        exact.crossings(p, "z", 0.15, 1e-9))
    assert (c_pm == 2 * k).all()


# --------------------------------------------------------------------------------------
# Degenerate places of MODEL.md
# --------------------------------------------------------------------------------------


def degenerate_points(eps: float, axis: str = "z") -> dict[str, np.ndarray]:
    """Hard cases for the rotation about `axis` (plane coordinates, then to xyz)."""
    w = np.array([0.0, 0.3, -0.7, 0.95])
    L = np.sqrt(1 - w**2)
    cases = {}
    # layer ends at the wall: u = +-L (delta = 0), y = 0 and just below
    cases["layer ends"] = np.concatenate([
        np.stack([s * L * (1 - 1e-15), -0.0 * L, w], -1) for s in (-1, 1)
    ] + [np.stack([s * L * (1 - 1e-9), -1e-6 * L, w], -1) for s in (-1, 1)])
    # poles of the rotation: w = +-1
    cases["poles"] = np.array([[0.0, 0.0, 1.0], [0.0, 0.0, -1.0], [1e-9, -1e-9, 1 - 1e-18]])
    # orbit centre (0, -eps L): r = 0
    cases["orbit centre"] = np.stack([0 * w, -eps * L, w], -1)
    # exactly on y = -delta, and on y = 0
    u = np.array([-0.6, -0.2, 0.0, 0.3, 0.55]) [:, None] * L[None, :]
    ww = np.broadcast_to(w, u.shape)
    d = eps * np.sqrt(np.maximum(1 - ww**2 - u**2, 0))
    cases["on y=-delta"] = np.stack([u, -d, ww], -1).reshape(-1, 3)
    cases["on y=0"] = np.stack([u, 0 * u, ww], -1).reshape(-1, 3)
    # grazing orbit rho = eps*L (r = 0) seen from the bulk, and the outermost orbit rho = L
    cases["grazing orbit"] = np.stack([0 * w, -eps * L, w], -1)
    cases["wall circle"] = np.stack([L * np.cos(-2.0), L * np.sin(-2.0), w], -1)
    out = {}
    for k, v in cases.items():
        v = np.asarray(v, dtype=float)
        out[k] = v if axis == "z" else v[:, [2, 1, 0]]
    return out


@pytest.mark.parametrize("eps", [1e-3, 0.05, 0.15, 0.9])
@pytest.mark.parametrize("axis", ["z", "x"])
def test_degenerate_places_map_to_finite_points_in_domain(eps, axis):
    for name, p in degenerate_points(eps, axis).items():
        for theta in (0.0, 1e-9, 0.5, 3.0, 100.0):
            q = np.asarray(exact.rotate(p, axis, eps, theta))
            assert _inside(q, 1e-9), f"{name}, eps={eps}, theta={theta}: {q}"
        q = np.asarray(exact.period_map(p, Protocol(eps, eps, 1.0, 2.0), periods=50))
        assert _inside(q, 1e-9), f"{name}, eps={eps}, period map"


def test_thin_layer_and_many_orbits_match_reference():
    # eps = 1e-3: layer speed ~ 1/eps, (y + delta)/eps cancels; theta = 100 orbits
    p = region_points(20, "z", 1e-3, True, seed=2)
    q = np.asarray(exact.rotate(p, "z", 1e-3, 0.5))
    assert np.abs(q - mpref.rotate(p, "z", 1e-3, 0.5)).max() < 1e-12
    p = random_points(20, seed=4)
    T = float(np.asarray(exact.orbit(p[:1], "z", 0.15).period)[0])
    q = np.asarray(exact.rotate(p, "z", 0.15, 100 * T))
    assert np.abs(q - mpref.rotate(p, "z", 0.15, 100 * T)).max() < 1e-11


# --------------------------------------------------------------------------------------
# Inputs
# --------------------------------------------------------------------------------------


def test_rounding_error_outside_domain_is_accepted():
    p = np.array([[0.6, -0.8 * (1 + 1e-13), 0.0], [0.3, 1e-14, 0.2]])
    q = np.asarray(exact.rotate(p, "z", 0.15, 1.0))
    assert np.all(np.isfinite(q))


@pytest.mark.parametrize(
    ("kwargs", "match"),
    [
        (dict(points=[[0.9, -0.5, 0.2]]), r"outside the tumbler .*index 0"),
        (dict(points=[[0.1, -0.1, 0.1], [0.1, 0.2, 0.1]]), r"above the free surface.*index 1"),
        (dict(points=[[np.nan, -0.1, 0.0]]), r"NaN or inf.*index 0"),
        (dict(points=[[0.1, -0.1]]), r"shape \(\.\.\., 3\)"),
        (dict(eps=0.0), r"eps must lie in the open interval \(0, 1\)"),
        (dict(eps=1.0), r"eps must lie"),
        (dict(eps=np.nan), r"eps must lie"),
        (dict(theta=-0.1), r"theta must be finite and >= 0"),
        (dict(theta=np.inf), r"theta must be finite"),
        (dict(axis="y"), r"unknown rotation axis 'y'"),
    ],
)
def test_bad_inputs_raise_clear_errors(kwargs, match):
    args = dict(points=[[0.1, -0.2, 0.3]], axis="z", eps=0.15, theta=1.0) | kwargs
    with pytest.raises(ValueError, match=match):
        exact.rotate(args["points"], args["axis"], args["eps"], args["theta"])


def test_period_map_bad_inputs():
    with pytest.raises(ValueError, match="eps_x"):
        exact.period_map([[0.1, -0.2, 0.3]], Protocol(0.15, 1.5, 1.0, 1.0))
    with pytest.raises(ValueError, match="theta_z"):
        exact.period_map([[0.1, -0.2, 0.3]], Protocol(0.15, 0.15, -1.0, 1.0))
    with pytest.raises(ValueError, match="periods"):
        exact.period_map([[0.1, -0.2, 0.3]], Protocol(0.15, 0.15, 1.0, 1.0), periods=-2)


def test_usable_under_callers_jit_and_vmap():
    p = jnp.asarray(random_points(64, seed=9))
    f = jax.jit(jax.vmap(lambda q, e: exact.period_map_unchecked(q, Protocol(e, e, 0.8, 1.1), 3),
                         in_axes=(None, 0)))
    out = f(p, jnp.array([0.05, 0.15]))
    assert out.shape == (2, 64, 3)
    np.testing.assert_allclose(np.asarray(out[1]),
                               np.asarray(exact.period_map(p, Protocol(0.15, 0.15, 0.8, 1.1), 3)),
                               rtol=0, atol=1e-13)  # other fusion / FMA contraction


def test_reverse_mode_gradient_through_period_map():
    """`jax.grad` of a scalar function of `period_map` (a static number of periods) equals
    central finite differences, in the points and in the angles."""
    p0 = jnp.array([[0.3, -0.5, 0.2], [-0.1, -0.3, -0.6]])
    args = (0.15, 0.05, 0.7, 1.1)

    def f(p, tz):
        q = exact.period_map(p, Protocol(args[0], args[1], tz, args[3]), 3)
        return jnp.sum(q[:, 0] * q[:, 1]) + jnp.sum(q[:, 2] ** 2)

    gp, gt = jax.grad(f, argnums=(0, 1))(p0, args[2])
    h = 1e-6
    fd_p = np.zeros(p0.shape)
    for i in range(p0.shape[0]):
        for j in range(3):
            e = np.zeros(p0.shape)
            e[i, j] = h
            fd_p[i, j] = (f(p0 + e, args[2]) - f(p0 - e, args[2])) / (2 * h)
    fd_t = (f(p0, args[2] + h) - f(p0, args[2] - h)) / (2 * h)
    np.testing.assert_allclose(np.asarray(gp), fd_p, rtol=1e-6, atol=1e-7)
    np.testing.assert_allclose(float(gt), float(fd_t), rtol=1e-6, atol=1e-7)


@pytest.mark.parametrize("order", ["zx", "xz"])
def test_mpref_period_map_takes_a_protocol(order):
    """The 50-digit period map follows the protocol's order (the float64 map agrees to
    rounding) and refuses loose layer depths and angles, bad points and periods."""
    pr = Protocol(0.15, 0.1, 0.7, 1.3, order)
    p = np.array([[0.3, -0.4, 0.2], [-0.5, -0.6, 0.1]])
    q = mpref.period_map(p, pr, 2)
    assert np.abs(q - np.asarray(exact.period_map(p, pr, 2))).max() < 1e-13
    other = Protocol(0.15, 0.1, 0.7, 1.3, "xz" if order == "zx" else "zx")
    assert np.abs(q - mpref.period_map(p, other, 2)).max() > 1e-3
    with pytest.raises(TypeError, match="Protocol"):
        mpref.period_map(p, 0.15, 0.1)
    with pytest.raises(ValueError, match="outside the tumbler"):
        mpref.period_map([[0.0, -1.5, 0.0]], pr)
    with pytest.raises(ValueError, match="whole number"):
        mpref.period_map(p, pr, 1.5)
