"""The study's statistics under the conventions the paper does not state (issue 15).

Recomputes a stated subsample of the paper's study (every second angle on both axes: 5, 55,
..., 355 deg, 8 x 8 pairs; all 10 shells; both eps: 1,280 of the 4,500 runs) with
`tumbler_ode.analysis.conventions.curves`: the paper's tracers advanced once per run and
binned under every variant of `conventions.STUDY_VARIANTS` (bins N, pole axis, latitude,
layer tracers, the empty cap, the plane of the initial segregation), sampled also after
the first rotation of each period (per-rotation sampling), and the same runs with the
rotations in the order x then z. The baseline is the paper's binning on the same runs (bit
for bit the study store's curves: checked when `--store` is given). Each curve is fitted
with `mixing.fit_tau_bias` (window 200; for the paper's binning also over 0..100 and with
the free-amplitude form `conventions.fit_free_amplitude`).

Writes `OUT/conventions_sample.csv` (one row per run and variant: the study table's
columns plus `variant`), and with `--store`, `OUT/runs_free.csv` (the free-amplitude fit of
every run of the full study, refitted from the store's I(n)). Curves are cached in
`--cache` (one `.npz` per chunk of runs, so an interrupted run resumes).

Usage: `python validation/study/conventions_study.py --store STORE [--out validation/study]
[--cache DIR] [--workers 2]`
"""

from __future__ import annotations

import argparse
import csv
import os
import sys
import time
from pathlib import Path

import numpy as np

#: The subsample: every second angle of the paper's grid (5..355 step 50), all shells.
SAMPLE_ANGLES_DEG = tuple(range(5, 356, 50))
CHUNK_RUNS = 20
PERIODS = 200


def sample_runs():
    """`(eps, theta_z_deg, theta_x_deg, shell, rbar)` of the subsample, in a fixed order."""
    from tumbler_ode import study as study_run

    out = []
    for e in study_run.PAPER_EPS:
        rbs = study_run.paper_rbar(e)
        for tz in SAMPLE_ANGLES_DEG:
            for tx in SAMPLE_ANGLES_DEG:
                for s, rb in enumerate(rbs):
                    out.append((float(e), float(tz), float(tx), s, float(rb)))
    return out


def _worker(args):
    chunk_id, runs, cache = args
    path = Path(cache) / f"chunk_{chunk_id:04d}.npz"
    if path.exists():
        return str(path)
    from tumbler_ode.analysis import conventions as C
    from tumbler_ode.core.protocol import Protocol

    binnings = tuple(C.STUDY_VARIANTS.values())
    I_all, L_all, mid_all, xz_all = [], [], [], []
    for e, tz, tx, _s, rb in runs:
        p = Protocol.from_degrees(e, e, tz, tx)
        I, L, mid = C.curves(rb, p, PERIODS, binnings, per_rotation=(0,))
        pxz = Protocol.from_degrees(e, e, tz, tx, order="xz")
        Ixz, _, _ = C.curves(rb, pxz, PERIODS)
        I_all.append(I)
        L_all.append(L)
        mid_all.append(mid[0])
        xz_all.append(Ixz[0])
    tmp = path.with_suffix(".tmp.npz")
    np.savez(tmp, I=np.stack(I_all), left=np.stack(L_all), mid=np.stack(mid_all),
             xz=np.stack(xz_all))
    os.replace(tmp, path)
    return str(path)


def _pin_one_core(counter, cores):
    """Pool initializer: pin this process to the next of `cores` (round robin), as the
    study pins its workers (`study.cluster.pin_to_cores`)."""
    if not cores:
        return
    from tumbler_ode.study.cluster import pin_to_cores as _pin_to_cores

    with counter.get_lock():
        k = counter.value
        counter.value += 1
    _pin_to_cores({cores[k % len(cores)]})


def compute(cache: Path, workers: int):
    """Curves of the subsample: `I (R, V, 201)`, `left (R, V, 201)`, `mid (R, 200)`,
    `xz (R, 201)`."""
    import multiprocessing as mp

    runs = sample_runs()
    cache.mkdir(parents=True, exist_ok=True)
    jobs = [(k, runs[i:i + CHUNK_RUNS], str(cache))
            for k, i in enumerate(range(0, len(runs), CHUNK_RUNS))]
    os.environ.setdefault("OMP_NUM_THREADS", "1")
    t0 = time.perf_counter()
    ctx = mp.get_context("spawn")
    # each pool process pinned to its own core before it imports JAX: XLA sizes its thread
    # pool by the cores a process may use, and no flag bounds it (tumbler_ode.study.cluster's
    # workers are pinned the same way)
    cores = sorted(os.sched_getaffinity(0)) if hasattr(os, "sched_getaffinity") else []
    with ctx.Pool(workers, initializer=_pin_one_core,
                  initargs=(ctx.Value("i", 0), cores)) as pool:
        for j, _ in enumerate(pool.imap_unordered(_worker, jobs)):
            print(f"chunk {j + 1}/{len(jobs)} done, {time.perf_counter() - t0:.0f} s",
                  file=sys.stderr, flush=True)
    parts = [np.load(Path(cache) / f"chunk_{k:04d}.npz") for k in range(len(jobs))]
    return runs, {k: np.concatenate([p[k] for p in parts]) for k in ("I", "left", "mid", "xz")}


COLUMNS = ["variant", "eps", "theta_z_deg", "theta_x_deg", "shell", "rbar", "tau", "bias",
           "r2", "fit_status", "I_final", "left_out_mean"]


def variant_rows(runs, cur):
    """Fitted rows of every variant: list of dicts (`COLUMNS`)."""
    from tumbler_ode.analysis import conventions as C
    from tumbler_ode.analysis import mixing

    names = list(C.STUDY_VARIANTS)
    rows = []

    def add(name, f, I_final, left=None, tau_scale=1.0, free=None):
        for k, (e, tz, tx, s, rb) in enumerate(runs):
            if free is not None:
                tau, bias, r2, st = free[k, 0], free[k, 1], np.nan, "free_amplitude"
            else:
                tau, bias, r2, st = f.tau[k] * tau_scale, f.bias[k], f.r2[k], f.status[k]
            rows.append(dict(variant=name, eps=e, theta_z_deg=tz, theta_x_deg=tx, shell=s,
                             rbar=rb, tau=tau, bias=bias, r2=r2, fit_status=st,
                             I_final=I_final[k],
                             left_out_mean=(np.nan if left is None else
                                            left[k, 1:].mean() / 19600.0)))

    for v, name in enumerate(names):
        I = cur["I"][:, v]
        add(name, mixing.fit_tau_bias(I), I[:, -1], cur["left"][:, v])
    base = cur["I"][:, 0]
    add("fit window 100 periods", mixing.fit_tau_bias(base[:, :101]), base[:, 100])
    add("fit form: free amplitude A exp(-n/tau) + bias", None, base[:, -1],
        free=C.fit_free_amplitude(base))
    inter = np.empty((len(runs), 2 * PERIODS + 1))
    inter[:, 0], inter[:, 1::2], inter[:, 2::2] = base[:, 0], cur["mid"], base[:, 1:]
    add("sampling after every rotation (tau in periods)", mixing.fit_tau_bias(inter),
        base[:, -1], tau_scale=0.5)
    add("axis order x then z", mixing.fit_tau_bias(cur["xz"]), cur["xz"][:, -1])
    return rows


def write_csv(path, rows, columns):
    with open(path, "w", newline="") as fh:
        w = csv.DictWriter(fh, columns)
        w.writeheader()
        for r in rows:
            w.writerow({k: (f"{v:.10g}" if isinstance(v, float | np.floating) else v)
                        for k, v in r.items()})


def free_full(store):
    """The free-amplitude fit of every run of the store: rows of the study table."""
    from tumbler_ode.analysis import conventions as C
    from tumbler_ode.study import store as st

    ds = st.open_dataset(store).load()
    I = ds["I"].values
    shp = I.shape[:-1]
    fr = C.fit_free_amplitude(I.reshape(-1, I.shape[-1]))
    rows = []
    for flat, (ie, iz, ix, s) in enumerate(np.ndindex(*shp)):
        rows.append(dict(eps=float(ds["eps"].values[ie]),
                         theta_z_deg=float(ds["theta_z_deg"].values[iz]),
                         theta_x_deg=float(ds["theta_x_deg"].values[ix]), shell=s,
                         rbar=float(ds["rbar"].values[ie, s]), tau=fr[flat, 0],
                         bias=fr[flat, 1], A=fr[flat, 2], I_final=float(I[ie, iz, ix, s, -1])))
    return rows, ds


def store_check(runs, cur, ds):
    """Largest |I - I_store| of the baseline over the subsample (0: bit for bit)."""
    eps = list(np.round(ds["eps"].values, 12))
    tz = list(ds["theta_z_deg"].values)
    tx = list(ds["theta_x_deg"].values)
    dev = 0.0
    for k, (e, a, b, s, _rb) in enumerate(runs):
        ref = ds["I"].values[eps.index(round(e, 12)), tz.index(a), tx.index(b), s]
        dev = max(dev, float(np.max(np.abs(ref - cur["I"][k, 0]))))
    return dev


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    ap.add_argument("--store", help="the full study store (for runs_free.csv and the check)")
    ap.add_argument("--out", default=str(Path(__file__).resolve().parent))
    ap.add_argument("--cache", default="conventions_cache")
    ap.add_argument("--workers", type=int, default=2)
    a = ap.parse_args(argv)
    out = Path(a.out)
    out.mkdir(parents=True, exist_ok=True)
    t0 = time.perf_counter()
    runs, cur = compute(Path(a.cache), a.workers)
    t_curves = time.perf_counter() - t0
    write_csv(out / "conventions_sample.csv", variant_rows(runs, cur), COLUMNS)
    msg = f"{len(runs)} runs, curves {t_curves:.0f} s"
    if a.store:
        rows, ds = free_full(a.store)
        write_csv(out / "runs_free.csv", rows, ["eps", "theta_z_deg", "theta_x_deg", "shell",
                                                "rbar", "tau", "bias", "A", "I_final"])
        msg += f"; baseline vs store: max |dI| = {store_check(runs, cur, ds):.1e}"
    print(msg + f"; all {time.perf_counter() - t0:.0f} s")
    return 0


if __name__ == "__main__":
    sys.exit(main())
