"""Benchmark: error and cost of the integrators against the exact map (work-precision data).

One run, one machine, one rotation (default: about z by 180 deg, eps = 0.15) of the same
random points:

- diffrax, batched (`tumbler_ode.integrators.diffrax_ivp`,
                    jit + vmap), on `--points` points (10,000):
  Tsit5 and Dopri8 with and without event location, Dopri5 with events, for
  rtol in 1e-6 ... 1e-12 (atol = rtol * 1e-2); Kvaerno5 (slow, implicit) on
  `--kvaerno-points` points at rtol 1e-6 and 1e-8;
- the scipy reference (`tumbler_ode.integrators.scipy_ivp`: a Python loop over points,
                       `solve_ivp` with
  terminal events and restarts), DOP853 and RK45, on a subsample of `--scipy-points`
  points (200): per-trajectory cost extrapolated from the subsample (the cost per point
  does not depend on the number of points in a Python loop).

For each configuration: max and median error against `exact.rotate`, crossing mismatches
against `exact.crossings`, mean nfev and steps per trajectory, wall time per trajectory
after a warm-up call (the fastest of `--repeats`) and the process CPU time of that call
(all threads: robust to other load on a shared machine), compile time apart. The speed-up
of the batched diffrax path over scipy DOP853 is read off at equal maximum error (1e-8 by
default) by log-log interpolation of time per trajectory against error, for wall and for
CPU time.

Usage: `python validation/bench_integrate.py [--quick | --full] [--points 10000]
[--scipy-points 200] [--out validation/results]` (writes `OUT/bench_integrate.json`); in
code, `run(mode, out, **options)`.
"""

from __future__ import annotations

import os
import platform
import sys
import time
from pathlib import Path

import harness as V
import jax
import numpy as np

import tumbler_ode
from tumbler_ode.analysis import compare
from tumbler_ode.methods import Diffrax, Scipy


def _wall_at_error(rows, target, key="wall_per_point"):
    """Time per trajectory (`key`: wall or CPU) at max error `target`, log-log interpolated
    over `rows` (sorted by error); `None` if `target` lies outside the measured errors."""
    pts = sorted((r["max_error"], r[key]) for r in rows
                 if np.isfinite(r["max_error"]) and r["max_error"] > 0 and r["failures"] == 0)
    for (e0, w0), (e1, w1) in zip(pts, pts[1:], strict=False):
        if e0 <= target <= e1:
            f = (np.log(target) - np.log(e0)) / (np.log(e1) - np.log(e0)) if e1 > e0 else 0.0
            return float(np.exp(np.log(w0) + f * (np.log(w1) - np.log(w0))))
    return None


FULL = dict(points=10_000, scipy_points=200, kvaerno_points=512, eps=0.15, theta_deg=180.0,
            axis="z", rtols="1e-6,1e-8,1e-10,1e-12", target_error=1e-8, repeats=2, seed=0)
QUICK = dict(points=512, scipy_points=8, kvaerno_points=64, repeats=1)


def run(mode: str, out: Path, **options) -> dict:  # noqa: PLR0915
    """Measure, write `out/bench_integrate.json`, return its content. `options` override
    the mode's settings (`FULL`, or `FULL` updated with `QUICK`)."""
    a = V.settings(mode, FULL, QUICK, options)
    rtols = [float(x) for x in a.rtols.split(",")]
    theta = np.deg2rad(a.theta_deg)
    pts = compare.random_points(a.points, a.seed)
    sub = pts[: a.scipy_points]
    rows = []
    n_rk45 = len([r for r in rtols if r >= 1e-10])  # the bench() calls below, in all:
    done = V.steps(5 * len(rtols) + 2 + len(rtols) + n_rk45, "bench_integrate: configurations",
                   unit="configuration")

    def bench(backend, solver, rtol, events, p, repeats):
        t0 = time.perf_counter()
        method = (Scipy(method=solver, rtol=rtol, atol=rtol * 1e-2) if backend == "scipy" else
                  Diffrax(solver=solver, rtol=rtol, atol=rtol * 1e-2, events=events))
        m = compare.measure(p, a.axis, a.eps, theta, method=method, repeats=repeats)
        d = m.to_dict()
        d["bench_seconds"] = time.perf_counter() - t0
        rows.append(d)
        done.update(1)
        print(f"{backend:>7} {solver:>8} ev={int(events)} rtol={rtol:.0e} n={m.n_points:>6} "
              f"max={m.max_error:.2e} med={m.median_error:.2e} mism={m.crossing_mismatches:>3} "
              f"nfev={m.nfev_mean:8.1f} steps={m.steps_mean:7.1f} "
              f"wall/traj={1e6 * m.wall_per_point:9.2f}us cpu/traj={1e6 * m.cpu_per_point:9.2f}us "
              f"compile={m.compile_time:6.2f}s "
              f"fail={m.failures}", flush=True)

    for solver, events in (("tsit5", True), ("tsit5", False), ("dopri8", True),
                           ("dopri8", False), ("dopri5", True)):
        for rt in rtols:
            bench("diffrax", solver, rt, events, pts, a.repeats)
    for rt in (1e-6, 1e-8):
        bench("diffrax", "kvaerno5", rt, True, pts[: a.kvaerno_points], 1)
    for rt in rtols:
        bench("scipy", "DOP853", rt, True, sub, 1)
    for rt in [r for r in rtols if r >= 1e-10]:  # (n_rk45)
        bench("scipy", "RK45", rt, True, sub[: max(1, len(sub) // 4)], 1)
    done.close()

    # speed-up at equal error
    def sel(backend, solver, events=True):
        return [r for r in rows if r["backend"] == backend and r["solver"] == solver
                and r["events"] == events]

    ref = _wall_at_error(sel("scipy", "DOP853"), a.target_error)
    ref_cpu = _wall_at_error(sel("scipy", "DOP853"), a.target_error, "cpu_per_point")
    speedup = {}
    for solver, events in (("tsit5", True), ("dopri8", True), ("dopri5", True),
                           ("tsit5", False), ("dopri8", False)):
        rs = sel("diffrax", solver, events)
        w = _wall_at_error(rs, a.target_error)
        c = _wall_at_error(rs, a.target_error, "cpu_per_point")
        key = f"{solver}{'' if events else ' (no events)'}"
        speedup[key] = dict(wall_per_point=w, scipy_dop853_wall_per_point=ref,
                            ratio=(ref / w) if (w and ref) else None,
                            cpu_per_point=c, scipy_dop853_cpu_per_point=ref_cpu,
                            cpu_ratio=(ref_cpu / c) if (c and ref_cpu) else None)
    print(f"\nat max error {a.target_error:.0e}: scipy DOP853 "
          + ("n/a" if ref is None else
             f"{1e6 * ref:.1f} us wall, {1e6 * ref_cpu:.1f} us CPU per trajectory"))
    for k, v in speedup.items():
        w, c = v["wall_per_point"], v["cpu_per_point"]
        if w is None or c is None or not v["ratio"] or not v["cpu_ratio"]:
            print(f"  diffrax {k:>20}: error not bracketed")
            continue
        print(f"  diffrax {k:>20}: {1e6 * w:8.2f} us wall ({v['ratio']:.1f}x), "
              f"{1e6 * c:8.2f} us CPU ({v['cpu_ratio']:.1f}x) per trajectory")

    res = dict(
        description="integrators vs exact map: one rotation, error and cost per trajectory",
        axis=a.axis, eps=a.eps, theta_deg=a.theta_deg, points=a.points,
        scipy_points=a.scipy_points, kvaerno_points=a.kvaerno_points, seed=a.seed,
        target_error=a.target_error, rows=rows, speedup_vs_scipy_dop853=speedup,
        notes=("scipy cost per trajectory measured on the subsample (Python loop, cost "
               "linear in points); diffrax wall time after a warm-up call, compile apart"),
        machine=dict(platform=platform.platform(), cpu_count=os.cpu_count(),
                     jax=jax.__version__, devices=[str(d) for d in jax.devices()],
                     tumbler_ode=tumbler_ode.__version__,
                     load_average=os.getloadavg()),
    )
    V.write_json(Path(out) / "bench_integrate.json", res, indent=1)
    return res


def main(argv=None) -> int:
    """`python validation/bench_integrate.py [--quick | --full] [--out DIR] [--points N] ...`"""
    return V.settings_main(__doc__, FULL, run, argv)


if __name__ == "__main__":
    sys.exit(main())
