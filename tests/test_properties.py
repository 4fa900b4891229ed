"""Property-based tests (hypothesis) of the exact maps: finite, in the domain, and the
invariants of MODEL.md, over random points, layer depths and angles."""

from __future__ import annotations

import jax
import jax.numpy as jnp
import numpy as np
from hypothesis import given, settings
from hypothesis import strategies as st

from tumbler_ode.core import exact, shells
from tumbler_ode.core.protocol import Protocol

settings.register_profile("tumbler", max_examples=150, deadline=None, derandomize=True)
settings.load_profile("tumbler")

unit = st.floats(0.0, 1.0, allow_nan=False)


@st.composite
def points(draw):
    """A point of the half ball from (radius fraction, polar, azimuth), edges included."""
    r = draw(st.one_of(unit, st.sampled_from([0.0, 1.0, 1 - 1e-12])))
    cth = draw(st.floats(-1.0, 0.0))  # y = r * cth <= 0
    phi = draw(st.floats(-np.pi, np.pi))
    s = np.sqrt(max(1 - cth * cth, 0.0))
    return np.array([r * s * np.cos(phi), r * cth, r * s * np.sin(phi)])


eps_s = st.one_of(st.floats(1e-3, 0.99), st.sampled_from([1e-3, 0.05, 0.15, 0.5, 0.9]))
theta_s = st.one_of(st.floats(0.0, 60.0), st.sampled_from([0.0, 1e-12, np.pi, 2 * np.pi]))
axis_s = st.sampled_from(["z", "x"])


@jax.jit
def _both(p, eps, theta):
    return exact.rotate_unchecked(p, "z", eps, theta), exact.rotate_unchecked(p, "x", eps, theta)


def _check_in_domain(q, tol=1e-9):
    assert np.all(np.isfinite(q))
    assert np.linalg.norm(q) <= 1 + tol
    assert q[1] <= tol


@given(points(), eps_s, theta_s)
def test_rotation_is_finite_in_domain_and_keeps_axial_coordinate(p, eps, theta):
    qz, qx = (np.asarray(a) for a in _both(jnp.asarray(p), eps, theta))
    _check_in_domain(qz)
    _check_in_domain(qx)
    assert qz[2] == p[2] and qx[0] == p[0]


@given(points(), eps_s, theta_s)
def test_rotation_keeps_orbit_and_shell_label(p, eps, theta):
    q = np.asarray(_both(jnp.asarray(p), eps, theta)[0])
    o0, o1 = exact.orbit(p, "z", eps), exact.orbit(q, "z", eps)
    assert abs(float(o1.r) - float(o0.r)) <= 1e-9
    assert abs(float(o1.gap) - float(o0.gap)) <= 1e-9
    # T = eps*pi + pi - 2*atan2(eps*sqrt(gap), r): on the outermost orbit (gap -> 0, the
    # streamline through the wall corners) T has a square-root singularity, so a round-off
    # gap of 1e-16 moves it by ~2 eps 1e-8.
    assert abs(float(o1.period) - float(o0.period)) <= 1e-8 + 4 * eps * np.sqrt(
        abs(float(o1.gap) - float(o0.gap)) + 1e-15)
    R0, R1 = float(shells.shell_label(p, eps)), float(shells.shell_label(q, eps))
    assert abs(R1 - R0) <= 1e-9


@given(points(), eps_s, st.floats(0.0, 10.0), st.floats(0.0, 10.0), axis_s)
def test_group_property(p, eps, a, b, axis):
    f = exact.rotate
    two = np.asarray(f(f(p, axis, eps, a), axis, eps, b))
    one = np.asarray(f(p, axis, eps, a + b))
    # away from the outermost orbit (gap = L^2 - r^2 -> 0: the free surface y = 0 joined to
    # the wall circle), where the orbit period has a square-root singularity in the gap
    if float(exact.orbit(p, axis, eps).gap) > 1e-6:
        assert np.abs(two - one).max() <= 1e-10 * max(1.0, a + b)


@given(points(), eps_s, eps_s, theta_s, theta_s)
def test_period_map_in_domain(p, ez, ex, tz, tx):
    q = np.asarray(exact.period_map(p, Protocol(ez, ex, tz, tx), periods=7))
    _check_in_domain(q)
