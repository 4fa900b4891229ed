"""Benchmark: single-rotation maps per second of the exact map against plain NumPy, its XLA
flop count, and its accuracy against the 50-digit reference.

Measures, in one run and on the same points (default 196,000 points x 20 periods,
float64, after compilation, minimum of repeats):

- `exact.period_map` (public API, `(n, 3)` arrays) and `exact.period_map_components`
  (structure of arrays, the fast path used by the mixing sweep) and `exact.rotate`;
- the same closed form with XLA's library `atan2`/`sin`/`cos` (`MATH["libm"]`);
- the baseline: a plain vectorised NumPy transcription of MODEL.md's formulas (as a user
  would write them: `arcsin` phases), timed on the same points;
- the throughput of `period_map_components` at other batch sizes (`--sizes`);

and prints the throughput ratios against the NumPy baseline (measured in the same run, so
that the ratio holds under the machine's load, recorded before and after), the XLA flop
count per map (`cost_analysis()` of `period_map_unchecked`, see `flops_per_map`), the
agreement of the fast path with the libm path and with the NumPy baseline, the error
percentiles of `exact.rotate` and `exact.period_map` against `mpref` (50 digits) on random
points and every hard-place category of `tumbler_ode.core.hard_places`, and how far the
fast path is from this machine's arithmetic limit (flops per map times the measured peak
flop rate of a fused FMA kernel).

Usage: `python validation/bench_exact.py [--quick | --full] [--points 196000] [--periods 20]
[--out DIR]` (writes `OUT/bench_exact.json`, default `validation/results/`; `--quick`:
19,600 points, 5 periods, 60 points per accuracy cell, for a smoke test); in code,
`run(mode, out, **options)`.
"""

from __future__ import annotations

import os
import platform
import sys
import time
from pathlib import Path

import harness as V
import jax
import jax.numpy as jnp
import numpy as np

import tumbler_ode
from tumbler_ode.core import exact, hard_places, mpref
from tumbler_ode.core.model import random_points
from tumbler_ode.core.protocol import Protocol

THETA_Z, THETA_X, EPS = np.deg2rad(45.0), np.deg2rad(65.0), 0.15
#: accuracy cells: (eps, axis, theta) x every hard-place category
ACC_EPS, ACC_AXES, ACC_THETAS = (0.15, 0.05), ("z", "x"), (0.7, 2.7, 30.0)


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
# Cost analysis
# ---------------------------------------------------------------------------------------


def _cost(compiled) -> dict:
    c = compiled.cost_analysis()
    return c[0] if isinstance(c, list | tuple) else c


def flops_per_map(n: int = 4096, math: str | None = None, seed: int = 0) -> float:
    """XLA's flop count of one single-rotation map: `cost_analysis()["flops"]` of
    `jax.jit(exact.period_map_unchecked)` on `n` random points with a traced period count,
    divided by `2 n` (XLA counts a while loop's body once, so this is one period of
    `2 n` maps). `math`: a `exact.MATH` key to force a back-end (default: the backend's).

    Deterministic for a given jaxlib and backend (it counts HLO operations, not time):
    `tests/test_exact_cost.py` asserts a ceiling on it.
    """
    pts = jnp.asarray(random_points(n, seed))
    prot = Protocol(EPS, EPS, THETA_Z, THETA_X)
    env = getattr(exact, "MATH_ENV", None)  # None: an older exact.py (fast only)
    if math is not None and env is None:
        return float("nan")
    old = os.environ.get(env) if env else None
    try:
        if math is not None:
            os.environ[env] = math
        # a fresh function object, so that jit traces anew under this back-end
        fn = jax.jit(lambda p, pr, k: exact.period_map_unchecked(p, pr, k))
        cost = _cost(fn.lower(pts, prot, 3).compile())
    finally:
        if env and old is None:
            os.environ.pop(env, None)
        elif env:
            os.environ[env] = old
    return float(cost["flops"]) / (2 * n)


# ---------------------------------------------------------------------------------------
# Accuracy against the 50-digit reference
# ---------------------------------------------------------------------------------------


def _percentiles(err) -> dict:
    err = np.asarray(err, dtype=float)
    return dict(n=int(err.size), p50=float(np.percentile(err, 50)),
                p99=float(np.percentile(err, 99)), max=float(err.max()))


def accuracy(n_per_cell: int = 300, pm_random: int = 2000, pm_hard: int = 100,
             pm_periods: int = 3, seed: int = 10, points_file: str | None = None) -> dict:
    """Error of the float64 map against `mpref` (50 digits): the largest coordinate error
    of each point after `exact.rotate` by `theta in ACC_THETAS` for every hard-place
    category (`n_per_cell` points each) and layer depth and axis, and after `pm_periods`
    periods of `exact.period_map` (eps 0.15, (45, 65) deg) on random points and every
    category. `points_file` (`.npz`): read the points and their 50-digit images from it if
    it exists, else write them there, so that two versions of the map are compared on the
    same points (some samplers place points with the map itself). **Returns:**
    percentiles overall, per category, for the well-posed categories and for the period
    map."""
    saved = dict(np.load(points_file)) if points_file and Path(points_file).exists() else None
    errs, cats, store = [], [], {}
    for eps in V.sweep(ACC_EPS, "bench_exact: accuracy", unit="depth"):
        for axis in ACC_AXES:
            for k, theta in enumerate(ACC_THETAS):
                for c in hard_places.CATEGORIES:
                    key = f"{eps}|{axis}|{theta}|{c}"
                    if saved is not None:
                        p, ref = saved["p:" + key], saved["r:" + key]
                    else:
                        p = hard_places.sample(c, n_per_cell, eps, axis, seed=seed + k)
                        ref = mpref.rotate(p, axis, eps, theta)
                    store["p:" + key], store["r:" + key] = p, ref
                    q = np.asarray(exact.rotate(p, axis, eps, theta))
                    errs.append(np.abs(q - ref).max(-1))
                    cats += [c] * len(p)
    err, cats = np.concatenate(errs), np.array(cats)
    out = {"rotate_all": _percentiles(err),
           "rotate_well_posed": _percentiles(err[np.isin(cats, hard_places.WELL_POSED)]),
           "rotate_degenerate": _percentiles(err[np.isin(cats, hard_places.DEGENERATE)]),
           "rotate_by_category": {c: _percentiles(err[cats == c])
                                  for c in hard_places.CATEGORIES}}
    prot = Protocol(EPS, EPS, THETA_Z, THETA_X)
    if saved is not None:
        pts, ref = saved["pm_points"], saved["pm_ref"]
    else:
        pts = np.concatenate([random_points(pm_random, seed)] + [
            hard_places.sample(c, pm_hard, EPS, "z", seed=seed) for c in hard_places.CATEGORIES])
        ref = mpref.period_map(pts, Protocol(EPS, EPS, THETA_Z, THETA_X), pm_periods)
    q = np.asarray(exact.period_map(pts, prot, pm_periods))
    if points_file and saved is None:
        np.savez_compressed(points_file, pm_points=pts, pm_ref=ref, **store)
    out["period_map"] = _percentiles(np.abs(q - ref).max(-1))
    out["period_map"]["periods"] = pm_periods
    out["config"] = dict(n_per_cell=n_per_cell, eps=list(ACC_EPS), axes=list(ACC_AXES),
                         thetas=list(ACC_THETAS), categories=list(hard_places.CATEGORIES),
                         pm_random=pm_random, pm_hard_per_category=pm_hard, seed=seed)
    return out


# ---------------------------------------------------------------------------------------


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
    t = V.best_time(lambda: kern(x), repeats)
    return 2.0 * terms * 64 * n / t


def _components_jit(math=None):
    """`period_map_components` on separate arrays with a traced protocol (the mixing
    sweep's fast path); `math`: a `MATH` value to force a back-end."""
    def pm(x, y, z, prot, periods):
        if math is None:
            return exact.period_map_components(x, y, z, prot, periods)

        def one(_, c):
            x, y, z = c
            x, y = exact.rotate_plane(x, y, z, prot.eps_z, prot.theta_z, math)
            z, y = exact.rotate_plane(z, y, x, prot.eps_x, prot.theta_x, math)
            return x, y, z
        return jax.lax.fori_loop(0, periods, one, (x, y, z))
    return jax.jit(pm)


def _default_math_name() -> str:
    if not hasattr(exact, "default_math"):
        return "fast"
    m = exact.default_math()
    return next(k for k, v in exact.MATH.items() if v is m)


def _timed(fn):
    t = time.perf_counter()
    fn()
    return time.perf_counter() - t


FULL = dict(points=196_000, periods=20, repeats=5, numpy_periods=5, sizes="19600,1000000",
            acc_points=300, acc_points_file=None)
QUICK = dict(points=19_600, periods=5, repeats=3, numpy_periods=2, sizes="", acc_points=60)
HELP = dict(numpy_periods="periods for the (slow) NumPy baseline; throughput is per map",
            sizes="other batch sizes (points) for period_map_components",
            acc_points="points per accuracy cell (category x eps x axis x theta)",
            acc_points_file="npz of the accuracy points and their mpref images: read if it "
                            "exists, else written (to compare two versions on the same points)")


def run(mode: str, out: Path, **options) -> dict:  # noqa: PLR0915
    """Measure, write `out/bench_exact.json`, return its content. `options` override the
    mode's settings (`FULL`, or `FULL` updated with `QUICK`)."""
    args = V.settings(mode, FULL, QUICK, options)
    load_before = os.getloadavg()
    n, P = args.points, args.periods
    p_np = random_points(n)
    p = jnp.asarray(p_np)
    maps = 2 * n * P
    prm = (EPS, EPS, THETA_Z, THETA_X)
    prot = Protocol(*prm)
    res = {}

    # public API, (n, 3) arrays
    t0 = time.perf_counter()
    exact.period_map(p, prot, P).block_until_ready()
    res["compile_s_period_map"] = time.perf_counter() - t0
    t = V.best_time(lambda: exact.period_map(p, prot, P), args.repeats)
    res["period_map_maps_per_s"] = maps / t

    # structure of arrays
    comp = _components_jit()
    xyz = (p[:, 0], p[:, 1], p[:, 2])
    jax.block_until_ready(comp(*xyz, prot, P))
    t = V.best_time(lambda: comp(*xyz, prot, P), args.repeats)
    res["components_maps_per_s"] = maps / t

    # one rotation through the public rotate
    exact.rotate(p, "z", EPS, THETA_Z).block_until_ready()
    t = V.best_time(lambda: exact.rotate(p, "z", EPS, THETA_Z), args.repeats)
    res["rotate_maps_per_s"] = n / t

    # libm back-end, same structure-of-arrays loop
    libm = _components_jit(exact.MATH["libm"])
    jax.block_until_ready(libm(*xyz, prot, P))
    t = V.best_time(lambda: libm(*xyz, prot, P), args.repeats)
    res["libm_components_maps_per_s"] = maps / t

    # NumPy baseline (fewer periods; per-map throughput)
    Pn = args.numpy_periods
    t = min(_timed(lambda: numpy_period_map(p_np, *prm, Pn)) for _ in range(2))
    res["numpy_maps_per_s"] = 2 * n * Pn / t

    # other batch sizes (the same kernel; per-device batch choice, exact.batch_size)
    res["components_maps_per_s_by_points"] = {str(n): res["components_maps_per_s"]}
    for m in V.sweep([int(s) for s in args.sizes.split(",") if s.strip()],
                     "bench_exact: batch sizes", unit="size"):
        pm_ = jnp.asarray(random_points(m, 1))
        xyz_m = (pm_[:, 0], pm_[:, 1], pm_[:, 2])
        Pm = max(1, int(round(P * n / m)))
        jax.block_until_ready(comp(*xyz_m, prot, Pm))
        t = V.best_time(lambda xyz_m=xyz_m, Pm=Pm: comp(*xyz_m, prot, Pm), max(2, args.repeats - 2))
        res["components_maps_per_s_by_points"][str(m)] = 2 * m * Pm / t

    best = max(res["components_maps_per_s"], res["period_map_maps_per_s"])
    res["ratio_components_vs_numpy"] = res["components_maps_per_s"] / res["numpy_maps_per_s"]
    res["ratio_period_map_vs_numpy"] = res["period_map_maps_per_s"] / res["numpy_maps_per_s"]
    res["ratio_fast_vs_libm"] = res["components_maps_per_s"] / res["libm_components_maps_per_s"]
    res["load_during_timing"] = [load_before[0], os.getloadavg()[0]]

    # agreement after one period: fast vs libm vs NumPy, arbitrated by mpmath
    fast1 = np.stack([np.asarray(a) for a in comp(*xyz, prot, 1)], -1)
    libm1 = np.stack([np.asarray(a) for a in libm(*xyz, prot, 1)], -1)
    np1 = numpy_period_map(p_np, *prm, 1)
    res["max_diff_fast_vs_libm_1period"] = float(np.abs(fast1 - libm1).max())
    res["max_diff_fast_vs_numpy_1period"] = float(np.abs(fast1 - np1).max())
    worst = np.argsort(np.abs(fast1 - np1).max(1))[-10:]
    mp1 = mpref.period_map(p_np[worst], Protocol(*prm), 1)
    res["worst10_error_fast_vs_mpmath"] = float(np.abs(fast1[worst] - mp1).max())
    res["worst10_error_numpy_vs_mpmath"] = float(np.abs(np1[worst] - mp1).max())

    # flop counts and the arithmetic limit
    res["xla_flops_per_map"] = flops_per_map()
    res["xla_flops_per_map_libm"] = flops_per_map(math="libm")
    peak = peak_flops()
    res["measured_peak_flops"] = peak
    res["arithmetic_limit_maps_per_s"] = peak / res["xla_flops_per_map"]
    res["fraction_of_arithmetic_limit"] = best / res["arithmetic_limit_maps_per_s"]

    # accuracy against the 50-digit reference
    res["accuracy_vs_mpref"] = accuracy(args.acc_points, points_file=args.acc_points_file)
    res["accuracy_vs_mpref"]["points_file"] = args.acc_points_file

    res["load_avg_before"] = list(load_before)
    res["load_avg_after"] = list(os.getloadavg())
    res["config"] = dict(points=n, periods=P, numpy_periods=Pn, eps=EPS, theta_z_deg=45.0,
                         theta_x_deg=65.0, repeats=args.repeats, quick=mode == "quick")
    res["machine"] = dict(cpus=os.cpu_count(), processor=platform.processor() or platform.machine(),
                          jax=jax.__version__, tumbler_ode=tumbler_ode.__version__,
                          backend=jax.default_backend(),
                          default_math=_default_math_name(),
                          devices=[str(d) for d in jax.devices()])

    print(f"exact map benchmark: {n} points x {P} periods, float64, eps={EPS}, (45, 65) deg; "
          f"load average {load_before[0]:.2f} before timing, "
          f"{res['load_during_timing'][1]:.2f} after")
    rows = [
        ("exact.period_map_components (SoA)", res["components_maps_per_s"]),
        ("exact.period_map ((n, 3) arrays)", res["period_map_maps_per_s"]),
        ("exact.rotate (one rotation)", res["rotate_maps_per_s"]),
        ("same closed form, libm atan2/sin/cos", res["libm_components_maps_per_s"]),
        ("NumPy baseline (MODEL.md formulas)", res["numpy_maps_per_s"]),
    ]
    for name, v in rows:
        print(f"  {name:<40s} {v:10.3e} maps/s  {v / res['numpy_maps_per_s']:6.2f} x NumPy")
    for m, v in res["components_maps_per_s_by_points"].items():
        print(f"  period_map_components at {int(m):>9,d} points  {v:10.3e} maps/s")
    print(f"  compile time of period_map: {res['compile_s_period_map']:.2f} s")
    print(f"  ratio vs NumPy (target >= 6, stretch 8): {res['ratio_components_vs_numpy']:.2f} "
          f"(components), {res['ratio_period_map_vs_numpy']:.2f} (period_map); fast / libm "
          f"{res['ratio_fast_vs_libm']:.2f}")
    print(f"  XLA flops per map: {res['xla_flops_per_map']:.1f} (fast), "
          f"{res['xla_flops_per_map_libm']:.1f} (libm; its atan2/sin/cos count as "
          "'transcendentals', not flops)")
    print(f"  agreement after 1 period: fast vs libm {res['max_diff_fast_vs_libm_1period']:.2e}, "
          f"fast vs NumPy {res['max_diff_fast_vs_numpy_1period']:.2e}")
    print(f"  on the 10 worst points vs mpmath (50 digits): fast "
          f"{res['worst10_error_fast_vs_mpmath']:.2e}, "
          f"NumPy {res['worst10_error_numpy_vs_mpmath']:.2e}")
    acc = res["accuracy_vs_mpref"]
    print("  error against mpref (50 digits), largest coordinate error per point:")
    for key in ("rotate_all", "rotate_well_posed", "rotate_degenerate", "period_map"):
        a = acc[key]
        print(f"    {key:<20s} n={a['n']:6d}  p50 {a['p50']:.2e}  p99 {a['p99']:.2e}  "
              f"max {a['max']:.2e}")
    for c, a in acc["rotate_by_category"].items():
        print(f"      {c:<18s} p50 {a['p50']:.2e}  p99 {a['p99']:.2e}  max {a['max']:.2e}")
    print(f"  arithmetic limit: {res['xla_flops_per_map']:.0f} flops/map (XLA count) x peak "
          f"{peak:.3e} flop/s = {res['arithmetic_limit_maps_per_s']:.3e} maps/s; "
          f"fast path at {100 * res['fraction_of_arithmetic_limit']:.0f}% of it")
    V.write_json(Path(out) / "bench_exact.json", res, indent=2)
    return res


def main(argv=None) -> int:
    """`python validation/bench_exact.py [--quick | --full] [--out DIR] [--points N] ...`"""
    return V.settings_main(__doc__, FULL, run, argv, HELP)


if __name__ == "__main__":
    sys.exit(main())
