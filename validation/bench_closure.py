"""Benchmark: a `Protocol` passed to `jax.jit` as an argument against one closed over.

The same exact map (`exact.period_map_unchecked`, `periods` periods of a symmetric
protocol on `points` random points), compiled twice: once as `jit(lambda q, p: ...)` with
the protocol an argument (as every kernel of the package takes it), once as
`jit(lambda q: ...)` with the protocol closed over, a compile-time constant that XLA folds
into the program. Reported: the best wall time of each (interleaved, `repeats` times), their
ratio, and whether the two give bitwise the same points (they do not: folding changes the
rounding). The advice in `tumbler_ode.core.exact`'s docstring rests on these numbers.

Usage: `python validation/bench_closure.py [--quick | --full] [--points 65536]
[--periods 50] [--repeats 5] [--out validation/results]` (writes `OUT/bench_closure.json`)
"""

from __future__ import annotations

import os
import platform
import sys
import time
from pathlib import Path

import harness as V  # the validation folder is on sys.path
import jax
import numpy as np

import tumbler_ode  # noqa: F401  (float64)
from tumbler_ode.core import exact, model
from tumbler_ode.core.protocol import Protocol

FULL = dict(points=65_536, periods=50, repeats=5)
QUICK = dict(points=4_096, periods=5, repeats=2)
HELP = dict(points="random points of the unit half-ball", periods="periods per call",
            repeats="timed calls of each (interleaved); the least is kept")


def run(mode: str, out: Path, **options) -> dict:
    """Measure; writes `out/bench_closure.json` and returns its content."""
    a = V.settings(mode, FULL, QUICK, options)
    prot = exact.f64_protocol(Protocol.symmetric_deg(0.15, 30.0, 55.0))
    pts = jax.numpy.asarray(model.random_points(a.points, seed=3))
    P = int(a.periods)
    as_argument = jax.jit(lambda q, p: exact.period_map_unchecked(q, p, P))
    closed_over = jax.jit(lambda q: exact.period_map_unchecked(q, prot, P))
    ra = as_argument(pts, prot).block_until_ready()
    rc = closed_over(pts).block_until_ready()
    best = {"argument": np.inf, "closure": np.inf}
    for _ in V.sweep(range(a.repeats), "bench_closure: repeats", unit="repeat"):
        t0 = time.perf_counter()
        as_argument(pts, prot).block_until_ready()
        best["argument"] = min(best["argument"], time.perf_counter() - t0)
        t0 = time.perf_counter()
        closed_over(pts).block_until_ready()
        best["closure"] = min(best["closure"], time.perf_counter() - t0)
    maps = 2 * a.points * P
    res = {"machine": platform.platform(), "cpu_count": os.cpu_count(), "mode": mode,
           "loadavg": os.getloadavg()[0], "points": a.points, "periods": P,
           "argument_s": best["argument"], "closure_s": best["closure"],
           "argument_maps_per_s": maps / best["argument"],
           "closure_maps_per_s": maps / best["closure"],
           "closure_over_argument_time": best["closure"] / best["argument"],
           "bitwise_equal": bool(np.array_equal(np.asarray(ra), np.asarray(rc))),
           "max_abs_diff": float(np.max(np.abs(np.asarray(ra) - np.asarray(rc))))}
    print(f"protocol as argument {best['argument']:.4f} s, closed over {best['closure']:.4f} s "
          f"({res['closure_over_argument_time']:.2f}x the time); bitwise equal: "
          f"{res['bitwise_equal']} (max |diff| {res['max_abs_diff']:.2g})")
    V.write_json(Path(out) / "bench_closure.json", res)
    return res


def main(argv=None) -> int:
    """`python validation/bench_closure.py [--quick | --full] [--out DIR] ...`."""
    return V.settings_main(__doc__, FULL, run, argv, help=HELP)


if __name__ == "__main__":
    sys.exit(main())
