"""The zero-thickness-layer limit: cutting and shuffling of the hemispherical shell (exact).

**Derivation from the exact map.** In a cross-section `w = const` (plane coordinates
`(u, y)`, `L^2 = 1 - w^2`; `docs/MODEL.md`, "The closed-form solution of one rotation") an
orbit is a bulk circle of radius `rho` in `eps L <= rho <= L` joined to a layer streamline;
the layer passage takes the time `eps*pi`, the bulk arc `pi - 2 beta` with
`sin(beta) = delta(r)/rho = O(eps)`, so the orbit period `T = eps*pi + pi - 2 beta -> pi`.
As `eps -> 0` the layer shrinks to the free surface, the exit point `(r, -delta(r))` and the
entry point `(-r, -delta(r))` tend to the ends `(+rho, 0)` and `(-rho, 0)` of the circle's
diameter, and the layer passage becomes instantaneous. So every point of the lower half
circle of radius `rho = sqrt(u^2 + y^2)` turns clockwise with unit angular speed, and when
it reaches the free surface at `(-rho, 0)` it reappears at once at `(+rho, 0)`: with the
phase `s = -atan2(-|y|, u)` in `[0, pi]` (0 at `(rho, 0)`),

    s' = (s + theta) mod pi,     (u', y') = (rho cos s', -rho sin s').

In 3-D the circle of radius `rho` in the plane `w` lies on the sphere `|p| = R`,
`R^2 = rho^2 + w^2`: the map is the rigid rotation by `theta` about the axis for the part of
the lower hemisphere that stays below `y = 0`, and the rotation by `theta - pi` (a rotation
by `theta` followed by the half turn `(u, y) -> (-u, -y)`, which takes the upper hemisphere
to the lower) for the part that would cross it: a **piecewise isometry** (PWI) of each
hemispherical shell `|p| = R, y <= 0` (`R` is invariant, for every pair of angles and both
axes). This is the cut-and-shuffle map of Juarez, Lueptow, Ottino, Sturman and Wiggins
(2010). The two pieces of one rotation are separated by the half great circle `s = pi -
(theta mod pi)` (the *cut*, which is sent to the free surface), and after the rotation they
meet along the half great circle `s' = theta mod pi` (the image of the free-surface circle:
the *cutting line* of that rotation).

**The layer depths are ignored**: the PWI is the `eps -> 0` limit, so `period_map` takes
any `Protocol` and uses its angles and order only. `validation/val_pwi.py` checks the limit
(the exact map at `eps` differs from this map by `O(eps)` except on a set of measure
`O(eps)` near the cuts and in the layer).

**Non-commuting limits on the free surface.** A point exactly on `y = 0` belongs, at every
`eps > 0`, to the outermost layer streamline (`r = L`, `docs/MODEL.md`), so the exact map
sends it down the wall circle whatever its `u`. The PWI follows its own shell instead: it
gives a point with `y = 0` the phase 0 (the end `(+rho, 0)`; `(-rho, 0)` is identified with
it), the limit of the points just below it (`y -> 0-` after `eps -> 0`). The free surface
has measure zero on every shell.

**Exceptional set.** `cutting_lines` returns the forward images of the free-surface circle
under the half-periods, `E_N = union_{n < N} f^n(C)` with `C` the cutting lines of one
period: every line along which material has been cut and re-joined in `N` periods.
`coverage` measures the fraction `Phi` of the shell's area within a distance `d/2` of
`E_N` (lines drawn with thickness `d`), by Monte Carlo with its standard error;
`line_density` the Minkowski estimate `Phi / d` of the length of `E_N` (counted once where
lines overlap) per unit area.
"""

from __future__ import annotations

import functools
from concurrent.futures import ThreadPoolExecutor
from typing import NamedTuple

import jax
import jax.numpy as jnp
import numpy as np
from jax import lax

from tumbler_ode.core import exact, model
from tumbler_ode.core.protocol import Protocol

__all__ = [
    "rotate_plane",
    "rotate",
    "period_map",
    "period_map_unchecked",
    "trajectory",
    "itinerary",
    "cutting_lines",
    "CuttingLines",
    "coverage",
    "Coverage",
    "line_density",
    "uniform_on_shell",
    "lambert_grid",
]

_PI = np.pi


def _turn_of(theta):
    """`(cos t, sin t, m)` of an angle `theta >= 0`: `t = theta - m pi` in `[0, pi)`,
    `m = floor(theta / pi)` (only `t` moves a point: the map is `s' = (s + theta) mod pi`)."""
    m = jnp.floor(theta / _PI)
    t = theta - m * _PI
    t = jnp.where(t >= _PI, t - _PI, jnp.maximum(t, 0.0))
    return jnp.cos(t), jnp.sin(t), m


def _turn(u, y, c, s):
    """One PWI rotation by `t` (`c = cos t`, `s = sin t`, `t` in `[0, pi)`) of points
    `(u, y)`, `y <= 0`: the rigid rotation `(u c + y s, y c - u s)` (phase `s -> s + t`),
    then the half turn `(u, y) -> (-u, -y)` where it left the lower half plane (phase
    `s + t >= pi`; `(-rho, 0)`, phase `pi`, is identified with `(+rho, 0)`).
    **Returns:** `(u', y', crossed)`.

    `y' = -|y1|` is the half turn's `y` where it applies and `y1 <= 0` elsewhere (one
    select fewer than two `where`s; XLA vectorises `abs`). `crossed` is `y1 > 0`, or
    `u1 < 0` where `y1 == 0`, written as one comparison of `where(y1 == 0, -u1, y1)`
    (three operations instead of five; the same for every input, signed zeros included)."""
    u1 = u * c + y * s
    y1 = y * c - u * s
    n1 = -u1
    crossed = jnp.where(y1 == 0.0, n1, y1) > 0.0
    return jnp.where(crossed, n1, u1), -jnp.abs(y1), crossed


def rotate_plane(u, y, theta):
    """One PWI rotation in plane coordinates. **Returns:** `(u', y', piece)`: the new
    coordinates and the piece (0: stayed below the free surface, `k >= 1`: crossed it `k`
    times, i.e. `floor((s + theta) / pi)` with the phase `s` of `(u, y)`).

    Written without trigonometry of the points: with `t = theta mod pi` the map is the
    rotation by `t` and, for the points it carries above `y = 0`, the half turn
    (`_turn`); `cos t` and `sin t` are computed once per angle."""
    c, s, m = _turn_of(theta)
    u1, y1, crossed = _turn(u, -jnp.abs(y), c, s)
    return u1, y1, (m + crossed).astype(jnp.int32)


def _steps(protocol: Protocol):
    """`((axis, cos t, sin t, m), ...)` of the rotations of one period (`_turn_of`)."""
    return tuple((axis,) + _turn_of(theta) for axis, _eps, theta in protocol.steps())


def _rot(x, y, z, step):
    axis, c, s, m = step
    if axis == "z":
        x, y, k = _turn(x, y, c, s)
    else:
        z, y, k = _turn(z, y, c, s)
    return x, y, z, m + k


def _period(c, steps):
    x, y, z = c
    ks = []
    for step in steps:
        x, y, z, k = _rot(x, y, z, step)
        ks.append(k.astype(jnp.int32))
    return (x, y, z), ks


#: Points per block of the compiled loop: the three coordinates of a block (192 KiB) stay
#: in the core's cache for all the periods, instead of streaming the whole array through
#: memory every period.
BLOCK = 8192

#: Periods per pass of the compiled loop (`_passes`).
UNROLL = 4


def _passes(state, one, periods):
    """`periods` (may be traced) applications of `one` to the `(k, n)` array `state`, in
    one compiled loop of `UNROLL` periods per pass.

    Why this shape (measured, `validation/bench_pwi.py`): with the coordinates as separate
    loop variables XLA compiles a period into three loop fusions and three copies of the
    state; as one stacked array a period is one fusion, and with `UNROLL` periods per pass
    the copy of the loop state is made once per pass. The `optimization_barrier` between
    periods keeps each period its own fusion: fused across periods, XLA regroups the
    arithmetic (results 4e-15 apart after 200 periods) and recomputes shared terms. So a
    period is computed alike wherever it falls in a pass: `n` periods equal `a` periods
    then `n - a`, bitwise (`tests/test_pwi.py`), and the blocks have one shape whatever the
    number of points, so a point's image does not depend on the points passed with it. It
    equals the loop over separate variables it replaces, bitwise (checked on 40,000
    points, 4 protocols, 2 orders, 1 to 50 periods), and `trajectory` (a scan compiled for
    the whole array) to rounding (bitwise at some sizes, 6e-16 apart at others). The
    loop runs on one core (its fusions are not split over threads)."""
    def run(_, s):
        for _j in range(UNROLL - 1):
            s = lax.optimization_barrier(one(s))
        return one(s)

    state = lax.fori_loop(0, periods // UNROLL, run, state)
    return lax.fori_loop(0, periods % UNROLL, lambda _, s: one(s), state)


def _iterate(c, steps, periods):
    """`periods` (may be traced) periods of the coordinates `c`, in one compiled loop."""
    def one(s):
        return jnp.stack(_period((s[0], s[1], s[2]), steps)[0])

    s = _passes(jnp.stack(c), one, periods)
    return s[0], s[1], s[2]


def _blocked(fn, c):
    """`fn` applied to blocks of `BLOCK` points of the flat coordinates `c` (a tuple of
    `(n,)` arrays), one block after the other (`lax.map`); padded with the centre (a fixed
    point) to whole blocks. **Returns:** `fn`'s outputs, each `(n, ...)`."""
    n = c[0].shape[0]
    b = max(min(BLOCK, n), 1)
    nb = -(-n // b)
    pad = nb * b - n
    blocks = tuple(jnp.pad(a, (0, pad)).reshape(nb, b) for a in c)
    out = lax.map(fn, blocks)
    return jax.tree_util.tree_map(lambda a: a.reshape((nb * b,) + a.shape[2:])[:n], out)


def period_map_unchecked(points, protocol: Protocol, periods=1):
    """`period_map` without input checks, returning a JAX array; `periods` may be traced."""
    shape = points.shape
    p = points.reshape(-1, 3)
    c0 = (p[:, 0], -jnp.abs(p[:, 1]), p[:, 2])
    steps = _steps(protocol)
    c = _blocked(lambda c: _iterate(c, steps, periods), c0)
    return jnp.stack(c, axis=-1).reshape(shape)


_period_map_jit = jax.jit(period_map_unchecked)


def _check(points, protocol, periods, min_periods=0):
    exact.check_protocol(points, protocol, periods, min_periods)
    return jnp.asarray(points, jnp.float64), jax.tree_util.tree_map(
        lambda a: jnp.asarray(a, jnp.float64), protocol)


def rotate(points, axis: str, theta):
    """One cut-and-shuffle rotation about `axis` (`"z"` or `"x"`) by `theta` radians.

    **Returns:** the points, same shape (NumPy float64).
    """
    model.check_axis(axis)
    model.check_points(points)
    model.check_theta(theta)
    p = jnp.asarray(points, jnp.float64)
    step = (axis,) + _turn_of(jnp.float64(theta))
    x, y, z, _ = _rot(p[..., 0], -jnp.abs(p[..., 1]), p[..., 2], step)
    return np.asarray(jnp.stack((x, y, z), axis=-1))


def period_map(points, protocol: Protocol, periods: int = 1):
    """`periods` periods of the zero-thickness-layer limit (the cut-and-shuffle PWI).

    **Arguments:**

    - `points`: array `(..., 3)` in the half ball.
    - `protocol`: a `Protocol`; only `theta_z`, `theta_x` (radians) and `order` are used
      (the layer depths are ignored: this is the `eps -> 0` limit).
    - `periods`: whole number `>= 0`.

    **Returns:** the points after the last period, same shape (NumPy float64); `|p|` is
    unchanged and `y <= 0`. From `2 BLOCK` points on, the two halves run on two threads
    (the compiled loop itself uses one core).
    """
    p, pr = _check(points, protocol, periods)
    q = np.asarray(p).reshape(-1, 3)
    out = _on_two_threads(lambda h: _period_map_jit(h, pr, int(periods)), q)
    return out.reshape(p.shape)


def _on_two_threads(fn, q):
    """`fn` (a compiled function of `(m, 3)` points, returning `(m, ...)`) on the two halves
    of the `(n, 3)` NumPy array `q`, on two threads (JAX releases the GIL while the
    compiled loop runs, and that loop runs on one core), so both cores work; `q` whole
    below `2 BLOCK` points. An odd `n` gets the centre (a fixed point) appended, so the
    halves have one shape (one compilation). **Returns:** the outputs (NumPy),
    concatenated."""
    n = len(q)
    if n < 2 * BLOCK:
        return np.asarray(fn(jnp.asarray(q)))
    halves = np.split(np.concatenate([q, np.zeros((n % 2, 3))]), 2)
    with ThreadPoolExecutor(2) as ex:
        out = list(ex.map(lambda h: np.asarray(fn(jnp.asarray(h))), halves))
    return np.concatenate(out)[:n]


@functools.partial(jax.jit, static_argnames=("periods",))
def _trajectory_jit(points, protocol, periods):
    steps = _steps(protocol)

    def one(c, _):
        c, ks = _period(c, steps)
        return c, (jnp.stack(c, axis=-1), jnp.stack(ks, axis=-1))

    c0 = (points[..., 0], -jnp.abs(points[..., 1]), points[..., 2])
    _, (ps, ks) = lax.scan(one, c0, None, length=periods)
    return jnp.concatenate([points[None], ps], axis=0), ks


def trajectory(points, protocol: Protocol, periods: int):
    """The points after every period: array `(periods + 1, ..., 3)` (index 0: the input)."""
    p, pr = _check(points, protocol, periods)
    return np.asarray(_trajectory_jit(p, pr, int(periods))[0])


def itinerary(points, protocol: Protocol, periods: int):
    """The piece of every rotation: integer array `(..., 2 periods)` (`rotate_plane`'s
    `piece`, rotations in the order applied). Two points with the same itinerary are moved
    by the same rigid rotations, so their distance is preserved exactly."""
    p, pr = _check(points, protocol, periods, 1)
    ks = np.asarray(_trajectory_jit(p, pr, int(periods))[1])   # (periods, ..., 2)
    return np.moveaxis(ks, 0, -2).reshape(ks.shape[1:-1] + (2 * int(periods),))


# --------------------------------------------------------------------------------------
# Cutting lines, coverage of the exceptional set, line density
# --------------------------------------------------------------------------------------


class CuttingLines(NamedTuple):
    """Samples of the cutting lines `E_N` on the shell of radius `rbar` (NumPy).

    - `points`: `(n, 3)` samples, spaced `spacing` (geodesic) along each line;
    - `period`: `(n,)` the period `0..N-1` in which each line was cut (its age is `N - 1 -
      period` periods);
    - `spacing`, `rbar`, `periods`.
    """

    points: np.ndarray
    period: np.ndarray
    spacing: float
    rbar: float
    periods: int


def _half_circle(axis, rbar, spacing):
    """The half of the free-surface circle of radius `rbar` that a rotation about `axis`
    maps one-to-one onto its cutting line (`u >= 0`)."""
    n = max(int(np.ceil(np.pi * rbar / spacing)), 2)
    a = (np.arange(n) + 0.5) * (np.pi / n) - 0.5 * np.pi      # u = rbar cos a >= 0
    u, w = rbar * np.cos(a), rbar * np.sin(a)
    zero = np.zeros_like(u)
    return np.stack((u, zero, w) if axis == "z" else (w, zero, u), axis=-1)


#: A line sample within this distance (relative to `rbar`) of `y = 0` after the last
#: rotation lies on the free surface (rounding of a point the exact map puts on it).
FREE_SURFACE_TOL = 1e-12


def _mirror(pts, axis):
    """The other end of the diameter of a rotation about `axis`: `(u, 0, w) -> (-u, 0, w)`."""
    q = pts.copy()
    q[:, 0 if axis == "z" else 2] *= -1.0
    return q


def cutting_lines(protocol: Protocol, periods: int, *, rbar: float = 1.0,
                  spacing: float = 2e-3) -> CuttingLines:
    """Samples of the cutting lines after `periods` periods on the shell `|p| = rbar`.

    At every rotation the free-surface circle is cut into the shell along the half great
    circle `s' = theta mod pi` (its image; sampled from the half `u >= 0`, which the
    rotation maps one-to-one onto it), and every line cut earlier is moved by the rotation.
    So the lines cut in one period, `C`, are moved on by the period map, and the lines of
    age `a` periods are `f^a(C)`: `E_N` is the trajectory of the samples of `C` over
    `N - 1` periods (`trajectory`, the same map as `period_map`). The PWI is an isometry,
    so the spacing along each line stays `spacing`.

    **Free surface.** A line the last rotation carries onto the free surface (`|y| <=
    FREE_SURFACE_TOL rbar`; it happens where an angle is a multiple of `pi/2`, e.g. (90,
    90) degrees) is given at both ends of that rotation's diameter, `(u, 0, w)` and `(-u, 0,
    w)`: the two ends are one point of the map (`docs/MODEL.md`, "The free-surface band"),
    and the material on the two sides of the line arrives at both.

    **Arguments:** `protocol` (angles, order; layer depths ignored); `periods >= 1`;
    `rbar` in `(0, 1]`; `spacing > 0` (geodesic, in units of the tumbler radius).

    **Returns:** a `CuttingLines`.
    """
    exact.check_protocol(None, protocol, periods, 1)
    rbar = model.check_positive(rbar, "rbar")
    if rbar > 1.0:
        raise ValueError(f"rbar must lie in (0, 1], got {rbar!r}")
    spacing = model.check_positive(spacing, "spacing")
    if spacing > 0.5 * rbar:
        raise ValueError(f"spacing must be at most rbar/2 = {0.5 * rbar:g}, got {spacing!r}")
    fresh = {a: _half_circle(a, rbar, spacing) for a in ("z", "x")}
    n_new = sum(len(v) for v in fresh.values())
    if n_new * int(periods) > 5e7:
        raise ValueError(f"periods x line samples too large ({n_new * int(periods):.3g} > "
                         "5e7): use a larger spacing or fewer periods")
    pr = jax.tree_util.tree_map(lambda x: jnp.asarray(x, jnp.float64), protocol)
    steps = protocol.steps()
    one = jnp.zeros((0, 3))
    for axis, _eps, theta in steps:         # C: the lines of one period, at its end
        one = jnp.concatenate([one, jnp.asarray(fresh[axis])])
        one = jnp.asarray(rotate(one, axis, float(theta)))
    traj = np.asarray(_trajectory_jit(one, pr, int(periods) - 1)[0])   # (periods, n, 3)
    pts = traj.reshape(-1, 3)
    period = np.repeat(int(periods) - 1 - np.arange(int(periods)), len(one))
    on = np.abs(pts[:, 1]) <= FREE_SURFACE_TOL * rbar
    if on.any():
        pts = np.concatenate([pts, _mirror(pts[on], steps[-1][0])])
        period = np.concatenate([period, period[on]])
    return CuttingLines(pts, period, float(spacing), float(rbar), int(periods))


def uniform_on_shell(n: int, rbar: float = 1.0, seed: int = 0) -> np.ndarray:
    """`n` points uniform in area on the lower hemisphere `|p| = rbar, y <= 0` (NumPy)."""
    n = model.check_int(n, "n", 1)
    rng = np.random.default_rng(seed)
    y = -rbar * rng.uniform(0.0, 1.0, n)            # a sphere zone's area is linear in y
    phi = rng.uniform(-np.pi, np.pi, n)
    s = np.sqrt(np.maximum(rbar * rbar - y * y, 0.0))
    return np.stack((s * np.sin(phi), y, s * np.cos(phi)), axis=-1)


def lambert_grid(n: int, rbar: float = 1.0) -> np.ndarray:
    """The nodes of an `n x n` grid of cell centres on the equal-area (Lambert azimuthal)
    disk of the lower hemisphere `|p| = rbar, y <= 0`, centred on the bottom pole: the
    disk radius `rho = 2 rbar sin(a/2)` (`a` the angle from the bottom pole) spans
    `[0, sqrt(2) rbar]`, `X = rho sin(phi)`, `Z = rho cos(phi)` as in the Lambert views of
    `plotting`. The map is equal-area, so the nodes sample the hemisphere uniformly in
    area. `n = 1000` gives 785,456 nodes, the grid of the peer code's coverage table
    (issue 31; `validation/val_pwi.py --peer-convention`), `n = 400` 125,676, its timing
    run's.

    **Returns:** NumPy array `(m, 3)`, the nodes inside the disk, row-major in `(Z, X)`.
    """
    n = model.check_int(n, "n", 1)
    a = np.sqrt(2.0) * rbar
    g = -a + (np.arange(n) + 0.5) * (2.0 * a / n)
    Z, X = np.meshgrid(g, g, indexing="ij")
    rho = np.hypot(X, Z)
    m = rho <= a
    rho, X, Z = rho[m], X[m], Z[m]
    ang = 2.0 * np.arcsin(np.minimum(rho / (2.0 * rbar), 1.0))
    s = rbar * np.sin(ang)
    phi = np.arctan2(X, Z)
    return np.stack((s * np.sin(phi), -rbar * np.cos(ang), s * np.cos(phi)), axis=-1)


class Coverage(NamedTuple):
    """`coverage` result (NumPy arrays of shape `(len(periods), len(thickness))`):

    - `phi`: the covered area fraction;
    - `se`: its Monte Carlo standard error `sqrt(phi (1 - phi) / samples)`;
    - `disc`: the bound on the discretisation error (`method="lines"`: half the width of the
      bracket the line spacing leaves, `phi` its midpoint; `method="orbit"`: 0, the
      distance to each cutting line is computed exactly);
    - `err`: the error to quote, `se + disc`;
    - `periods`, `thickness`, `samples`, `method`.
    """

    phi: np.ndarray
    se: np.ndarray
    periods: np.ndarray
    thickness: np.ndarray
    samples: int
    disc: np.ndarray
    err: np.ndarray
    method: str


def _cut_proximity(c, steps, periods, g):
    """`periods` periods of the coordinates `c`, with `g` the running maximum over the
    rotations of `max(a, 0)^2 + w^2`, `a` the component along the rotation's cutting line
    `e = (cos t, -sin t)` (plane coordinates `(u, y)`, after the rotation) and `w` the
    coordinate along its axis. On the shell `|p| = R` the chord distance to the cutting
    line (a half great circle from pole to pole) is `sqrt(2 R (R - sqrt(g)))`."""
    def period(_, cg):
        x, y, z, g = cg
        for axis, cs, sn, _m in steps:
            if axis == "z":
                x, y, _ = _turn(x, y, cs, sn)
                a, w = x * cs - y * sn, z
            else:
                z, y, _ = _turn(z, y, cs, sn)
                a, w = z * cs - y * sn, x
            a = jnp.maximum(a, 0.0)
            g = jnp.maximum(g, a * a + w * w)
        return x, y, z, g

    # the loop over separate variables (not `_passes`): with the distance tracked, the
    # stacked state is slower (3.7-5.1 ns against 2.5 ns per point-period, measured)
    return lax.fori_loop(0, periods, period, c + (g,))


@jax.jit
def _orbit_jit(points, protocol, lengths):
    """`g` (`_cut_proximity`) after each of the cumulative period counts `cumsum(lengths)`:
    array `(n, len(lengths))`."""
    steps = _steps(protocol)

    def block(c):
        def seg(cg, n):
            cg = _cut_proximity(cg[:3], steps, n, cg[3])
            return cg, cg[3]

        _, gs = lax.scan(seg, c + (jnp.zeros_like(c[0]),), lengths)
        return gs.T

    c0 = (points[:, 0], -jnp.abs(points[:, 1]), points[:, 2])
    return _blocked(block, c0)


def _orbit_distances(q, protocol, ns):
    """Chord distance of each point's orbit to the nearest cutting line within the first
    `n` periods, for each `n` in the sorted `ns`: array `(len(q), len(ns))`, on both cores
    (`_on_two_threads`)."""
    pr = jax.tree_util.tree_map(lambda a: jnp.asarray(a, jnp.float64), protocol)
    lengths = jnp.asarray(np.diff(np.concatenate([[0], ns])), jnp.int64)
    g = _on_two_threads(lambda h: _orbit_jit(h, pr, lengths), q)
    R = np.linalg.norm(q, axis=1)[:, None]
    return np.sqrt(np.maximum(2.0 * R * (R - np.sqrt(g)), 0.0))


def coverage(protocol: Protocol, periods, thickness, *, rbar: float = 1.0,
             samples: int = 20000, method: str | None = None, spacing: float | None = None,
             seed: int = 0, lines: CuttingLines | None = None,
             points=None) -> Coverage:
    """Coverage `Phi` of the exceptional set: the area fraction of the shell within a
    distance `d/2` of the cutting lines `E_n` (lines of thickness `d`; `docs/MODEL.md`,
    "The exceptional set", defines it, the free-surface band included).

    Two estimators on `samples` points uniform on the hemisphere (the same points for the
    same `seed`), which agree within their errors (`validation/val_pwi.py`):

    - `method="orbit"` (the default unless `spacing` or `lines` is given; the grid
      method of Park et al. 2017): each point is iterated and the chord distance to the
      cutting line of every rotation, just after it, is computed exactly; the point is
      covered in `n` periods when the minimum over the first `2 n` rotations is `<= d/2`.
      Cost: `samples x max(periods)` period maps; no discretisation error (`disc = 0`).
    - `method="lines"`: the chord distance at the end to the nearest sample of
      `cutting_lines` (`spacing` apart along the lines). A point at distance `D` from a
      line lies within `sqrt(D^2 + (h^2/4)(1 + D/R))` of a sample (`h` the spacing, the
      nearest sample at most `h/2` along the arc; a gap `h` misses a width at most
      `h^2/(4 d)` on each side), so `Phi` lies between the fraction within `d/2` of the
      samples and the fraction within that radius: `phi` is the bracket's midpoint and
      `disc` its half-width. The bracket holds inside line pieces; at a piece's end (a
      later cut) the gap can reach `h`, covered by the younger line through the cut except
      at the last rotation (measured: `validation/val_pwi.py`). Cost: `2 pi rbar / h`
      samples per period, `max(periods)` periods.

    **Arguments:** `protocol`; `periods`: iteration counts `n >= 1` (one or several);
    `thickness`: line thicknesses `d > 0` (one or several); `rbar`; `samples`; `method`;
    `spacing` (`"lines"`; default `min(d)/16`); `seed`; `lines`: precomputed
    `cutting_lines` (with at least `max(periods)` periods) to reuse (`"lines"`);
    `points`: `(m, 3)` points of the hemisphere to use instead of `samples` random ones
    (`"orbit"`; e.g. `lambert_grid`, the peer's grid: `se` is then the binomial error of
    `m` points, a scale for the quadrature error of a grid rather than a bound).

    **Returns:** a `Coverage`; quote `phi +- err`.
    """
    ns = np.atleast_1d(np.asarray(periods))
    ds = np.atleast_1d(np.asarray(thickness, dtype=np.float64))
    for n in ns:
        model.check_int(n, "periods", 1)
    for d in ds:
        model.check_positive(d, "thickness")
    samples = model.check_int(samples, "samples", 1)
    if method is None:
        method = "lines" if lines is not None or spacing is not None else "orbit"
    elif lines is not None and method != "lines":
        raise ValueError(f"lines are given: method must be 'lines', got {method!r}")
    if method not in ("orbit", "lines"):
        raise ValueError(f"method must be 'orbit' or 'lines', got {method!r}")
    if points is not None and method != "orbit":
        raise ValueError(f"points are given: method must be 'orbit', got {method!r}")
    ns = ns.astype(int)
    if method == "orbit":
        exact.check_protocol(None, protocol, int(ns.max()), 1)
        rbar = model.check_positive(rbar, "rbar")
        if rbar > 1.0:
            raise ValueError(f"rbar must lie in (0, 1], got {rbar!r}")
        if points is None:
            q = uniform_on_shell(samples, rbar, seed)
        else:
            q = np.asarray(points, dtype=np.float64)
            if q.ndim != 2 or q.shape[1] != 3 or not len(q) or not np.isfinite(q).all():
                raise ValueError(f"points must be a finite (m, 3) array, got shape {q.shape}")
            samples = len(q)
        order = np.argsort(ns, kind="stable")
        dist = np.empty((samples, len(ns)))
        dist[:, order] = _orbit_distances(q, protocol, ns[order])
        phi = (dist[:, :, None] <= 0.5 * ds[None, None, :]).mean(axis=0)
        disc = np.zeros_like(phi)
    else:
        phi, disc = _coverage_lines(protocol, ns, ds, rbar, samples, spacing, seed, lines)
    se = np.sqrt(phi * (1.0 - phi) / samples)
    return Coverage(phi, se, ns, ds, samples, disc, se + disc, method)


def _coverage_lines(protocol, ns, ds, rbar, samples, spacing, seed, lines):
    # lazy: scipy is heavy to import, and only this path needs it
    from scipy.spatial import cKDTree

    sp = float(ds.min()) / 16.0 if spacing is None else float(spacing)
    if lines is None:
        lines = cutting_lines(protocol, int(ns.max()), rbar=rbar, spacing=sp)
    elif lines.periods < ns.max():
        raise ValueError(f"lines has {lines.periods} periods, periods asks for {ns.max()}")
    h, R = lines.spacing, lines.rbar
    q = uniform_on_shell(samples, R, seed)
    r_lo = 0.5 * ds
    r_hi = np.sqrt(r_lo ** 2 + 0.25 * h * h * (1.0 + r_lo / R))
    lo = np.empty((len(ns), len(ds)))
    hi = np.empty_like(lo)
    for i, n in enumerate(ns):
        # E_n = the lines younger than n periods: E_N is the union over ages a < N of
        # f^a(C), and the lines of age a are those cut in period N - 1 - a
        sel = lines.points[lines.period >= lines.periods - n]
        dist, _ = cKDTree(sel).query(q, k=1, distance_upper_bound=r_hi.max() + 1e-12)
        lo[i] = (dist[:, None] <= r_lo[None, :]).mean(axis=0)
        hi[i] = (dist[:, None] <= r_hi[None, :]).mean(axis=0)
    return 0.5 * (lo + hi), 0.5 * (hi - lo)


def line_density(protocol: Protocol, periods: int, thickness: float = 0.01, **kw) -> float:
    """Cutting-line density after `periods` periods: the length of `E_n` per unit area of
    the shell (counted once where lines overlap), estimated as `Phi(d) / d` at thickness
    `d` (the Minkowski content; a line of length `l` covers the area `l d` while lines are
    farther apart than `d`). Keyword arguments go to `coverage`.

    **Returns:** the density (1 / length), a float.
    """
    c = coverage(protocol, periods, thickness, **kw)
    return float(c.phi[0, 0] / c.thickness[0])
