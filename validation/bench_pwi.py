"""Speed of the cut-and-shuffle map (`tumbler_ode.integrators.pwi`) against plain loops.

Measured on the same points in the same run (protocol (57, 57) degrees, points uniform on
the shell R = 1), per point-iteration (one period: two rotations):

- `pwi.period_map`'s compiled loop (`period_map_unchecked` in `jax.jit`), and the same
  map with the distance to the cutting lines tracked (`coverage`'s orbit method). XLA runs
  this loop on **one core** (its fusions are not split over threads; the CPU time over the
  wall time of the call, `jax_cpu_over_wall`, is 1.0 on an idle machine), so it is
  compared with the one-thread C loops below;
- the public `pwi.period_map`, which runs the two halves on two threads: compared with
  the blocked C loop on two OpenMP threads;
- a NumPy loop of the same formulas (one array operation per formula, one period per
  Python iteration): the baseline of `perf_table.py`'s first row;
- where a C compiler is found (`cc`), small C loops of the same formulas, written and
  built here at run time (never committed as a binary) and called through `ctypes`, all
  with `-ffp-contract=off` (no fused multiply-add: the formulas as written) and each
  checked against `pwi.period_map` (max |difference|):

  - `plain`, `-O2`, one point at a time with its periods inside: **the plain compiled
    loop** of issue 31's target. It is the loop a port of the per-point GPU kernel is (the
    issue's own "ported loop", 14.4 ns there), built at the usual optimisation level;
    one point at a time leaves no SIMD lanes, so the compiler does not vectorise it;
  - `vectorised`, `-O3 -march=native`, periods outside and points inside (structure of
    arrays, branch-free): a loop restructured for the compiler's auto-vectoriser (AVX-512
    on this CPU), streaming all points every period. This is a tuned loop, the stronger
    baseline, not the plain one;
  - `blocked`, the vectorised loop on blocks of `pwi.BLOCK` points (a block stays in
    cache for all the periods, as in `period_map`), on one thread and, with OpenMP, two;

- the time to `Phi` at (57, 57), `N = 500`, `d = 0.01` on 125,676 points (the issue's
  case) with `pwi.coverage` (two threads) against the C loop with the distance tracked
  (`-O2`, one thread and two OpenMP threads).

The JAX timings are the best of `repeats` runs after a compile-and-warm-up run; the
machine's 1-minute load is recorded before and after, and the CPU time over the wall time
of every call (`*_cpu_over_wall`; below 1 under load) with the CPU time per point-period
(`*_cpu_ns`, all threads), which other jobs disturb less than the wall time.

Usage: `python validation/bench_pwi.py [--quick | --full] [--out DIR]` (default
`validation/results/`; writes `bench_pwi.json`).
"""

from __future__ import annotations

import argparse
import ctypes
import json
import os
import platform
import shutil
import subprocess
import sys
import tempfile
import time
from pathlib import Path

import jax
import jax.numpy as jnp
import numpy as np

import tumbler_ode  # noqa: F401  (float64)
from tumbler_ode import Protocol
from tumbler_ode.integrators import pwi

C_SOURCE = r"""
#include <math.h>
/* one PWI rotation by t (c = cos t, s = sin t) of (u, y), y <= 0: the rigid rotation, then
   the half turn where the point left the lower half plane ((-rho, 0) counts as crossed) */
#define TURN(u, y, c, s) do { double u1_ = (u) * (c) + (y) * (s), y1_ = (y) * (c) - (u) * (s); \
    int f_ = (y1_ > 0.0) | ((y1_ == 0.0) & (u1_ < 0.0)); \
    (u) = f_ ? -u1_ : u1_; (y) = -fabs(y1_); } while (0)

/* steps: (axis_is_z, c, s) x 2, in the order applied */
void pwi_plain(double *p, long n, long periods, const double *st) {
    for (long i = 0; i < n; i++) {
        double x = p[3 * i], y = p[3 * i + 1], z = p[3 * i + 2];
        for (long k = 0; k < periods; k++)
            for (int j = 0; j < 2; j++) {
                if (st[3 * j] != 0.0) TURN(x, y, st[3 * j + 1], st[3 * j + 2]);
                else TURN(z, y, st[3 * j + 1], st[3 * j + 2]);
            }
        p[3 * i] = x; p[3 * i + 1] = y; p[3 * i + 2] = z;
    }
}

void pwi_vectorised(double *restrict x, double *restrict y, double *restrict z, long n,
                    long periods, const double *st) {
    const double c0 = st[1], s0 = st[2], c1 = st[4], s1 = st[5];
    const int z0 = st[0] != 0.0;
    for (long k = 0; k < periods; k++) {
        if (z0) {
            for (long i = 0; i < n; i++) { TURN(x[i], y[i], c0, s0); TURN(z[i], y[i], c1, s1); }
        } else {
            for (long i = 0; i < n; i++) { TURN(z[i], y[i], c0, s0); TURN(x[i], y[i], c1, s1); }
        }
    }
}

/* the vectorised loop on blocks of `block` points (a block stays in cache for all the
   periods, as in pwi.period_map), the blocks shared out over `threads` OpenMP threads */
void pwi_blocked(double *restrict x, double *restrict y, double *restrict z, long n,
                 long periods, const double *st, long block, int threads) {
#pragma omp parallel for schedule(static) num_threads(threads)
    for (long b = 0; b < n; b += block)
        pwi_vectorised(x + b, y + b, z + b, n - b < block ? n - b : block, periods, st);
    (void)threads;
}

/* the same with g = max over rotations of max(a, 0)^2 + w^2 (coverage's orbit method),
   the points shared out over `threads` OpenMP threads */
void pwi_tracked(double *p, double *g, long n, long periods, const double *st, int threads) {
#pragma omp parallel for schedule(static) num_threads(threads)
    for (long i = 0; i < n; i++) {
        double x = p[3 * i], y = p[3 * i + 1], z = p[3 * i + 2], gm = 0.0;
        for (long k = 0; k < periods; k++)
            for (int j = 0; j < 2; j++) {
                double c = st[3 * j + 1], s = st[3 * j + 2], a, w;
                if (st[3 * j] != 0.0) { TURN(x, y, c, s); a = x * c - y * s; w = z; }
                else { TURN(z, y, c, s); a = z * c - y * s; w = x; }
                a = a > 0.0 ? a : 0.0;
                a = a * a + w * w;
                gm = a > gm ? a : gm;
            }
        p[3 * i] = x; p[3 * i + 1] = y; p[3 * i + 2] = z; g[i] = gm;
    }
    (void)threads;
}
"""

_DBL = ctypes.POINTER(ctypes.c_double)


def _config(mode):
    if mode == "quick":
        return dict(points=32768, periods=100, numpy_periods=10, repeats=2, phi_samples=32768,
                    phi_periods=100)
    return dict(points=131072, periods=1000, numpy_periods=20, repeats=3, phi_samples=125676,
                phi_periods=500)


def _steps(protocol):
    st = []
    for axis, _eps, theta in protocol.steps():
        c, s, _m = pwi._turn_of(jnp.float64(theta))
        st += [1.0 if axis == "z" else 0.0, float(c), float(s)]
    return np.asarray(st, np.float64)


def _numpy_map(p, st, periods):
    """The same formulas in NumPy, one period per Python iteration."""
    x, y, z = p[:, 0].copy(), -np.abs(p[:, 1]), p[:, 2].copy()
    for _ in range(periods):
        for j in range(2):
            isz, c, s = st[3 * j:3 * j + 3]
            u = x if isz else z
            u1, y1 = u * c + y * s, y * c - u * s
            f = (y1 > 0.0) | ((y1 == 0.0) & (u1 < 0.0))
            u1 = np.where(f, -u1, u1)
            y = -np.abs(y1)
            if isz:
                x = u1
            else:
                z = u1
    return np.stack((x, y, z), axis=-1)


def _build_c(tmp: Path):
    """The two shared libraries (`plain`, `vectorised`) and whether OpenMP was used, or
    `(None, None, False)` without a C compiler."""
    cc = shutil.which("cc") or shutil.which("gcc")
    if cc is None:
        return None, None, False
    src = tmp / "pwi_loop.c"
    src.write_text(C_SOURCE)

    def build(name, flags, omp):
        so = tmp / f"pwi_{name}{'_omp' if omp else ''}.so"
        subprocess.run([cc, *flags, "-ffp-contract=off", *(["-fopenmp"] if omp else []),
                        "-shared", "-fPIC", "-o", str(so), str(src), "-lm"], check=True,
                       capture_output=True)
        return ctypes.CDLL(str(so))

    libs, omp = {}, True
    for name, flags in (("plain", ["-O2"]), ("vectorised", ["-O3", "-march=native"])):
        try:
            lib = build(name, flags, omp)
        except (subprocess.CalledProcessError, OSError):    # no OpenMP: one thread
            omp = False
            lib = build(name, flags, omp)
        libs[name] = (lib, flags)
    ver = subprocess.run([cc, "--version"], capture_output=True, text=True).stdout
    return libs, ver.splitlines()[0] if ver else cc, omp


def _thread_ticks() -> dict:
    """CPU clock ticks (user + system) of each thread of this process (Linux
    `/proc/self/task`; empty elsewhere)."""
    out = {}
    try:
        tasks = os.listdir("/proc/self/task")
    except OSError:
        return out
    for t in tasks:
        try:
            f = open(f"/proc/self/task/{t}/stat").read().rsplit(")", 1)[1].split()
            out[t] = int(f[11]) + int(f[12])
        except (OSError, IndexError, ValueError):
            pass
    return out


def _best(fn, repeats, setup=None):
    """Best wall time of `repeats` calls of `fn(*setup())` (setup not timed), the CPU time
    of that call (all threads) over its wall time, and the number of threads that did its
    work (those with at least a quarter of the busiest one's CPU time; load-independent,
    unlike the wall time; `None` where it cannot be read or the call is too short)."""
    best, ratio, used = np.inf, np.nan, None
    for _ in range(repeats):
        args = setup() if setup is not None else ()
        a = _thread_ticks()
        t, c = time.perf_counter(), time.process_time()
        fn(*args)
        w = time.perf_counter() - t
        cpu = time.process_time() - c
        b = _thread_ticks()
        if w < best:
            d = [b[k] - a.get(k, 0) for k in b]
            busy = max(d, default=0)
            used = sum(x >= 0.25 * busy for x in d) if busy >= 5 else None
            best, ratio = w, cpu / w
    return best, ratio, used


def _c_maps(res, libs, omp, p, st, ref, cfg):
    """The C loops of the map (plain, vectorised, blocked on 1 and 2 threads) into `res`."""
    n, per, rep = cfg["points"], cfg["periods"], cfg["repeats"]
    ns = 1e9 / (n * per)
    stp = st.ctypes.data_as(_DBL)
    lib, flags = libs["plain"]
    last: dict = {}

    def aos():
        last["p"] = p.copy()
        return (last["p"],)

    t, cw, th = _best(lambda a: lib.pwi_plain(a.ctypes.data_as(_DBL), ctypes.c_long(n),
                                              ctypes.c_long(per), stp), 1, aos)
    res.update(c_plain_ns=t * ns, c_plain_cpu_over_wall=cw, c_plain_threads=th,
               c_plain_max_diff=float(np.abs(last["p"] - ref).max()),
               c_plain_flags=" ".join(flags))
    lib, flags = libs["vectorised"]
    res["c_vectorised_flags"] = " ".join(flags)

    def soa():
        last["c"] = _soa(p)
        return last["c"]

    def vec(x, y, z):
        lib.pwi_vectorised(x.ctypes.data_as(_DBL), y.ctypes.data_as(_DBL),
                           z.ctypes.data_as(_DBL), ctypes.c_long(n),
                           ctypes.c_long(per), stp)

    t, cw, th = _best(vec, rep, soa)
    res.update(c_vectorised_ns=t * ns, c_vectorised_cpu_over_wall=cw, c_vectorised_threads=th,
               c_vectorised_max_diff=float(np.abs(np.stack(last["c"], -1) - ref).max()))
    for key, threads in (("c_blocked", 1), ("c_blocked_2t", 2)):
        if threads > 1 and not omp:
            continue

        def blk(x, y, z, threads=threads):
            lib.pwi_blocked(x.ctypes.data_as(_DBL), y.ctypes.data_as(_DBL),
                            z.ctypes.data_as(_DBL), ctypes.c_long(n),
                            ctypes.c_long(per), stp, ctypes.c_long(pwi.BLOCK),
                            ctypes.c_int(threads))

        t, cw, th = _best(blk, rep, soa)
        res.update({f"{key}_ns": t * ns, f"{key}_cpu_over_wall": cw, f"{key}_threads": th,
                    f"{key}_max_diff": float(np.abs(np.stack(last["c"], -1)
                                                    - ref).max())})
    res["ratio_jax_vs_c_plain"] = res["c_plain_ns"] / res["jax_ns"]
    res["ratio_jax_vs_c_vectorised"] = res["c_vectorised_ns"] / res["jax_ns"]
    res["ratio_jax_vs_c_blocked"] = res["c_blocked_ns"] / res["jax_ns"]
    if "c_blocked_2t_ns" in res:
        res["ratio_jax_2t_vs_c_blocked_2t"] = res["c_blocked_2t_ns"] / res["jax_2t_ns"]


def _c_phi(res, libs, omp, pr, st, cfg):
    """Time to Phi: `pwi.coverage` against the C loop with the distance tracked."""
    stp = st.ctypes.data_as(_DBL)
    # time to Phi: the case, JAX coverage (2 threads) against the C loop
    # with the distance tracked, on the same points, 1 thread and (OpenMP) 2
    ns_, N = cfg["phi_samples"], cfg["phi_periods"]
    pwi.coverage(pr, N, 0.01, samples=ns_)              # compile
    t = time.perf_counter()
    cov = pwi.coverage(pr, N, 0.01, samples=ns_)
    t_phi = time.perf_counter() - t
    lib, _ = libs["plain"]
    phi = dict(samples=ns_, periods=N, thickness=0.01, jax_s=t_phi,
               phi_jax=float(cov.phi[0, 0]), se=float(cov.se[0, 0]))
    for key, threads in (("c_tracked", 1), ("c_tracked_2t", 2)):
        if threads > 1 and not omp:
            continue
        q = pwi.uniform_on_shell(ns_, 1.0, 0)
        g = np.zeros(ns_)
        t = time.perf_counter()
        lib.pwi_tracked(q.ctypes.data_as(_DBL), g.ctypes.data_as(_DBL),
                        ctypes.c_long(ns_), ctypes.c_long(N), stp, ctypes.c_int(threads))
        dist = np.sqrt(np.maximum(2.0 * (1.0 - np.sqrt(g)), 0.0))
        phi_c = float(np.mean(dist <= 0.005))
        phi[f"{key}_s"] = time.perf_counter() - t
        phi[f"phi_{key}"] = phi_c
    phi["ratio_c_over_jax"] = phi["c_tracked_s"] / t_phi
    if "c_tracked_2t_s" in phi:
        phi["ratio_c_2t_over_jax"] = phi["c_tracked_2t_s"] / t_phi
    phi["phi_c"] = phi["phi_c_tracked"]
    res["phi"] = phi
    res["c_tracked_ns"] = 1e9 * phi["c_tracked_s"] / (ns_ * N)
    res["ratio_jax_tracked_vs_c_tracked"] = res["c_tracked_ns"] / res["jax_tracked_ns"]


def _soa(p):
    x, y, z = (np.ascontiguousarray(p[:, k]) for k in range(3))
    return x, -np.abs(y), z


def run(mode: str, out) -> dict:
    cfg = _config(mode)
    out = Path(out)
    load0 = os.getloadavg()
    pr = Protocol.symmetric_deg(0.1, 57.0, 57.0)
    prj = jax.tree_util.tree_map(lambda a: jnp.asarray(a, jnp.float64), pr)
    n, per, rep = cfg["points"], cfg["periods"], cfg["repeats"]
    ns = 1e9 / (n * per)
    p = pwi.uniform_on_shell(n, 1.0, 7)
    pj = jnp.asarray(p)
    f = jax.jit(pwi.period_map_unchecked)
    ref = np.asarray(f(pj, prj, per).block_until_ready())
    t_jax, cw_jax, th_jax = _best(lambda: f(pj, prj, per).block_until_ready(), rep)
    # the public map: the two halves on two threads (pwi._on_two_threads)
    two = np.asarray(pwi.period_map(p, pr, per))
    t_jax2, cw_jax2, th_jax2 = _best(lambda: pwi.period_map(p, pr, per), rep)
    lengths = jnp.asarray([per], jnp.int64)
    pwi._orbit_jit(pj, prj, lengths).block_until_ready()
    t_track, _, th_track = _best(lambda: pwi._orbit_jit(pj, prj, lengths).block_until_ready(), rep)
    st = _steps(pr)
    npn = cfg["numpy_periods"]
    q_np = _numpy_map(p, st, npn)
    t_np = _best(lambda: _numpy_map(p, st, npn), 1)[0] / npn * per
    res = dict(mode=mode, protocol_deg=[57.0, 57.0], points=n, periods=per,
               jax_ns=t_jax * ns, jax_cpu_over_wall=cw_jax, jax_threads=th_jax,
               jax_2t_ns=t_jax2 * ns, jax_2t_cpu_over_wall=cw_jax2, jax_2t_threads=th_jax2,
               jax_tracked_threads=th_track, jax_2t_bitwise=bool(np.array_equal(two, ref)),
               jax_tracked_ns=t_track * ns, numpy_ns=t_np * ns,
               numpy_max_diff=float(np.abs(q_np - np.asarray(f(pj, prj, npn))).max()),
               block=pwi.BLOCK, unroll=pwi.UNROLL)
    res["ratio_jax_vs_numpy"] = res["numpy_ns"] / res["jax_ns"]
    with tempfile.TemporaryDirectory() as td:
        libs, ccver, omp = _build_c(Path(td))
        res["cc"] = ccver
        res["c_openmp"] = omp
        if libs is not None:
            _c_maps(res, libs, omp, p, st, ref, cfg)
            _c_phi(res, libs, omp, pr, st, cfg)
    for k in [k for k in res if k.endswith("_cpu_over_wall")]:    # CPU time, all threads
        base = k[: -len("_cpu_over_wall")]
        res[f"{base}_cpu_ns"] = res[f"{base}_ns"] * res[k]
    res["load_before"] = list(load0)
    res["load_after"] = list(os.getloadavg())
    res["machine"] = dict(cpu=platform.processor() or platform.machine(), cores=os.cpu_count(),
                          jax=jax.__version__)
    out.mkdir(parents=True, exist_ok=True)
    (out / "bench_pwi.json").write_text(json.dumps(res, indent=1) + "\n")
    return res


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    g = ap.add_mutually_exclusive_group()
    g.add_argument("--quick", action="store_true")
    g.add_argument("--full", action="store_true")
    ap.add_argument("--out", default=str(Path(__file__).resolve().parent / "results"))
    a = ap.parse_args(argv)
    res = run("quick" if a.quick else "full", a.out)
    print(json.dumps(res, indent=1))
    return 0


if __name__ == "__main__":
    sys.exit(main())
