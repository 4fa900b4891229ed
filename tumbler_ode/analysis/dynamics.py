"""Why protocols mix: Jacobians, Lyapunov exponents, FTLE fields and side exchange.

The closed-form map (`tumbler_ode.core.exact`) is differentiable away from a measure-zero set
(region boundaries, poles, orbit centres), so its Jacobians come from JAX forward-mode
autodiff (`jax.jacfwd` / `jax.jvp`), not from finite differences or variational equations
(the tests check them against both).

What this module computes (symmetric case `eps_z == eps_x == eps` unless said otherwise):

- `rotation_jacobian`, `period_map_jacobian`: 3x3 Jacobians of one rotation and of `n`
  periods. Their determinant is 1 bulk to bulk, `1 - eps^2` layer to bulk and
  `1/(1 - eps^2)` bulk to layer (MODEL.md).
- `lyapunov`: Lyapunov exponents per period on a shell by the standard QR
  (renormalisation) method: two tangent vectors, pushed by the Jacobian every period,
  projected on the tangent plane of the invariant shell (the normal of the shell label's
  level set), re-orthonormalised. `lambda_1 + lambda_2 -> 0` (area preservation) is a
  built-in check. `lyapunov_3d` does the same in the volume (non-symmetric tumbler, three
  exponents); `lyapunov_of_map` for any differentiable map (e.g. a rigid rotation).
- `ftle`: the finite-time Lyapunov exponent after `n` periods,
  `log(sigma_max(DP^n restricted to the tangent plane)) / n` (per period; Euclidean metric of
  the ambient space) at points of a shell (on the equal-area grid: `analysis.ftle`).
- `side_exchange`: the fraction of tracers that change side of the initial interface
  `x = 0` in a given number of periods (a barrier that is not an island: small `theta_z`).

Periodic orbits on a shell: `tumbler_ode.analysis.periodic_orbits` (one finder).
"""

from __future__ import annotations

import functools
from typing import NamedTuple

import jax
import jax.numpy as jnp
import numpy as np
from jax import lax

from tumbler_ode import guard
from tumbler_ode.core import exact, model, shells
from tumbler_ode.core.protocol import Protocol

__all__ = [
    "rotation_jacobian",
    "period_map_jacobian",
    "Lyapunov",
    "lyapunov",
    "lyapunov_3d",
    "lyapunov_of_map",
    "ftle",
    "side_exchange",
]



def _f64(a):
    return jnp.asarray(a, dtype=jnp.float64)


# --------------------------------------------------------------------------------------
# Jacobians of the exact map
# --------------------------------------------------------------------------------------


def _jac_rotation_one(p, axis, eps, theta):
    return jax.jacfwd(lambda q: exact.rotate_unchecked(q, axis, eps, theta))(p)


@functools.partial(jax.jit, static_argnames=("axis",))
def _jac_rotation_jit(points, axis, eps, theta):
    f = jnp.vectorize(lambda p: _jac_rotation_one(p, axis, eps, theta), signature="(3)->(3,3)")
    return f(points)


def _jac_period_one(p, pr, periods):
    f = lambda q: exact.period_map_unchecked(q, pr, periods)
    return jax.jacfwd(f)(p)


@jax.jit
def _jac_period_jit(points, pr, periods):
    f = jnp.vectorize(
        lambda p: _jac_period_one(p, pr, periods),
        signature="(3)->(3,3)",
    )
    return f(points)


def rotation_jacobian(points, axis: str, eps, theta):
    """Jacobian `d p' / d p` of one exact rotation, by forward-mode autodiff.

    **Arguments:**

    - `points`: array of shape `(..., 3)` (generic points: not on a region boundary, a
      pole or an orbit centre, where the map is not differentiable).
    - `axis`: `"z"` or `"x"`; `eps`: layer depth in `(0, 1)`; `theta`: angle (radians) `>= 0`.

    **Returns:** array of shape `(..., 3, 3)`, `J[..., i, j] = d p'_i / d p_j`.
    """
    model.check_axis(axis)
    model.check_points(points)
    model.check_eps(eps)
    model.check_theta(theta)
    return _jac_rotation_jit(_f64(points), axis, _f64(eps), _f64(theta))


def period_map_jacobian(points, protocol: Protocol, periods: int = 1):
    """Jacobian of `periods` periods of the blinking protocol (z-rotation, then x-rotation).

    **Arguments:** as `exact.period_map` (`periods` is traced: changing it does not
    recompile). The product of many Jacobians grows like `exp(lambda * periods)`; for long
    times use `lyapunov` or `ftle`, which renormalise.

    **Returns:** array of shape `(..., 3, 3)`.
    """
    exact.check_protocol(points, protocol, periods)
    return np.asarray(_jac_period_jit(_f64(points), _pr(protocol), int(periods)))


# --------------------------------------------------------------------------------------
# Tangent dynamics: Lyapunov exponents and FTLE (QR renormalisation)
# --------------------------------------------------------------------------------------


def _push(step, x, V):
    """`(step(x), J(x) @ V)` by forward-mode autodiff (one JVP per column of `V`)."""
    y, JV = jax.vmap(lambda v: jax.jvp(step, (x,), (v,)), in_axes=1, out_axes=(None, 1))(V)
    return y, JV


def _qr_pos(V):
    """QR with a positive diagonal of R."""
    Q, R = jnp.linalg.qr(V)
    d = jnp.diagonal(R)
    sg = jnp.where(d < 0, -1.0, 1.0)
    return Q * sg[None, :], R * sg[:, None]


def _tangent_run(step, project, x0, V0, periods):
    """Iterate `periods` steps of `step`, carrying tangent vectors `V0` (`(d, k)`) with QR
    renormalisation. Returns `(x_n, sum of log diag R (k,), log sigma_max of the product)`.

    `project(x, V)` removes components the caller does not want (the shell normal)."""
    k = V0.shape[1]
    Q0, R0 = _qr_pos(project(x0, V0))

    def body(_, c):
        x, Q, logs, P, lscale = c
        x1, V = _push(step, x, Q)
        Q1, R = _qr_pos(project(x1, V))
        P = R @ P
        s = jnp.max(jnp.abs(P))
        return x1, Q1, logs + jnp.log(jnp.abs(jnp.diagonal(R))), P / s, lscale + jnp.log(s)

    init = (x0, Q0, jnp.zeros(k), R0 / jnp.max(jnp.abs(R0)), jnp.log(jnp.max(jnp.abs(R0))))
    x, _, logs, P, lscale = lax.fori_loop(0, periods, body, init)
    smax = jnp.linalg.svd(P, compute_uv=False)[0]
    return x, logs, lscale + jnp.log(smax)


def _project_shell(eps):
    def project(x, V):
        n = shells.shell_normal(x, eps)
        return V - n[:, None] * (n @ V)[None, :]

    return project


def _no_project(x, V):
    return V


def _period_step(pr):
    return lambda p: exact.period_map_unchecked(p, pr, 1)


def _shell_tangent_one(p, pr, periods):
    eps = pr.eps_z
    return _tangent_run(_period_step(pr), _project_shell(eps), p, shells.tangent_frame(p, eps),
                        periods)


@jax.jit
def _shell_tangent_flat(flat, pr, periods):
    return jax.vmap(lambda p: _shell_tangent_one(p, pr, periods))(flat)


@jax.jit
def _volume_tangent_flat(flat, pr, periods):
    step = _period_step(pr)
    return jax.vmap(lambda p: _tangent_run(step, _no_project, p, jnp.eye(3), periods))(flat)


def _batched(fn, k, points, *args):
    """Run a flat `(B, 3)` kernel on points of shape `(..., 3)` (one compilation per
    number of points, not per shape)."""
    sh = points.shape[:-1]
    x, logs, lsig = fn(points.reshape(-1, 3), *args)
    return x.reshape(points.shape), logs.reshape(sh + (k,)), lsig.reshape(sh)


def _shell_tangent_jit(points, pr, periods):
    return _batched(_shell_tangent_flat, 2, points, pr, periods)


def _volume_tangent_jit(points, pr, periods):
    return _batched(_volume_tangent_flat, 3, points, pr, periods)


class Lyapunov(NamedTuple):
    """Lyapunov exponents (natural log, per period), largest first.

    - `exponents`: array `(..., k)` (`k = 2` on a shell, 3 in the volume);
    - `periods`: number of periods averaged over (after `transient` discarded ones);
    - `final`: the points after the last period, `(..., 3)`.
    """

    exponents: np.ndarray
    periods: int
    final: np.ndarray


def _check_sym(points, protocol):
    """A symmetric protocol (the shells are invariant only then) and valid points."""
    exact.check_protocol(points, protocol)
    protocol.eps  # noqa: B018  (raises for unequal layer depths)


def _pr(protocol: Protocol) -> Protocol:
    return jax.tree_util.tree_map(_f64, protocol)


@guard.interruptible_api  # Ctrl-C ends the compiled call at once
def lyapunov(points, protocol: Protocol, periods: int = 1000, transient: int = 0) -> Lyapunov:
    """Lyapunov exponents on the invariant shells of the symmetric tumbler.

    Two tangent vectors of the shell through each point are pushed by the Jacobian of the
    period map (`jax.jvp`) every period, projected on the shell's tangent plane and
    re-orthonormalised (QR); the exponents are the averages of `log diag R`.
    Area preservation makes `lambda_1 + lambda_2 -> 0` (a check of convergence);
    `lambda_1 > 0` means chaos, `lambda_1 -> 0` (like `log(n)/n`) a regular orbit.

    **Arguments:**

    - `points`: starting points `(..., 3)`.
    - `protocol`: a symmetric `Protocol` (`eps_z == eps_x`).
    - `periods`: periods averaged over; `transient`: periods run first and discarded.

    **Returns:** a `Lyapunov` with `exponents` of shape `(..., 2)`.
    """
    _check_sym(points, protocol)
    return _lyapunov_qr(_shell_tangent_jit, points, protocol, periods, transient)


@guard.interruptible_api  # Ctrl-C ends the compiled call at once
def lyapunov_3d(points, protocol: Protocol, periods: int = 1000,
                transient: int = 0) -> Lyapunov:
    """The three Lyapunov exponents per period of the period map in the volume (any
    `eps_z`, `eps_x`; the non-symmetric tumbler has no invariant shells). In the symmetric
    case one exponent is 0 (the direction across shells) and the other two are those of
    `lyapunov`. QR method as in `lyapunov`, without projection.

    **Returns:** a `Lyapunov` with `exponents` of shape `(..., 3)`.
    """
    exact.check_protocol(points, protocol, 0)
    return _lyapunov_qr(_volume_tangent_jit, points, protocol, periods, transient)


def _check_work(n: float, periods: int, tangents: int, what: str, per_point: float = 0.0):
    """The bound on work (`guard.check_work`, before any allocation): `periods` periods of
    `n` points with `tangents` tangent vectors pushed along (forward-mode: each costs about
    one more map); above `guard.WORK_BUDGET_S` allowed only inside `guard.allow_large()`."""
    guard.check_work(2.0 * n * periods * (1 + tangents), n * (24.0 * 8 + per_point),
                     f"{what} of {n:.0f} point(s) x {periods} period(s)",
                     override="guard.allow_large()", extra_s=periods * 2.5e-6)


def _n_points(points) -> float:
    return float(np.prod(np.shape(points)[:-1], dtype=np.float64))


def _lyapunov_qr(tangent_jit, points, protocol: Protocol, periods, transient) -> Lyapunov:
    """The QR average of `tangent_jit` (shell or volume) after `transient` periods."""
    periods = model.check_int(periods, "periods", 1)
    transient = model.check_int(transient, "transient", 0)
    _check_work(_n_points(points), periods + transient, 2, "lyapunov")
    p = _f64(points)
    pr = _pr(protocol)
    if transient:
        p = exact.period_map_unchecked(p, pr, transient)
    x, logs, _ = tangent_jit(p, pr, periods)
    return Lyapunov(_descending(np.asarray(logs) / periods), periods, np.asarray(x))


def _descending(lam: np.ndarray) -> np.ndarray:
    """Exponents sorted largest first along the last axis (the QR method orders them only
    asymptotically: on a regular orbit both are ~0 and may come out in either order)."""
    return np.sort(lam, axis=-1)[..., ::-1]


#: Tolerance of the area-preservation check on a shell, per period: `|lambda_1 + lambda_2|`
#: above it is flagged. The period map preserves area on a shell, so the sum telescopes to
#: `log(area distortion between the first and the last point) / periods`: ~1e-16 for most
#: points, but up to ~2.7 / periods when an end point lies in the flowing layer (measured
#: for the paper's cases, 16 points each, 200 and 2000 periods). A flagged point's
#: exponents are uncertain by about `|sum|`: run more periods.
AREA_TOL = 1e-3


class AreaCheck(NamedTuple):
    """The area-preservation check of shell exponents: `sums` (`lambda_1 + lambda_2` per
    point), the tolerance `tol`, and `ok` (`|sum| <= tol`) per point."""

    sums: np.ndarray
    tol: float
    ok: np.ndarray

    @property
    def passed(self) -> bool:
        return bool(np.all(self.ok))

    def text(self) -> str:
        """One line for reports: the tolerance, the largest |sum|, the flagged points."""
        s = np.abs(np.atleast_1d(self.sums)).ravel()
        bad = np.flatnonzero(~np.atleast_1d(self.ok).ravel())
        head = (f"area check (lambda_1 + lambda_2 = 0 on a shell, tolerance {self.tol:.1e} "
                f"per period): {len(s) - len(bad)} of {len(s)} points pass, max |sum| "
                f"{s.max() if len(s) else 0.0:.1e}")
        if not len(bad):
            return head
        pts = ", ".join(f"{i} ({s[i]:.1e})" for i in bad[:10]) + (" ..." if len(bad) > 10
                                                                   else "")
        return (head + f"; FLAGGED: point(s) {pts}: their exponents are uncertain by about "
                "|sum| (an end point in the flowing layer distorts the area); run more periods")


def area_check(res: Lyapunov, tol: float | None = None) -> AreaCheck:
    """Check `lambda_1 + lambda_2 ~ 0` for exponents on a shell (`lyapunov`), with the
    tolerance `tol` per period (default `AREA_TOL`)."""
    tol = AREA_TOL if tol is None else model.check_positive(tol, "tol")
    lam = np.asarray(res.exponents)
    if lam.shape[-1] != 2:
        raise ValueError(f"the area check applies to shell exponents (2 per point), got "
                         f"{lam.shape[-1]}")
    sums = lam.sum(axis=-1)
    return AreaCheck(sums, float(tol), np.abs(sums) <= tol)


def lyapunov_of_map(step, point, periods: int, tangents=None, project=None):
    """Lyapunov exponents (per step) of any differentiable map `step: (d,) -> (d,)`.

    Used for known cases (a rigid rotation: all exponents 0) and for maps built by the
    caller. `tangents`: initial tangent vectors `(d, k)` (default: the identity);
    `project(x, V)`: optional projection applied after each step.

    **Returns:** array `(k,)` of exponents, largest first (by the QR method they come
    out ordered for generic starting vectors).
    """
    periods = model.check_int(periods, "periods", 1)
    x0 = _f64(point)
    V0 = jnp.eye(x0.shape[0]) if tangents is None else _f64(tangents)
    proj = _no_project if project is None else project
    _, logs, _ = jax.jit(lambda x, V: _tangent_run(step, proj, x, V, periods))(x0, V0)
    return np.asarray(logs) / periods


def ftle(points, protocol: Protocol, periods: int):
    """Finite-time Lyapunov exponent on the shell after `periods` periods (per period):
    `log(sigma_max(DP^n E)) / n`, `E` an orthonormal basis of the shell's tangent plane at
    the start (Euclidean norms in space; the product is accumulated with QR
    renormalisation, so long times do not overflow).

    **Returns:** NumPy array of shape `(...)`.
    """
    _check_sym(points, protocol)
    periods = model.check_int(periods, "periods", 1)
    _check_work(_n_points(points), periods, 2, "ftle")
    _, _, lsig = _shell_tangent_jit(_f64(points), _pr(protocol), periods)
    return np.asarray(lsig) / periods


def side_exchange(rbar, protocol: Protocol, periods: int = 1, N: int = 14, M: int = 10):
    """Fraction of the paper's tracers on shell `rbar` (`shells.seed_tracers`, uniform in
    area) that are on the other side of the initial interface `x = 0` after `periods`
    periods: the exchange between the gray and black halves. A property of the map alone;
    a small one-period exchange is a transport barrier of its own (e.g. `theta_z` near 0:
    the x-rotation keeps `x`, so the halves barely exchange whatever the stretching).

    A map that swaps the halves (`f` near 1) exchanges nothing as far as segregation is
    concerned: read `min(f, 1 - f)` as the exchange.

    **Returns:** `f`, a float in `[0, 1]` (about 0.5 for a mixing map after many periods).
    """
    eps = shells.check_shell_protocol(rbar, protocol)
    pts, gray = shells.seed_tracers(rbar, eps, N, M)
    q = np.asarray(exact.period_map(pts, protocol, model.check_int(periods, "periods", 1)))
    return float(np.mean((q[:, 0] >= 0.0) != np.asarray(gray)))
