"""Solid-body rotation: the flow with no flowing layer (every point turns with the drum).

The exact answer is a rotation matrix (`rotate`, `period_map`); `rotate_diffrax` and
`rotate_scipy` integrate the bulk field `model.velocity_plane(..., layer=False)` everywhere
with diffrax or scipy, as a check of the integrators on a smooth field with a known answer.
A scene with `flowing_layer = false` uses these (through `methods.Rigid`).
"""

from __future__ import annotations

import functools

import jax
import numpy as np

from tumbler_ode.core import model
from tumbler_ode.core.protocol import Protocol

__all__ = ["rotate", "period_map", "rotate_diffrax", "rotate_scipy"]


def rotate(points, axis: str, theta):
    """Solid-body rotation about `axis` by `theta` (clockwise, as the model's bulk):
    the exact answer of the flow with no flowing layer.

    About z: `x' = x cos(theta) + y sin(theta)`, `y' = -x sin(theta) + y cos(theta)`;
    about x the same with x and z exchanged. Any point of the ball (also `y > 0`).

    **Returns:** NumPy float64 array, same shape as `points`.
    """
    model.check_axis(axis)
    p = np.asarray(points, dtype=np.float64)
    u, y, w = model.to_plane(p, axis)
    c, s = np.cos(theta), np.sin(theta)
    return np.asarray(model.from_plane(u * c + y * s, -u * s + y * c, w, axis))


def period_map(points, protocol: Protocol, periods: int = 1, rotation=None):
    """`periods` periods of solid-body rotations (about z by `theta_z` and about x by
    `theta_x`, in the protocol's order; its layer depths are not used).

    `rotation(points, axis, theta) -> points`: how one rotation is done (default `rotate`,
    the rotation matrices; `rotate_diffrax` or `rotate_scipy` with their options bound, to
    integrate the bulk field). **Returns:** NumPy array, same shape.
    """
    model.check_periods(periods)
    rotation = rotate if rotation is None else rotation
    p = np.asarray(points, dtype=np.float64)
    for _ in range(int(periods)):
        for axis, _eps, th in protocol.steps():
            p = rotation(p, axis, th)
    return p


def _bulk_field(t, s, w):
    u, y = s
    du, dy, _ = model.velocity_plane(u, y, w, 0.5, layer=False)  # eps unused in the bulk
    return du, dy


@functools.partial(jax.jit, static_argnames=("solver", "adaptive"))
def _rigid_diffrax_jit(u, y, w, theta, rtol, atol, dt, solver, adaptive):
    # lazy: diffrax is heavy to import and only this path integrates
    import diffrax

    cls = getattr(diffrax, solver.capitalize())
    ctrl = diffrax.PIDController(rtol=rtol, atol=atol) if adaptive else diffrax.ConstantStepSize()

    def one(u0, y0, w0):
        sol = diffrax.diffeqsolve(
            diffrax.ODETerm(_bulk_field), cls(), 0.0, theta, None if adaptive else dt,
            (u0, y0), args=w0, stepsize_controller=ctrl, max_steps=100_000,
            saveat=diffrax.SaveAt(t1=True))
        return sol.ys[0][-1], sol.ys[1][-1], sol.result == diffrax.RESULTS.successful

    return jax.vmap(one)(u, y, w)


def _plane(points, axis):
    model.check_axis(axis)
    p = np.asarray(points, dtype=np.float64)
    return p.shape, model.to_plane(p.reshape(-1, 3), axis)


def rotate_diffrax(points, axis: str, theta, *, solver: str | None = None, rtol=1e-13,
                   atol=1e-15, dt=None):
    """Integrate the bulk field `model.velocity_plane(..., layer=False)` everywhere (no
    flowing layer) through a rotation about `axis` by `theta` with diffrax (solver default
    `"dopri8"`, one adaptive solve per point, vmapped; `dt` for a fixed step).

    **Returns:** NumPy float64 array, same shape. **Raises:** `RuntimeError` if a solve fails.
    """
    # lazy: JAX is heavy; --help and the CLI's start-up must not import it
    import jax.numpy as jnp

    shape, (u, y, w) = _plane(points, axis)
    f = jnp.float64
    solver = solver or "dopri8"
    u1, y1, ok = _rigid_diffrax_jit(
        jnp.asarray(u), jnp.asarray(y), jnp.asarray(w), f(theta), f(rtol), f(atol),
        f(1.0 if dt is None else dt), solver=solver, adaptive=dt is None)
    if not np.all(np.asarray(ok)):
        raise RuntimeError(f"diffrax {solver}: solid-body rotation failed for "
                           f"{int(np.sum(~np.asarray(ok)))} points")
    return np.asarray(model.from_plane(np.asarray(u1), np.asarray(y1), w, axis)).reshape(shape)


def rotate_scipy(points, axis: str, theta, *, method: str | None = None, rtol=1e-13,
                 atol=1e-15):
    """`rotate_diffrax` with scipy `solve_ivp` (method default `"DOP853"`, all points as one
    vectorised system). **Returns:** NumPy float64 array, same shape."""
    # lazy: scipy is heavy to import, and only this path needs it
    from scipy.integrate import solve_ivp

    shape, (u, y, w) = _plane(points, axis)
    n = len(u)
    method = method or "DOP853"

    def rhs(t, s):
        du, dy, _ = model.velocity_plane(s[:n], s[n:], w, 0.5, layer=False)
        return np.concatenate([du, dy])

    sol = solve_ivp(rhs, (0.0, float(theta)), np.concatenate([u, y]), method=method,
                    rtol=rtol, atol=atol)
    if not sol.success:
        raise RuntimeError(f"scipy {method}: solid-body rotation failed: {sol.message}")
    u1, y1 = sol.y[:n, -1], sol.y[n:, -1]
    return np.asarray(model.from_plane(u1, y1, w, axis)).reshape(shape)
