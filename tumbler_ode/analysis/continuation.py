"""Continuation of periodic orbits of the map on an invariant shell in one parameter.

A period-`k` orbit of the period map `P` restricted to the shell `Rbar` (symmetric
protocol `eps_z == eps_x == eps`) is followed as one of the parameters `rbar`, `eps`,
`theta_z`, `theta_x` changes, by **pseudo-arclength continuation** on the exact map
(`tumbler_ode.core.exact`) with its autodiff Jacobian:

- unknowns `z = (q, lam)`, `q` in R^3 and the parameter `lam`; equations
  `H(z) = [E(q)^T (P^k(q; lam) - q); shell_label(q) - Rbar] = 0` (3 equations: the fixed-point
  condition in the tangent plane of the shell, `E` from `shells.tangent_frame`, and
  the shell constraint), so the branch is a curve in R^4;
- predictor: a step `ds` along the unit tangent `t` (the null vector of the 3x4 Jacobian
  `DH`, by SVD, oriented like the previous one); corrector: Newton on `H(z) = 0`,
  `t . (z - z_pred) = 0`. Unlike natural-parameter continuation it passes folds
  (saddle-nodes, where `lam` turns back);
- step control: the step is halved when the corrector fails (more than 12 iterations or a
  residual above `1e-11`) and grows by 1.3 after easy steps, between `min_step` and `step`.

Along the branch the module records the point, the trace and determinant of the 2x2
tangent-space Jacobian of `P^k`, the stability class and the region pattern (which of the
`2k` positions before a rotation lie in the flowing layer). Between two branch points it
detects and locates (secant iteration at fixed parameter):

- `trace = 2`: **saddle-node** (fold or pitchfork: an eigenvalue 1);
- `trace = -2`: **period-doubling** (an eigenvalue -1: a period-`2k` orbit is born);
- `trace = -1`: the **1:3 resonance** (eigenvalues `exp(+-2 pi i/3)`);
- `trace = 0`: the **1:4 resonance** (eigenvalues `+-i`);
- a change of the region pattern: a **border collision** (an orbit point crosses the
  layer/bulk boundary, where the map is not differentiable and the trace may jump). A trace
  event in the same interval is flagged `smooth=False`: it may be a jump, not a crossing.
"""

from __future__ import annotations

import functools
import math
from typing import NamedTuple, cast

import jax
import jax.numpy as jnp
import numpy as np

from tumbler_ode.analysis import stability
from tumbler_ode.core import exact, model, shells
from tumbler_ode.core.protocol import Protocol

__all__ = [
    "PARAMETERS",
    "EVENTS",
    "BranchEvent",
    "Branch",
    "continue_orbit",
]

#: The parameters that can be continued (angles in radians).
PARAMETERS = ("rbar", "eps", "theta_z", "theta_x")

#: Trace values of the detected bifurcations and resonances, and their labels.
EVENTS = {2.0: "saddle-node", -2.0: "period-doubling", -1.0: "1:3 resonance",
          0.0: "1:4 resonance"}

_TOL = 1e-11


class BranchEvent(NamedTuple):
    """A bifurcation, resonance or border collision located on a branch.

    - `kind`: `"saddle-node"`, `"period-doubling"`, `"1:3 resonance"`, `"1:4 resonance"`
      or `"border collision"`;
    - `value`: the parameter value (radians for angles);
    - `trace`: the trace there (the target value for a located trace event);
    - `point`: `(3,)` the orbit point there;
    - `smooth`: `False` when the interval also holds a border collision (the trace may have
      jumped through the value rather than crossed it).
    """

    kind: str
    value: float
    trace: float
    point: np.ndarray
    smooth: bool


class Branch(NamedTuple):
    """A continued branch of a period-`period` orbit.

    - `parameter`: the name of the continued parameter (`PARAMETERS`);
    - `values` `(n,)`: the parameter along the branch (radians for angles);
    - `points` `(n, 3)`, `trace`, `det`, `residual` `(n,)`, `kind` `(n,)` (stability class,
      `stability.classify_trace`), `pattern` `(n, 2 period)` (region pattern);
    - `events`: list of `BranchEvent`, in branch order;
    - `stopped`: why the continuation ended (`"reached stop"`, `"max_steps"`, ...);
    - `period`, `rbar`, `protocol`: the orbit's period and the starting shell and protocol.
    """

    parameter: str
    values: np.ndarray
    points: np.ndarray
    trace: np.ndarray
    det: np.ndarray
    residual: np.ndarray
    kind: np.ndarray
    pattern: np.ndarray
    events: list
    stopped: str
    period: int
    rbar: float
    protocol: Protocol


def _setting(lam, rbar, protocol: Protocol, parameter: str):
    """`(rbar, protocol)` with `parameter` set to `lam` (traceable)."""
    if parameter == "rbar":
        return lam, protocol
    if parameter == "eps":
        return rbar, Protocol(lam, lam, protocol.theta_z, protocol.theta_x, protocol.order)
    if parameter == "theta_z":
        return rbar, Protocol(protocol.eps_z, protocol.eps_x, lam, protocol.theta_x,
                              protocol.order)
    return rbar, Protocol(protocol.eps_z, protocol.eps_x, protocol.theta_z, lam,
                          protocol.order)


def _H(z, rbar, protocol, parameter, k):
    q, lam = z[:3], z[3]
    rb, p = _setting(lam, rbar, protocol, parameter)
    eps = p.eps_z
    E = shells.tangent_frame(q, eps)
    f = exact.period_map_unchecked(q, p, k)
    return jnp.concatenate([E.T @ (f - q), jnp.array([shells.shell_label(q, eps) - rb])])


@functools.partial(jax.jit, static_argnums=(3,))
def _correct(z0, a, rbar, parameter, protocol, k):
    """Newton on `[H(z); a . (z - z0)] = 0`; returns `(z, max(|H|, |P^k(q) - q|),
    iterations)`."""
    def body(c):
        z, _, i = c
        h = _H(z, rbar, protocol, parameter, k)
        D = jax.jacfwd(_H)(z, rbar, protocol, parameter, k)
        A = jnp.concatenate([D, a[None, :]], axis=0)
        b = -jnp.concatenate([h, jnp.array([jnp.dot(a, z - z0)])])
        dz = jnp.linalg.solve(A, b)
        n = jnp.linalg.norm(dz)
        dz = jnp.where(n > 0.05, dz * (0.05 / jnp.where(n > 0, n, 1.0)), dz)
        return z + dz, n, i + 1

    def cond(c):
        _, n, i = c
        return (i < 20) & (n > 1e-15) & jnp.isfinite(n)

    z, _, it = jax.lax.while_loop(cond, body, (z0, jnp.float64(1.0), 0))
    # |H| and the full residual |P^k(q) - q| (E^T (f - q) = 0 alone would also accept an
    # image straight across the shell, f - q along the normal)
    rb, p = _setting(z[3], rbar, protocol, parameter)
    full = jnp.linalg.norm(exact.period_map_unchecked(z[:3], p, k) - z[:3])
    h = jnp.linalg.norm(_H(z, rbar, protocol, parameter, k))
    return z, jnp.maximum(h, full), it


@functools.partial(jax.jit, static_argnums=(2,))
def _tangent(z, rbar, parameter, protocol, k):
    D = jax.jacfwd(_H)(z, rbar, protocol, parameter, k)
    return jnp.linalg.svd(D)[2][-1]


@functools.partial(jax.jit, static_argnums=(2, 4))
def _stability(z, rbar, parameter, protocol, k):
    """Trace, determinant, residual `|P^k(q) - q|` and the region pattern at `z`."""
    q, lam = z[:3], z[3]
    rb, p = _setting(lam, rbar, protocol, parameter)
    eps = p.eps_z
    J = jax.jacfwd(lambda a: exact.period_map_unchecked(a, p, k))(q)
    E0 = shells.tangent_frame(q, eps)
    f = exact.period_map_unchecked(q, p, k)
    E1 = shells.tangent_frame(f, eps)
    M = E1.T @ J @ E0
    yc = shells.y_c(rb, eps)

    def one(c, _):
        x, y, z_ = c
        (a0, e0, t0), (a1, e1, t1) = p.steps()
        pt = exact.rotate_unchecked(jnp.stack((x, y, z_)), a0, e0, t0)
        y1 = pt[1]
        pt = exact.rotate_unchecked(pt, a1, e1, t1)
        return (pt[0], pt[1], pt[2]), jnp.stack((y, y1))

    _, ys = jax.lax.scan(one, (q[0], q[1], q[2]), None, length=k)
    return (jnp.trace(M), jnp.linalg.det(M), jnp.linalg.norm(f - q),
            (ys.ravel() > yc))


def _check_parameter_value(parameter, v, rbar, protocol):
    """A `ValueError` naming the parameter when `v` is outside its range."""
    if parameter == "rbar":
        e = float(protocol.eps_z)
        if not (e < v < 1.0):
            raise ValueError(f"stop for rbar must lie in (eps, 1) = ({e!r}, 1), got {v!r}")
    elif parameter == "eps":
        if not (0.0 < v < min(1.0, float(rbar))):
            raise ValueError(f"stop for eps must lie in (0, rbar) = (0, {float(rbar)!r}), "
                             f"got {v!r}")
    elif not (0.0 <= v <= model.THETA_MAX):
        raise ValueError(f"stop for {parameter} must lie in [0, {model.THETA_MAX:g}] rad "
                         f"(radians; {math.degrees(v):g} deg given), got {v!r}")


def _in_range(parameter, v, rbar, protocol) -> bool:
    try:
        _check_parameter_value(parameter, v, rbar, protocol)
        return True
    except ValueError:
        return False


def continue_orbit(q0, rbar, protocol: Protocol, period: int = 1, parameter: str = "rbar",
                   stop: float | None = None, step: float = 0.01, *,
                   min_step: float = 1e-5, max_steps: int = 2000,
                   locate: bool = True) -> Branch:
    """Follow the period-`period` orbit through `q0` as `parameter` goes to `stop`.

    **Arguments:**

    - `q0`: `(3,)`, a point of the orbit on shell `rbar` (corrected by Newton first, so an
      approximate point is fine, e.g. from `periodic_orbits.periodic_orbits`).
    - `rbar`: the shell, in `(eps, 1)`.
    - `protocol`: a symmetric `Protocol`.
    - `period`: the orbit's period `k >= 1`.
    - `parameter`: `"rbar"`, `"eps"` (both layer depths), `"theta_z"` or `"theta_x"`
      (radians).
    - `stop`: the parameter value to reach (its side of the start sets the direction;
      radians for the angles).
    - `step`: the largest pseudo-arclength step (in the units of `(q, parameter)`).
    - `min_step`: the continuation stops when the step has to shrink below it.
    - `max_steps`: the most steps taken.
    - `locate`: refine the parameter of each trace event by a secant iteration (else linear
      interpolation).

    **Returns:** a `Branch`, from the start (the corrected `q0`) to `stop` or to where it
    ended (`Branch.stopped` says why).
    """
    q0 = model.check_point(q0, "q0")
    shells.check_shell_protocol(rbar, protocol)
    k = model.check_int(period, "period", 1)
    if parameter not in PARAMETERS:
        raise ValueError(f"parameter must be one of {PARAMETERS}, got {parameter!r}")
    step = model.check_positive(step, "step")
    min_step = model.check_positive(min_step, "min_step")
    max_steps = model.check_int(max_steps, "max_steps", 1)
    p = exact.f64_protocol(protocol)
    lam0 = {"rbar": float(rbar), "eps": float(cast(float, protocol.eps_z)),
            "theta_z": float(cast(float, protocol.theta_z)),
            "theta_x": float(cast(float, protocol.theta_x))}[parameter]
    if stop is None:
        raise ValueError("stop must be given: the parameter value to continue to")
    try:
        stop = float(stop)
    except (TypeError, ValueError):
        raise ValueError(f"stop must be a number, got {stop!r}") from None
    _check_parameter_value(parameter, stop, rbar, protocol)
    rb = jnp.float64(rbar)
    args = (rb, parameter, p, k)
    e4 = jnp.array([0.0, 0.0, 0.0, 1.0])
    z, h, _ = _correct(jnp.concatenate([jnp.asarray(q0), jnp.array([lam0])]), e4, *args)
    if not (float(h) <= _TOL):
        raise ValueError(f"q0 is not close to a period-{k} point of shell rbar={float(rbar)!r}"
                         f": Newton left a residual {float(h):.3g}")
    direction = 1.0 if stop >= lam0 else -1.0
    t = np.asarray(_tangent(z, rb, parameter, p, k))
    if t[3] * direction < 0:
        t = -t
    zs = [np.asarray(z)]
    ds = step
    stopped = "max_steps"
    for _ in range(max_steps):
        if (zs[-1][3] - stop) * direction >= -1e-12 * max(1.0, abs(stop)):
            stopped = "reached stop"
            break
        zc = zs[-1]
        zp = zc + ds * t
        constraint = t
        if (zp[3] - stop) * direction > 0 and abs(t[3]) > 1e-3:
            # land on stop: shorten the step so that the predicted parameter is stop, and
            # correct with the parameter held there (the natural-parameter constraint, as
            # for the start point; the branch is not at a fold, |t_lambda| > 1e-3). The
            # pseudo-arclength corrector would move the parameter off stop by a hair, and
            # the next step would add a near-duplicate point to close the gap.
            ds_stop = (stop - zc[3]) / t[3]
            if 0 < ds_stop < ds:
                zp = zc + ds_stop * t
                zp[3] = stop
                constraint = np.asarray(e4)
        zn, hn, it = _correct(jnp.asarray(zp), jnp.asarray(constraint), *args)
        zn = np.asarray(zn)
        ok = (float(hn) <= _TOL and np.all(np.isfinite(zn))
              and np.linalg.norm(zn - zc) <= 2.0 * ds
              and _in_range(parameter, float(zn[3]), rbar, protocol)
              and float(zn @ zn - zn[3] ** 2) <= 1.0 and zn[1] <= 0.0)
        if not ok:
            if not _in_range(parameter, float(zp[3]), rbar, protocol):
                stopped = "left the parameter range"
                break
            ds *= 0.5
            if ds < min_step:
                stopped = "step below min_step (corrector failed)"
                break
            continue
        tn = np.asarray(_tangent(jnp.asarray(zn), rb, parameter, p, k))
        if tn @ t < 0:
            tn = -tn
        zs.append(zn)
        t = tn
        if int(it) <= 4:
            ds = min(step, ds * 1.3)
    Z = np.array(zs)
    stab = [tuple(np.asarray(a) for a in _stability(jnp.asarray(zz), rb, parameter, p, k))
            for zz in Z]
    trace = np.array([s[0] for s in stab], dtype=float)
    det = np.array([s[1] for s in stab], dtype=float)
    res = np.array([s[2] for s in stab], dtype=float)
    pattern = np.array([s[3] for s in stab], dtype=bool).reshape(len(Z), 2 * k)
    events = _events(Z, trace, pattern, args, locate)
    return Branch(parameter, Z[:, 3].copy(), Z[:, :3].copy(), trace, det, res,
                  stability.classify_trace(trace) if len(trace) else np.array([], str), pattern,
                  events, stopped, k, float(rbar), protocol)


def _events(Z, trace, pattern, args, locate):
    out = []
    for i in range(len(Z) - 1):
        border = not np.array_equal(pattern[i], pattern[i + 1])
        if border:
            out.append(BranchEvent("border collision", 0.5 * (Z[i, 3] + Z[i + 1, 3]),
                                   math.nan, 0.5 * (Z[i, :3] + Z[i + 1, :3]), False))
        for c, name in EVENTS.items():
            a, b = trace[i] - c, trace[i + 1] - c
            if not (a * b < 0):
                continue
            f = a / (a - b)
            z = Z[i] + f * (Z[i + 1] - Z[i])
            if locate:
                z = _secant(Z[i], Z[i + 1], a, b, c, args)
            out.append(BranchEvent(name, float(z[3]), c, np.asarray(z[:3]), not border))
    return out


def _secant(z0, z1, a, b, c, args, iters: int = 8):
    """Parameter of `trace = c` between branch points `z0`, `z1` (traces `c + a`, `c + b`),
    by regula falsi on the parameter with a natural-parameter corrector."""
    rb, parameter, p, k = args
    e4 = jnp.array([0.0, 0.0, 0.0, 1.0])
    lo, hi = (z0, a), (z1, b)
    z = z0 + a / (a - b) * (z1 - z0)
    for _ in range(iters):
        zc, h, _ = _correct(jnp.asarray(z), e4, *args)
        if not float(h) <= _TOL:
            break
        zc = np.asarray(zc)
        tr = float(_stability(jnp.asarray(zc), rb, parameter, p, k)[0]) - c
        z = zc
        if abs(tr) < 1e-12:
            break
        if tr * lo[1] < 0:
            hi = (zc, tr)
        else:
            lo = (zc, tr)
        f = lo[1] / (lo[1] - hi[1])
        z = lo[0] + f * (hi[0] - lo[0])
    return z
