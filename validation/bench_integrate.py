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

Usage: `python validation/bench_integrate.py [--points 10000] [--scipy-points 200]
[--json validation/results/bench_integrate.json]`
"""

from __future__ import annotations

import argparse
import json
import os
import platform
import time
from pathlib import Path

import jax
import numpy as np

import tumbler_ode
from tumbler_ode.integrators import compare
from tumbler_ode.integrators.methods import Diffrax, Scipy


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


def main(argv=None):
    ap = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    ap.add_argument("--points", type=int, default=10_000)
    ap.add_argument("--scipy-points", type=int, default=200)
    ap.add_argument("--kvaerno-points", type=int, default=512)
    ap.add_argument("--eps", type=float, default=0.15)
    ap.add_argument("--theta-deg", type=float, default=180.0)
    ap.add_argument("--axis", default="z")
    ap.add_argument("--rtols", default="1e-6,1e-8,1e-10,1e-12")
    ap.add_argument("--target-error", type=float, default=1e-8)
    ap.add_argument("--repeats", type=int, default=2)
    ap.add_argument("--seed", type=int, default=0)
    ap.add_argument("--quick", action="store_true", help="small sizes, for a smoke test")
    ap.add_argument("--json", default=str(Path(__file__).parent / "results" /
                                          "bench_integrate.json"))
    a = ap.parse_args(argv)
    if a.quick:
        a.points, a.scipy_points, a.kvaerno_points, a.repeats = 512, 8, 64, 1
    rtols = [float(x) for x in a.rtols.split(",")]
    theta = np.deg2rad(a.theta_deg)
    pts = compare.random_points(a.points, a.seed)
    sub = pts[: a.scipy_points]
    rows = []

    def run(backend, solver, rtol, events, p, repeats):
        t0 = time.perf_counter()
        method = (Scipy(method=solver, rtol=rtol, atol=rtol * 1e-2) if backend == "scipy" else
                  Diffrax(solver=solver, rtol=rtol, atol=rtol * 1e-2, events=events))
        m = compare.measure(p, a.axis, a.eps, theta, method=method, repeats=repeats)
        d = m.to_dict()
        d["bench_seconds"] = time.perf_counter() - t0
        rows.append(d)
        print(f"{backend:>7} {solver:>8} ev={int(events)} rtol={rtol:.0e} n={m.n_points:>6} "
              f"max={m.max_error:.2e} med={m.median_error:.2e} mism={m.crossing_mismatches:>3} "
              f"nfev={m.nfev_mean:8.1f} steps={m.steps_mean:7.1f} "
              f"wall/traj={1e6 * m.wall_per_point:9.2f}us cpu/traj={1e6 * m.cpu_per_point:9.2f}us "
              f"compile={m.compile_time:6.2f}s "
              f"fail={m.failures}", flush=True)

    for solver, events in (("tsit5", True), ("tsit5", False), ("dopri8", True),
                           ("dopri8", False), ("dopri5", True)):
        for rt in rtols:
            run("diffrax", solver, rt, events, pts, a.repeats)
    for rt in (1e-6, 1e-8):
        run("diffrax", "kvaerno5", rt, True, pts[: a.kvaerno_points], 1)
    for rt in rtols:
        run("scipy", "DOP853", rt, True, sub, 1)
    for rt in [r for r in rtols if r >= 1e-10]:
        run("scipy", "RK45", rt, True, sub[: max(1, len(sub) // 4)], 1)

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

    out = dict(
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
    Path(a.json).parent.mkdir(parents=True, exist_ok=True)
    Path(a.json).write_text(json.dumps(out, indent=1))
    print(f"wrote {a.json}")
    return out


if __name__ == "__main__":
    main()
