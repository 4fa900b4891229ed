"""Exact versus integrated: errors, crossing counts and cost of the numerical integrators.

For given points and a blinking protocol, `compare` runs the exact map
(`tumbler_ode.exact`) and an integrator (`tumbler_ode.integrate` with diffrax, or the scipy
reference `tumbler_ode.reference`) and reports

- **per-rotation errors**: each rotation integrated from the *exact* point at its start,
  against the exact rotation (the integrator's accuracy, free of chaotic amplification);
- **per-period errors**: the integrated trajectory (started once, never reset) against the
  exact trajectory after each whole period (grows exponentially with the period count for
  chaotic protocols, see `docs/MODEL.md`, "Chaos");
- **crossing counts** of each rotation against the exact number over (0, theta]
  (`exact.crossing_range`: a mark within 1e-9 in phase of either end may go either way);
- **cost**: steps, right-hand-side evaluations, wall time per trajectory (after a warm-up
  call on the same shapes), and the compile time apart.

`measure` runs one (backend, solver, rtol) combination on one rotation: the building block
of work-precision diagrams (`work_precision`).
"""

from __future__ import annotations

import time
from dataclasses import asdict, dataclass, field

import numpy as np

from . import exact, integrate, model, reference

__all__ = [
    "Measurement",
    "Comparison",
    "random_points",
    "measure",
    "work_precision",
    "compare",
    "format_table",
]

BACKENDS = ("diffrax", "scipy")


random_points = model.random_points  # (kept here: part of this module's API)


@dataclass
class Measurement:
    """Error and cost of one integrator configuration on one rotation of `n_points` points.

    Errors are Euclidean distances to the exact map; `nfev` is per point (mean; -1 where
    the solver does not report it); `wall_per_point` is seconds per trajectory (one
    rotation of one point) measured after a warm-up call; `cpu_per_point` the process CPU
    time of that call per point (all threads; robust to other load on the machine);
    `compile_time` is the first call's extra time (0 for scipy).
    """

    backend: str
    solver: str
    rtol: float
    atol: float
    events: bool
    n_points: int
    max_error: float
    median_error: float
    crossing_mismatches: int
    nfev_mean: float
    steps_mean: float
    rejected_mean: float
    wall_per_point: float
    compile_time: float
    failures: int
    dt: float | None = None
    cpu_per_point: float = float("nan")

    def as_dict(self) -> dict:
        return asdict(self)


def _check_backend(backend: str, solver: str) -> None:
    if backend not in BACKENDS:
        raise ValueError(f"unknown backend {backend!r}: expected one of {BACKENDS}")
    if backend == "scipy" and solver not in reference.METHODS:
        raise ValueError(f"scipy method {solver!r} unknown: expected one of {reference.METHODS}")
    if backend == "diffrax" and solver not in integrate.SOLVERS:
        raise ValueError(f"unknown solver {solver!r}: expected one of {integrate.SOLVERS}")


def _integrate_rotation(points, axis, eps, theta, backend, solver, rtol, atol, events, dt):
    """`(points, nfev, steps, rejected, crossings, success)` of one integrated rotation."""
    if backend == "scipy":
        if not events:
            raise ValueError("the scipy reference always locates the crossings (events=True)")
        if dt is not None:
            raise ValueError("the scipy reference has no fixed-step mode")
        out, st = reference.rotate(points, axis, eps, theta, method=solver, rtol=rtol,
                                   atol=atol, return_stats=True)
        nan = np.full(len(points), np.nan)
        return out, st.nfev, st.steps, nan, st.crossings, st.success
    r = integrate.rotate_with_stats(points, axis, eps, theta, solver=solver, rtol=rtol,
                                    atol=atol, events=events, dt=dt, raise_on_failure=False)
    return (r.points, r.nfev, r.accepted_steps + r.rejected_steps, r.rejected_steps,
            r.crossings, r.success)


def measure(points, axis: str, eps, theta, *, backend: str = "diffrax", solver: str = "tsit5",
            rtol=1e-8, atol=None, events: bool = True, dt=None, repeats: int = 1
            ) -> Measurement:
    """Run one integrator configuration on one rotation and compare with the exact map.

    **Arguments:**

    - `points`: array `(n, 3)`; `axis`, `eps`, `theta`: the rotation.
    - `backend`: `"diffrax"` (batched, `integrate.rotate_with_stats`) or `"scipy"` (a loop
      over points, `reference.rotate`).
    - `solver`: a diffrax solver name (`integrate.SOLVERS`) or a scipy method
      (`reference.METHODS`).
    - `rtol`, `atol` (default `atol = rtol * 1e-2`), `events`, `dt`: integrator options.
    - `repeats`: timed calls after the warm-up (the fastest is kept; diffrax only).

    **Returns:** a `Measurement`. Failed points count in `failures` and are left out of
    the errors.
    """
    _check_backend(backend, solver)
    pts = np.asarray(model.check_points(points), dtype=np.float64).reshape(-1, 3)
    atol = rtol * 1e-2 if atol is None else atol
    args = (pts, axis, eps, theta, backend, solver, rtol, atol, events, dt)
    t0, c0 = time.perf_counter(), time.process_time()
    res = _integrate_rotation(*args)
    first, cpu = time.perf_counter() - t0, time.process_time() - c0
    if backend == "diffrax":
        best = np.inf
        for _ in range(max(1, int(repeats))):
            t0, c0 = time.perf_counter(), time.process_time()
            res = _integrate_rotation(*args)
            dt_wall = time.perf_counter() - t0
            if dt_wall < best:
                best, cpu = dt_wall, time.process_time() - c0
        compile_time = max(first - best, 0.0)
        wall = best
    else:
        compile_time, wall = 0.0, first
    out, nfev, steps, rej, cross, ok = res
    ex = np.asarray(exact.rotate(pts, axis, eps, theta))
    err = np.linalg.norm(out - ex, axis=-1)[ok]
    lo, hi = (np.asarray(a) for a in exact.crossing_range(pts, axis, eps, theta))
    return Measurement(
        backend=backend, solver=solver, rtol=float(rtol), atol=float(atol), events=bool(events),
        n_points=len(pts), max_error=float(err.max()) if err.size else np.nan,
        median_error=float(np.median(err)) if err.size else np.nan,
        crossing_mismatches=int(np.sum(((cross < lo) | (cross > hi)) & ok)) if events else -1,
        nfev_mean=float(np.mean(nfev)), steps_mean=float(np.mean(steps)),
        rejected_mean=float(np.mean(rej)), wall_per_point=wall / len(pts),
        compile_time=compile_time, failures=int(np.sum(~ok)),
        dt=None if dt is None else float(dt), cpu_per_point=cpu / len(pts),
    )


def work_precision(points, axis: str, eps, theta, *, solvers=("tsit5", "dopri8"),
                   rtols=(1e-6, 1e-8, 1e-10, 1e-12), backend: str = "diffrax",
                   events: bool = True, atol_factor: float = 1e-2, repeats: int = 1
                   ) -> list[Measurement]:
    """`measure` for each solver x rtol (atol = rtol * atol_factor): rows of a
    work-precision diagram (error against nfev or wall time per trajectory)."""
    return [
        measure(points, axis, eps, theta, backend=backend, solver=s, rtol=rt,
                atol=rt * atol_factor, events=events, repeats=repeats)
        for s in solvers for rt in rtols
    ]


@dataclass
class Comparison:
    """Exact versus integrated over a protocol (arrays over rotations/periods x points).

    - `rotation_error[k, i]`: error of rotation `k` (z, x, z, x, ...) of point `i`,
      integrated from the exact point at its start;
    - `period_error[n, i]`: error of the integrated trajectory after period `n + 1`;
    - `crossing_mismatch[k]`: points whose located crossing count in rotation `k` differs
      from the exact count;
    - `nfev`, `steps`: per point, summed over the rotations of the per-rotation runs
      (steps: accepted + rejected for diffrax, accepted for scipy);
    - `wall_per_trajectory`: seconds per point for the whole protocol (per-rotation runs,
      after warm-up); `compile_time`: seconds, apart; `failures`: failed point-rotations.
    """

    backend: str
    solver: str
    rtol: float
    atol: float
    events: bool
    eps_z: float
    eps_x: float
    theta_z: float
    theta_x: float
    periods: int
    rotation_error: np.ndarray
    period_error: np.ndarray
    crossing_mismatch: np.ndarray
    nfev: np.ndarray
    steps: np.ndarray
    wall_per_trajectory: float
    compile_time: float
    failures: int
    messages: list[str] = field(default_factory=list)

    def summary(self) -> dict:
        """Max and median of the errors, per rotation and per period, and the cost."""
        def stats(a):
            return [float(np.nanmax(r)) if np.isfinite(r).any() else np.nan for r in a], [
                float(np.nanmedian(r)) if np.isfinite(r).any() else np.nan for r in a]

        rmax, rmed = stats(self.rotation_error)
        pmax, pmed = stats(self.period_error)
        return dict(
            rotation_max=rmax, rotation_median=rmed, period_max=pmax, period_median=pmed,
            crossing_mismatch=self.crossing_mismatch.tolist(),
            nfev_mean=float(np.mean(self.nfev)), steps_mean=float(np.mean(self.steps)),
            wall_per_trajectory=self.wall_per_trajectory, compile_time=self.compile_time,
            failures=self.failures,
        )


def compare(points, eps_z, eps_x, theta_z, theta_x, periods: int = 1, *,
            backend: str = "diffrax", solver: str = "tsit5", rtol=1e-8, atol=None,
            events: bool = True, dt=None) -> Comparison:
    """Run the exact map and an integrator over `periods` periods of the protocol.

    **Arguments:** points `(n, 3)`, the protocol (`eps_z, eps_x, theta_z, theta_x` in
    radians, `periods >= 1`), and the integrator (`backend`, `solver`, `rtol`,
    `atol = rtol * 1e-2` by default, `events`, `dt`) as in `measure`.

    **Returns:** a `Comparison`. Failed solves are counted in `failures`, their errors are
    NaN, and their messages are kept.
    """
    _check_backend(backend, solver)
    pts = np.asarray(model.check_points(points), dtype=np.float64).reshape(-1, 3)
    model.check_protocol(None, eps_z, eps_x, theta_z, theta_x, periods, min_periods=1)
    periods = int(periods)
    atol = rtol * 1e-2 if atol is None else atol
    rot = [("z", eps_z, theta_z), ("x", eps_x, theta_x)]
    opts = (backend, solver, rtol, atol, events, dt)

    # Warm-up (compile) on the shapes used below, timed apart.
    compile_time = 0.0
    if backend == "diffrax":
        t0 = time.perf_counter()
        for axis, e, th in rot:
            _integrate_rotation(pts, axis, e, th, *opts)
        first = time.perf_counter() - t0
        t0 = time.perf_counter()
        for axis, e, th in rot:
            _integrate_rotation(pts, axis, e, th, *opts)
        compile_time = max(first - (time.perf_counter() - t0), 0.0)

    n = len(pts)
    rot_err = np.full((2 * periods, n), np.nan)
    per_err = np.full((periods, n), np.nan)
    mismatch = np.zeros(2 * periods, dtype=np.int64)
    nfev = np.zeros(n)
    steps = np.zeros(n)
    failures = 0
    messages: list[str] = []
    wall = 0.0
    p_exact = pts.copy()
    p_int = pts.copy()
    alive = np.ones(n, dtype=bool)
    for k in range(2 * periods):
        axis, e, th = rot[k % 2]
        # per rotation: from the exact start point
        t0 = time.perf_counter()
        out, nf, st, _, cross, ok = _integrate_rotation(p_exact, axis, e, th, *opts)
        wall += time.perf_counter() - t0
        ex = np.asarray(exact.rotate(p_exact, axis, e, th))
        lo, hi = (np.asarray(a) for a in exact.crossing_range(p_exact, axis, e, th))
        rot_err[k] = np.where(ok, np.linalg.norm(out - ex, axis=-1), np.nan)
        if events:
            mismatch[k] = int(np.sum(((cross < lo) | (cross > hi)) & ok))
        nfev = np.where((nfev < 0) | (nf < 0), -1.0, nfev + nf)
        steps += st
        failures += int(np.sum(~ok))
        if not ok.all():
            messages.append(f"rotation {k} ({axis}): {int(np.sum(~ok))} points failed")
        # per period: the integrated trajectory, never reset
        ok_int = alive & model.in_domain(np.where(np.isfinite(p_int), p_int, 0.0), 1e-6)
        q = np.where(ok_int[:, None], p_int, ex)
        out2 = _integrate_rotation(q, axis, e, th, *opts)
        alive = ok_int & out2[5]
        p_int = np.where(alive[:, None], out2[0], np.nan)
        p_exact = ex
        if k % 2 == 1:
            per_err[k // 2] = np.linalg.norm(p_int - p_exact, axis=-1)
    return Comparison(
        backend=backend, solver=solver, rtol=float(rtol), atol=float(atol), events=bool(events),
        eps_z=float(eps_z), eps_x=float(eps_x), theta_z=float(theta_z),
        theta_x=float(theta_x), periods=periods, rotation_error=rot_err, period_error=per_err,
        crossing_mismatch=mismatch, nfev=nfev, steps=steps, wall_per_trajectory=wall / n,
        compile_time=compile_time, failures=failures, messages=messages,
    )


def format_table(c: Comparison) -> str:
    """A plain-text table of a `Comparison`: errors per rotation and per period, cost."""
    s = c.summary()
    lines = [
        f"{c.backend} {c.solver}  rtol={c.rtol:.0e} atol={c.atol:.0e}  events={c.events}  "
        f"eps_z={c.eps_z:g} eps_x={c.eps_x:g}  theta_z={np.rad2deg(c.theta_z):g} deg "
        f"theta_x={np.rad2deg(c.theta_x):g} deg  points={c.rotation_error.shape[1]}",
        f"{'step':>10} {'max error':>12} {'median error':>13} {'crossing mismatches':>20}",
    ]
    for k in range(2 * c.periods):
        mm = "-" if not c.events else str(int(c.crossing_mismatch[k]))
        lines.append(
            f"{'rot ' + str(k + 1) + ('z' if k % 2 == 0 else 'x'):>10} "
            f"{s['rotation_max'][k]:>12.3e} {s['rotation_median'][k]:>13.3e} {mm:>20}"
        )
    for n in range(c.periods):
        lines.append(
            f"{'period ' + str(n + 1):>10} {s['period_max'][n]:>12.3e} "
            f"{s['period_median'][n]:>13.3e} {'':>20}"
        )
    nfev = "n/a" if s["nfev_mean"] < 0 else f"{s['nfev_mean']:.1f}"
    lines.append(
        f"cost per trajectory ({2 * c.periods} rotations): nfev {nfev}, steps "
        f"{s['steps_mean']:.1f}, wall {1e6 * c.wall_per_trajectory:.1f} us; compile "
        f"{c.compile_time:.2f} s; failures {c.failures}"
    )
    lines += c.messages
    return "\n".join(lines)
