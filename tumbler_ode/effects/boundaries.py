"""The diffusion operator's reflected steps: into one rotation's flowing layer, into the half ball.

`S` of the splitting (`docs/MODEL.md`, "Fickian diffusion") moves a tracer by a Gaussian
step mirrored back into the region where `D` acts, *with a Metropolis acceptance* that makes
the step reversible with respect to the uniform density, exactly, whatever the step and the
curvature of the boundaries:

- proposal: `x + sigma xi` mirrored into the region by a fixed piecewise-isometric (or
  volume-preserving) fold `F`;
- proposal density `q(x -> x') = sum over the preimages z of x' under F of g(z - x)` (`g`
  the Gaussian; the folds have unit Jacobian);
- accept with probability `min(1, q(x' -> x) / q(x -> x'))`, otherwise stay.

Detailed balance with respect to the uniform density then holds for every step size, so the
uniform state is stationary; as the step goes to 0 a reversible walk with uniform invariant
measure and isotropic interior steps is reflected Brownian motion with the *normal*
(Neumann) boundary condition, the Fickian flux condition. A plain vertical fold without
the acceptance is not: at the tilted interface `y = -delta(u, w)` it is an oblique
reflection (along `y`), which pumps tracers towards the thin rim of the layer.

- `layer_step(u, y, w, xi, unif, sigma, eps)`: the flowing layer `-delta(u, w) < y <= 0` of
  one rotation (plane coordinates). Fold: `(u, w)` mirrored into the unit disk by the
  area-preserving `rho^2 -> 2 - rho^2` (proposals with `rho^2 > 2` are refused), then `y`
  folded into `[-delta, 0]` by the mirrors at the free surface and at the interface (the
  images `+-y + 2 k delta`); the image sums in closed form (direct sum, or its Poisson dual
  for a layer thinner than the step).
- `half_ball_step(x, y, z, xi, unif, sigma)`: the half ball. Fold: `y -> -|y|`, then the
  volume-preserving `r^3 -> 2 - r^3` in the sphere (proposals with `r^3 > 2` refused).

Functions of JAX arrays of one shape (batched elementwise), no input checks: the kernels
of `effects.splitting` and of the Fickian `effects.diffusion` SDE.
"""

from __future__ import annotations

import jax
import jax.numpy as jnp

from tumbler_ode.core import fastmath, model

__all__ = ["reflect_half_ball", "fold_into_layer_plane", "layer_step", "half_ball_step",
           "stored"]

_SQRT_2PI = 2.5066282746310002


def stored(one, *arrays):
    """The arrays computed once and stored, on XLA:CPU (elsewhere unchanged): XLA:CPU fuses
    elementwise code into single-output loops and recomputes every value a loop reads, so
    a value read by several outputs of a step (the proposal, the acceptance) would be
    computed again in each; a division by `one` (a traced 1.0: `x / 1.0 == x` exactly)
    makes it a loop of its own (the device of `core.exact`). Measured in the splitting's
    loop: 30x less time per step."""
    if jax.default_backend() != "cpu":
        return arrays
    return tuple(a / one for a in arrays)


def reflect_half_ball(x, y, z):
    """Mirror into the half ball: `y -> -|y|`, then `r -> 2 - r` along the radius (clamped
    at 0). **Returns:** `(x, y, z, reflected)`. (Puts back points a rounding error outside.)"""
    up = y > 0
    y = -jnp.abs(y)
    r = jnp.sqrt(x * x + y * y + z * z)
    out = r > 1.0
    s = jnp.where(out, jnp.maximum(2.0 - r, 0.0) / jnp.where(out, r, 1.0), 1.0)
    return x * s, y * s, z * s, up | out


def _disk_mirror(u, w):
    """`rho^2 -> 2 - rho^2` (area preserving) for `rho^2 > 1`; identity inside."""
    r2 = u * u + w * w
    out = r2 > 1.0
    sc = jnp.sqrt(jnp.where(out, jnp.maximum(2.0 - r2, 0.0) / jnp.where(out, r2, 1.0), 1.0))
    return u * sc, w * sc


def _fold_y(y, d):
    """Fold `y` into `[-d, 0]` (mirrors at 0 and `-d`, period `2 d`)."""
    t = -y / jnp.where(d > 0, d, 1.0)
    tm = t - 2.0 * jnp.floor(0.5 * t)
    tf = jnp.where(tm > 1.0, 2.0 - tm, tm)
    return jnp.where(d > 0, -tf * d, 0.0)


def fold_into_layer_plane(u, y, w, eps):
    """The fold of `layer_step` without the acceptance: `(u, w)` into the disk, `y` into
    `[-delta, 0]`. **Returns:** `(u, y, w, moved)`."""
    r2 = u * u + w * w
    u1, w1 = _disk_mirror(u, w)
    d = model.delta_plane(u1, w1, eps)
    inside = (r2 <= 1.0) & (y <= 0.0) & (y > -d)
    y1 = jnp.where(inside, y, _fold_y(y, d))
    return u1, y1, w1, ~inside


def _images_1d(c, d, s):
    """`sum_k exp(-(c + 2 k d)^2 / (2 s^2))` over all integers `k` (unnormalised Gaussians):
    the direct sum for `s < 0.4 d` (`|k| <= 3`: the next term is below `exp(-110)`),
    otherwise its Poisson dual `s sqrt(2 pi)/(2 d) (1 + 2 sum_m exp(-(pi m s/d)^2/2)
    cos(pi m c/d))` (`m <= 6`: the next term is below `exp(-38)`)."""
    dd = jnp.maximum(d, 1e-300)
    inv2s2 = 0.5 / (s * s)
    direct = sum(jnp.exp(-((c + 2.0 * k * dd) ** 2) * inv2s2) for k in range(-3, 4))
    q = s / dd
    # cos(m a) by the Chebyshev recursion from one (vectorised) cosine
    c1 = fastmath.cos(jnp.pi * c / dd)
    cm, cm1 = c1, jnp.ones_like(c1)
    dual = 1.0
    for m in range(1, 7):
        dual = dual + 2.0 * jnp.exp(-0.5 * (jnp.pi * m * q) ** 2) * cm
        cm, cm1 = 2.0 * c1 * cm - cm1, cm
    dual = dual * (s * _SQRT_2PI * 0.5 / dd)
    return jnp.where(q < 0.4, direct, dual)


def _q_layer(uh, wh, y, u1, w1, y1, d1, s):
    """Proposal density (up to the common normalisation) of the layer fold from
    `(uh, y, wh)` to `(u1, y1, w1)` (in the layer, depth `d1` there)."""
    inv2s2 = 0.5 / (s * s)
    mu, mw = _disk_mirror_out(u1, w1)
    qh = (jnp.exp(-((u1 - uh) ** 2 + (w1 - wh) ** 2) * inv2s2)
          + jnp.exp(-((mu - uh) ** 2 + (mw - wh) ** 2) * inv2s2))
    qv = _images_1d(y1 - y, d1, s) + _images_1d(-y1 - y, d1, s)
    return qh * qv


def _disk_mirror_out(u, w):
    """The preimage outside the disk of a point inside: `rho^2 -> 2 - rho^2`."""
    r2 = u * u + w * w
    sc = jnp.sqrt(jnp.maximum(2.0 - r2, 0.0) / jnp.where(r2 > 0, r2, 1.0))
    return u * sc, w * sc


def layer_step(u, y, w, xi, unif, sigma, eps):
    """One reflected Gaussian step of standard deviation `sigma` (per coordinate) inside the
    flowing layer of depth parameter `eps`, with the Metropolis acceptance (module
    docstring). `xi`: three standard normals `(..., 3)`; `unif`: a uniform in `(0, 1)`.

    **Returns:** `(u, y, w, accepted)`; a refused step leaves the point where it was.
    """
    one = jax.lax.stop_gradient(eps / eps)
    pu, pw, py = u + sigma * xi[..., 0], w + sigma * xi[..., 2], y + sigma * xi[..., 1]
    ok = pu * pu + pw * pw <= 2.0
    u1, w1 = _disk_mirror(pu, pw)
    d1 = model.delta_plane(u1, w1, eps)
    y1 = _fold_y(py, d1)
    u1, w1, y1, d1 = stored(one, u1, w1, y1, d1)
    d0 = model.delta_plane(u, w, eps)
    fwd = _q_layer(u, w, y, u1, w1, y1, d1, sigma)
    bwd = _q_layer(u1, w1, y1, u, w, y, d0, sigma)
    (acc,) = stored(one, jnp.where(ok & (d1 > 0) & (y1 > -d1) & (unif * fwd < bwd), 1.0, 0.0))
    ok = acc > 0.5
    return jnp.where(ok, u1, u), jnp.where(ok, y1, y), jnp.where(ok, w1, w), ok


def _ball_images(x, y, z):
    """The four preimages of a point of the half ball under the fold of `half_ball_step`:
    itself, its mirror in `y = 0`, their mirrors `r^3 -> 2 - r^3` in the sphere."""
    r2 = x * x + y * y + z * z
    r3 = r2 * jnp.sqrt(r2)
    sc = jnp.cbrt(jnp.maximum(2.0 - r3, 0.0) / jnp.where(r3 > 0, r3, 1.0))
    return ((x, y, z), (x, -y, z), (x * sc, y * sc, z * sc), (x * sc, -y * sc, z * sc))


def _q_ball(x0, y0, z0, x1, y1, z1, s):
    inv2s2 = 0.5 / (s * s)
    return sum(jnp.exp(-((a - x0) ** 2 + (b - y0) ** 2 + (c - z0) ** 2) * inv2s2)
               for a, b, c in _ball_images(x1, y1, z1))


def half_ball_step(x, y, z, xi, unif, sigma):
    """One reflected Gaussian step in the half ball (free surface and wall) with the
    Metropolis acceptance. **Returns:** `(x, y, z, accepted)`."""
    px, py, pz = x + sigma * xi[..., 0], y + sigma * xi[..., 1], z + sigma * xi[..., 2]
    py = -jnp.abs(py)
    r2 = px * px + py * py + pz * pz
    r3 = r2 * jnp.sqrt(r2)
    ok = r3 <= 2.0
    out = r3 > 1.0
    sc = jnp.where(out, jnp.cbrt(jnp.maximum(2.0 - r3, 0.0) / jnp.where(out, r3, 1.0)), 1.0)
    sg = jnp.asarray(sigma)
    one = jax.lax.stop_gradient(jnp.where(sg > 0, sg / jnp.where(sg > 0, sg, 1.0), 1.0))
    x1, y1, z1 = stored(one, px * sc, py * sc, pz * sc)
    fwd = _q_ball(x, y, z, x1, y1, z1, sigma)
    bwd = _q_ball(x1, y1, z1, x, y, z, sigma)
    (acc,) = stored(one, jnp.where(ok & (unif * fwd < bwd), 1.0, 0.0))
    ok = acc > 0.5
    return jnp.where(ok, x1, x), jnp.where(ok, y1, y), jnp.where(ok, z1, z), ok
