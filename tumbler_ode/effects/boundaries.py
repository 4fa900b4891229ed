"""Reflections of a diffusive step: into the half ball, and into one rotation's flowing layer.

Both are the "mirror" half of a reflected Gaussian step (`docs/MODEL.md`, "Fickian
diffusion"): a Gaussian step `x + sigma xi` that leaves the region is folded back into it by
a volume-preserving map that keeps the distance to a flat boundary. For a flat boundary the
kernel "Gaussian, then mirror" is the reflected heat kernel (the method of images), which is
symmetric, so the uniform density is stationary; for the curved boundaries of the tumbler it
is so up to the curvature times the step (the tests measure it).

- `reflect_half_ball(x, y, z)`: the free surface `y = 0` (`y -> -|y|`), then the sphere
  (`r -> 2 - r` along the radius). For `where="everywhere"`.
- `fold_into_layer_plane(u, y, w, eps)`: the flowing layer of one rotation,
  `-delta(u, w) < y <= 0` (plane coordinates): the axial-radial position
  `(u, w)` is mirrored into the unit disk with the area-preserving `rho^2 -> 2 - rho^2`, then
  the column `y` is folded into `[-delta, 0]` (mirrors at the free surface and at the
  interface `y = -delta`, repeated: the images of a slab). The vertical mirror
  `y -> -2 delta - y` at the interface keeps the perpendicular distance to the tangent plane
  (for a plane of any tilt), so it is exact for a flat interface of any slope. With `D = 0`
  in the bulk this is the reflecting flux condition `D n.grad c = 0` on the layer side.

Functions of JAX arrays of one shape, elementwise (no checks: library internals of the
diffusion methods; public so that both methods share one rule).
"""

from __future__ import annotations

import jax.numpy as jnp

from tumbler_ode.core import model

__all__ = ["reflect_half_ball", "fold_into_layer_plane"]


def reflect_half_ball(x, y, z):
    """Mirror into the half ball: `y -> -|y|`, then `r -> 2 - r` along the radius (clamped
    at 0). **Returns:** `(x, y, z, reflected)`."""
    up = y > 0
    y = -jnp.abs(y)
    r = jnp.sqrt(x * x + y * y + z * z)
    out = r > 1.0
    s = jnp.where(out, jnp.maximum(2.0 - r, 0.0) / jnp.where(out, r, 1.0), 1.0)
    return x * s, y * s, z * s, up | out


def fold_into_layer_plane(u, y, w, eps):
    """Fold a point into the flowing layer `-delta(u, w) < y <= 0` of one rotation (plane
    coordinates; see the module docstring). **Returns:** `(u, y, w, reflected)`."""
    rho2 = u * u + w * w
    out = rho2 > 1.0
    # area-preserving mirror in the rim circle: rho^2 -> 2 - rho^2 (clamped at 0)
    sc = jnp.sqrt(jnp.where(out, jnp.maximum(2.0 - rho2, 0.0) / jnp.where(out, rho2, 1.0),
                            1.0))
    u, w = u * sc, w * sc
    d = model.delta_plane(u, w, eps)
    # t = -y/delta in [0, 1] inside; fold with period 2 (mirrors at t = 0 and t = 1)
    t = -y / jnp.where(d > 0, d, 1.0)
    tm = t - 2.0 * jnp.floor(0.5 * t)
    tf = jnp.where(tm > 1.0, 2.0 - tm, tm)
    inside = (t >= 0.0) & (t < 1.0)
    y1 = jnp.where(d > 0, jnp.where(inside, y, -tf * d), 0.0)
    return u, y1, w, out | ~inside
