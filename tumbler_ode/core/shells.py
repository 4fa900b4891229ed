"""Invariant shells of the symmetric blinking tumbler, equal-area bins and tracer seeding.

With `eps_z == eps_x == eps` every particle stays on a shell labelled by `Rbar in (eps, 1)`
(see `docs/MODEL.md`, "Invariant shells and their caps"):

- the *bulk zone*: the sphere `|p| = Rbar` for `-Rbar <= y <= y_c`,
  `y_c = -eps*sqrt((1 - Rbar^2)/(1 - eps^2))`;
- the *layer cap*: `y = eps*(sqrt(h_max^2 - h^2) - sqrt(1 - h^2))`, `h^2 = x^2 + z^2 <= h_max^2`,
  `h_max^2 = (Rbar^2 - eps^2)/(1 - eps^2)`.

Binning conventions (MODEL.md): the bulk zone is cut into `N` longitude bins of
`phi = atan2(x, z)` in `[-pi, pi)` times `N` height bins of equal width in `y` over
`[-Rbar, y_c]`. A zone of a sphere between two heights has area `2*pi*Rbar*(y1 - y0)`, so
all `N^2` bins have the same area. Bin `k*N + j` is height bin `k` (0 at the bottom pole)
and longitude bin `j` (0 at `phi = -pi`).

Tracers: `M x M` per bin at the cell centres of an even `(phi, y)` grid (uniform in area);
gray where `x >= 0`. For even `N` the plane `x = 0` (`phi = 0, +-pi`) is a bin boundary, so
every bin is all gray or all black and the intensity of segregation starts at exactly 1.

Every function is written with `jax.numpy` and is traceable in `rbar` and `eps` (they may be
traced arguments of a caller's `jit`/`vmap`); `N` and `M` are Python integers (static).
The layer depth comes from `tumbler_ode.core.model`.
"""

from __future__ import annotations

import jax
import jax.numpy as jnp
import numpy as np

from tumbler_ode.core import exact, fastmath, model
from tumbler_ode.core.model import safe_sqrt

__all__ = [
    "y_c",
    "h_max",
    "cap_height",
    "bulk_area",
    "bin_area",
    "shell_label",
    "onto_shell",
    "shell_point",
    "shell_coords",
    "in_bulk_zone",
    "seed_tracers",
    "bin_index",
    "bin_index_components",
    "check_rbar",
    "check_shell_protocol",
    "shell_normal",
    "tangent_frame",
]


def check_rbar(rbar, eps, name: str = "rbar"):
    """Validate a shell label for a layer depth `eps`: `eps < rbar < 1` (concrete inputs)."""
    model.check_eps(eps)
    if not model.is_concrete(rbar) or not model.is_concrete(eps):
        return rbar
    r = np.asarray(rbar, dtype=np.float64)
    e = np.asarray(eps, dtype=np.float64)
    bad = ~(np.isfinite(r) & (r > e) & (r < 1.0))
    if bad.any():
        v = r[bad].ravel()[0] if r.ndim else r
        raise ValueError(
            f"{name} must lie in the open interval (eps, 1) = ({float(e.max())!r}, 1), "
            f"got {float(v)!r}"
        )
    return rbar


def check_shell_protocol(rbar, protocol, periods=None, min_periods: int = 0,
                         name: str = "rbar") -> float:
    """Validate a run on one shell: a symmetric `Protocol` of scalars (the shells are
    invariant only for equal layer depths), the shell label `rbar` in `(eps, 1)` and
    `periods` (skipped if `None`). Returns `eps`."""
    exact.check_protocol(None, protocol, periods, min_periods)
    eps = float(protocol.eps)  # ValueError for unequal depths
    model.check_scalar(rbar, name)
    check_rbar(rbar, eps, name)
    return eps


def y_c(rbar, eps):
    """Height of the top edge of the shell's bulk zone:
    `y_c = -eps*sqrt((1 - Rbar^2)/(1 - eps^2))`."""
    return -eps * safe_sqrt((1.0 - rbar * rbar) / (1.0 - eps * eps))


def h_max(rbar, eps):
    """Horizontal radius of the layer cap (and of the bulk zone's top circle):
    `h_max = sqrt((Rbar^2 - eps^2)/(1 - eps^2))`."""
    return safe_sqrt((rbar * rbar - eps * eps) / (1.0 - eps * eps))


def cap_height(h, rbar, eps):
    """Height `y` of the layer cap of shell `rbar` at horizontal radius `h = sqrt(x^2 + z^2)`:
    `y = eps*(sqrt(h_max^2 - h^2) - sqrt(1 - h^2))` (for `h <= h_max`)."""
    hm = h_max(rbar, eps)
    return eps * (safe_sqrt(hm * hm - h * h) - safe_sqrt(1.0 - h * h))


def bulk_area(rbar, eps):
    """Area of the bulk zone of shell `rbar`: `2*pi*Rbar*(Rbar + y_c)`."""
    return 2.0 * jnp.pi * rbar * (rbar + y_c(rbar, eps))


def bin_area(rbar, eps, N: int = 14):
    """Area of each of the `N^2` equal-area bins: `bulk_area / N^2`."""
    return bulk_area(rbar, eps) / (N * N)


def shell_label(points, eps):
    """Shell label `Rbar` of points, in the bulk zone or on the layer cap.

    In the bulk (`y <= -delta`) `Rbar = |p|`; in the flowing layer
    `Rbar^2 = eps^2 + (1 - eps^2)*h_max^2` with `h_max^2 = h^2 + ((y + delta)/eps)^2`,
    `h^2 = x^2 + z^2`, `delta = eps*sqrt(1 - h^2)` (`model.delta_plane`).

    **Arguments:**

    - `points`: array of shape `(..., 3)`.
    - `eps`: the layer depth of both rotations (symmetric case), in `(0, 1)`.

    **Returns:** array of shape `(...)`. The label is invariant under the symmetric
    blinking protocol.
    """
    p = jnp.asarray(points)
    x, y, z = p[..., 0], p[..., 1], p[..., 2]
    d = model.delta_plane(x, z, eps)
    layer = model.in_layer_plane(x, y, z, eps)
    c = (y + d) / eps
    hm2 = x * x + z * z + c * c
    r_cap = jnp.sqrt(eps * eps + (1.0 - eps * eps) * hm2)
    r_bulk = jnp.sqrt(x * x + y * y + z * z)
    return jnp.where(layer, r_cap, r_bulk)


def shell_normal(point, eps):
    """Unit normal of the invariant shell through `point` (shape `(3,)`): the normalised
    gradient of `shell_label` (the sphere's radial direction in the bulk zone, the cap's
    normal in the flowing layer). Traceable; batch with `jax.vmap`."""
    g = jax.grad(shell_label)(point, eps)
    return g / jnp.linalg.norm(g)


def tangent_frame(point, eps):
    """Orthonormal basis `(3, 2)` of the tangent plane of the shell through `point`.

    `e1` is the projection of `e_x` on the tangent plane (of `e_z` where the normal is
    within 37 deg of `+-e_x`, which happens only on the layer cap near its rim), `e2 = n x
    e1` with `n = shell_normal(point, eps)`. The projected axis keeps a length of at least
    0.6 everywhere on every shell, so the frame has no singular point (a frame built on a
    cross product with `e_y` would vanish at the bottom pole `(0, -Rbar, 0)`, a point of
    every bulk zone). Traceable; batch with `jax.vmap`.
    """
    n = shell_normal(point, eps)
    a = jnp.where(jnp.abs(n[0]) < 0.8, jnp.array([1.0, 0.0, 0.0]), jnp.array([0.0, 0.0, 1.0]))
    e1 = a - n * jnp.dot(n, a)
    e1 = e1 / jnp.linalg.norm(e1)
    e2 = jnp.cross(n, e1)
    return jnp.stack((e1, e2), axis=1)


def onto_shell(points, rbar, eps, steps: int = 3):
    """Points moved onto shell `rbar` (symmetric layer depth `eps`) along the gradient of
    `shell_label`: `steps` Newton steps `p <- p - (label(p) - rbar) g / |g|^2`,
    `g = grad label(p)`. In the bulk one step is the radial projection `rbar p / |p|`;
    on the layer cap the label is smooth but strongly curved (its `1/eps` scalings): a
    point `d = 1e-4` off the shell is within 1e-6 after one step, 2e-12 after two and
    round-off after three (`tests/test_shells.py`). For points a small distance off the
    shell (a tangent-line approximation, a perturbation), not for points far from it.
    Traceable (jit, vmap).

    **Returns:** array of the shape of `points`.
    """
    p = jnp.asarray(points, jnp.float64)
    flat = p.reshape(-1, 3)

    def one(q):
        for _ in range(int(steps)):
            lab, g = jax.value_and_grad(lambda a: shell_label(a, eps))(q)
            q = q - (lab - rbar) * g / jnp.dot(g, g)
        return q

    return jax.vmap(one)(flat).reshape(p.shape)


def shell_point(phi, y, rbar):
    """Bulk-zone point of shell `rbar` at longitude `phi = atan2(x, z)` and height `y`:
    `x = s*sin(phi)`, `z = s*cos(phi)`, `s = sqrt(Rbar^2 - y^2)`.

    **Returns:** array of shape `broadcast(phi, y, rbar).shape + (3,)`.
    """
    phi, y, rbar = jnp.broadcast_arrays(
        jnp.asarray(phi, jnp.float64), jnp.asarray(y, jnp.float64), jnp.asarray(rbar, jnp.float64)
    )
    s = safe_sqrt(rbar * rbar - y * y)
    return jnp.stack((s * jnp.sin(phi), y, s * jnp.cos(phi)), axis=-1)


def shell_coords(points):
    """`(phi, y)` of points: longitude `phi = atan2(x, z)` in `(-pi, pi]` and height `y`."""
    p = jnp.asarray(points)
    return jnp.arctan2(p[..., 0], p[..., 2]), p[..., 1]


def in_bulk_zone(points, rbar, eps):
    """`True` where points of shell `rbar` lie in its bulk zone, `y <= y_c(rbar, eps)`.

    For points on the shell this is the model's region test `y <= -delta` (bulk of both
    rotations in the symmetric case); written as the bin range of the height bins so that
    binning and the layer test can never disagree.
    """
    p = jnp.asarray(points)
    return p[..., 1] <= y_c(rbar, eps)


def _tracer_grid(rbar, eps, N: int, M: int):
    """Cell centres of the even `(N*M) x (N*M)` grid in `(phi, y)` over the bulk zone."""
    K = N * M
    i = (jnp.arange(K, dtype=jnp.float64) + 0.5) / K
    phi = -jnp.pi + 2.0 * jnp.pi * i
    y = -rbar + (y_c(rbar, eps) + rbar) * i
    yy, pp = jnp.meshgrid(y, phi, indexing="ij")
    return pp.ravel(), yy.ravel()


def seed_tracers(rbar, eps, N: int = 14, M: int = 10):
    """The paper's tracers on shell `rbar` and their colour.

    `M x M` tracers per bin at the cell centres of an even `(phi, y)` grid inside each of
    the `N x N` equal-area bins (uniform in area); gray where `x >= 0` (the quarter sphere
    of the paper's initial condition), black elsewhere.

    **Arguments:**

    - `rbar`: shell label in `(eps, 1)` (may be traced).
    - `eps`: layer depth in `(0, 1)` (may be traced).
    - `N`, `M`: bins per direction and tracers per bin and direction (Python ints).

    **Returns:** `(points, gray)`: float64 array of shape `(N^2 M^2, 3)` and a boolean
    array of shape `(N^2 M^2,)`. Tracers are ordered height-major (`y` slowest).
    """
    check_rbar(rbar, eps)
    phi, y = _tracer_grid(rbar, eps, N, M)
    pts = shell_point(phi, y, rbar)
    return pts, pts[:, 0] >= 0.0


def bin_index_components(x, y, z, rbar, eps, N: int = 14):
    """`bin_index` on separate coordinate arrays (the structure-of-arrays fast path).

    The longitude comes from `fastmath.atan2` (within an ulp or two of the correctly rounded
    value, like the exact map's own transcendentals): XLA's `arctan2` cost a quarter of the
    study's time per period (measured by `validation/bench_study.py`)."""
    return bin_index_below(x, y, z, rbar, y_c(rbar, eps), N)


def bin_index_below(x, y, z, rbar, yc, N: int = 14):
    """`bin_index_components` with the bulk zone's top `yc = y_c(rbar, eps)` given (the
    study kernel computes it once per tracer, not once per period)."""
    phi = fastmath.atan2(x, z)
    j = jnp.floor((phi + jnp.pi) * (N / (2.0 * jnp.pi))).astype(jnp.int32)
    j = jnp.where(j >= N, j - N, jnp.maximum(j, 0))
    k = jnp.floor((y + rbar) / (yc + rbar) * N).astype(jnp.int32)
    k = jnp.clip(k, 0, N - 1)
    return jnp.where(y <= yc, k * N + j, -1)


def bin_index(points, rbar, eps, N: int = 14):
    """Bin of each point of shell `rbar`: `k*N + j` (height bin `k`, longitude bin `j`), or
    `-1` for points in the flowing layer (above `y_c`: not in the bulk zone).

    Longitude `phi = atan2(x, z)` is taken in `[-pi, pi)` (`phi = pi` belongs to bin 0);
    heights below `-Rbar` (rounding) go to the bottom bin.

    **Returns:** int array of shape `(...)`.
    """
    p = jnp.asarray(points)
    return bin_index_components(p[..., 0], p[..., 1], p[..., 2], rbar, eps, N)


def spread_points(rbar, eps, n: int = 16):
    """`n` points spread evenly in area over the bulk zone of shell `rbar` (a Fibonacci
    spiral: equal steps in height, golden-angle steps in longitude), as a NumPy array."""
    check_rbar(rbar, eps)
    k = np.arange(n) + 0.5
    yc = float(y_c(rbar, eps))
    y = -rbar + (yc + rbar) * k / n
    phi = np.mod(k * np.pi * (3.0 - np.sqrt(5.0)) + np.pi, 2 * np.pi) - np.pi
    return np.asarray(shell_point(phi, y, rbar))
