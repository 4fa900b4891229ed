"""Benchmark on one accelerator: the exact map and the full-size study kernel.

Runs on whatever JAX's default backend is, and says which in its JSON:

- **the exact map**: `exact.period_map_components` on a batch sized for the device
  (`exact.batch_size`), with the `fast` kernels (`tumbler_ode.core.fastmath`) and with the
  library transcendentals (`libm`, XLA's `atan2`/`sin`/`cos`): maps per second of each, the
  faster of the two (the measured choice for `exact.DEFAULT_MATH` on this backend), and
  the agreement of this backend's map with the CPU's after one period;
- **the study kernel**: the paper's study (docs/MODEL.md, "The paper's study"; the grid of
  `tumbler_ode/study/run.py`: eps in {0.15, 0.05} x theta_z, theta_x in {5, 30, ..., 355}
  deg x 10 shells Rbar from eps + 0.1 to 0.95 = 4,500 runs, each 19,600 tracers (N = 14
  bins, M = 10 tracers per bin and direction) x 200 periods, 3.5e10 single-rotation
  maps), written here from `shells.seed_tracers`, `exact.period_map_components` and
  `mixing.intensity` (vmapped over a batch of runs, the periods in one device loop), then
  `mixing.fit_tau_bias` on the host: wall time of the kernel, of the fits and in all, and
  maps per second.

On a GPU the study runs at full size (target: <= 60 s on one H100). On a CPU it runs a
reduced size (`--cpu-runs` runs x `--cpu-periods` periods, default 8 x 20), says so
(`"reduced": true`) and extrapolates the full size from the measured rate.

Usage: `python validation/bench_gpu.py [--quick | --full] [--out DIR] [--math fast|libm|both]
[--runs K]` (writes `OUT/bench_gpu.json` on a GPU, `OUT/bench_gpu_cpu.json` otherwise;
default `validation/results/`); in code, `run(mode, out, **options)`.
"""

from __future__ import annotations

import argparse
import functools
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
from tumbler_ode.analysis import mixing
from tumbler_ode.core import exact, shells
from tumbler_ode.core.model import random_points
from tumbler_ode.core.protocol import Protocol

# The paper's study (tumbler_ode/study/run.py: PAPER_EPS, PAPER_THETA_DEG, PAPER_SHELLS,
# paper_rbar; N = 14, M = 10, p = 200), copied so that this script does not depend on the
# study module's API.
STUDY_EPS = (0.15, 0.05)
STUDY_THETA_DEG = tuple(float(t) for t in range(5, 356, 25))
STUDY_SHELLS = 10
STUDY_N, STUDY_M, STUDY_PERIODS = 14, 10, 200


def study_runs() -> np.ndarray:
    """The study's runs, `(4500, 4)`: `eps, rbar, theta_z, theta_x` (radians), eps-major."""
    rows = []
    for eps in STUDY_EPS:
        rbar = np.linspace(eps + 0.1, 0.95, STUDY_SHELLS)
        for tz in STUDY_THETA_DEG:
            for tx in STUDY_THETA_DEG:
                for r in rbar:
                    rows.append((eps, r, np.deg2rad(tz), np.deg2rad(tx)))
    return np.array(rows, dtype=np.float64)


@functools.partial(jax.jit, static_argnames=("N", "M"))
def _seed(rbar, eps, N, M):
    pts, gray = jax.vmap(lambda r, e: shells.seed_tracers(r, e, N, M))(rbar, eps)
    return pts[..., 0], pts[..., 1], pts[..., 2], gray


@functools.partial(jax.jit, static_argnames=("N",))
def _study_kernel(x, y, z, gray, rbar, eps, tz, tx, periods, N):
    """`I(0..periods)` of a batch of runs `(B, periods + 1)`: the exact period map of
    every run's tracers (arrays `(B, T)`, the protocol's fields `(B, 1)`), then `I` of
    each run, `periods` times in one device loop (`periods` traced: one compilation)."""
    prot = Protocol(eps[:, None], eps[:, None], tz[:, None], tx[:, None])
    inten = jax.vmap(lambda x, y, z, g, r, e: mixing.intensity(
        jnp.stack((x, y, z), axis=-1), g, r, e, N))
    i0 = inten(x, y, z, gray, rbar, eps)
    out = jnp.full((x.shape[0], STUDY_PERIODS + 1), jnp.nan).at[:, 0].set(i0)

    def body(n, c):
        x, y, z, out = c
        x, y, z = exact.period_map_components(x, y, z, prot, 1)
        return x, y, z, out.at[:, n + 1].set(inten(x, y, z, gray, rbar, eps))

    return jax.lax.fori_loop(0, periods, body, (x, y, z, out))[3]


def run_study(runs: np.ndarray, periods: int, batch: int, fit: bool = True) -> dict:
    """The study kernel over `runs` (rows of `study_runs`) in batches of `batch` runs (the
    last batch padded with copies of its last run, so every call has the same shape)."""
    N, M = STUDY_N, STUDY_M
    n_tr = N * N * M * M
    curves, t_kernel, t_fit, t_compile = [], 0.0, 0.0, None
    fits = []
    for b0 in V.sweep(range(0, len(runs), batch), "bench_gpu: study batches", unit="batch"):
        blk = runs[b0:b0 + batch]
        k = len(blk)
        if k < batch:
            blk = np.concatenate([blk, np.repeat(blk[-1:], batch - k, 0)])
        eps, rbar, tz, tx = (jnp.asarray(blk[:, i]) for i in range(4))
        t0 = time.perf_counter()
        x, y, z, gray = _seed(rbar, eps, N, M)
        if t_compile is None:  # the first call compiles; timed apart from the rest
            jax.block_until_ready(_study_kernel(x, y, z, gray, rbar, eps, tz, tx, 1, N))
            t_compile = time.perf_counter() - t0
            t0 = time.perf_counter()
        cur = _study_kernel(x, y, z, gray, rbar, eps, tz, tx, periods, N)
        cur = np.asarray(cur)[:k, : periods + 1]
        t_kernel += time.perf_counter() - t0
        curves.append(cur)
        if fit:
            t0 = time.perf_counter()
            fits.append(mixing.fit_tau_bias(cur))
            t_fit += time.perf_counter() - t0
    curves = np.concatenate(curves)
    maps = len(runs) * n_tr * periods * 2
    res = dict(runs=int(len(runs)), periods=int(periods), tracers_per_run=n_tr,
               batch_runs=int(batch), maps=int(maps), compile_s=t_compile,
               kernel_s=t_kernel, fit_s=t_fit, wall_s=t_kernel + t_fit,
               wall_with_compile_s=t_kernel + t_fit + (t_compile or 0.0),
               kernel_maps_per_s=maps / t_kernel, study_maps_per_s=maps / (t_kernel + t_fit),
               finite_curves=int(np.isfinite(curves).all(axis=1).sum()))
    if fit and fits:
        status = np.concatenate([np.atleast_1d(np.asarray(f.status)) for f in fits])
        res["fit_status_counts"] = {str(s): int(c) for s, c in
                                    zip(*np.unique(status, return_counts=True), strict=True)}
    return res


def bench_map(n: int, periods: int, math: str, repeats: int = 3) -> dict:
    """Maps per second of `period_map_components` with the `math` back-end."""
    os.environ[exact.MATH_ENV] = math
    try:
        fn = jax.jit(lambda x, y, z, p, k: exact.period_map_components(x, y, z, p, k))
        pts = jnp.asarray(random_points(n, 1))
        xyz = (pts[:, 0], pts[:, 1], pts[:, 2])
        prot = Protocol(0.15, 0.15, np.deg2rad(45.0), np.deg2rad(65.0))
        t0 = time.perf_counter()
        jax.block_until_ready(fn(*xyz, prot, 1))
        compile_s = time.perf_counter() - t0
        t = V.best_time(lambda: fn(*xyz, prot, periods), repeats)
    finally:
        os.environ.pop(exact.MATH_ENV, None)
    return dict(points=n, periods=periods, maps_per_s=2 * n * periods / t, best_s=t,
                compile_s=compile_s)


def agreement_with_cpu(n: int = 10_000) -> float | None:
    """Largest coordinate difference after one period between this backend's map and
    the CPU's (None when the default backend is the CPU)."""
    if jax.default_backend() == "cpu":
        return None
    pts = random_points(n, 2)
    prot = Protocol(0.15, 0.15, np.deg2rad(45.0), np.deg2rad(65.0))
    dev = np.asarray(exact.period_map(pts, prot, 1))
    with jax.default_device(jax.devices("cpu")[0]):
        cpu = np.asarray(jax.jit(exact.period_map_unchecked)(jnp.asarray(pts), prot, 1))
    return float(np.abs(dev - cpu).max())


FULL = dict(math="both", runs=None, cpu_runs=8, cpu_periods=20, map_points=None,
            map_periods=None, no_fit=False)
QUICK = dict(cpu_runs=2, cpu_periods=4, map_points=4096, map_periods=2)


def run(mode: str, out: Path, **options) -> dict:  # noqa: PLR0915
    """Measure, write `out/bench_gpu.json` (`out/bench_gpu_cpu.json` on a CPU), return its
    content. `options` override the mode's settings (`FULL`, or `FULL` updated with
    `QUICK`)."""
    args = V.settings(mode, FULL, QUICK, options)
    backend = jax.default_backend()
    dev = jax.devices()[0]
    on_cpu = backend == "cpu"
    out_path = Path(out) / ("bench_gpu_cpu.json" if on_cpu else "bench_gpu.json")
    res = dict(backend=backend, device=str(dev), device_kind=getattr(dev, "device_kind", ""),
               reduced=on_cpu, default_math=exact.DEFAULT_MATH.get(backend, "fast"),
               load_avg_before=list(os.getloadavg()))
    print(f"bench_gpu: backend {backend}, device {res['device_kind'] or dev}"
          + (" (CPU: reduced size, full size extrapolated)" if on_cpu else ""))

    # --- the exact map ----------------------------------------------------------------
    n_map = args.map_points or exact.batch_size(dev)
    p_map = args.map_periods or (5 if on_cpu else 20)
    res["map"] = {}
    for m in (("fast", "libm") if args.math == "both" else (args.math,)):
        r = bench_map(n_map, p_map, m)
        res["map"][m] = r
        print(f"  exact map, {m:>4s}: {r['maps_per_s']:.3e} maps/s ({n_map:,d} points x "
              f"{p_map} periods; compile {r['compile_s']:.1f} s)")
    if len(res["map"]) == 2:
        best = max(res["map"], key=lambda k: res["map"][k]["maps_per_s"])
        res["measured_best_math"] = best
        res["fast_over_libm"] = res["map"]["fast"]["maps_per_s"] / res["map"]["libm"]["maps_per_s"]
        print(f"  faster back-end here: {best} (fast / libm = {res['fast_over_libm']:.2f}); "
              f"exact.DEFAULT_MATH[{backend!r}] = "
              f"{exact.DEFAULT_MATH.get(backend, 'fast')!r}")
    res["max_diff_vs_cpu_1period"] = agreement_with_cpu()
    if res["max_diff_vs_cpu_1period"] is not None:
        print(f"  map agrees with the CPU's after one period to "
              f"{res['max_diff_vs_cpu_1period']:.1e}")

    # --- the study kernel ---------------------------------------------------------------
    runs = study_runs()
    n_full = len(runs)
    periods = args.cpu_periods if on_cpu else STUDY_PERIODS
    k = args.runs if args.runs is not None else (args.cpu_runs if on_cpu else n_full)
    # a spread of the grid (every eps, angle and shell kind), not its first rows
    sel = np.linspace(0, n_full - 1, min(k, n_full)).round().astype(int)
    batch = min(len(sel), exact.batch_size(dev, n_per_item=STUDY_N**2 * STUDY_M**2))
    st = run_study(runs[sel], periods, batch, fit=not args.no_fit)
    st["full_size"] = dict(runs=n_full, periods=STUDY_PERIODS,
                           maps=n_full * STUDY_N**2 * STUDY_M**2 * STUDY_PERIODS * 2)
    if st["runs"] < n_full or periods < STUDY_PERIODS:
        scale = st["full_size"]["maps"] / st["maps"]
        st["full_size"]["extrapolated_wall_s"] = st["wall_s"] * scale
    else:
        st["full_size"]["wall_s"] = st["wall_s"]
    res["study"] = st
    print(f"  study kernel: {st['runs']} runs x {st['periods']} periods x "
          f"{st['tracers_per_run']:,d} tracers in batches of {batch} runs: kernel "
          f"{st['kernel_s']:.1f} s, fits {st['fit_s']:.1f} s, compile {st['compile_s']:.1f} s; "
          f"{st['kernel_maps_per_s']:.3e} maps/s (kernel), {st['study_maps_per_s']:.3e} "
          "(with fits)")
    full = st["full_size"]
    if "wall_s" in full:
        print(f"  full study: {full['wall_s']:.1f} s (target <= 60 s on one H100)")
    else:
        print(f"  full study extrapolated: {full['extrapolated_wall_s']:.0f} s")

    res["load_avg_after"] = list(os.getloadavg())
    res["machine"] = dict(cpus=os.cpu_count(), processor=platform.processor() or platform.machine(),
                          jax=jax.__version__, tumbler_ode=tumbler_ode.__version__,
                          devices=[str(d) for d in jax.devices()])
    V.write_json(out_path, res, indent=2)
    return res


def main(argv=None) -> int:
    """`python validation/bench_gpu.py [--quick | --full] [--out DIR] [--math ...] ...`"""
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0],
                                 argument_default=argparse.SUPPRESS)
    ap.add_argument("--math", choices=("fast", "libm", "both"),
                    help="back-end(s) of the map benchmark (the study uses the default)")
    ap.add_argument("--runs", type=int,
                    help="runs of the study (default: all 4,500 on a GPU, --cpu-runs on CPU)")
    ap.add_argument("--cpu-runs", type=int, help="default 8")
    ap.add_argument("--cpu-periods", type=int, help="default 20")
    ap.add_argument("--map-points", type=int,
                    help="points of the map benchmark (default: exact.batch_size)")
    ap.add_argument("--map-periods", type=int)
    ap.add_argument("--no-fit", action="store_true", help="skip the host-side fits")
    mode, out, opts = V.script_args(ap, argv)
    run(mode, out, **opts)
    return 0


if __name__ == "__main__":
    sys.exit(main())
