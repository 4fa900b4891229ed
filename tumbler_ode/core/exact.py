"""The closed-form solution of the blinking tumbler (JAX, float64).

Each cross-section `w = const` of one rotation is a planar flow whose orbits are closed:
a bulk circle of radius `rho` joined to a flowing-layer streamline with label `r`,
`r^2 = (rho^2 - eps^2 L^2) / (1 - eps^2)`. A rotation by `theta` is a shift of the cyclic
phase `s in [0, T)` along the orbit, with orbit period `T = eps*pi + pi - 2*beta`,
`tan(beta) = delta(r) / r` (derivation: `docs/MODEL.md`, "The closed-form solution of one
rotation"). The layer depth and the region test come from `tumbler_ode.core.model`.

Numerics (all checked against an adaptive integrator with event location and against a
50-digit reference, see `tests/` and `validation/`):

- the phase angles use `atan2` of two components (never `arcsin` of a ratio, which loses
  half the digits near the layer's ends and near the orbit's turning points);
- two arctangents of the right half-plane (`fastmath.atan2_halfplane`, one division each),
  one `sincos` of an angle in `[-pi/2, pi/2]` (`fastmath.sincos_halfpi`, no range
  reduction), five square roots and two more divisions per map (the phase wrap, the layer
  depth): both regions share the same calls, selected by `jnp.where`, so the map
  vectorises without branches; on XLA:CPU the values that several fused loops read are
  computed once and stored (`_stored`): 350 XLA flops per map, against 938 before
  (`tests/test_exact_cost.py` holds a ceiling, `validation/bench_exact.py` the speed);
- `L^2 = 1 - w^2` is rounded once (`model.half_length_sq`, Dekker's exact product), not
  left to whether XLA contracts it into an FMA: near the poles and the wall the map is sensitive
  to the last bit of `L^2`;
- square roots go through `model.safe_sqrt`, so the map is finite and differentiable
  (`jax.jvp`, `jax.jacfwd`) everywhere except on the measure-zero places where the
  derivative really is singular (poles, orbit centre, region boundary).

Public functions validate concrete inputs (`ValueError` naming the problem); inside a
caller's `jax.jit` or `jax.vmap` they run unchecked. The `*_unchecked` functions are the
jit-friendly cores for library code.

Inside your own `jax.jit`, pass the `Protocol` as an argument, never close over it: a
closed-over protocol is a compile-time constant, XLA folds its numbers into the program,
and the map runs 2.9x slower and rounds differently from every entry point of the package
(`validation/bench_closure.py`: `jit(lambda q: period_map_unchecked(q, p, 50))` against
`jit(lambda q, p: ...)` on 65,536 points; not bitwise equal, 6.4e-5 apart after 50 periods
of a chaotic protocol, where last-bit differences grow). The package's own kernels all take
it as an argument.
"""

from __future__ import annotations

import functools
import os
from typing import NamedTuple

import jax
import jax.numpy as jnp
import numpy as np
from jax import lax

from tumbler_ode import guard
from tumbler_ode.core import fastmath, model
from tumbler_ode.core.model import check_axis, from_plane, safe_sqrt, to_plane
from tumbler_ode.core.protocol import Protocol

__all__ = [
    "MATH",
    "DEFAULT_MATH",
    "MATH_ENV",
    "default_math",
    "batch_size",
    "Orbit",
    "orbit",
    "orbit_plane",
    "rotate",
    "rotate_plane",
    "advance_plane",
    "rotate_unchecked",
    "period_map",
    "period_map_unchecked",
    "period_map_components",
    "trajectory",
    "crossings",
    "crossing_range",
    "orbit_position",
    "f64_protocol",
]

_PI = jnp.pi


class _LibmMath:
    """`atan2`/`sincos` from XLA's elementwise library calls (slower on CPU; kept to check
    that the vectorised `fastmath` versions change results only at round-off level)."""

    atan2 = staticmethod(jnp.arctan2)
    atan2_halfplane = staticmethod(jnp.arctan2)

    @staticmethod
    def sincos(a):
        return jnp.sin(a), jnp.cos(a)

    sincos_halfpi = sincos


#: Transcendental back-ends of the exact map: `"fast"` (`tumbler_ode.core.fastmath`) or
#: `"libm"` (XLA's library calls). A back-end supplies `atan2_halfplane` (right half-plane,
#: the map's two angles) and `sincos_halfpi` (arguments in `[-pi/2, pi/2]`, the map's
#: position angle), besides the general `atan2` and `sincos`.
MATH = {"fast": fastmath, "libm": _LibmMath}

#: The back-end used when none is given, per JAX backend (`jax.default_backend()`), chosen
#: by measurement (`validation/bench_exact.py` on CPU, `validation/bench_gpu.py` on a GPU):
#: on CPU `"fast"` is 2-4x faster than `"libm"` (2.6x in the committed
#: `validation/results/bench_exact.json`; XLA:CPU calls libm one element at a time).
#: The GPU entry is provisional until `bench_gpu.py` has run on one (it prints the
#: measured choice). The environment variable `TUMBLER_ODE_MATH` (`fast` or `libm`)
#: overrides the table, read when a function is first traced.
DEFAULT_MATH = {"cpu": "fast", "gpu": "fast", "cuda": "fast", "rocm": "fast", "tpu": "fast"}
MATH_ENV = "TUMBLER_ODE_MATH"


def default_math(backend: str | None = None):
    """The transcendental back-end (a `MATH` value) for `backend` (default: JAX's default
    backend): `$TUMBLER_ODE_MATH` if set, else `DEFAULT_MATH[backend]`, else `"fast"`.

    **Raises:** `ValueError` if `$TUMBLER_ODE_MATH` is not a key of `MATH`.
    """
    name = os.environ.get(MATH_ENV, "").strip()
    if name and name not in MATH:
        raise ValueError(f"{MATH_ENV} must be one of {tuple(MATH)}, got {name!r}")
    if not name:
        name = DEFAULT_MATH.get(backend or jax.default_backend(), "fast")
    return MATH[name]


def batch_size(device=None, n_per_item: int = 1, budget: int | None = None) -> int:
    """How many items of `n_per_item` points to map in one call on `device` (default: JAX's
    first device), so that a call fills the device without exhausting its memory.

    On CPU the working set should stay near the caches: about 2e5 points a call (measured by
    `validation/bench_exact.py --sizes`: about the same rate at 2e4 and 2e5 points, within
    the scatter between runs, and half of it at 1e6, where the map's stored intermediates
    leave the cache). A GPU needs about 2e6
    points in flight to fill its cores (an H100 runs about 2.7e5 threads at once, and
    several points per thread hide the memory latency; not yet measured here), at most a
    tenth of the device's free memory at 200 bytes a point (positions, the map's
    intermediates and the bin counts). `budget` overrides the points per call.

    **Returns:** a whole number `>= 1` of items per call.
    """
    n_per_item = model.check_int(n_per_item, "n_per_item", 1)
    if budget is None:
        dev = device if device is not None else jax.devices()[0]
        if dev.platform == "cpu":
            budget = 200_000
        else:
            budget = 2_000_000
            try:
                stats = dev.memory_stats() or {}
                free = stats.get("bytes_limit", 0) - stats.get("bytes_in_use", 0)
                if free > 0:
                    budget = min(budget * 4, max(budget, free // 10 // 200))
            except Exception:  # noqa: BLE001 - memory_stats is optional per platform
                pass
    else:
        budget = model.check_int(budget, "budget", 1)
    return max(1, int(budget) // n_per_item)


def _stored(one, *arrays):
    """The arrays, computed once and stored, on XLA:CPU (elsewhere unchanged).

    XLA:CPU fuses elementwise code into single-output loops and recomputes every cheap value
    inside each loop that uses it: the map's polynomials would be evaluated again in each
    consumer (938 flops per map instead of 350). A division is "expensive" to XLA,
    so a value divided by `one` (a traced 1.0, `eps / eps`, exactly 1 and not foldable
    when `eps` is traced) is computed in a loop of its own and stored; `x / 1.0 == x`
    exactly. GPU backends fuse multi-output kernels and get the arrays unchanged.
    """
    if jax.default_backend() != "cpu":
        return arrays
    return tuple(a / one for a in arrays)


def _one(eps):
    return lax.stop_gradient(eps / eps)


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


def orbit_plane(u, y, w, eps, math=None) -> Orbit:
    """Orbit quantities in plane coordinates `(u, y, w)` (see `model.to_plane`).

    `math` supplies the transcendentals (`MATH["fast"]` or `MATH["libm"]`; default
    `default_math()`). Two arctangents, both of the right half-plane, and three square
    roots; `rho` and `L` cost nothing where only `rotate_plane` uses the orbit (XLA drops
    them)."""
    math = default_math() if math is None else math
    L2 = model.half_length_sq(w)  # rounded once whatever XLA fuses
    e2 = eps * eps
    # Divisions by the (scalar) layer parameters become multiplications by reciprocals
    # computed once: an elementwise division costs several multiplications on CPU.
    inv_eps = 1.0 / eps
    inv_1me2 = 1.0 / (1.0 - e2)
    uu = u * u
    d = eps * safe_sqrt(L2 - uu)  # model.delta_plane, the same operations
    # The region test as model.in_layer_plane: a comparison with no arithmetic after the
    # (stored) square root, so every fused loop that evaluates it decides alike (`y + d > 0`
    # is not: XLA may contract it into an FMA in one loop and not in another).
    layer = y > -d
    # Layer: r cos(psi) = (y + delta)/eps > 0, r sin(psi) = u. Bulk: rho^2 = u^2 + y^2.
    c = (y + d) * inv_eps
    rho_b2 = uu + y * y
    # r^2 clamped to [0, L^2] (the same as clamping r: sqrt is monotone and correctly rounded)
    r2 = jnp.clip(jnp.where(layer, uu + c * c, (rho_b2 - e2 * L2) * inv_1me2), 0.0, L2)
    # gap = L^2 - r^2 without cancellation: in the layer L^2 - u^2 = (delta/eps)^2 and
    # c = (y + delta)/eps, so L^2 - r^2 = (delta/eps)^2 - c^2 = -y (2 delta + y) / eps^2.
    gap = jnp.maximum(
        jnp.where(layer, -y * (2.0 * d + y) * (inv_eps * inv_eps), (L2 - rho_b2) * inv_1me2), 0.0
    )
    r = safe_sqrt(r2)
    d_exit = eps * safe_sqrt(gap)
    beta = math.atan2_halfplane(d_exit, r)
    # One arctangent of the right half-plane for both regions: psi = atan2(u, c) in the
    # layer; in the bulk (y <= 0) phi = atan2(y, u) = A - pi/2 with A = atan2(u, -y), so
    # y = +0 at the wall u = -L gives phi = -pi (the layer entry), not +pi.
    ang = math.atan2_halfplane(u, jnp.where(layer, c, -y))
    one = _one(eps)
    (beta,) = _stored(one, beta)  # used by the phase and the period
    s = jnp.where(layer, eps * (ang + 0.5 * _PI), (eps * _PI + 0.5 * _PI) - beta - ang)
    period = eps * _PI + _PI - 2.0 * beta
    s, period = _stored(one, s, period)  # each used by the wrap and the position
    # bulk circle: u^2 + y^2 of a bulk point, r^2 + delta(r)^2 for a layer point (no
    # cancellation; the layer's own invariant is r)
    rho = safe_sqrt(jnp.where(layer, r2 + e2 * gap, rho_b2))
    return Orbit(layer, r, rho, beta, s, period, jnp.sqrt(L2), gap)


def orbit_position(o: Orbit, s, w, eps, math=None):
    """Point of the orbit `o` at phase `s` (`0 <= s <= T`; a rounding error beyond either
    end is continued smoothly), in plane coordinates. Uses `o.r`, `o.rho`, `o.beta`, `o.gap`."""
    math = default_math() if math is None else math
    t_layer = eps * _PI
    in_l = s < t_layer
    # One sincos for both regions, of an angle in [-pi/2, pi/2] (no range reduction): the
    # layer angle psi = s/eps - pi/2, and in the bulk phi + pi/2 with the bulk angle
    # phi = -beta - (s - eps*pi) (cos(phi) = sin(phi + pi/2)).
    ang = jnp.where(in_l, s * (1.0 / eps) - 0.5 * _PI, (t_layer + 0.5 * _PI) - o.beta - s)
    sn, cs = math.sincos_halfpi(ang)
    # Layer: u = r sin(psi), y = eps (r cos(psi) - sqrt(L^2 - u^2)). With
    # L^2 - u^2 = gap + (r cos(psi))^2 this is -eps gap / (r cos(psi) + sqrt(gap + (r cos psi)^2)):
    # no cancellation near the layer's ends at the wall, where both terms -> 0 (0 / tiny = 0
    # at a pole or an orbit centre, where both vanish).
    rc = o.r * jnp.maximum(cs, 0.0)
    den = jnp.maximum(rc + safe_sqrt(o.gap + rc * rc), 1e-300)
    y_l = (-eps * o.gap) / den
    # Bulk: u = rho cos(phi) = rho sin(ang), y = rho sin(phi) = -rho cos(ang); rho is the
    # bulk invariant itself (sqrt(u^2 + y^2) of a bulk point), so staying in the bulk does
    # not drift it.
    u = sn * jnp.where(in_l, o.r, o.rho)
    # stored: the next rotation reads each in several loops
    return _stored(_one(eps), u, jnp.where(in_l, y_l, -o.rho * cs))


def advance_plane(o: Orbit, w, eps, theta, math=None):
    """The point of orbit `o` (from `orbit_plane`) a time `theta >= 0` later, in plane
    coordinates `(u', y')`: `rotate_plane` for a caller that already holds the orbit (the
    diffusion splitting reads the region and the phase first, then advances)."""
    math = default_math() if math is None else math
    s = o.s + theta
    s1 = s - jnp.floor(s / o.period) * o.period
    return orbit_position(o, s1, w, eps, math)


def rotate_plane(u, y, w, eps, theta, math=None):
    """Exact rotation by `theta` in plane coordinates; returns `(u', y')` (`w` is unchanged).

    This is the core every other function of the module calls. `math` selects the
    transcendental back-end (see `MATH`; default `default_math()`). The phase wraps with
    one division and a `floor` (`s + theta - k T`, `k = floor((s + theta) / T)`), not with
    `jnp.mod`, whose float remainder is a scalar `fmod` call on XLA:CPU."""
    math = default_math() if math is None else math
    o = orbit_plane(u, y, w, eps, math)
    s = o.s + theta
    s1 = s - jnp.floor(s / o.period) * o.period
    return orbit_position(o, s1, w, eps, math)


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


def period_map_components(x, y, z, protocol: Protocol, periods=1):
    """`periods` blinking periods on separate coordinate arrays; returns `(x, y, z)`.

    The structure-of-arrays form is the fast path (about 2x faster on CPU than slicing
    `(..., 3)` arrays in every period): batch code such as the mixing sweep calls this.
    `periods` may be traced (a `fori_loop`); `protocol.order` is static.
    """
    zx = protocol.order == "zx"

    def one(_, c):
        x, y, z = c
        if zx:
            x, y = rotate_plane(x, y, z, protocol.eps_z, protocol.theta_z)
            z, y = rotate_plane(z, y, x, protocol.eps_x, protocol.theta_x)
        else:
            z, y = rotate_plane(z, y, x, protocol.eps_x, protocol.theta_x)
            x, y = rotate_plane(x, y, z, protocol.eps_z, protocol.theta_z)
        return x, y, z

    return lax.fori_loop(0, periods, one, (x, y, z))


def period_map_unchecked(points, protocol: Protocol, periods=1):
    """`period_map` without input checks, returning a JAX array; `periods` may be traced."""
    x, y, z = period_map_components(points[..., 0], points[..., 1], points[..., 2], protocol,
                                    periods)
    return jnp.stack((x, y, z), axis=-1)


_period_map_jit = jax.jit(period_map_unchecked)


def check_protocol(points, protocol, periods=None, min_periods: int = 0) -> Protocol:
    """Validate `points` (skipped if `None`), a `Protocol` of real scalars and `periods`."""
    if not isinstance(protocol, Protocol):
        raise TypeError(f"protocol must be a tumbler_ode.Protocol, got {type(protocol).__name__}"
                        " (make one with Protocol(eps_z, eps_x, theta_z, theta_x) or "
                        "Protocol.symmetric_deg(eps, theta_z_deg, theta_x_deg))")
    model.check_protocol(points, protocol.eps_z, protocol.eps_x, protocol.theta_z,
                         protocol.theta_x, periods, min_periods)
    return protocol


def f64_protocol(p: Protocol) -> Protocol:
    """The protocol with every parameter a float64 JAX array (one compiled map for every
    value of the parameters)."""
    return jax.tree_util.tree_map(_as_f64, p)


def _traced(*trees) -> bool:
    return any(isinstance(a, jax.core.Tracer) for a in jax.tree_util.tree_leaves(trees))


#: A call of `period_map`/`trajectory` on concrete arrays runs as compiled chunks of about
#: this many single-rotation maps (0.1-0.2 s at the stated rate), so that Ctrl-C and other
#: signals are seen between chunks; smaller calls run in one piece.
CHUNK_MAPS = 8_000_000
#: ... and of at most this many periods (each period of the loop costs ~2.5 us whatever the
#: number of points).
CHUNK_PERIODS = 1 << 16


def _chunk_periods(n_points: int) -> int:
    return int(max(1, min(CHUNK_PERIODS, CHUNK_MAPS // max(2 * n_points, 1))))


def _n_points(points) -> int:
    return int(np.prod(np.shape(points)[:-1], dtype=np.float64))


def _check_work(points, periods: int, per_point: float, per_point_period: float,
                allow_large, what: str) -> None:
    """The bound on work (`guard.check_work`) of `periods` periods of `points`, holding
    `per_point + per_point_period * periods` bytes per point at once, before anything is
    allocated."""
    n = _n_points(points)
    if not _traced(points):
        periods = model.check_periods(periods, 0)
        guard.check_work(2.0 * n * periods, n * (per_point + per_point_period * periods),
                         f"{what} of {n} point(s) x {periods} period(s)",
                         allow_large=allow_large, extra_s=periods * 2.5e-6)


def period_map(points, protocol: Protocol, periods: int = 1, *,
               allow_large: bool | None = None):
    """Apply `periods` periods of the blinking protocol (by default rotate about z, then x).

    **Arguments:**

    - `points`: array of shape `(..., 3)`.
    - `protocol`: the `Protocol` (layer depths, angles in radians, order).
    - `periods`: number of periods, a whole number `>= 0` (changing it does not recompile;
      inside `jax.grad`, `jit` or `vmap` of the caller it is static, so that reverse-mode
      derivatives of a scalar function of the result work).
    - `allow_large`: run work estimated above `guard.WORK_BUDGET_S` instead of refusing it
      (default: refused, unless inside `guard.allow_large()`).

    Concrete work above `CHUNK_MAPS` runs as a sequence of compiled chunks (the same
    arithmetic, the same result), so that an interrupt is seen between them.

    **Returns:** the points after the last period, same shape (a JAX float64 array; inside
    a caller's transformation a traced array).

    **Raises:** `ValueError` for invalid input; `guard.CostError` (a `ValueError`, with the
    estimate) for work that would not fit in memory or exceeds the budget.
    """
    if not _traced(points, protocol):
        # input, output and the loop's temporaries (~6 arrays of the points' size), checked
        # before the points themselves are (the check allocates as much again)
        _check_work(points, periods, 6 * 24.0, 0.0, allow_large, "period_map")
    check_protocol(points, protocol, periods)
    if _traced(points, protocol):
        # inside a caller's transformation (jax.grad, jit, vmap): a static period count, so
        # that the loop is a scan and reverse-mode differentiation passes through it
        return period_map_unchecked(_as_f64(points), f64_protocol(protocol), int(periods))
    periods = int(periods)
    pts, p = _as_f64(points), f64_protocol(protocol)
    chunk = _chunk_periods(_n_points(points))
    if periods <= chunk:
        return _period_map_jit(pts, p, periods)
    done = 0
    while done < periods:
        k = min(chunk, periods - done)
        pts = _period_map_jit(pts, p, k).block_until_ready()
        done += k
    return pts


@functools.partial(jax.jit, static_argnames=("periods",))
def _trajectory_jit(points, protocol, periods):
    def one(c, _):
        c = period_map_components(*c, protocol, 1)
        return c, c

    c0 = (points[..., 0], points[..., 1], points[..., 2])
    _, (xs, ys, zs) = lax.scan(one, c0, None, length=periods)
    return jnp.concatenate([points[None], jnp.stack((xs, ys, zs), axis=-1)], axis=0)


def trajectory(points, protocol: Protocol, periods: int, *, allow_large: bool | None = None):
    """Stroboscopic trajectory: the points after each whole period.

    `allow_large`: as in `period_map` (the memory of the result is checked first: it
    must fit). Long trajectories are computed in compiled chunks of `_chunk_periods`
    periods (signals are seen between them).

    **Returns:** array of shape `(periods + 1, ..., 3)`; index `n` holds the points after
    `n` periods (index 0 is the input).
    """
    n = _n_points(points)
    # the result (device and host copies) and one chunk's buffers
    _check_work(points, periods, 2 * 24.0, 2 * 24.0, allow_large, "trajectory")
    check_protocol(points, protocol, periods)
    periods = int(periods)
    pts, p = _as_f64(points), f64_protocol(protocol)
    chunk = _chunk_periods(n)
    if periods <= chunk or _traced(points, protocol):
        return _trajectory_jit(pts, p, periods)
    out = np.empty((periods + 1,) + tuple(np.shape(points)), np.float64)
    out[0] = np.asarray(pts)
    done = 0
    while done < periods:
        k = min(chunk, periods - done)
        part = np.asarray(_trajectory_jit(pts, p, k))
        out[done + 1: done + k + 1] = part[1:]
        pts = jnp.asarray(part[-1])
        done += k
    return jnp.asarray(out)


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
