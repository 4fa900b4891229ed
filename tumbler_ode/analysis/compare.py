"""Exact versus integrated: errors, crossing counts and cost of the numerical integrators.

For given points and a blinking protocol, `compare` runs the exact map
(`tumbler_ode.core.exact`) and an integrator method (`methods.Diffrax` or `methods.Scipy`)
and reports

- **per-rotation errors**: each rotation integrated from the *exact* point at its start,
  against the exact rotation (the integrator's accuracy, free of chaotic amplification);
- **per-period errors**: the integrated trajectory (started once, never reset) against the
  exact trajectory after each whole period (grows exponentially with the period count for
  chaotic protocols, see `docs/MODEL.md`, "Chaos");
- **crossing counts** of each rotation against the exact number over (0, theta]
  (`exact.crossing_range`: a mark within 1e-9 in phase of either end may go either way);
- **cost**: steps, right-hand-side evaluations, wall time per trajectory (after a warm-up
  call on the same shapes), and the compile time apart.

`measure` runs one integrator method on one rotation: the building block
of work-precision diagrams (`work_precision`).
"""

from __future__ import annotations

import time
from dataclasses import asdict, dataclass, field

import numpy as np

from tumbler_ode import guard
from tumbler_ode.core import exact, model
from tumbler_ode.core.protocol import Protocol
from tumbler_ode.methods import Diffrax, Method, as_method

__all__ = [
    "Measurement",
    "Comparison",
    "random_points",
    "measure",
    "work_precision",
    "compare",
    "format_table",
]

random_points = model.random_points  # (kept here: part of this module's API)


@dataclass
class Measurement:
    """Error and cost of one integrator configuration on one rotation of `n_points` points.

    Errors are Euclidean distances to the exact map; `nfev` is per point (mean; -1 where
    the solver does not report it); `wall_per_point` is seconds per trajectory (one
    rotation of one point) measured after a warm-up call; `cpu_per_point` the process CPU
    time of that call per point (all threads; robust to other load on the machine);
    `compile_time` is the first call's extra time (0 for scipy). `method` is the method's
    `describe()` line, `backend` its registry name.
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
    method: str = ""

    def to_dict(self) -> dict:
        """Plain Python for JSON."""
        return asdict(self)


def _integrator(method) -> Method:
    m = as_method(method, default="diffrax")
    if not (m.integrated and m.flowing_layer):
        raise ValueError(f"compare needs an integrator (diffrax or scipy), got {m.name!r}")
    return m


def _labels(m: Method) -> dict:
    o = m.options()
    return dict(backend=m.name, solver=o.get("solver", o.get("method", "")),
                rtol=float(o["rtol"]), atol=float(o["atol"]), events=bool(o.get("events", True)),
                dt=None if o.get("dt") is None else float(o["dt"]), method=m.describe())


def measure(points, axis: str, eps, theta, *, method: Method | str = "diffrax",
            repeats: int = 1) -> Measurement:
    """Run one integrator configuration on one rotation and compare with the exact map.

    **Arguments:**

    - `points`: array `(n, 3)`; `axis`, `eps`, `theta`: the rotation.
    - `method`: an integrator `Method` (`Diffrax(...)`, batched; `Scipy(...)`, a loop over
      points) or its registry name.
    - `repeats`: timed calls after the warm-up (the fastest is kept; diffrax only).

    **Returns:** a `Measurement`. Failed points count in `failures` and are left out of
    the errors.
    """
    m = _integrator(method)
    pts = np.asarray(model.check_points(points), dtype=np.float64).reshape(-1, 3)
    t0, c0 = time.perf_counter(), time.process_time()
    res = m.rotate(pts, axis, eps, theta)
    first, cpu = time.perf_counter() - t0, time.process_time() - c0
    if m.compiled:
        best = np.inf
        for _ in range(max(1, int(repeats))):
            t0, c0 = time.perf_counter(), time.process_time()
            res = m.rotate(pts, axis, eps, theta)
            dt_wall = time.perf_counter() - t0
            if dt_wall < best:
                best, cpu = dt_wall, time.process_time() - c0
        compile_time = max(first - best, 0.0)
        wall = best
        rej = res.rejected_steps
    else:
        compile_time, wall = 0.0, first
        rej = np.full(len(pts), np.nan)
    ok = res.success
    ex = np.asarray(exact.rotate(pts, axis, eps, theta))
    err = np.linalg.norm(res.points - ex, axis=-1)[ok]
    lo, hi = (np.asarray(a) for a in exact.crossing_range(pts, axis, eps, theta))
    lab = _labels(m)
    cross = res.crossings
    return Measurement(
        n_points=len(pts), max_error=float(err.max()) if err.size else np.nan,
        median_error=float(np.median(err)) if err.size else np.nan,
        crossing_mismatches=(int(np.sum(((cross < lo) | (cross > hi)) & ok))
                             if lab["events"] else -1),
        nfev_mean=float(np.mean(res.nfev)),
        steps_mean=float(np.mean(res.accepted_steps + res.rejected_steps)),
        rejected_mean=float(np.mean(rej)), wall_per_point=wall / len(pts),
        compile_time=compile_time, failures=int(np.sum(~ok)), cpu_per_point=cpu / len(pts),
        **lab,
    )


def work_precision(points, axis: str, eps, theta, *, methods, repeats: int = 1
                   ) -> list[Measurement]:
    """`measure` for each method of `methods` (e.g. `[Diffrax(solver=s, rtol=r,
    atol=r * 1e-2) for s in ... for r in ...]`): rows of a work-precision diagram (error
    against nfev or wall time per trajectory)."""
    return [measure(points, axis, eps, theta, method=m, repeats=repeats) for m in methods]


@dataclass
class Comparison:
    """Exact versus integrated over a protocol (arrays over rotations/periods x points).

    - `rotation_error[k, i]`: error of rotation `k` (in the protocol's order) of point
      `i`, integrated from the exact point at its start;
    - `period_error[n, i]`: error of the integrated trajectory after period `n + 1`;
    - `crossing_mismatch[k]`: points whose located crossing count in rotation `k` differs
      from the exact count;
    - `nfev`, `steps`: per point, summed over the rotations of the per-rotation runs
      (steps: accepted + rejected for diffrax, accepted for scipy);
    - `wall_per_trajectory`: seconds per point for the whole protocol (per-rotation runs,
      after warm-up); `compile_time`: seconds, apart; `failures`: failed point-rotations.
    """

    method: str
    backend: str
    solver: str
    rtol: float
    atol: float
    events: bool
    protocol: Protocol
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

    def to_dict(self) -> dict:
        """The summary, the method and the protocol, as plain Python for JSON."""
        return dict(method=self.method, protocol=self.protocol.to_dict(),
                    periods=self.periods, **self.summary(), messages=list(self.messages))


@guard.interruptible_api  # Ctrl-C ends the compiled call at once
def compare(points, protocol: Protocol, periods: int = 1, *,
            method: Method | str | None = None) -> Comparison:
    """Run the exact map and an integrator over `periods` periods of the protocol.

    **Arguments:** points `(n, 3)`, the `Protocol`, `periods >= 1`, and the integrator
    `method` (default `Diffrax(rtol=1e-8, atol=1e-10)`).

    **Returns:** a `Comparison`. Failed solves are counted in `failures`, their errors are
    NaN, and their messages are kept.
    """
    m = _integrator(Diffrax(rtol=1e-8, atol=1e-10) if method is None else method)
    pts = np.asarray(model.check_points(points), dtype=np.float64).reshape(-1, 3)
    exact.check_protocol(None, protocol, periods, min_periods=1)
    periods = int(periods)
    # the integrator (and the exact map) over every rotation of every point, before any
    # solve: above the budget only inside guard.allow_large()
    guard.check_work(2.0 * periods * len(pts), 2.0 * periods * len(pts) * 8 * 4 +
                     len(pts) * 24 * 16, f"compare of {len(pts)} point(s) x {periods} "
                     "period(s)", method=m.name,
                     override="guard.allow_large()")
    rot = list(protocol.steps())
    lab = _labels(m)

    # Warm-up (compile) on the shapes used below, timed apart.
    compile_time = 0.0
    if m.compiled:
        t0 = time.perf_counter()
        for axis, e, th in rot:
            m.rotate(pts, axis, e, th)
        first = time.perf_counter() - t0
        t0 = time.perf_counter()
        for axis, e, th in rot:
            m.rotate(pts, axis, e, th)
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
        r = m.rotate(p_exact, axis, e, th)
        wall += time.perf_counter() - t0
        ok = r.success
        ex = np.asarray(exact.rotate(p_exact, axis, e, th))
        lo, hi = (np.asarray(a) for a in exact.crossing_range(p_exact, axis, e, th))
        rot_err[k] = np.where(ok, np.linalg.norm(r.points - ex, axis=-1), np.nan)
        if lab["events"]:
            mismatch[k] = int(np.sum(((r.crossings < lo) | (r.crossings > hi)) & ok))
        nfev = np.where((nfev < 0) | (r.nfev < 0), -1.0, nfev + r.nfev)
        steps += r.accepted_steps + r.rejected_steps
        failures += int(np.sum(~ok))
        if not ok.all():
            messages.append(f"rotation {k} ({axis}): {int(np.sum(~ok))} points failed")
        # per period: the integrated trajectory, never reset
        ok_int = alive & model.in_domain(np.where(np.isfinite(p_int), p_int, 0.0), 1e-6)
        q = np.where(ok_int[:, None], p_int, ex)
        r2 = m.rotate(q, axis, e, th)
        alive = ok_int & r2.success
        p_int = np.where(alive[:, None], r2.points, np.nan)
        p_exact = ex
        if k % 2 == 1:
            per_err[k // 2] = np.linalg.norm(p_int - p_exact, axis=-1)
    return Comparison(
        method=lab["method"], backend=lab["backend"], solver=lab["solver"], rtol=lab["rtol"],
        atol=lab["atol"], events=lab["events"], protocol=protocol, periods=periods,
        rotation_error=rot_err, period_error=per_err, crossing_mismatch=mismatch, nfev=nfev,
        steps=steps, wall_per_trajectory=wall / n, compile_time=compile_time,
        failures=failures, messages=messages,
    )


def format_table(c: Comparison) -> str:
    """A plain-text table of a `Comparison`: errors per rotation and per period, cost."""
    s = c.summary()
    lines = [
        f"{c.backend} {c.solver}  rtol={c.rtol:.0e} atol={c.atol:.0e}  events={c.events}  "
        f"{c.protocol}  points={c.rotation_error.shape[1]}",
        f"{'step':>10} {'max error':>12} {'median error':>13} {'crossing mismatches':>20}",
    ]
    for k in range(2 * c.periods):
        mm = "-" if not c.events else str(int(c.crossing_mismatch[k]))
        lines.append(
            f"{'rot ' + str(k + 1) + c.protocol.steps()[k % 2][0]:>10} "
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
