"""Speed of the cut-and-shuffle map (`tumbler_ode.integrators.pwi`) against plain loops.

Measured on the same points in the same run (protocol (57, 57) degrees, points uniform on
the shell R = 1), per point-iteration (one period: two rotations):

- `pwi.period_map`'s compiled loop (`period_map_unchecked` in `jax.jit`), and the same
  map with the distance to the cutting lines tracked (`coverage`'s orbit method);
- a NumPy loop of the same formulas (one array operation per formula, one period per
  Python iteration): the baseline of `perf_table.py`'s rows;
- where a C compiler is found (`cc`), a small C loop of the same formulas, written and
  built here at run time (never committed as a binary) and called through `ctypes`:
  `plain`, compiled `-O2` with one point at a time and its periods inside (the way a port
  of a per-point GPU kernel reads), and `vectorised`, `-O3 -march=native` with the
  periods outside and the points inside (structure of arrays, branch-free), both with
  `-ffp-contract=off` (no fused multiply-add: the formulas as written); each checked
  against `pwi.period_map` (max |difference|);
- the time to `Phi` at (57, 57), `N = 500`, `d = 0.01` on 125,676 points (the issue's
  case) with `pwi.coverage` (two threads) against the C loop with the distance tracked
  (one thread).

The JAX timings are the best of `repeats` runs after a compile-and-warm-up run; the
machine's 1-minute load is recorded before and after.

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

/* the same with g = max over rotations of max(a, 0)^2 + w^2 (coverage's orbit method) */
void pwi_tracked(double *p, double *g, long n, long periods, const double *st) {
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
    """The two shared libraries (plain, vectorised) or None without a C compiler."""
    cc = shutil.which("cc") or shutil.which("gcc")
    if cc is None:
        return None, None
    src = tmp / "pwi_loop.c"
    src.write_text(C_SOURCE)
    libs = {}
    for name, flags in (("plain", ["-O2"]), ("vectorised", ["-O3", "-march=native"])):
        so = tmp / f"pwi_{name}.so"
        subprocess.run([cc, *flags, "-ffp-contract=off", "-shared", "-fPIC", "-o", str(so),
                        str(src), "-lm"], check=True, capture_output=True)
        libs[name] = (ctypes.CDLL(str(so)), flags)
    ver = subprocess.run([cc, "--version"], capture_output=True, text=True).stdout
    return libs, ver.splitlines()[0] if ver else cc


def _best(fn, repeats):
    best = np.inf
    for _ in range(repeats):
        t = time.perf_counter()
        fn()
        best = min(best, time.perf_counter() - t)
    return best


def run(mode: str, out) -> dict:
    cfg = _config(mode)
    out = Path(out)
    load0 = os.getloadavg()
    pr = Protocol.symmetric_deg(0.1, 57.0, 57.0)
    prj = jax.tree_util.tree_map(lambda a: jnp.asarray(a, jnp.float64), pr)
    n, per = cfg["points"], cfg["periods"]
    p = pwi.uniform_on_shell(n, 1.0, 7)
    pj = jnp.asarray(p)
    f = jax.jit(pwi.period_map_unchecked)
    ref = np.asarray(f(pj, prj, per).block_until_ready())
    t_jax = _best(lambda: f(pj, prj, per).block_until_ready(), cfg["repeats"])
    lengths = jnp.asarray([per], jnp.int64)
    pwi._orbit_jit(pj, prj, lengths).block_until_ready()
    t_track = _best(lambda: pwi._orbit_jit(pj, prj, lengths).block_until_ready(),
                    cfg["repeats"])
    st = _steps(pr)
    npn = cfg["numpy_periods"]
    q_np = _numpy_map(p, st, npn)
    t_np = _best(lambda: _numpy_map(p, st, npn), 1) / npn * per
    res = dict(mode=mode, protocol_deg=[57.0, 57.0], points=n, periods=per,
               jax_ns=1e9 * t_jax / (n * per), jax_tracked_ns=1e9 * t_track / (n * per),
               numpy_ns=1e9 * t_np / (n * per),
               numpy_max_diff=float(np.abs(q_np - np.asarray(f(pj, prj, npn))).max()),
               block=pwi.BLOCK)
    res["ratio_jax_vs_numpy"] = res["numpy_ns"] / res["jax_ns"]
    with tempfile.TemporaryDirectory() as td:
        libs, ccver = _build_c(Path(td))
        res["cc"] = ccver
        if libs is not None:
            stp = st.ctypes.data_as(_DBL)
            lib, flags = libs["plain"]
            a = p.copy()
            t = time.perf_counter()
            lib.pwi_plain(a.ctypes.data_as(_DBL), ctypes.c_long(n), ctypes.c_long(per), stp)
            res["c_plain_ns"] = 1e9 * (time.perf_counter() - t) / (n * per)
            res["c_plain_max_diff"] = float(np.abs(a - ref).max())
            res["c_plain_flags"] = " ".join(flags)
            lib, flags = libs["vectorised"]
            x, y, z = (np.ascontiguousarray(p[:, k]) for k in range(3))
            y = -np.abs(y)
            t = time.perf_counter()
            lib.pwi_vectorised(x.ctypes.data_as(_DBL), y.ctypes.data_as(_DBL),
                               z.ctypes.data_as(_DBL), ctypes.c_long(n), ctypes.c_long(per),
                               stp)
            res["c_vectorised_ns"] = 1e9 * (time.perf_counter() - t) / (n * per)
            res["c_vectorised_max_diff"] = float(np.abs(np.stack((x, y, z), -1) - ref).max())
            res["c_vectorised_flags"] = " ".join(flags)
            res["ratio_jax_vs_c_plain"] = res["c_plain_ns"] / res["jax_ns"]
            res["ratio_jax_vs_c_vectorised"] = res["c_vectorised_ns"] / res["jax_ns"]
            # time to Phi: the case, JAX coverage (2 threads) against the C loop
            # with the distance tracked (1 thread), on the same points
            ns_, N = cfg["phi_samples"], cfg["phi_periods"]
            pwi.coverage(pr, N, 0.01, samples=ns_)              # compile
            t = time.perf_counter()
            cov = pwi.coverage(pr, N, 0.01, samples=ns_)
            t_phi = time.perf_counter() - t
            q = pwi.uniform_on_shell(ns_, 1.0, 0)
            g = np.zeros(ns_)
            lib, _ = libs["plain"]
            t = time.perf_counter()
            lib.pwi_tracked(q.ctypes.data_as(_DBL), g.ctypes.data_as(_DBL), ctypes.c_long(ns_),
                            ctypes.c_long(N), stp)
            dist = np.sqrt(np.maximum(2.0 * (1.0 - np.sqrt(g)), 0.0))
            phi_c = float(np.mean(dist <= 0.005))
            t_c = time.perf_counter() - t
            res["phi"] = dict(samples=ns_, periods=N, thickness=0.01, jax_s=t_phi, c_tracked_s=t_c,
                              phi_jax=float(cov.phi[0, 0]), phi_c=phi_c,
                              se=float(cov.se[0, 0]), ratio_c_over_jax=t_c / t_phi)
            res["c_tracked_ns"] = 1e9 * t_c / (ns_ * N)
            res["ratio_jax_tracked_vs_c_tracked"] = res["c_tracked_ns"] / res["jax_tracked_ns"]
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
