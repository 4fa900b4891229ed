"""Periodic orbits of the period map on an invariant shell, found by a targeted method.

In the symmetric case (`eps_z == eps_x == eps`) the period map `P` (exact closed form,
`tumbler_ode.core.exact`) maps each shell `Rbar` onto itself. This module finds the
period-`k` orbits of `P` restricted to a shell for `k = 1 .. max_period`:

- **Targeted search: Schmelcher-Diakonos stabilisation transforms, in the Davidchack-Lai
  form.** For each of the eight 2x2 orthogonal matrices `C` with entries `0, +-1`, the
  iteration `q <- q + (beta |g| C^T - G)^(-1) g`, with `g = P^k(q) - q` and `G = DP^k - I`
  both in the tangent plane of the shell, has every period-`k` point whose local stability
  matches `C` as an attracting fixed point, hyperbolic and elliptic alike (Schmelcher &
  Diakonos, PRL 78, 4733 (1997); Davidchack & Lai, PRE 60, 6172 (1999)); far from a
  solution it is a damped SD step, close to one it is Newton's method. Every candidate is
  polished by Newton's method and kept only if `|P^k(q) - q| <= tol` (default `1e-12`).
- **Chart-free Newton on the shell.** The unknown is the point `q` in R^3 and the equations
  are `P^k(q) - q = 0` together with the shell constraint `shell_label(q) = Rbar`
  (`tumbler_ode.core.shells.shell_label`); the 4x3 system is consistent at a solution and
  solved by least squares (Gauss-Newton, quadratic convergence at a non-degenerate orbit).
  No chart is needed, so orbits with points in the layer cap are found as well as those in
  the bulk zone (the bowl chart `(x, z)` of `dynamics.periodic_points` sees only the bulk
  zone).
- **The tangent-space Jacobian.** `M = E(q)^T DP^k(q) E(q)` with `E` an orthonormal basis of
  the shell's tangent plane at `q` (`shells.tangent_frame`). At a periodic point `DP^k` maps the
  tangent plane into itself, so `M` is the 2x2 Jacobian of the map on the shell in any
  orthonormal chart; `trace(M)` classifies the orbit (elliptic `|tr| < 2`, hyperbolic
  `tr > 2`, reflection-hyperbolic `tr < -2`) and `det(M) = 1` (the map preserves an area
  with a smooth density on each region) is reported as a check.
- **Deduplicated orbits.** Each orbit is reported once (by its point with the smallest
  longitude), with all its `k` points, its minimal period, residual, trace, determinant,
  stability and rotation number.

**Reversing symmetries (checked, `reversor`, `reflection_reversor`).** Each rotation is
reversed by the half turn `C2: (x, y, z) -> (-x, y, -z)` (it reverses both the z- and the
x-rotation and commutes with the shells), so the symmetrised map `Z_{tz/2} X Z_{tz/2}` is
reversed by `C2` and the period map `P = X Z` is reversed by the involution
`R = Z_{tz/2}^(-1) C2 Z_{tz/2}`: `R P R = P^(-1)` (tested to round-off). `R` preserves the
orientation of the shell, so its fixed set on a shell is two points, not a curve: it gives
no symmetry *lines*, which is why the general targeted method here is Schmelcher-Diakonos.
When `theta_z == theta_x` the reflection `G: (x, y, z) -> (-z, y, -x)` swaps the two
rotations and reverses each (`G Z G = X^(-1)`), so `G P G = P^(-1)` too; `G` reverses the
orientation and its fixed set on a shell is the line `x = -z`. `symmetry_line_orbits`
searches it (a 1-D root search: the even-period symmetric orbits), a second method that
the tests and the validation check the SD search against. Both reversors map orbits to
orbits (traversed backwards).

**Not differentiable places.** The map is only piecewise smooth: its Jacobian jumps where
an orbit point lies on the layer/bulk boundary of the shell (the rim `y = y_c`) before
either rotation. `PeriodicOrbit.margin` is the smallest distance `|y - y_c|` of the orbit's
points before each rotation; a small margin means that the trace is one-sided.
"""

from __future__ import annotations

import functools
import math
from typing import NamedTuple, cast

import jax
import jax.numpy as jnp
import numpy as np

from tumbler_ode import guard
from tumbler_ode import progress as progress_lines
from tumbler_ode.analysis import stability
from tumbler_ode.core import exact, model, shells
from tumbler_ode.core.protocol import Protocol

__all__ = [
    "PeriodicOrbit",
    "SD_MATRICES",
    "tangent_jacobian",
    "inverse_period_map",
    "reversor",
    "shell_newton",
    "orbit_report",
    "periodic_orbits",
    "search_estimate",
    "SEARCH_BATCH",
    "winding_number",
    "reflection_reversor",
    "symmetry_line_orbits",
]

#: The eight 2x2 orthogonal matrices with entries 0 and +-1 (Schmelcher-Diakonos).
SD_MATRICES = np.array([
    [[1, 0], [0, 1]], [[-1, 0], [0, 1]], [[1, 0], [0, -1]], [[-1, 0], [0, -1]],
    [[0, 1], [1, 0]], [[0, -1], [1, 0]], [[0, 1], [-1, 0]], [[0, -1], [-1, 0]],
], dtype=np.float64)


# --------------------------------------------------------------------------------------
# Checks
# --------------------------------------------------------------------------------------


# --------------------------------------------------------------------------------------
# Geometry of a shell: label, normal, tangent frame, projection
# --------------------------------------------------------------------------------------


def _label(q, eps):
    return shells.shell_label(q, eps)


def _project(q, rbar, eps, steps: int = 2):
    """Newton steps along the normal onto the shell `shell_label = rbar`."""
    for _ in range(steps):
        g = jax.grad(_label)(q, eps)
        q = q - (_label(q, eps) - rbar) * g / jnp.dot(g, g)
    return q


def _pmap(q, protocol, k: int):
    return exact.period_map_unchecked(q, protocol, k)


def inverse_period_map_unchecked(q, protocol: Protocol, k):
    """`k` periods of the inverse map (each rotation by minus its angle, reverse order)."""
    def one(_, c):
        x, y, z = c
        if protocol.order == "zx":
            z, y = exact.rotate_plane(z, y, x, protocol.eps_x, -protocol.theta_x)
            x, y = exact.rotate_plane(x, y, z, protocol.eps_z, -protocol.theta_z)
        else:
            x, y = exact.rotate_plane(x, y, z, protocol.eps_z, -protocol.theta_z)
            z, y = exact.rotate_plane(z, y, x, protocol.eps_x, -protocol.theta_x)
        return x, y, z

    x, y, z = jax.lax.fori_loop(0, k, one, (q[..., 0], q[..., 1], q[..., 2]))
    return jnp.stack((x, y, z), axis=-1)


_inverse_jit = jax.jit(inverse_period_map_unchecked)


def inverse_period_map(points, protocol: Protocol, periods: int = 1) -> np.ndarray:
    """`periods` periods of the inverse of the period map (each rotation undone: the
    rotation about the second axis by minus its angle, then about the first).

    The exact map is a phase shift along closed orbits, so its inverse is the shift by
    minus the angle (`exact.rotate_plane` takes any real angle).

    **Arguments:** `points` `(..., 3)`; `protocol`; `periods` (whole number `>= 0`).

    **Returns:** NumPy array of the same shape.
    """
    exact.check_protocol(points, protocol, periods)
    return np.asarray(_inverse_jit(jnp.asarray(points, jnp.float64),
                                   exact.f64_protocol(protocol), int(periods)))


def _c2(q):
    return q * jnp.array([-1.0, 1.0, -1.0])


def _reversor_unchecked(q, protocol: Protocol):
    h = 0.5 * (protocol.theta_z if protocol.order == "zx" else protocol.theta_x)
    first = "z" if protocol.order == "zx" else "x"
    e = protocol.eps_z if first == "z" else protocol.eps_x
    p = exact.rotate_unchecked(q, first, e, h)
    return exact.rotate_unchecked(_c2(p), first, e, -h)


_reversor_jit = jax.jit(_reversor_unchecked)


def reversor(points, protocol: Protocol) -> np.ndarray:
    """The reversing involution `R = Z_{tz/2}^(-1) C2 Z_{tz/2}` of the period map
    (`C2`: the half turn `(x, y, z) -> (-x, y, -z)`; for `order="xz"` the same with the
    x-rotation): `R(R(p)) = p` and `R(P(R(p))) = P^(-1)(p)`.

    **Returns:** NumPy array of the shape of `points`.
    """
    exact.check_protocol(points, protocol)
    return np.asarray(_reversor_jit(jnp.asarray(points, jnp.float64),
                                    exact.f64_protocol(protocol)))


# --------------------------------------------------------------------------------------
# Newton on the shell and the tangent-space Jacobian
# --------------------------------------------------------------------------------------


def _tangent_jac(q, protocol, k: int):
    """`(M, J)`: the 2x2 tangent-space Jacobian `E(P^k q)^T DP^k(q) E(q)` and `DP^k`."""
    eps = protocol.eps_z
    J = jax.jacfwd(lambda a: _pmap(a, protocol, k))(q)
    E0 = shells.tangent_frame(q, eps)
    E1 = shells.tangent_frame(_pmap(q, protocol, k), eps)
    return E1.T @ J @ E0, J


def tangent_jacobian(q, rbar, protocol: Protocol, period: int = 1) -> np.ndarray:
    """The 2x2 tangent-space Jacobian `E(P^k q)^T DP^k(q) E(q)` of `period` periods at the
    shell point `q` (orthonormal frames `tangent_frame`; at a periodic point its trace and
    determinant are those of the map on the shell in any chart).

    **Returns:** NumPy array `(2, 2)`.
    """
    shells.check_shell_protocol(rbar, protocol)
    q = model.check_point(q, "q")
    k = model.check_int(period, "period", 1)
    return np.asarray(tangent_jacobian_unchecked(jnp.asarray(q), exact.f64_protocol(protocol), k))


def _newton_core(q, rbar, protocol, k: int, iters: int = 40):
    """Gauss-Newton on `[P^k(q) - q; label(q) - rbar] = 0` (4 equations, 3 unknowns).

    Steps longer than 0.05 are cut to 0.05 (the map is only piecewise smooth). Returns the
    last iterate and the final step length."""
    eps = protocol.eps_z

    def body(c):
        q, _, i = c
        r = _pmap(q, protocol, k) - q
        J = jax.jacfwd(lambda a: _pmap(a, protocol, k))(q)
        g = jax.grad(_label)(q, eps)
        A = jnp.concatenate([J - jnp.eye(3), g[None, :]], axis=0)
        b = -jnp.concatenate([r, jnp.array([_label(q, eps) - rbar])])
        dq = jnp.linalg.lstsq(A, b)[0]
        n = jnp.linalg.norm(dq)
        dq = jnp.where(n > 0.05, dq * (0.05 / jnp.where(n > 0, n, 1.0)), dq)
        q = q + dq
        return q, n, i + 1

    def cond(c):
        _, n, i = c
        return (i < iters) & (n > 1e-15) & jnp.isfinite(n)

    q, n, _ = jax.lax.while_loop(cond, body, (q, jnp.float64(1.0), 0))
    return q, n


@jax.jit
def _newton_batch_jit(q, rbar, protocol, k):
    return jax.vmap(lambda a: _newton_core(a, rbar, protocol, k))(q)


def _pad(q):
    """Pad a batch `(n, 3)` to 8 or to a multiple of `SEARCH_BATCH` (few compilations)."""
    q = np.asarray(q, dtype=np.float64)
    n = len(q)
    m = 8 if n <= 8 else -(-n // SEARCH_BATCH) * SEARCH_BATCH
    fill = np.broadcast_to(np.array([0.0, -0.5, 0.0]), (m - n, 3))
    return np.concatenate([q, fill]), n


def _newton_batch(q, rbar, protocol, k):
    qp, n = _pad(q)
    a, b = _newton_batch_jit(jnp.asarray(qp), rbar, protocol, k)
    return np.asarray(a)[:n], np.asarray(b)[:n]


def shell_newton(q0, rbar, protocol: Protocol, period: int = 1):
    """Newton's method for a period-`period` point of the map on shell `rbar`, from `q0`.

    Chart-free: solves `P^k(q) = q` with the constraint `shell_label(q) = rbar` by
    Gauss-Newton in R^3 (module docstring), so `q0` may be off the shell and the solution
    may lie in the layer cap.

    **Arguments:** `q0` `(3,)` or `(n, 3)` (seeds); `rbar` in `(eps, 1)`; a symmetric
    `protocol`; `period` `>= 1`.

    **Returns:** `(q, residual)`: NumPy arrays `(..., 3)` and `(...)`, the residual being
    `|P^k(q) - q|` (NaN where Newton left the tumbler).
    """
    shells.check_shell_protocol(rbar, protocol)
    k = model.check_int(period, "period", 1)
    a = np.asarray(q0, dtype=np.float64)
    if a.shape[-1:] != (3,) or a.ndim > 2:
        raise ValueError(f"q0 must have shape (3,) or (n, 3), got {a.shape}")
    p = exact.f64_protocol(protocol)
    q, _ = _newton_batch(np.atleast_2d(a), jnp.float64(rbar), p, k)
    res = periodic_residual(q, p, k)
    return (q[0], res[0]) if a.ndim == 1 else (q, res)


_pmap_jit = jax.jit(_pmap)


def periodic_residual(q, protocol, k):
    q = np.asarray(q)
    ok = np.all(np.isfinite(q), axis=-1)
    ok &= (np.sum(q * q, axis=-1) <= 1.0 + 1e-9) & (q[..., 1] <= 1e-9)
    qq = np.where(ok[..., None], q, np.array([0.0, -0.5, 0.0]))
    flat, n = _pad(qq.reshape(-1, 3))
    img = np.asarray(_pmap_jit(jnp.asarray(flat), protocol, k))[:n].reshape(qq.shape)
    return np.where(ok, np.linalg.norm(img - qq, axis=-1), np.nan)


class PeriodicOrbit(NamedTuple):
    """One periodic orbit of the map on a shell.

    - `period`: minimal period `k`;
    - `points`: `(k, 3)`, the orbit `q, P(q), ..., P^(k-1)(q)`;
    - `residual`: `max_j |P^k(q_j) - q_j|` over the orbit's points;
    - `trace`, `det`: of the 2x2 tangent-space Jacobian of `P^k` (at `points[0]`);
    - `kind`: `stability.classify_trace(trace)`;
    - `rotation_number`: for an elliptic orbit `arccos(trace/2) / (2 pi)` in `(0, 1/2)`,
      the rotation of its neighbourhood per `k` periods in turns (the linearised twist);
      NaN otherwise;
    - `in_layer`: `(k,)`, which points lie in the layer cap (`y > y_c`);
    - `margin`: smallest `|y - y_c|` of the orbit's points before each rotation (distance to
      the region boundary, where the map is not differentiable);
    - `rbar`: the shell.
    """

    period: int
    points: np.ndarray
    residual: float
    trace: float
    det: float
    kind: str
    rotation_number: float
    in_layer: np.ndarray
    margin: float
    rbar: float

    def to_dict(self) -> dict:
        """Plain JSON data (`rotation_number` `None` unless elliptic; `rbar` left out, it is
        the caller's)."""
        rot = None if np.isnan(self.rotation_number) else float(self.rotation_number)
        return dict(period=int(self.period), kind=str(self.kind), trace=float(self.trace),
                    det=float(self.det), rotation_number=rot, residual=float(self.residual),
                    margin=float(self.margin), points=np.asarray(self.points).tolist(),
                    in_layer=[bool(v) for v in self.in_layer])

    @classmethod
    def from_dict(cls, d: dict, rbar: float) -> PeriodicOrbit:
        """The orbit `to_dict` wrote, on shell `rbar`."""
        rot = d.get("rotation_number")
        return cls(int(d["period"]), np.asarray(d["points"], dtype=np.float64),
                   float(d["residual"]), float(d["trace"]), float(d["det"]), str(d["kind"]),
                   float("nan") if rot is None else float(rot),
                   np.asarray(d["in_layer"], dtype=bool), float(d["margin"]), float(rbar))


@jax.jit
def tangent_jacobian_unchecked(q, protocol, k):
    return _tangent_jac(q, protocol, k)[0]


@jax.jit
def _first_rotation_jit(q, protocol):
    axis, e, th = protocol.steps()[0]
    return exact.rotate_unchecked(q, axis, e, th)


def _orbit_points(q, protocol, k: int) -> np.ndarray:
    pts = [np.asarray(q, dtype=np.float64)]
    for _ in range(k - 1):
        pts.append(np.asarray(_pmap_jit(jnp.asarray(pts[-1]), protocol, 1)))
    return np.stack(pts)


def orbit_report(q, rbar, protocol: Protocol, period: int, polish: bool = True
                 ) -> PeriodicOrbit:
    """The `PeriodicOrbit` of a period-`period` point `q` of shell `rbar` (no search:
    `q` should come from `shell_newton`). The minimal period is found (the smallest `d`
    dividing `period` with `|P^d(q) - q| <= 1e-9`); with `polish`, every point of the orbit
    is refined by `shell_newton` (so that the residual is small at each of them, not only
    at `q`).

    **Returns:** a `PeriodicOrbit`.
    """
    eps = shells.check_shell_protocol(rbar, protocol)
    k = model.check_int(period, "period", 1)
    q = model.check_point(q, "q")
    p = exact.f64_protocol(protocol)
    for d in range(1, k + 1):
        if k % d == 0 and periodic_residual(q, p, d) <= 1e-9:
            k = d
            break
    orbit = _orbit_points(q, p, k)
    if polish:
        pol, _ = _newton_batch(orbit, jnp.float64(rbar), p, k)
        better = np.all(np.isfinite(pol), axis=1) & (
            periodic_residual(pol, p, k) <= periodic_residual(orbit, p, k))
        orbit = np.where(better[:, None], pol, orbit)
    M = np.asarray(tangent_jacobian_unchecked(jnp.asarray(orbit[0]), p, k))
    ymid = np.asarray(_first_rotation_jit(jnp.asarray(_pad(orbit)[0]), p))[:k, 1]
    yc = float(shells.y_c(rbar, eps))
    res = float(np.max(periodic_residual(orbit, p, k)))
    tr, det = float(np.trace(M)), float(np.linalg.det(M))
    kind = stability.classify_trace(tr)
    rot = math.acos(tr / 2.0) / (2 * math.pi) if kind == "elliptic" else math.nan
    margin = float(min(np.min(np.abs(orbit[:, 1] - yc)), np.min(np.abs(ymid - yc))))
    return PeriodicOrbit(k, orbit, res, tr, det, kind, rot, orbit[:, 1] > yc, margin,
                         float(rbar))


# --------------------------------------------------------------------------------------
# Schmelcher-Diakonos / Davidchack-Lai search
# --------------------------------------------------------------------------------------


def _dl_core(q, C, beta, rbar, protocol, k: int, iters: int):
    """Davidchack-Lai iteration with the stabilising matrix `C` (2x2) on the shell."""
    eps = protocol.eps_z

    def body(_, q):
        f = _pmap(q, protocol, k)
        J = jax.jacfwd(lambda a: _pmap(a, protocol, k))(q)
        E = shells.tangent_frame(q, eps)
        g2 = E.T @ (f - q)
        G2 = E.T @ (J - jnp.eye(3)) @ E
        A = beta * jnp.linalg.norm(g2) * C.T - G2
        d2 = jnp.linalg.solve(A, g2)
        n = jnp.linalg.norm(d2)
        d2 = jnp.where(n > 0.05, d2 * (0.05 / jnp.where(n > 0, n, 1.0)), d2)
        qn = _project(q + E @ d2, rbar, eps)
        ok = jnp.all(jnp.isfinite(qn)) & (jnp.dot(qn, qn) < 1.0) & (qn[1] < 0.0)
        return jnp.where(ok, qn, q)

    return jax.lax.fori_loop(0, iters, body, q)


#: The batch size of the search (seeds x matrices x betas are padded or chunked to it, so
#: that every search shares one compilation).
SEARCH_BATCH = 1024


def search_estimate(seeds: int, iterations: int, periods, n_betas: int = 2) -> guard.Estimate:
    """The cost of an orbit search (`guard.Estimate`, before any allocation): for each
    period `k` of `periods` (a `range` or a sequence), the padded batch of `seeds x 8` SD
    matrices `x n_betas` betas runs `iterations` Davidchack-Lai steps and ~40 Newton steps,
    each a map of `k` periods (2 rotations) with its forward-mode Jacobian (~4 map
    evaluations). Memory: the starts (point, SD matrix, beta and the result: ~32 numbers a
    row) and one batch's positions with their temporaries (the search runs batch by batch)."""
    rows = -(-int(seeds) * len(SD_MATRICES) * int(n_betas) // SEARCH_BATCH) * SEARCH_BATCH
    k_sum = ((periods.start + periods.stop - 1) * len(periods) / 2
             if isinstance(periods, range) else float(sum(periods)))  # no loop over a huge K
    return guard.Estimate(maps=float(rows * (int(iterations) + 40) * 4 * 2 * k_sum),
                          memory=float(rows * 32 * 8 + SEARCH_BATCH * 3 * 8 * 64 + 2**20),
                          what="search batch")


@functools.partial(jax.jit, static_argnums=(6,))
def _dl_batch(q, C, beta, rbar, protocol, k, iters):
    f = jax.vmap(lambda a, c, b: _dl_core(a, c, b, rbar, protocol, k, iters))
    return f(q, C, beta)


def _chunks(n: int):
    return [(i, min(i + SEARCH_BATCH, n)) for i in range(0, n, SEARCH_BATCH)]


def _fixed(a, fill):
    """Pad the leading axis of `a` to `SEARCH_BATCH` with `fill`."""
    pad = SEARCH_BATCH - len(a)
    return np.concatenate([a, np.broadcast_to(fill, (pad,) + a.shape[1:])]) if pad else a


def _seeds(rbar, eps, n: int, seed: int = 0) -> np.ndarray:
    """`n` seeds on the shell: about 80% spread evenly over the bulk zone (Fibonacci) and
    the rest on the layer cap, in proportion to area."""
    n_cap = max(1, n // 5)
    bulk = shells.spread_points(rbar, eps, n - n_cap)
    hm = float(shells.h_max(rbar, eps))
    k = np.arange(n_cap) + 0.5
    h = hm * np.sqrt(k / n_cap) * 0.98
    phi = k * np.pi * (3.0 - np.sqrt(5.0))
    x, z = h * np.sin(phi), h * np.cos(phi)
    y = np.asarray(shells.cap_height(h, rbar, eps))
    return np.concatenate([bulk, np.stack((x, y, z), axis=-1)])


def _orbit_key(orbit: np.ndarray) -> int:
    """Index of the representative point of an orbit: the smallest longitude."""
    return int(np.argmin(np.arctan2(orbit[:, 0], orbit[:, 2])))


@guard.interruptible_api  # Ctrl-C ends the compiled call at once
def periodic_orbits(rbar, protocol: Protocol, max_period: int = 6, *, seeds: int = 64,
                    betas=(1.0, 10.0), iterations: int = 30, tol: float = 1e-12,
                    dedup: float = 1e-7, min_margin: float = 1e-9,
                    progress: bool = False) -> list[PeriodicOrbit]:
    """All periodic orbits of period `1 .. max_period` that the targeted search finds on
    shell `rbar` (symmetric protocol), each once.

    For each period `k`, `seeds` seed points (spread over the bulk zone and the layer cap)
    times the eight `SD_MATRICES` times the `betas` are run through `iterations`
    Davidchack-Lai steps (module docstring), then polished by `shell_newton`. A solution is
    kept when its residual `|P^k(q) - q|` is `<= tol` at every point of the orbit, its
    minimal period is `k` (lower periods are found at their own `k`), and it lies at least
    `min_margin` from the region boundary (where the Jacobian is one-sided). Orbits are
    deduplicated: a solution within `dedup` of a point of an orbit already kept is that orbit.

    **Arguments:**

    - `rbar`: shell label in `(eps, 1)`.
    - `protocol`: a symmetric `Protocol` (`eps_z == eps_x`).
    - `max_period`: the largest period searched, `>= 1`.
    - `seeds`, `betas`, `iterations`: size of the search (cost ~ seeds x 8 x len(betas) x
      iterations x k map Jacobians per period k).
    - `tol`, `dedup`, `min_margin`: acceptance, identity and boundary thresholds.
    - `progress`: report progress on stderr in seed-periods (work ~ k per seed of period
      k): a bar on a terminal, lines with rate and time left in a log
      (`tumbler_ode.progress`); the results do not depend on it.

    **Returns:** list of `PeriodicOrbit`, sorted by period and then by longitude of the
    representative point. A search estimated above `guard.WORK_BUDGET_S`
    (`search_estimate`) is refused with `guard.CostError` unless inside `guard.allow_large()`.
    """
    eps = shells.check_shell_protocol(rbar, protocol)
    K = model.check_int(max_period, "max_period", 1)
    n_seeds = model.check_int(seeds, "seeds", 1)
    iters = model.check_int(iterations, "iterations", 0)
    tol = model.check_positive(tol, "tol")
    dedup = model.check_positive(dedup, "dedup")
    betas = tuple(model.check_positive(b, "betas") for b in np.atleast_1d(betas))
    est = search_estimate(n_seeds, iters, range(1, K + 1), len(betas))
    guard.check_work(est.maps, est.memory, f"orbit search of {n_seeds} seed(s), periods "
                     f"1..{K}", override="guard.allow_large()")
    p = exact.f64_protocol(protocol)
    rb = jnp.float64(rbar)
    q0 = _seeds(float(rbar), eps, n_seeds)
    nC, nB = len(SD_MATRICES), len(betas)
    Q = np.repeat(q0, nC * nB, axis=0)
    Cs = np.tile(np.repeat(SD_MATRICES, nB, axis=0), (len(q0), 1, 1))
    Bs = np.tile(np.asarray(betas, dtype=np.float64), len(q0) * nC)
    found: list[PeriodicOrbit] = []
    bar = progress_lines.bar(len(Q) * K * (K + 1) // 2, desc="orbit search",
                             unit="seed-period", enabled=progress)
    try:
        for k in range(1, K + 1):
            _search_period(found, k, Q, Cs, Bs, rb, p, iters, rbar, eps, protocol, tol,
                           min_margin, dedup, bar)
    finally:
        if bar is not None:
            bar.close()
    return _sorted_orbits(found)


def _search_period(found, k, Q, Cs, Bs, rb, p, iters, rbar, eps, protocol, tol, min_margin,
                   dedup, bar) -> None:
    """One period `k` of `periodic_orbits`: search, polish, keep the new orbits."""
    out = []
    for i, j in _chunks(len(Q)):
        a = _dl_batch(jnp.asarray(_fixed(Q[i:j], Q[0])), jnp.asarray(_fixed(Cs[i:j], Cs[0])),
                      jnp.asarray(_fixed(Bs[i:j], Bs[0])), rb, p, k, iters)
        a, _ = _newton_batch_jit(a, rb, p, k)
        out.append(np.asarray(a)[:j - i])
        if bar is not None:
            bar.update((j - i) * k)
    q = np.concatenate(out)
    res = periodic_residual(q, p, k)
    ok = np.isfinite(res) & (res <= tol)
    lab = np.asarray(shells.shell_label(q[ok], eps)) if ok.any() else np.zeros(0)
    _add_new_orbits(found, q[ok][np.abs(lab - rbar) <= 1e-10], rbar, protocol, k,
                    tol, min_margin, dedup, minimal=True)


def _add_new_orbits(found: list, roots, rbar, protocol: Protocol, k: int, tol: float,
                    min_margin: float, dedup: float, minimal: bool) -> None:
    """Append to `found` the orbit of each root of `P^k` not already on one of them (within
    `dedup`) whose residual is at most `tol` and whose margin to a region boundary is at
    least `min_margin`; with `minimal`, only orbits whose least period is `k`. Each orbit
    starts at its canonical point (`_orbit_key`), so one orbit is reported one way."""
    for qi in roots:
        if any(np.min(np.linalg.norm(o.points - qi, axis=1)) <= dedup for o in found):
            continue
        o = orbit_report(qi, float(rbar), protocol, k)
        if (minimal and o.period != k) or o.residual > tol or o.margin < min_margin:
            continue
        j = _orbit_key(o.points)
        found.append(o._replace(points=np.roll(o.points, -j, axis=0),
                                in_layer=np.roll(o.in_layer, -j)) if j else o)


def _sorted_orbits(found: list) -> list:
    """By period, then by the azimuth of the first point."""
    found.sort(key=lambda o: (o.period, float(np.arctan2(o.points[0, 0], o.points[0, 2]))))
    return found


def winding_number(orbit, centre, rbar, protocol: Protocol) -> float:
    """Rotation number `m/k` of a period-`k` orbit about a `centre` point of the shell
    (e.g. an elliptic fixed point): the angles of `orbit[0], P(orbit[0]), ...,
    P^k(orbit[0])` about `centre` in the tangent plane there, summed step by step (each
    step's angle in `(-pi, pi]`), in turns per period.

    **Arguments:** `orbit` `(k, 3)` (a `PeriodicOrbit.points`), `centre` `(3,)`, `rbar`,
    a symmetric `protocol`.

    **Returns:** a float (a multiple of `1/k` when the orbit circles `centre` with steps of
    less than half a turn).
    """
    eps = shells.check_shell_protocol(rbar, protocol)
    o = np.asarray(orbit, dtype=np.float64)
    if o.ndim != 2 or o.shape[1] != 3:
        raise ValueError(f"orbit must have shape (k, 3), got {o.shape}")
    c = model.check_point(centre, "centre")
    k = len(o)
    traj = np.asarray(exact.trajectory(o[0], protocol, k))
    E = np.asarray(shells.tangent_frame(jnp.asarray(c), eps))
    v = (traj - c) @ E
    ang = np.arctan2(v[:, 1], v[:, 0])
    d = np.angle(np.exp(1j * np.diff(ang)))
    return float(np.sum(d) / (2 * np.pi) / k)


# --------------------------------------------------------------------------------------
# Symmetry lines (equal angles: the reflection reversor G)
# --------------------------------------------------------------------------------------


def reflection_reversor(points) -> np.ndarray:
    """The reflection `G: (x, y, z) -> (-z, y, -x)`. When `theta_z == theta_x` (and
    `eps_z == eps_x`) it reverses the period map, `G P G = P^(-1)` (it swaps the two
    rotations, `G Z G = X^(-1)`, `G X G = Z^(-1)`); it reverses the shell's orientation,
    so its fixed set on a shell is a curve, the symmetry line `x = -z`.

    **Returns:** NumPy array of the shape of `points`.
    """
    p = np.asarray(points, dtype=np.float64)
    if p.shape[-1:] != (3,):
        raise ValueError(f"points must have shape (..., 3), got {p.shape}")
    return np.stack((-p[..., 2], p[..., 1], -p[..., 0]), axis=-1)


def _line_points(alpha, rbar):
    """Points of the bulk-zone part of the symmetry line `x = -z` (a great-circle arc
    through the bottom pole), at the angle `alpha` from the pole."""
    s = rbar * jnp.sin(alpha) / jnp.sqrt(2.0)
    return jnp.stack((s, -rbar * jnp.cos(alpha), -s), axis=-1)


@jax.jit
def _line_g(alpha, rbar, protocol, j):
    q = _line_points(alpha, rbar)
    w = exact.period_map_unchecked(q, protocol, j)
    return w[..., 0] + w[..., 2]


def symmetry_line_orbits(rbar, protocol: Protocol, max_period: int = 6, *, n: int = 4000,
                         tol: float = 1e-12) -> list[PeriodicOrbit]:
    """Symmetric periodic orbits of even period found on the symmetry line of the
    reflection reversor (`reflection_reversor`; needs `theta_z == theta_x`).

    For `q` on the line `Fix(G)` (its bulk-zone arc, through the bottom pole), `G P^j G =
    P^(-j)` gives: `P^j(q)` lies on `Fix(G)` if and only if `P^(2j)(q) = q`. So the
    period-`2j` symmetric orbits through the arc are the zeros of the scalar
    `g_j(alpha) = x + z` of `P^j(q(alpha))`, bracketed on `n` points of the arc and
    refined by bisection, then polished by `shell_newton`; the minimal period is reported
    (a fixed point on the line appears for every `j`). Deduplicated like
    `periodic_orbits`. Odd-period symmetric orbits meet the line `Fix(P G)`, not searched
    here.

    **Returns:** list of `PeriodicOrbit` (periods dividing `2, 4, ..., <= max_period`).
    """
    eps = shells.check_shell_protocol(rbar, protocol)
    if not np.isclose(float(cast(float, protocol.theta_z)),
                      float(cast(float, protocol.theta_x)), rtol=0, atol=1e-15):
        raise ValueError("symmetry lines need theta_z == theta_x (the reflection reversor "
                         f"exists only then), got theta_z_deg={float(protocol.theta_z_deg)!r}, "
                         f"theta_x_deg={float(protocol.theta_x_deg)!r}")
    K = model.check_int(max_period, "max_period", 1)
    n = model.check_int(n, "n", 8)
    p = exact.f64_protocol(protocol)
    yc = float(shells.y_c(rbar, eps))
    amax = float(np.arccos(-yc / rbar))
    a = np.linspace(-amax, amax, n)
    rb = jnp.float64(rbar)
    found: list[PeriodicOrbit] = []
    for j in range(1, K // 2 + 1):
        g = np.asarray(_line_g(jnp.asarray(a), rb, p, j))
        idx = np.nonzero(np.sign(g[:-1]) * np.sign(g[1:]) < 0)[0]
        if not len(idx):
            continue
        lo, hi, glo = a[idx].copy(), a[idx + 1].copy(), g[idx].copy()
        for _ in range(60):  # bisection, vectorised over the brackets
            mid = 0.5 * (lo + hi)
            gm = np.asarray(_line_g(jnp.asarray(mid), rb, p, j))
            left = np.sign(gm) == np.sign(glo)
            lo, glo = np.where(left, mid, lo), np.where(left, gm, glo)
            hi = np.where(left, hi, mid)
        q = np.asarray(_line_points(jnp.asarray(0.5 * (lo + hi)), rb))
        res0 = periodic_residual(q, p, 2 * j)
        q = q[np.isfinite(res0) & (res0 < 1e-6)]  # a jump of g (region boundary) is no root
        if not len(q):
            continue
        q, _ = _newton_batch(q, rb, p, 2 * j)
        res = periodic_residual(q, p, 2 * j)
        _add_new_orbits(found, q[np.isfinite(res) & (res <= tol)], rbar, protocol, 2 * j,
                        tol, 1e-9, 1e-7, minimal=False)
    return _sorted_orbits(found)
