"""Benchmark: cost per tracer-period of the Fickian split scheme (`methods.Split`) in exact
periods, measured in the same run as the exact map.

Measures, after compilation (a first call with the same shapes), on the same points:

- `exact.period_map` (the closed form, the baseline: one exact period per tracer-period) and
  `effects.splitting.period_map` (`where="layer"`, D = 1e-3, step `dt`) for Fig. 2(b)
  (45, 65 deg) and Fig. 4(a) (180, 180 deg), eps = 0.15;
- per tracer-period: seconds, loop iterations, and the ratio split / exact (the cost in
  exact periods; the issue's target is <= 200). The ratio holds under the machine's load,
  recorded before and after with `os.getloadavg()`.

Usage: `python validation/bench_split.py [--quick | --full] [--points 4096] [--periods 4]
[--dt 0.05] [--out validation/results]` (writes `OUT/bench_split.json`); in code,
`run(mode, out, **options)`.
"""

from __future__ import annotations

import os
import sys
from pathlib import Path

import harness as V
import numpy as np

from tumbler_ode import Protocol, exact
from tumbler_ode.core.model import random_points
from tumbler_ode.effects import splitting

CASES = {"Fig. 2(b)": (45.0, 65.0), "Fig. 4(a)": (180.0, 180.0)}
EPS, D = 0.15, 1e-3
FULL = dict(points=4096, periods=4, dt=0.05, repeats=3)
QUICK = dict(points=4096, periods=1, dt=0.05, repeats=1)



def run(mode: str, out: Path, **options) -> dict:
    """Measure, write `out/bench_split.json`, return its content."""
    a = V.settings(mode, FULL, QUICK, options)
    load0 = os.getloadavg()
    pts = random_points(a.points, 1)
    rows = []
    for name, (tz, tx) in V.sweep(list(CASES.items()), "bench_split: cases"):
        proto = Protocol.symmetric_deg(EPS, tz, tx)
        ex = lambda proto=proto: np.asarray(exact.period_map(pts, proto, a.periods))  # noqa: E731
        sp = lambda proto=proto: splitting.period_map(pts, proto, a.periods, D=D,  # noqa: E731
                                                      key=1, dt=a.dt)
        ex()
        r = sp()
        # interleaved, best of `repeats`: both see the same load
        t_ex, t_sp = np.inf, np.inf
        for _ in range(a.repeats):
            t_ex = min(t_ex, V.best_time(ex, 5))
            t_sp = min(t_sp, V.best_time(sp, 1))
        tp = a.points * a.periods
        row = dict(case=name, tracers=a.points, periods=a.periods, dt=a.dt, D=D,
                   exact_s=t_ex, split_s=t_sp,
                   exact_us_per_tracer_period=1e6 * t_ex / tp,
                   split_us_per_tracer_period=1e6 * t_sp / tp,
                   exact_periods_per_tracer_period=t_sp / t_ex,
                   iterations_per_period=r.iterations / a.periods, steps_per_period=r.steps /
                   max(a.periods, 1), refused=int(r.refused.sum()),
                   outside=int(r.outside.sum()))
        rows.append(row)
        print(f"{name}: exact {row['exact_us_per_tracer_period']:.3g} us, split "
              f"{row['split_us_per_tracer_period']:.3g} us per tracer-period "
              f"({row['iterations_per_period']:.0f} iterations per period), ratio "
              f"{row['exact_periods_per_tracer_period']:.3g} exact periods", flush=True)
    res = dict(rows=rows, **V.machine_info(load0), settings=vars(a))
    name = "bench_split_quick.json" if mode == "quick" else "bench_split.json"
    return V.write_bench(Path(out) / name, res)


def main(argv=None) -> int:
    """`python validation/bench_split.py [--quick | --full] [--out DIR] [--points N] ...`"""
    return V.settings_main(__doc__, FULL, run, argv)


if __name__ == "__main__":
    sys.exit(main())
