"""Benchmark: the parametric-study pipeline (Dask + JAX + zarr store) on a reduced sweep.

Measures, in one run:

- the reduced sweep (default: eps 0.15 and 0.05, theta_z in {30, 180}, theta_x in {55, 205}
  degrees, the paper's 10 shells, N = 14, M = 10, 200 periods: 80 runs, 6.3e8 maps) through
  `study.run_study` with (a) a LocalCluster of 2 workers pinned to one core each (the default on
  this machine), (b) a LocalCluster of 1 worker with 2 XLA threads, (c) no cluster (in
  process), (d) as (a) but unpinned (`pin_workers=False`: the workers share the cores);
  wall time (cluster start included), compute time (first task to last
  persisted), maps/s, peak memory of the process tree (client + scheduler + workers);
- the baseline: a plain NumPy loop over runs (the map of `validation/bench_exact.py`'s
  NumPy transcription, binning with `np.bincount`), timed on a subset of runs and periods
  and extrapolated per map (the ratio is per single-rotation map, same machine, same run);
- a check that the NumPy loop's I(n) equals the store's over the first periods (before
  chaos separates two correct implementations);
- a profile of one task (the exact map alone on its tracers, the one I(n) kernel on the
  task's group of shells: map + binning + I(n), and the fit) and the study's throughput
  over the exact map's, measured in the same run (per CPU second; target >= 0.85); the
  map's wall rate is measured at the start and again at the end, and the study's compute
  phase is compared with their mean.

The machine is a virtual one: the fraction of its CPU time the hypervisor gave to other
guests ("steal", `/proc/stat`) is recorded for the whole run, the profile and each
configuration; it slows every timing without showing in the load average.

The machine is shared: the 1-minute load average at start and end is recorded; under load
the wall-clock numbers are lower bounds of what the pipeline does on an idle machine, so
CPU time (`maps_per_cpu_s`: this process and its waited-for children, i.e. the local
cluster's scheduler and workers) is reported as well: it depends much less on the load.

Usage: `python validation/bench_study.py [--quick | --full] [--out validation/study]
[--periods 200] [--skip-configs b,c] [--sweep reduced|paper]` (writes
`OUT/bench_study.json`; `--sweep paper`: the whole 4,500-run study in the default
configuration, `OUT/bench_study_paper.json`)
"""

from __future__ import annotations

import json
import os
import platform
import resource
import shutil
import sys
import tempfile
import time
from pathlib import Path

import harness as V  # the validation folder is on sys.path
import numpy as np

import tumbler_ode  # noqa: F401
from tumbler_ode import study
from tumbler_ode.core import shells

#: Full mode: the committed benchmark; quick mode: a smoke test (one configuration).
FULL = dict(periods=200, numpy_runs=2, numpy_periods=20, skip_configs="", sweep="reduced")
QUICK = dict(periods=10, numpy_runs=1, numpy_periods=2, skip_configs="b,c")


def numpy_curve(theta_z_deg, theta_x_deg, rbar, eps, periods, N=14, M=10, seeds=None):
    """I(0..periods) of one run by a plain NumPy loop (baseline); `seeds`: the tracers
    and colours (`shells.seed_tracers`, as NumPy arrays), seeded outside the timing."""
    from bench_exact import numpy_rotate_plane

    pts, gray = seeds if seeds is not None else shells.seed_tracers(rbar, eps, N, M)
    x, y, z = (np.array(pts[:, i]) for i in range(3))
    gray = np.asarray(gray)
    tz, tx = np.deg2rad(theta_z_deg), np.deg2rad(theta_x_deg)
    yc = float(shells.y_c(rbar, eps))

    def intensity(x, y, z):
        phi = np.arctan2(x, z)
        j = np.floor((phi + np.pi) * (N / (2 * np.pi))).astype(np.int64)
        j = np.where(j >= N, j - N, np.maximum(j, 0))
        k = np.clip(np.floor((y + rbar) / (yc + rbar) * N).astype(np.int64), 0, N - 1)
        b = np.where(y <= yc, k * N + j, N * N)
        n = np.bincount(b, minlength=N * N + 1)[: N * N]
        g = np.bincount(b, weights=gray, minlength=N * N + 1)[: N * N]
        occ = n > 0
        c = g[occ] / n[occ]
        cm = c.mean()
        return np.mean((c - cm) ** 2) / (cm * (1 - cm))

    out = [intensity(x, y, z)]
    for _ in range(periods):
        x, y = numpy_rotate_plane(x, y, z, eps, tz)
        z, y = numpy_rotate_plane(z, y, x, eps, tx)
        out.append(intensity(x, y, z))
    return np.array(out)


def cpu_seconds():
    """CPU time of this process and of its finished (waited-for) children: a local
    cluster's workers count once the cluster is closed."""
    me, ch = resource.getrusage(resource.RUSAGE_SELF), resource.getrusage(
        resource.RUSAGE_CHILDREN)
    return me.ru_utime + me.ru_stime + ch.ru_utime + ch.ru_stime


def run_config(name, params, **kw):
    d = Path(tempfile.mkdtemp(prefix="bench_study_"))
    c0, st0 = cpu_seconds(), V.cpu_steal()
    try:
        s = study.run_study(d / "s.zarr", params, progress=False, **kw)
        cpu = cpu_seconds() - c0
        steal = V.steal_fraction(st0)
        ds = study.load_study(d / "s.zarr").load()
    finally:
        shutil.rmtree(d, ignore_errors=True)
    r = {"wall_s": s.wall_s, "compute_s": s.compute_s, "runs": s.runs_computed,
         "maps": s.maps, "maps_per_s": s.maps_per_s, "peak_rss_MiB": s.peak_rss_bytes / 2**20,
         "workers": s.workers, "cpu_s": cpu, "maps_per_cpu_s": s.maps / cpu,
         "steal_fraction": steal,
         "note_cpu": "CPU time of the whole job (client, scheduler, workers, start-up and "
                     "compilation included)"}
    print(f"[{name}] {s.text()}; {cpu:.1f} CPU-s, {s.maps / cpu:.3g} maps/CPU-s", flush=True)
    return r, ds


def task_tracers(params):
    """`(protocol, tracers (n, 3), periods)` of the study's first task: its first eps and
    angles, the paper's tracers on all its shells (the map baseline's input)."""
    from tumbler_ode import Protocol

    eps = params.eps[0]
    prot = Protocol.symmetric_deg(eps, params.theta_z_deg[0], params.theta_x_deg[0])
    pts = np.concatenate([np.asarray(shells.seed_tracers(r, eps, params.N, params.M)[0])
                          for r in params.rbar[0]])
    return prot, pts, params.periods


def map_rate(params, repeats=3) -> float:
    """Maps per second (wall, best of `repeats`) of the exact map alone on one task's
    tracers, in this process (all its cores): the study's baseline, measured again at the
    end of the run so that a change of the machine's speed during the run shows."""
    from tumbler_ode.core import exact

    prot, pts, P = task_tracers(params)
    t = V.best_time(lambda: exact.period_map(pts, prot, P), repeats)
    return 2 * len(pts) * P / t


def profile_task(params, repeats=3):
    """Profile one study task (one `(eps, theta_z, theta_x)`, all its shells): the exact map
    alone on the task's tracers, the one I(n) kernel (map + binning + I(n), the study's
    `task_curves`), and the tau-bias fit; CPU seconds (best of `repeats`) and the ratio of
    the kernel's throughput to the map's, measured in the same process one after the other."""
    from tumbler_ode.analysis import mixing
    from tumbler_ode.core import exact

    rb = params.rbar[0]
    prot, pts, P = task_tracers(params)
    maps = 2 * len(pts) * P
    exact.period_map(pts, prot, P).block_until_ready()      # compile
    study.task_curves(rb, prot, P, params.N, params.M)      # compile
    best = {"map": np.inf, "kernel": np.inf, "fit": np.inf, "map_wall": np.inf}
    for _ in range(repeats):
        c0, t0 = time.process_time(), time.perf_counter()
        exact.period_map(pts, prot, P).block_until_ready()
        best["map"] = min(best["map"], time.process_time() - c0)
        best["map_wall"] = min(best["map_wall"], time.perf_counter() - t0)
        c0 = time.process_time()
        I, _ = study.task_curves(rb, prot, P, params.N, params.M)
        best["kernel"] = min(best["kernel"], time.process_time() - c0)
        c0 = time.process_time()
        mixing.fit_tau_bias(I)
        best["fit"] = min(best["fit"], time.process_time() - c0)
    out = {"tracers": len(pts), "periods": P, "maps": maps,
           "map_cpu_s": best["map"], "kernel_cpu_s": best["kernel"], "fit_cpu_s": best["fit"],
           "map_maps_per_cpu_s": maps / best["map"],
           "map_maps_per_s": maps / best["map_wall"],
           "kernel_maps_per_cpu_s": maps / best["kernel"],
           "kernel_over_map": best["map"] / best["kernel"],
           "binning_and_I_share": 1.0 - best["map"] / best["kernel"],
           "fit_share_of_task": best["fit"] / (best["kernel"] + best["fit"])}
    print(f"[profile] one task ({len(rb)} shells x {params.N**2 * params.M**2} tracers x {P} "
          f"periods): map {best['map']:.2f} CPU-s, map+binning+I(n) {best['kernel']:.2f}, fit "
          f"{best['fit']:.3f}; kernel/map throughput {out['kernel_over_map']:.2f}", flush=True)
    return out


def run(mode: str, out: Path, **options) -> dict:  # noqa: PLR0915
    """Run the benchmark (`FULL` or `QUICK` sizes, updated with `options`); writes
    `out/bench_study.json` and returns its content."""
    args = V.settings(mode, FULL, QUICK, options)
    skip = set(filter(None, args.skip_configs.split(",")))

    if args.sweep == "paper":   # the whole 4,500-run study, default configuration only
        params = study.study_params(periods=args.periods)
        skip |= {"b", "c", "d"}
    elif args.sweep == "reduced":
        params = study.study_params(eps=[0.15, 0.05], theta_z_deg=[30, 180],
                                    theta_x_deg=[55, 205], periods=args.periods)
    else:
        raise ValueError(f"sweep {args.sweep!r}: expected 'reduced' or 'paper'")
    res = {"machine": platform.platform(), "cpu_count": os.cpu_count(),
           "loadavg_start": os.getloadavg()[0], "utc_start": time.strftime("%H:%M:%SZ",
                                                                          time.gmtime()),
           "sweep": {"eps": list(params.eps), "theta_z_deg": list(params.theta_z_deg),
                     "theta_x_deg": list(params.theta_x_deg), "shells": params.shape[3],
                     "periods": params.periods, "N": params.N, "M": params.M,
                     "runs": params.n_runs, "maps": params.n_runs * params.maps_per_run}}
    steal0 = V.cpu_steal()
    res["profile_one_task"] = profile_task(params)
    res["profile_one_task"]["steal_fraction"] = V.steal_fraction(steal0)
    ds = None
    configs = {"a": ("2 workers x 1 thread", dict(scheduler="local", n_workers=2,
                                                   threads_per_worker=1)),
               "b": ("1 worker x 2 threads", dict(scheduler="local", n_workers=1,
                                                   threads_per_worker=2)),
               "c": ("in process", dict(scheduler="none")),
               "d": ("2 workers x 1 thread, unpinned", dict(scheduler="local", n_workers=2,
                                                            threads_per_worker=1,
                                                            pin_workers=False))}
    for key, (name, kw) in V.sweep(list(configs.items()), "bench_study: configurations",
                                   unit="configuration"):
        if key in skip:
            continue
        res[name], ds_k = run_config(name, params, **kw)
        if ds is not None:
            res[name]["identical_to_first"] = bool(
                ds_k.drop_attrs().identical(ds.drop_attrs()))
        ds = ds_k if ds is None else ds

    # NumPy loop over runs: a subset, extrapolated per map
    P = args.numpy_periods
    runs = [(30.0, 55.0, float(params.rbar[0][s]), 0.15) for s in range(args.numpy_runs)]
    seeds = [tuple(np.asarray(a) for a in shells.seed_tracers(r[2], r[3], params.N, params.M))
             for r in runs]
    t0, c0 = time.perf_counter(), time.process_time()
    curves = [numpy_curve(*r, periods=P, seeds=sd) for r, sd in zip(runs, seeds, strict=True)]
    t_np, c_np = time.perf_counter() - t0, time.process_time() - c0
    maps_np = len(runs) * params.maps_per_run // params.periods * P
    res["numpy_loop"] = {"runs": len(runs), "periods": P, "maps": maps_np, "seconds": t_np,
                         "maps_per_s": maps_np / t_np, "cpu_s": c_np,
                         "maps_per_cpu_s": maps_np / c_np,
                         "extrapolated_full_default_study_s":
                             3.528e10 / (maps_np / t_np),
                         "note": "subset of runs and periods, extrapolated per map"}
    print(f"[numpy loop] {len(runs)} runs x {P} periods: {t_np:.1f} s, "
          f"{maps_np / t_np:.3g} maps/s", flush=True)
    if ds is not None:
        k = 5
        ref = ds["I"].sel(eps=0.15, theta_z_deg=30.0, theta_x_deg=55.0).values[: len(runs), : k + 1]
        diff = float(np.max(np.abs(np.stack(curves)[:, : k + 1] - ref)))
        res["numpy_vs_store_max_abs_diff_I_first_5_periods"] = diff
        print(f"[check] NumPy loop vs store, I(0..{k}): max |diff| = {diff:.3g}")
        for name in [c[0] for c in configs.values()]:
            if name in res:
                res[name]["speedup_vs_numpy_loop"] = res[name]["maps_per_s"] / (maps_np / t_np)
                res[name]["speedup_vs_numpy_loop_per_cpu_s"] = (res[name]["maps_per_cpu_s"]
                                                                / (maps_np / c_np))
    # the study against the exact map's own throughput, measured in the same run (per CPU
    # second: the machine is shared; the in-process config has no cluster overhead)
    # the whole job's CPU time includes compilation and cluster start-up, which a reduced
    # sweep of 80 runs does not amortise; the compute phase (first task to last persisted,
    # wall) is what scales to the 4,500-run study
    mp = res["profile_one_task"]["map_maps_per_cpu_s"]
    res["map_maps_per_s_end"] = map_rate(params)
    # the baseline: the map's rate at the start (profile) and at the end, averaged
    mw = 0.5 * (res["profile_one_task"]["map_maps_per_s"] + res["map_maps_per_s_end"])
    res["map_maps_per_s_baseline"] = mw
    for name in [c[0] for c in configs.values()]:
        if name in res:
            r = res[name]
            r["study_over_exact_map_per_cpu_s"] = r["maps_per_cpu_s"] / mp
            r["study_compute_over_exact_map_wall"] = r["maps"] / r["compute_s"] / mw
            print(f"[ratio] {name}: study / exact map = {r['study_over_exact_map_per_cpu_s']:.2f}"
                  f" per CPU-s (whole job), {r['study_compute_over_exact_map_wall']:.2f} in the "
                  "compute phase (wall); target 0.85")
    res["loadavg_end"] = os.getloadavg()[0]
    res["steal_fraction"] = V.steal_fraction(steal0)
    res["mode"] = mode
    out = Path(out)
    out.mkdir(parents=True, exist_ok=True)
    name = "bench_study.json" if args.sweep == "reduced" else "bench_study_paper.json"
    (out / name).write_text(json.dumps(res, indent=2) + "\n")
    print(json.dumps(res, indent=2))
    return res


def main(argv=None) -> int:
    """`python validation/bench_study.py [--quick | --full] [--out DIR] [--periods P] ...`
    (default `--out`: `validation/study/`)."""
    ap = V.parser(__doc__)
    ap.add_argument("--periods", type=int, help="periods per run (default 200)")
    ap.add_argument("--numpy-runs", type=int, help="runs of the NumPy baseline (default 2)")
    ap.add_argument("--numpy-periods", type=int, help="its periods (default 20)")
    ap.add_argument("--skip-configs", help="comma list of a,b,c to skip (default none)")
    ap.add_argument("--sweep", choices=("reduced", "paper"),
                    help="reduced: 80 runs, three configurations (default; bench_study.json); "
                         "paper: all 4,500 runs, 2 workers (bench_study_paper.json)")
    return V.run_main(ap, run, argv, out_kind="study")


if __name__ == "__main__":
    sys.exit(main())
