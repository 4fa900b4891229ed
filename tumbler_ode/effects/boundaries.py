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
           "stored", "skew_probability", "skew_normal_sample", "skew_normal_density",
           "skew_step", "slab_step"]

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


def _fold(px, py, pz):
    """The reflections of a proposed step back into the half ball: the free surface
    (`y -> -|y|`) and the wall, radially with `r^3 -> 2 - r^3` (the fold that keeps the
    uniform density). **Returns:** `(y, scale, ok)`: the reflected `y`, the radial factor of
    all three coordinates and whether the step folds once (`r^3 <= 2`)."""
    py = -jnp.abs(py)
    r2 = px * px + py * py + pz * pz
    r3 = r2 * jnp.sqrt(r2)
    ok = r3 <= 2.0
    out = r3 > 1.0
    sc = jnp.where(out, jnp.cbrt(jnp.maximum(2.0 - r3, 0.0) / jnp.where(out, r3, 1.0)), 1.0)
    return py, sc, ok


def half_ball_step(x, y, z, xi, unif, sigma):
    """One reflected Gaussian step in the half ball (free surface and wall) with the
    Metropolis acceptance. **Returns:** `(x, y, z, accepted)`."""
    px, py, pz = x + sigma * xi[..., 0], y + sigma * xi[..., 1], z + sigma * xi[..., 2]
    py, sc, ok = _fold(px, py, pz)
    sg = jnp.asarray(sigma)
    one = jax.lax.stop_gradient(jnp.where(sg > 0, sg / jnp.where(sg > 0, sg, 1.0), 1.0))
    x1, y1, z1 = stored(one, px * sc, py * sc, pz * sc)
    fwd = _q_ball(x, y, z, x1, y1, z1, sigma)
    bwd = _q_ball(x1, y1, z1, x, y, z, sigma)
    (acc,) = stored(one, jnp.where(ok & (unif * fwd < bwd), 1.0, 0.0))
    ok = acc > 0.5
    return jnp.where(ok, x1, x), jnp.where(ok, y1, y), jnp.where(ok, z1, z), ok


# --------------------------------------------------------------------------------------
# The interface rule for 0 < D_B != D_L: skew Brownian motion in the normal direction
# --------------------------------------------------------------------------------------


def skew_probability(sigma_i, sigma_j):
    """`p_j = sqrt(D_j) / (sqrt(D_i) + sqrt(D_j))`, the probability that an excursion from
    the interface goes to side `j` (`sigma = sqrt(2 D h)`, so `sigma_j / (sigma_i +
    sigma_j)`); `docs/MODEL.md`, "The interface rule when `0 < D_B != D_L`"."""
    return sigma_j / (sigma_i + sigma_j)


def skew_normal_sample(d, xi_n, v, sigma_i, sigma_j):
    """One exact step of the 1-D two-region (skew) diffusion normal to a flat interface,
    from distance `d >= 0` on side `i`: `b = d + sigma_i xi_n`; the path touched the
    interface if `b <= 0`, or else with the Brownian-bridge probability
    `exp(-2 d b / sigma_i^2)`; a path that touched ends on side `j` with probability `p_j`
    (one uniform `v`: switch iff `v < P(touch) p_j`), at distance `|b| sigma_j / sigma_i`,
    otherwise on side `i` at `|b|`. **Returns:** `(distance, switched)`."""
    b = d + sigma_i * xi_n
    pos = b > 0.0
    touch = jnp.where(pos, jnp.exp(-2.0 * d * jnp.where(pos, b, 0.0) / (sigma_i * sigma_i)),
                      1.0)
    sw = v < touch * skew_probability(sigma_i, sigma_j)
    r = jnp.abs(b)
    return jnp.where(sw, r * (sigma_j / sigma_i), r), sw


def skew_normal_density(d, r, same, sigma_i, sigma_j):
    """Density (times `sqrt(2 pi) sigma_i`, a factor common to every end point of a start)
    of `skew_normal_sample` from distance `d` on side `i` at distance `r` on the same side
    (`same`): `g(r - d) + (2 p_i - 1) g(r + d)`; or on side `j`:
    `2 p_j (sigma_i / sigma_j) g(r sigma_i / sigma_j + d)` (`g` the `N(0, sigma_i^2)`
    density). With these the kernel is symmetric for the uniform density."""
    inv = 0.5 / (sigma_i * sigma_i)
    p_j = skew_probability(sigma_i, sigma_j)
    same_side = jnp.exp(-((r - d) ** 2) * inv) + (1.0 - 2.0 * p_j) * jnp.exp(-((r + d) ** 2)
                                                                             * inv)
    k = sigma_i / sigma_j
    other = 2.0 * p_j * k * jnp.exp(-((r * k + d) ** 2) * inv)
    return jnp.where(same, same_side, other)


def _interface_frame(u, w, eps):
    """The foot `(u, -delta, w)` of the column of `(u, w)` on the interface and the unit
    normal there pointing into the layer: the interface is the ellipsoid
    `u^2 + w^2 + (y / eps)^2 = 1`, normal `~ (-u, delta / eps^2, -w)`."""
    d = model.delta_plane(u, w, eps)
    ny = d / (eps * eps)
    nn = jnp.sqrt(u * u + w * w + ny * ny)
    return d, -u / nn, ny / nn, -w / nn


def _skew_kernel(u, y, w, pu, py, pw, sL, sB, sX, eps):
    """Density (up to the start's normalisation) of the skew proposal from `(u, y, w)` at
    `(pu, py, pw)` (anywhere in space, before the fold): the normal part
    `skew_normal_density` relative to the tangent plane of the start's column, the
    tangential part an isotropic Gaussian of standard deviation `sigma_i` (no switch) or
    `sX` (switch), over the start's normalisation `sqrt(2 pi) sigma_i`."""
    d0, nu, ny, nw = _interface_frame(u, w, eps)
    lay = y > -d0
    s_i = jnp.where(lay, sL, sB)
    s_j = jnp.where(lay, sB, sL)
    s0 = (y + d0) * ny
    sp = (pu - u) * nu + (py + d0) * ny + (pw - w) * nw
    same = (sp > 0.0) == lay
    dn = sp - s0
    t2 = (pu - u) ** 2 + (py - y) ** 2 + (pw - w) ** 2 - dn * dn
    st = jnp.where(same, s_i, sX)
    tang = jnp.exp(-jnp.maximum(t2, 0.0) * (0.5 / (st * st))) / (st * st)
    return skew_normal_density(jnp.abs(s0), jnp.abs(sp), same, s_i, s_j) * tang / s_i


def skew_step(u, y, w, xi, unif, v, sigma_L, sigma_B, eps):
    """One step of the two-region diffusion (`D_L` in the flowing layer, `0 < D_B` in the
    bulk; `sigma = sqrt(2 D h)`) in the half ball, with the Metropolis acceptance (exactly
    reversible for the uniform density). Proposal: the skew rule (`skew_normal_sample`) in
    the normal direction of the interface's tangent plane at the start's column, an
    isotropic tangential step of `sigma_i` (or `sqrt((sigma_L^2 + sigma_B^2)/2)` for a step
    that switches sides), then the fold of `half_ball_step` (free surface, wall).
    `xi`: three standard normals `(..., 3)`; `unif`, `v`: uniforms in `(0, 1)` (the
    acceptance and the switch). **Returns:** `(u, y, w, accepted)`."""
    one = jax.lax.stop_gradient(eps / eps)
    sX = jnp.sqrt(0.5 * (sigma_L * sigma_L + sigma_B * sigma_B))
    d0, nu, ny, nw = _interface_frame(u, w, eps)
    lay = y > -d0
    s_i = jnp.where(lay, sigma_L, sigma_B)
    s_j = jnp.where(lay, sigma_B, sigma_L)
    s0 = (y + d0) * ny
    xn = xi[..., 0] * nu + xi[..., 1] * ny + xi[..., 2] * nw
    r, sw = skew_normal_sample(jnp.abs(s0), jnp.where(lay, xn, -xn), v, s_i, s_j)
    s1 = jnp.where(lay != sw, r, -r)
    st = jnp.where(sw, sX, s_i)
    # the start's tangential offset from the foot plus the tangential part of the step
    tu, ty, tw = (xi[..., 0] - xn * nu) * st, (xi[..., 1] - xn * ny) * st, \
        (xi[..., 2] - xn * nw) * st
    pu = u - s0 * nu + s1 * nu + tu
    py = y - s0 * ny + s1 * ny + ty
    pw = w - s0 * nw + s1 * nw + tw
    py, sc, ok = _fold(pu, py, pw)
    u1, y1, w1 = stored(one, pu * sc, py * sc, pw * sc)
    fwd = sum(_skew_kernel(u, y, w, a, b, c, sigma_L, sigma_B, sX, eps)
              for a, b, c in _ball_images(u1, y1, w1))
    bwd = sum(_skew_kernel(u1, y1, w1, a, b, c, sigma_L, sigma_B, sX, eps)
              for a, b, c in _ball_images(u, y, w))
    (acc,) = stored(one, jnp.where(ok & (unif * fwd < bwd), 1.0, 0.0))
    ok = acc > 0.5
    return jnp.where(ok, u1, u), jnp.where(ok, y1, y), jnp.where(ok, w1, w), ok


def _slab_kernel(x, z, sL, sB):
    lay = x > 0.0
    s_i = jnp.where(lay, sL, sB)
    s_j = jnp.where(lay, sB, sL)
    return skew_normal_density(jnp.abs(x), jnp.abs(z), (z > 0.0) == lay, s_i, s_j) / s_i


def slab_step(x, xi, unif, v, sigma_L, sigma_B, a, b):
    """The interface rule alone, in 1-D: one step in the slab `[-b, a]` with the interface
    at 0 (`D_L` on `x > 0`, `D_B` on `x <= 0`), reflecting ends: `skew_normal_sample`,
    then the mirrors at `a` and `-b` (a proposal still outside is refused), with the
    Metropolis acceptance (the three preimages of the mirrors). The checks of the rule
    (`tests/test_diffusion_skew.py`). **Returns:** `(x, accepted)`."""
    lay = x > 0.0
    s_i = jnp.where(lay, sigma_L, sigma_B)
    s_j = jnp.where(lay, sigma_B, sigma_L)
    r, sw = skew_normal_sample(jnp.abs(x), xi, v, s_i, s_j)
    z = jnp.where(lay != sw, r, -r)
    z = jnp.where(z > a, 2.0 * a - z, jnp.where(z < -b, -2.0 * b - z, z))
    ok = (z <= a) & (z >= -b)
    fwd = sum(_slab_kernel(x, p, sigma_L, sigma_B) for p in (z, 2.0 * a - z, -2.0 * b - z))
    bwd = sum(_slab_kernel(z, p, sigma_L, sigma_B) for p in (x, 2.0 * a - x, -2.0 * b - x))
    ok = ok & (unif * fwd < bwd)
    return jnp.where(ok, z, x), ok
