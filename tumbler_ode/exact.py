"""The closed-form solution of the blinking tumbler (JAX, float64).

Each cross-section `w = const` of one rotation is a planar flow whose orbits are closed:
a bulk circle of radius `rho` joined to a flowing-layer streamline with label `r`,
`r^2 = (rho^2 - eps^2 L^2) / (1 - eps^2)`. A rotation by `theta` is a shift of the cyclic
phase `s in [0, T)` along the orbit, with orbit period `T = eps*pi + pi - 2*beta`,
`tan(beta) = delta(r) / r` (derivation: `docs/MODEL.md`, "The closed-form solution of one
rotation"). The layer depth and the region test come from `tumbler_ode.model`.

Numerics (all checked against an adaptive integrator with event location and against a
50-digit reference, see `tests/` and `validation/`):

- the phase angles use `atan2` of two components (never `arcsin` of a ratio, which loses
  half the digits near the layer's ends and near the orbit's turning points);
- one `atan2`, one `sincos` and five square roots per map: both regions share the same
  transcendental calls, selected by `jnp.where`, so the map vectorises without branches;
- square roots go through `model.safe_sqrt`, so the map is finite and differentiable
  (`jax.jvp`, `jax.jacfwd`) everywhere except on the measure-zero places where the
  derivative really is singular (poles, orbit centre, region boundary).

Public functions validate concrete inputs (`ValueError` naming the problem); inside a
caller's `jax.jit` or `jax.vmap` they run unchecked. The `*_unchecked` functions are the
jit-friendly cores for library code.
"""

from __future__ import annotations

import functools
from typing import NamedTuple

import jax
import jax.numpy as jnp
from jax import lax

from . import fastmath, model
from .model import check_axis, from_plane, half_length_sq, safe_sqrt, to_plane

__all__ = [
    "Orbit",
    "orbit",
    "orbit_plane",
    "rotate",
    "rotate_plane",
    "rotate_unchecked",
    "period_map",
    "period_map_unchecked",
    "period_map_components",
    "trajectory",
    "crossings",
    "crossing_range",
]

_PI = jnp.pi


class _LibmMath:
    """`atan2`/`sincos` from XLA's elementwise library calls (slower on CPU; kept to check
    that the vectorised `fastmath` versions change results only at round-off level)."""

    atan2 = staticmethod(jnp.arctan2)

    @staticmethod
    def sincos(a):
        return jnp.sin(a), jnp.cos(a)


#: Transcendental back-ends of the exact map: `"fast"` (default) or `"libm"`.
MATH = {"fast": fastmath, "libm": _LibmMath}


class Orbit(NamedTuple):
    """Orbit quantities of points under one rotation (all arrays of shape `(...)`).

    - `layer`: the point is in the flowing layer;
    - `r`: layer-streamline label, `0 <= r <= L`;
    - `rho`: radius of the bulk circle of the orbit, `eps*L <= rho <= L`;
    - `beta`: angle below the free surface of the layer's exit point, `tan(beta) = delta(r)/r`;
    - `s`: phase along the orbit, `0 <= s < T` (`s = 0` at the layer entry `(-r, -delta(r))`,
      `s = eps*pi` at the layer exit `(r, -delta(r))`);
    - `period`: orbit period `T = eps*pi + pi - 2*beta` (time to return to the start);
    - `L`: half-length of the cross-section, `sqrt(1 - w^2)`;
    - `gap`: `L^2 - r^2`, computed without cancellation (`-y (2 delta + y) / eps^2` in the
      layer, `(L^2 - rho^2) / (1 - eps^2)` in the bulk): it sets the layer depth at the
      orbit's ends, `delta(r) = eps sqrt(gap)`, accurately near the wall.
    """

    layer: jax.Array
    r: jax.Array
    rho: jax.Array
    beta: jax.Array
    s: jax.Array
    period: jax.Array
    L: jax.Array
    gap: jax.Array


def orbit_plane(u, y, w, eps, math=fastmath) -> Orbit:
    """Orbit quantities in plane coordinates `(u, y, w)` (see `model.to_plane`).

    `math` supplies `atan2` and `sincos` (`MATH["fast"]` or `MATH["libm"]`)."""
    L2 = half_length_sq(w)
    e2 = eps * eps
    d = model.delta_plane(u, w, eps)
    layer = y > -d
    # Layer: r cos(psi) = (y + delta)/eps >= 0, r sin(psi) = u.
    # Divisions by the (scalar) layer parameters become multiplications by reciprocals
    # computed once: an elementwise division costs several multiplications on CPU.
    inv_eps = 1.0 / eps
    inv_1me2 = 1.0 / (1.0 - e2)
    c = (y + d) * inv_eps
    r_layer = jnp.sqrt(u * u + c * c)
    rho_b2 = u * u + y * y
    r_bulk = safe_sqrt((rho_b2 - e2 * L2) * inv_1me2)
    r = jnp.minimum(jnp.where(layer, r_layer, r_bulk), jnp.sqrt(L2))
    rho = jnp.where(layer, jnp.sqrt(r * r * (1.0 - e2) + e2 * L2), jnp.sqrt(rho_b2))
    # gap = L^2 - r^2 without cancellation: in the layer L^2 - u^2 = (delta/eps)^2 and
    # c = (y + delta)/eps, so L^2 - r^2 = (delta/eps)^2 - c^2 = -y (2 delta + y) / eps^2.
    gap = jnp.maximum(
        jnp.where(layer, -y * (2.0 * d + y) * (inv_eps * inv_eps), (L2 - rho_b2) * inv_1me2), 0.0
    )
    d_exit = eps * safe_sqrt(gap)
    beta = math.atan2(d_exit, r)
    # One atan2 for both regions: psi = atan2(u, c) in the layer, phi = atan2(y, u) in the
    # bulk (y <= 0 there; -|y| sends y = +0 at the wall u = -L to phi = -pi, not +pi).
    ang = math.atan2(
        jnp.where(layer, u, -jnp.abs(y)), jnp.where(layer, jnp.maximum(c, 0.0), u)
    )
    s = jnp.where(layer, eps * (ang + 0.5 * _PI), eps * _PI - beta - ang)
    period = eps * _PI + _PI - 2.0 * beta
    return Orbit(layer, r, rho, beta, s, period, jnp.sqrt(L2), gap)


def _position(o: Orbit, s, w, eps, math=fastmath):
    """Point of the orbit `o` at phase `s` (`0 <= s <= T`), in plane coordinates."""
    t_layer = eps * _PI
    in_l = s < t_layer
    # One sincos for both regions: layer angle psi, bulk angle phi = -beta - (s - eps*pi),
    # written as a sine argument: cos(phi) = sin(phi + pi/2).
    ang = jnp.where(in_l, s * (1.0 / eps) - 0.5 * _PI, -o.beta - (s - t_layer) + 0.5 * _PI)
    sn, cs = math.sincos(ang)
    # Layer: u = r sin(psi), y = eps (r cos(psi) - sqrt(L^2 - u^2)). With
    # L^2 - u^2 = gap + (r cos(psi))^2 this is -eps gap / (r cos(psi) + sqrt(gap + (r cos psi)^2)):
    # no cancellation near the layer's ends at the wall, where both terms -> 0.
    u_l = o.r * sn
    rc = o.r * jnp.maximum(cs, 0.0)
    den = rc + safe_sqrt(o.gap + rc * rc)
    y_l = jnp.where(den > 0, -eps * o.gap / jnp.where(den > 0, den, 1.0), 0.0)
    # Bulk: u = rho cos(phi) = rho sin(ang), y = rho sin(phi) = -rho cos(ang).
    u_b = o.rho * sn
    y_b = -o.rho * cs
    return jnp.where(in_l, u_l, u_b), jnp.where(in_l, y_l, y_b)


def rotate_plane(u, y, w, eps, theta, math=fastmath):
    """Exact rotation by `theta` in plane coordinates; returns `(u', y')` (`w` is unchanged).

    This is the core every other function of the module calls. `math` selects the
    transcendental back-end (see `MATH`)."""
    o = orbit_plane(u, y, w, eps, math)
    s1 = jnp.mod(o.s + theta, o.period)
    return _position(o, s1, w, eps, math)


def rotate_unchecked(points, axis: str, eps, theta):
    """`rotate` without input checks (for use inside `jit`, `vmap`, `grad`)."""
    u, y, w = to_plane(points, axis)
    u1, y1 = rotate_plane(u, y, w, eps, theta)
    return from_plane(u1, y1, jnp.broadcast_to(w, u1.shape), axis)


@functools.partial(jax.jit, static_argnames=("axis",))
def _rotate_jit(points, axis, eps, theta):
    return rotate_unchecked(points, axis, eps, theta)


def _as_f64(a):
    return jnp.asarray(a, dtype=jnp.float64)


def rotate(points, axis: str, eps, theta):
    """Rotate points about `axis` by the angle `theta` with the exact solution.

    **Arguments:**

    - `points`: array of shape `(..., 3)`, points `(x, y, z)` of the half-full tumbler.
    - `axis`: `"z"` or `"x"`.
    - `eps`: layer depth parameter in `(0, 1)`.
    - `theta`: rotation angle in radians, `>= 0`, any size (many orbits are fine).

    **Returns:** the rotated points, same shape, float64.

    **Raises:** `ValueError` for an unknown axis, points outside the tumbler or not finite,
    `eps` outside `(0, 1)`, a negative or non-finite `theta`.
    """
    check_axis(axis)
    model.check_points(points)
    model.check_eps(eps)
    model.check_theta(theta)
    return _rotate_jit(_as_f64(points), axis, _as_f64(eps), _as_f64(theta))


def period_map_components(x, y, z, eps_z, eps_x, theta_z, theta_x, periods=1):
    """`periods` blinking periods on separate coordinate arrays; returns `(x, y, z)`.

    The structure-of-arrays form is the fast path (about 2x faster on CPU than slicing
    `(..., 3)` arrays in every period): batch code such as the mixing sweep calls this.
    """

    def one(_, c):
        x, y, z = c
        x, y = rotate_plane(x, y, z, eps_z, theta_z)
        z, y = rotate_plane(z, y, x, eps_x, theta_x)
        return x, y, z

    return lax.fori_loop(0, periods, one, (x, y, z))


def period_map_unchecked(points, eps_z, eps_x, theta_z, theta_x, periods=1):
    """`period_map` without input checks; `periods` may be traced."""
    x, y, z = period_map_components(
        points[..., 0], points[..., 1], points[..., 2], eps_z, eps_x, theta_z, theta_x, periods
    )
    return jnp.stack((x, y, z), axis=-1)


_period_map_jit = jax.jit(period_map_unchecked)


_check_protocol = model.check_protocol


def period_map(points, eps_z, eps_x, theta_z, theta_x, periods: int = 1):
    """Apply `periods` periods of the blinking protocol (rotate about z, then about x).

    **Arguments:**

    - `points`: array of shape `(..., 3)`.
    - `eps_z`, `eps_x`: layer depth parameters of the two rotations, in `(0, 1)`.
    - `theta_z`, `theta_x`: rotation angles in radians, `>= 0`.
    - `periods`: number of periods, a whole number `>= 0` (changing it does not recompile;
      inside `jax.grad`, `jit` or `vmap` of the caller it is static, so that reverse-mode
      derivatives of a scalar function of the result work).

    **Returns:** the points after the last period, same shape.
    """
    _check_protocol(points, eps_z, eps_x, theta_z, theta_x, periods)
    args = (_as_f64(points), _as_f64(eps_z), _as_f64(eps_x), _as_f64(theta_z),
            _as_f64(theta_x))
    if any(isinstance(a, jax.core.Tracer) for a in (points, eps_z, eps_x, theta_z, theta_x)):
        # inside a caller's transformation (jax.grad, jit, vmap): a static period count, so
        # that the loop is a scan and reverse-mode differentiation passes through it
        return period_map_unchecked(*args, int(periods))
    return _period_map_jit(*args, int(periods))


@functools.partial(jax.jit, static_argnames=("periods",))
def _trajectory_jit(points, eps_z, eps_x, theta_z, theta_x, periods):
    def one(c, _):
        c = period_map_components(*c, eps_z, eps_x, theta_z, theta_x, 1)
        return c, c

    c0 = (points[..., 0], points[..., 1], points[..., 2])
    _, (xs, ys, zs) = lax.scan(one, c0, None, length=periods)
    return jnp.concatenate([points[None], jnp.stack((xs, ys, zs), axis=-1)], axis=0)


def trajectory(points, eps_z, eps_x, theta_z, theta_x, periods: int):
    """Stroboscopic trajectory: the points after each whole period.

    **Returns:** array of shape `(periods + 1, ..., 3)`; index `n` holds the points after
    `n` periods (index 0 is the input).
    """
    _check_protocol(points, eps_z, eps_x, theta_z, theta_x, periods)
    return _trajectory_jit(
        _as_f64(points), _as_f64(eps_z), _as_f64(eps_x), _as_f64(theta_z), _as_f64(theta_x),
        int(periods),
    )


def orbit(points, axis: str, eps) -> Orbit:
    """Orbit quantities (label `r`, bulk radius `rho`, phase `s`, period `T`, ...) of points
    under the rotation about `axis`; see `Orbit`."""
    check_axis(axis)
    model.check_points(points)
    model.check_eps(eps)
    u, y, w = to_plane(_as_f64(points), axis)
    return orbit_plane(u, y, w, _as_f64(eps))


def crossings(points, axis: str, eps, theta, phase_tol=0.0):
    """Exact number of layer/bulk boundary crossings during a rotation by `theta`.

    A crossing happens each time the phase passes `s = 0` (bulk to layer, mod `T`) or
    `s = eps*pi` (layer to bulk). Crossings are counted at times in `(phase_tol,
    theta + phase_tol]`: a point that starts on the boundary (`s = 0` or `s = eps*pi`, or a
    rounding error from it) has not crossed at `t = 0`. Used to check the event-located
    integrators; `crossing_range` gives the counts a tolerance allows.

    **Returns:** integer array of shape `(...)`.
    """
    o = orbit(points, axis, eps)
    model.check_theta(theta)
    return _count_crossings(o, eps, _as_f64(theta), phase_tol)


def _count_crossings(o, eps, theta, phase_tol):
    t_layer = eps * _PI

    def count(mark):
        # number of k >= 0 with s + tol < mark + k*T <= s + theta + tol (passing the mark)
        # the first passage after s + tol: mark + k T with k = floor((s + tol - mark)/T) + 1
        first = mark + (jnp.floor((o.s + phase_tol - mark) / o.period) + 1.0) * o.period
        return jnp.where(
            first <= o.s + theta + phase_tol,
            jnp.floor((o.s + theta + phase_tol - first) / o.period) + 1, 0.0
        )

    # a pole (L = 0: the cross-section is a point) is a fixed point and crosses nothing
    return jnp.where(o.L > 0, count(0.0) + count(t_layer), 0.0).astype(jnp.int64)


def crossing_range(points, axis: str, eps, theta, phase_tol=1e-9):
    """The fewest and most crossings in `(0, theta]` that a phase error of at most
    `phase_tol` allows: `(lo, hi)`, integer arrays of shape `(...)`.

    A point within `phase_tol` of the boundary at the start or at the end of the rotation
    may or may not be counted as crossing there; an integrator's count is right if it lies
    in `[lo, hi]`.
    """
    o = orbit(points, axis, eps)
    model.check_theta(theta)
    theta = _as_f64(theta)
    lo = _count_crossings(o, eps, jnp.maximum(theta - 2.0 * phase_tol, 0.0), phase_tol)
    hi = _count_crossings(o, eps, theta + 2.0 * phase_tol, -phase_tol)
    return lo, hi
