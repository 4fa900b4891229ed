"""Benchmark: cost per tracer-period of the diffusion SDE against the exact map, measured in
the same run, and the wall time of the paper-size case (19,600 tracers, 100 periods).

Measures, after compilation (a first call with the same shapes), on the same points:

- `exact.period_map` (the deterministic closed form, the baseline) and
  `effects.diffusion.period_map` (D = 1e-3 in the layer; solvers heun (default) and euler;
  step 0.01; crossings located) for the cases Fig. 2(b) (45, 65 deg) and Fig. 4(a)
  (180, 180 deg), eps = 0.15;
- per tracer-period: seconds, SDE steps, and the ratio SDE / exact (the ratio holds under
  the machine's load, recorded before and after with `os.getloadavg()`);
- the paper-size case, 19,600 tracers x 100 periods with the default solver: measured in
  full when the measured fraction predicts less than 10 min, otherwise extrapolated from
  the measured fraction (19,600 tracers x `--fraction-periods` periods; the cost is linear
  in the period count, each period being the same fixed number of steps) and marked so.

Usage: `python validation/bench_diffusion.py [--quick | --full] [--points 2000] [--periods 2]
[--fraction-periods 2] [--out validation/results]` (writes `OUT/bench_diffusion.json`); in
code, `run(mode, out, **options)`.
"""

from __future__ import annotations

import os
import sys
from pathlib import Path

import harness as V
import numpy as np

from tumbler_ode import Protocol, exact
from tumbler_ode.core.model import random_points
from tumbler_ode.effects import diffusion

CASES = {"Fig. 2(b)": (45.0, 65.0), "Fig. 4(a)": (180.0, 180.0)}
EPS, D, DT = 0.15, 1e-3, 0.01
PAPER_TRACERS, PAPER_PERIODS = 19600, 100
LIMIT_S = 600.0



def measure(pts, proto, periods, solver):
    ex = lambda: np.asarray(exact.period_map(pts, proto, periods))  # noqa: E731
    sde = lambda: diffusion.period_map(pts, proto, periods, D=D, key=1, solver=solver,  # noqa: E731
                                       dt=DT)
    ex()
    r = sde()
    t_ex = V.best_time(ex, 5)
    t_sde = V.best_time(sde, 1)
    tp = len(pts) * periods
    return dict(solver=solver, tracers=len(pts), periods=periods, exact_s=t_ex, sde_s=t_sde,
                exact_us_per_tracer_period=1e6 * t_ex / tp,
                sde_us_per_tracer_period=1e6 * t_sde / tp,
                steps_per_period=r.steps // periods,
                sde_us_per_tracer_step=1e6 * t_sde / (tp * r.steps / periods),
                ratio=t_sde / t_ex, outside=int(r.outside.sum()))


FULL = dict(points=2000, periods=2, fraction_periods=2)
QUICK = dict(points=200, periods=1, fraction_periods=1)


def run(mode: str, out: Path, **options) -> dict:
    """Measure, write `out/bench_diffusion.json`, return its content. `options` override
    the mode's settings (`FULL`, or `FULL` updated with `QUICK`)."""
    a = V.settings(mode, FULL, QUICK, options)
    load0 = os.getloadavg()
    pts = random_points(a.points, 1)
    rows = []
    for name, (tz, tx) in V.sweep(list(CASES.items()), "bench_diffusion: cases"):
        proto = Protocol.symmetric_deg(EPS, tz, tx)
        for solver in ("heun", "euler"):
            r = measure(pts, proto, a.periods, solver)
            r["case"] = name
            rows.append(r)
            print(f"{name} {solver}: exact {r['exact_us_per_tracer_period']:.3g} us, SDE "
                  f"{r['sde_us_per_tracer_period']:.3g} us per tracer-period "
                  f"({r['steps_per_period']} steps; {r['sde_us_per_tracer_step']:.3g} us per "
                  f"tracer-step), ratio {r['ratio']:.3g}", flush=True)
    # the paper-size case: 19,600 tracers, 100 periods, default solver, Fig. 2(b)
    proto = Protocol.symmetric_deg(EPS, *CASES["Fig. 2(b)"])
    big = random_points(PAPER_TRACERS, 2)
    frac = lambda: diffusion.period_map(big, proto, a.fraction_periods, D=D, key=1,  # noqa: E731
                                        dt=DT)
    frac()                                       # compilation (the period count is static)
    t_frac = V.best_time(frac, 1)
    predicted = t_frac * PAPER_PERIODS / a.fraction_periods
    if predicted < LIMIT_S:
        t_full = V.best_time(lambda: diffusion.period_map(big, proto, PAPER_PERIODS, D=D,
                                                          key=1, dt=DT), 1)
        paper = dict(measured=True, wall_s=t_full)
    else:
        paper = dict(measured=False, wall_s=predicted,
                     note=f"extrapolated from {PAPER_TRACERS} tracers x {a.fraction_periods} "
                          f"periods measured in {t_frac:.1f} s after compilation (x "
                          f"{PAPER_PERIODS}/{a.fraction_periods})")
    paper.update(tracers=PAPER_TRACERS, periods=PAPER_PERIODS, case="Fig. 2(b)",
                 solver="heun", dt=DT, D=D, fraction_s=t_frac,
                 fraction_periods=a.fraction_periods)
    print(f"paper size ({PAPER_TRACERS} tracers x {PAPER_PERIODS} periods, Fig. 2(b), heun, "
          f"dt {DT}): {paper['wall_s']:.0f} s "
          + ("(measured)" if paper["measured"] else f"({paper['note']})"), flush=True)
    res = dict(rows=rows, paper_size=paper, **V.machine_info(load0),
               settings=dict(eps=EPS, D=D, dt=DT, where="layer", points=a.points,
                             periods=a.periods))
    return V.write_bench(Path(out) / "bench_diffusion.json", res)


def main(argv=None) -> int:
    """`python validation/bench_diffusion.py [--quick | --full] [--out DIR] [--points N] ...`"""
    return V.settings_main(__doc__, FULL, run, argv)


if __name__ == "__main__":
    sys.exit(main())
