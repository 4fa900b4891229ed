"""scipy reference integrator: `solve_ivp` with terminal events at `y = -delta` and restarts.

This is the baseline a user would otherwise write, and an integration path fully
independent of JAX: one region at a time (the field of that region is smooth), a
terminal event on `g = y + delta(u, w)` stops the solve at the boundary, and the solve
restarts in the other region from the located point. The right-hand side is
`tumbler_ode.model.velocity_plane` evaluated with NumPy scalars.

Methods: any `solve_ivp` method; the project uses `"RK45"`, `"DOP853"`, `"Radau"`, `"LSODA"`.
"""

from __future__ import annotations

import time
from dataclasses import dataclass, field

import numpy as np
from scipy.integrate import solve_ivp

from . import model

__all__ = ["METHODS", "RotationStats", "rotate", "period_map", "rotate_point_plane"]

METHODS = ("RK45", "DOP853", "Radau", "LSODA")

#: Upper bound on region segments in one rotation (guards against chattering).
MAX_SEGMENTS = 100_000


@dataclass
class RotationStats:
    """Per-point cost and outcome of scipy solves (arrays of shape `(n_points,)`).

    `nfev`: right-hand-side evaluations; `njev`: Jacobian evaluations (implicit methods);
    `crossings`: located boundary crossings; `success`: every segment succeeded;
    `wall_time`: seconds of the whole call; `crossing_residual`: the largest `|y + delta|`
    at a located crossing, per point (0 where there was none); `steps`: accepted steps.
    """

    nfev: np.ndarray
    njev: np.ndarray
    crossings: np.ndarray
    success: np.ndarray
    crossing_residual: np.ndarray
    wall_time: float = 0.0
    messages: list[str] = field(default_factory=list)
    steps: np.ndarray | None = None

    def __post_init__(self):
        if self.steps is None:
            self.steps = np.zeros(len(self.nfev), dtype=np.int64)

    @classmethod
    def empty(cls, n: int) -> RotationStats:
        z = np.zeros(n, dtype=np.int64)
        return cls(z.copy(), z.copy(), z.copy(), np.ones(n, bool), np.zeros(n))

    def __iadd__(self, other: RotationStats) -> RotationStats:
        self.nfev += other.nfev
        self.steps += other.steps
        self.njev += other.njev
        self.crossings += other.crossings
        self.success &= other.success
        self.crossing_residual = np.maximum(self.crossing_residual, other.crossing_residual)
        self.wall_time += other.wall_time
        self.messages += other.messages
        return self


def _check_method(method):
    if not isinstance(method, str) or method not in METHODS:
        raise ValueError(f"unknown scipy method {method!r}: expected one of {METHODS}")


def rotate_point_plane(u, y, w, eps, theta, method="DOP853", rtol=1e-12, atol=1e-14):
    """Integrate one point through a rotation by `theta` in plane coordinates.

    **Returns:** `(u, y, nfev, njev, crossings, success, max_residual, message, steps)`;
    `u, y` are NaN if the solve failed.
    """
    t, state = 0.0, np.array([u, y], dtype=np.float64)
    layer = bool(model.in_layer_plane(u, y, w, eps))
    nfev = njev = ncross = nsteps = 0
    resid = 0.0
    ok, msg = True, ""

    def g(_t, s):
        return s[1] + model.delta_plane(s[0], w, eps)

    g.terminal = True
    for _ in range(MAX_SEGMENTS):
        if t >= theta:
            break
        region = layer

        def rhs(_t, s, region=region):
            du, dy, _ = model.velocity_plane(s[0], s[1], w, eps, region)
            return np.array([du, dy])

        # bulk -> layer: g increases through 0; layer -> bulk: g decreases through 0.
        g.direction = -1.0 if region else 1.0
        sol = solve_ivp(
            rhs, (t, theta), state, method=method, rtol=rtol, atol=atol, events=g,
            dense_output=False,
        )
        nfev += sol.nfev
        nsteps += len(sol.t) - 1
        njev += getattr(sol, "njev", 0)
        if sol.status < 0:
            ok, msg = False, sol.message
            state = sol.y[:, -1]
            break
        if sol.status == 1 and sol.t_events[0].size:
            t = float(sol.t_events[0][0])
            state = sol.y_events[0][0].copy()
            ncross += 1
            resid = max(resid, abs(g(t, state)))
            layer = not region
        else:
            t = theta
            state = sol.y[:, -1]
    if ok and t < theta:
        ok, msg = False, f"more than {MAX_SEGMENTS} region segments"
    if not ok:
        state = np.full(2, np.nan)
    return state[0], state[1], nfev, njev, ncross, ok, resid, msg, nsteps


def rotate(points, axis: str, eps, theta, *, method="DOP853", rtol=1e-10, atol=1e-12,
           return_stats=False):
    """Rotate points about `axis` by `theta` with scipy `solve_ivp` and event location.

    **Arguments:** as `tumbler_ode.exact.rotate`, plus `method` (a `solve_ivp` method),
    `rtol`, `atol`, and `return_stats` (also return a `RotationStats`).

    **Returns:** the rotated points (NumPy, same shape), and the stats if asked.
    A failed solve raises `RuntimeError` unless `return_stats=True`, in which case the
    failure is reported in `stats.success` and `stats.messages` and the point is NaN.
    """
    model.check_axis(axis)
    model.check_points(points)
    model.check_eps(eps)
    model.check_theta(theta)
    _check_method(method)
    p = np.array(points, dtype=np.float64)
    flat = p.reshape(-1, 3)
    stats = RotationStats.empty(len(flat))
    t0 = time.perf_counter()
    u, y, w = model.to_plane(flat, axis)
    out = flat.copy()
    ou, oy = np.empty(len(flat)), np.empty(len(flat))
    for i in range(len(flat)):
        res = rotate_point_plane(u[i], y[i], w[i], float(eps), float(theta), method, rtol, atol)
        ou[i], oy[i] = res[0], res[1]
        stats.nfev[i], stats.njev[i], stats.crossings[i] = res[2], res[3], res[4]
        stats.success[i], stats.crossing_residual[i] = res[5], res[6]
        stats.steps[i] = res[8]
        if not res[5]:
            stats.messages.append(f"point {i}: {res[7]}")
    out = model.from_plane(ou, oy, w, axis)
    out[~stats.success] = np.nan
    stats.wall_time = time.perf_counter() - t0
    if not stats.success.all() and not return_stats:
        raise RuntimeError("scipy solve failed: " + "; ".join(stats.messages[:3]))
    out = out.reshape(p.shape)
    return (out, stats) if return_stats else out


def period_map(points, eps_z, eps_x, theta_z, theta_x, periods=1, *, method="DOP853",
               rtol=1e-10, atol=1e-12, return_stats=False):
    """`periods` blinking periods (z then x) with the scipy integrator; see `rotate`."""
    model.check_points(points)
    p = np.array(points, dtype=np.float64)
    shape = p.shape
    p = p.reshape(-1, 3)
    stats = RotationStats.empty(len(p))
    for _ in range(int(periods)):
        for axis, eps, theta in (("z", eps_z, theta_z), ("x", eps_x, theta_x)):
            alive = stats.success.copy()  # failed points stay NaN, are not integrated on
            q, st = rotate(p[alive], axis, eps, theta, method=method, rtol=rtol, atol=atol,
                           return_stats=True)
            p[alive] = q
            full = RotationStats.empty(len(p))
            for name in ("nfev", "njev", "crossings", "success", "crossing_residual",
                         "steps"):
                getattr(full, name)[alive] = getattr(st, name)
            full.wall_time, full.messages = st.wall_time, st.messages
            stats += full
    p = p.reshape(shape)
    if not stats.success.all() and not return_stats:
        raise RuntimeError("scipy solve failed: " + "; ".join(stats.messages[:3]))
    return (p, stats) if return_stats else p
