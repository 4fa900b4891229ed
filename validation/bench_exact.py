"""Benchmark: single-rotation maps per second of the exact map against plain NumPy.

Measures, in one run and on the same points (default 196,000 points x 20 periods,
float64, after compilation, minimum of repeats):

- `exact.period_map` (public API, `(n, 3)` arrays) and `exact.period_map_components`
  (structure of arrays, the fast path used by the mixing sweep) and `exact.rotate`;
- the same closed form with XLA's library `atan2`/`sin`/`cos` (`MATH["libm"]`);
- the baseline: a plain vectorised NumPy transcription of MODEL.md's formulas (as a user
  would write them: `arcsin` phases), timed on the same points;

and prints the throughput ratios, the agreement of the fast path with the libm path and
with the NumPy baseline, a 50-digit mpmath arbitration on the points where they disagree
most, and how far the fast path is from this machine's arithmetic limit (XLA's flop count
per map times the measured peak flop rate of a fused FMA kernel).

Usage: `python validation/bench_exact.py [--points 196000] [--periods 20] [--json PATH]`
"""

from __future__ import annotations

import argparse
import json
import os
import platform
import time
from pathlib import Path

import jax
import jax.numpy as jnp
import numpy as np

import tumbler_ode
from tumbler_ode import exact, mpref
from tumbler_ode.model import random_points

THETA_Z, THETA_X, EPS = np.deg2rad(45.0), np.deg2rad(65.0), 0.15


# ---------------------------------------------------------------------------------------
# The NumPy baseline: MODEL.md's formulas written out plainly.
# ---------------------------------------------------------------------------------------


def numpy_rotate_plane(u, y, w, eps, theta):
    L2 = np.maximum(1 - w * w, 0)
    L = np.sqrt(L2)
    d = eps * np.sqrt(np.maximum(L2 - u * u, 0))
    layer = y > -d
    with np.errstate(all="ignore"):
        r_l = np.sqrt(u * u + ((y + d) / eps) ** 2)
        rho_b = np.sqrt(u * u + y * y)
        r_b = np.sqrt(np.maximum((rho_b**2 - eps**2 * L2) / (1 - eps**2), 0))
        r = np.minimum(np.where(layer, r_l, r_b), L)
        rho = np.where(layer, np.sqrt(r * r * (1 - eps**2) + eps**2 * L2), rho_b)
        dr = eps * np.sqrt(np.maximum(L2 - r * r, 0))
        beta = np.arcsin(np.clip(dr / rho, -1, 1))
        s_l = eps * (np.arcsin(np.clip(u / r, -1, 1)) + np.pi / 2)
        phi = np.arctan2(y, u)
        phi = np.where(phi > 0, phi - 2 * np.pi, phi)
        s = np.where(layer, s_l, eps * np.pi - beta - phi)
        T = eps * np.pi + 2 * np.arcsin(np.clip(r / rho, -1, 1))
        s1 = np.mod(s + theta, T)
        in_l = s1 < eps * np.pi
        psi = s1 / eps - np.pi / 2
        ul = r * np.sin(psi)
        yl = eps * (r * np.cos(psi) - np.sqrt(np.maximum(L2 - ul * ul, 0)))
        ph = -beta - (s1 - eps * np.pi)
        ub, yb = rho * np.cos(ph), rho * np.sin(ph)
    return np.where(in_l, ul, ub), np.where(in_l, yl, yb)


def numpy_period_map(p, eps_z, eps_x, theta_z, theta_x, periods):
    x, y, z = p[:, 0].copy(), p[:, 1].copy(), p[:, 2].copy()
    for _ in range(periods):
        x, y = numpy_rotate_plane(x, y, z, eps_z, theta_z)
        z, y = numpy_rotate_plane(z, y, x, eps_x, theta_x)
    return np.stack([x, y, z], -1)


# ---------------------------------------------------------------------------------------


def best_time(fn, repeats):
    ts = []
    for _ in range(repeats):
        t = time.perf_counter()
        jax.block_until_ready(fn())
        ts.append(time.perf_counter() - t)
    return min(ts)


def peak_flops(n=1 << 16, terms=64, repeats=5):
    """Measured FMA throughput of a fused, cache-resident polynomial kernel (flop/s)."""
    x = jnp.linspace(-0.5, 0.5, n)

    @jax.jit
    def kern(x):
        def body(_, acc):
            for _k in range(terms):
                acc = acc * x + 0.25
            return acc
        return jax.lax.fori_loop(0, 64, body, x)

    kern(x).block_until_ready()
    t = best_time(lambda: kern(x), repeats)
    return 2.0 * terms * 64 * n / t


def main(argv=None):
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--points", type=int, default=196_000)
    ap.add_argument("--periods", type=int, default=20)
    ap.add_argument("--repeats", type=int, default=5)
    ap.add_argument("--numpy-periods", type=int, default=5,
                    help="periods for the (slow) NumPy baseline; throughput is per map")
    ap.add_argument("--json", default=str(Path(__file__).parent / "results" / "bench_exact.json"))
    args = ap.parse_args(argv)

    n, P = args.points, args.periods
    p_np = random_points(n)
    p = jnp.asarray(p_np)
    maps = 2 * n * P
    prm = (EPS, EPS, THETA_Z, THETA_X)
    res = {}

    # public API, (n, 3) arrays
    t0 = time.perf_counter()
    exact.period_map(p, *prm, periods=P).block_until_ready()
    res["compile_s_period_map"] = time.perf_counter() - t0
    t = best_time(lambda: exact.period_map(p, *prm, periods=P), args.repeats)
    res["period_map_maps_per_s"] = maps / t

    # structure of arrays
    comp = jax.jit(exact.period_map_components, static_argnames=())
    xyz = (p[:, 0], p[:, 1], p[:, 2])
    jax.block_until_ready(comp(*xyz, *prm, P))
    t = best_time(lambda: comp(*xyz, *prm, P), args.repeats)
    res["components_maps_per_s"] = maps / t

    # one rotation through the public rotate
    exact.rotate(p, "z", EPS, THETA_Z).block_until_ready()
    t = best_time(lambda: exact.rotate(p, "z", EPS, THETA_Z), args.repeats)
    res["rotate_maps_per_s"] = n / t

    # libm back-end, same structure-of-arrays loop
    def libm_pm(x, y, z, ez, ex, tz, tx, periods):
        def one(_, c):
            x, y, z = c
            x, y = exact.rotate_plane(x, y, z, ez, tz, exact.MATH["libm"])
            z, y = exact.rotate_plane(z, y, x, ex, tx, exact.MATH["libm"])
            return x, y, z
        return jax.lax.fori_loop(0, periods, one, (x, y, z))

    libm = jax.jit(libm_pm)
    jax.block_until_ready(libm(*xyz, *prm, P))
    t = best_time(lambda: libm(*xyz, *prm, P), args.repeats)
    res["libm_components_maps_per_s"] = maps / t

    # NumPy baseline (fewer periods; per-map throughput)
    Pn = args.numpy_periods
    t = min(_timed(lambda: numpy_period_map(p_np, *prm, Pn)) for _ in range(2))
    res["numpy_maps_per_s"] = 2 * n * Pn / t

    best = max(res["components_maps_per_s"], res["period_map_maps_per_s"])
    res["ratio_components_vs_numpy"] = res["components_maps_per_s"] / res["numpy_maps_per_s"]
    res["ratio_period_map_vs_numpy"] = res["period_map_maps_per_s"] / res["numpy_maps_per_s"]
    res["ratio_fast_vs_libm"] = res["components_maps_per_s"] / res["libm_components_maps_per_s"]

    # agreement after one period: fast vs libm vs NumPy, arbitrated by mpmath
    fast1 = np.stack([np.asarray(a) for a in comp(*xyz, *prm, 1)], -1)
    libm1 = np.stack([np.asarray(a) for a in libm(*xyz, *prm, 1)], -1)
    np1 = numpy_period_map(p_np, *prm, 1)
    res["max_diff_fast_vs_libm_1period"] = float(np.abs(fast1 - libm1).max())
    res["max_diff_fast_vs_numpy_1period"] = float(np.abs(fast1 - np1).max())
    worst = np.argsort(np.abs(fast1 - np1).max(1))[-10:]
    mp1 = mpref.period_map(p_np[worst], *prm, 1)
    res["worst10_error_fast_vs_mpmath"] = float(np.abs(fast1[worst] - mp1).max())
    res["worst10_error_numpy_vs_mpmath"] = float(np.abs(np1[worst] - mp1).max())

    # arithmetic limit
    cost = comp.lower(*xyz, *prm, 1).compile().cost_analysis()
    cost = cost[0] if isinstance(cost, list | tuple) else cost
    flops_per_map = float(cost.get("flops", float("nan"))) / (2 * n)
    peak = peak_flops()
    res["xla_flops_per_map"] = flops_per_map
    res["measured_peak_flops"] = peak
    res["arithmetic_limit_maps_per_s"] = peak / flops_per_map
    res["fraction_of_arithmetic_limit"] = best / res["arithmetic_limit_maps_per_s"]

    res["config"] = dict(points=n, periods=P, numpy_periods=Pn, eps=EPS, theta_z_deg=45.0,
                         theta_x_deg=65.0, repeats=args.repeats)
    res["machine"] = dict(cpus=os.cpu_count(), processor=platform.processor() or platform.machine(),
                          jax=jax.__version__, tumbler_ode=tumbler_ode.__version__,
                          devices=[str(d) for d in jax.devices()])

    print(f"exact map benchmark: {n} points x {P} periods, float64, eps={EPS}, (45, 65) deg")
    rows = [
        ("exact.period_map_components (SoA)", res["components_maps_per_s"]),
        ("exact.period_map ((n, 3) arrays)", res["period_map_maps_per_s"]),
        ("exact.rotate (one rotation)", res["rotate_maps_per_s"]),
        ("same closed form, libm atan2/sin/cos", res["libm_components_maps_per_s"]),
        ("NumPy baseline (MODEL.md formulas)", res["numpy_maps_per_s"]),
    ]
    for name, v in rows:
        print(f"  {name:<40s} {v:10.3e} maps/s  {v / res['numpy_maps_per_s']:6.2f} x NumPy")
    print(f"  compile time of period_map: {res['compile_s_period_map']:.2f} s")
    print(f"  ratio vs NumPy (target >= 4): {res['ratio_components_vs_numpy']:.2f} "
          f"(components), {res['ratio_period_map_vs_numpy']:.2f} (period_map)")
    print(f"  agreement after 1 period: fast vs libm {res['max_diff_fast_vs_libm_1period']:.2e}, "
          f"fast vs NumPy {res['max_diff_fast_vs_numpy_1period']:.2e}")
    print(f"  on the 10 worst points vs mpmath (50 digits): fast "
          f"{res['worst10_error_fast_vs_mpmath']:.2e}, "
          f"NumPy {res['worst10_error_numpy_vs_mpmath']:.2e}")
    print(f"  arithmetic limit: {flops_per_map:.0f} flops/map (XLA count) x peak "
          f"{peak:.3e} flop/s = {res['arithmetic_limit_maps_per_s']:.3e} maps/s; "
          f"fast path at {100 * res['fraction_of_arithmetic_limit']:.0f}% of it")
    out = Path(args.json)
    out.parent.mkdir(parents=True, exist_ok=True)
    out.write_text(json.dumps(res, indent=2) + "\n")
    print(f"  wrote {out}")
    return res


def _timed(fn):
    t = time.perf_counter()
    fn()
    return time.perf_counter() - t


if __name__ == "__main__":
    main()
