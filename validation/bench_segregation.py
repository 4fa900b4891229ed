"""Benchmark: cost per tracer-period of size segregation (`effects.segregation`) against the
exact map and the split diffusion scheme it stands on, measured in the same run.

Measures, after compilation (a first call with the same shapes), on the same points, for
the protocols (45, 65) deg and (90, 90) deg at eps = 0.15, D = 0.01 in the layer, dt = 0.05:

- `exact.period_map` (the baseline), `splitting.period_map` (Fickian diffusion) and
  `segregation.period_map` (S = 5 eps D: a segregation Péclet number of 5, cells
  (6, 4)); seconds per tracer-period and the ratios segregation / exact and
  segregation / split (the ratios hold under the machine's load, recorded before and
  after with `os.getloadavg()`); the ratio segregation / split is what
  `segregation.COST_FACTOR` states for the estimate.

Usage: `python validation/bench_segregation.py [--quick | --full] [--points 8192]
[--periods 2] [--out validation/results]` (writes `OUT/bench_segregation.json`); in code,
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
from tumbler_ode.effects import segregation, splitting

CASES = {"(45, 65) deg": (45.0, 65.0), "(90, 90) deg": (90.0, 90.0)}
EPS, D, DT, PE_S, CELLS = 0.15, 0.01, 0.05, 5.0, (6, 4)



def measure(pts, proto, periods):
    S = PE_S * EPS * D
    ex = lambda: np.asarray(exact.period_map(pts, proto, periods))  # noqa: E731
    sp = lambda: splitting.period_map(pts, proto, periods, D=D, key=1, dt=DT)  # noqa: E731
    sg = lambda: segregation.period_map(pts, proto, periods, S=S, D=D, key=1,  # noqa: E731
                                        dt=DT, cells=CELLS)
    ex()
    sp()
    r = sg()
    t_ex, t_sp, t_sg = V.best_time(ex, 5), V.best_time(sp, 2), V.best_time(sg, 2)
    tp = len(pts) * periods
    return dict(tracers=len(pts), periods=periods, S=S, peclet_s=r.peclet[0],
                exact_us_per_tracer_period=1e6 * t_ex / tp,
                split_us_per_tracer_period=1e6 * t_sp / tp,
                segregation_us_per_tracer_period=1e6 * t_sg / tp,
                steps_per_period=r.steps // periods,
                ratio_exact=t_sg / t_ex, ratio_split=t_sg / t_sp,
                split_ratio_exact=t_sp / t_ex, outside=int(r.outside.sum()))


FULL = dict(points=8192, periods=2)
#: Quick: one period; as many tracers as the full run, the fewest that fill the cells
#: (`segregation.check_grid`: 8 per layer cell of (6, 4) at eps 0.15 needs 6,827).
QUICK = dict(points=8192, periods=1)


def run(mode: str, out: Path, **options) -> dict:
    """Measure, write `out/bench_segregation.json`, return its content."""
    a = V.settings(mode, FULL, QUICK, options)
    load0 = os.getloadavg()
    pts = random_points(a.points, 1)
    rows = []
    for name, (tz, tx) in V.sweep(list(CASES.items()), "bench_segregation: cases"):
        r = measure(pts, Protocol.symmetric_deg(EPS, tz, tx), a.periods)
        r["case"] = name
        rows.append(r)
        print(f"{name}: exact {r['exact_us_per_tracer_period']:.3g} us, split "
              f"{r['split_us_per_tracer_period']:.3g} us, segregation "
              f"{r['segregation_us_per_tracer_period']:.3g} us per tracer-period; "
              f"segregation = {r['ratio_exact']:.3g} exact periods = {r['ratio_split']:.3g} "
              "split periods", flush=True)
    res = dict(rows=rows, **V.machine_info(load0),
               settings=dict(eps=EPS, D=D, dt=DT, peclet_s=PE_S, cells=list(CELLS),
                             points=a.points, periods=a.periods))
    return V.write_bench(Path(out) / "bench_segregation.json", res)


def main(argv=None) -> int:
    """`python validation/bench_segregation.py [--quick | --full] [--out DIR] ...`"""
    return V.settings_main(__doc__, FULL, run, argv)


if __name__ == "__main__":
    sys.exit(main())
