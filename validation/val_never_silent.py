"""Never silently wrong: every integrated result is within its bound or flagged as failed.

Points: the hard-place catalogue (`tumbler_ode.core.hard_places`: free surface, layer ends,
near-wall orbits with `1 - r/L` in 1e-12..1e-2, the wall circle and its corners, the orbit
centre, grazing orbits, poles) and random points uniform in the half ball; eps 0.5, 0.15,
0.05, 0.01; both axes; one rotation by 3 rad; diffrax Tsit5, Dopri5 and Dopri8 with event
location at rtol 1e-6, 1e-8, 1e-10, 1e-12 (atol = rtol), against the exact map; and the
scipy reference (`tumbler_ode.integrators.scipy_ivp`, DOP853 and RK45) on a subsample.

A result is **silent** when it reports success and its error exceeds
`30 sqrt(max(rtol, atol))`. Why a square root: at the wall corners the map depends on the
orbit label to the power 1/2 (the exit angle `beta = atan(delta(r)/r)` with
`delta(r) = eps sqrt(L^2 - r^2)`), so an integration error `O(tol)` in the orbit becomes
`O(sqrt(tol))` in the position there; float64 rounding of the input alone gives ~1e-8.

Checks:

- silent results: 0 in every category, for every solver and tolerance (never "known");
- failures where the forward solution is unique and the field Lipschitz along it
  (`hard_places.WELL_POSED`) at rtol <= 1e-8: 0;
- failures at the degenerate places (`hard_places.DEGENERATE`: orbit centre, grazing
  orbits, wall circle) are allowed only flagged: their rate is a known limitation with a
  committed ceiling (`CEILINGS`), the argument beside it.

Usage: `python validation/val_never_silent.py [--quick | --full] [--out DIR]`
"""

from __future__ import annotations

import sys
import time
from pathlib import Path

import harness as V
import numpy as np

import tumbler_ode  # noqa: F401  (float64)
from tumbler_ode.core import exact, hard_places
from tumbler_ode.integrators import diffrax_ivp as integrate
from tumbler_ode.integrators import scipy_ivp as reference

NAME = "val_never_silent"
TITLE = "Never silently wrong: integrated results at every hard place, flagged or in bound"

THETA = 3.0
SILENT_FACTOR = 30.0
#: Percentiles of error / rtol on the random points (the error constant C of
#: "error <= C rtol", stated over a large sample instead of as a small sample's maximum).
PERCENTILES = (50, 90, 99, 99.9, 100)
EPS = (0.5, 0.15, 0.05, 0.01)
AXES = ("z", "x")

#: Failure-rate ceilings at the degenerate places (fraction of that category's rotations,
#: all solvers and tolerances together), about 3x the full run's measured rates (orbit
#: centre 0.0082, grazing 0.0035, wall circle 0: all of them Dopri8 at rtol 1e-6 and 1e-8;
#: Tsit5 and Dopri5 failed none), so that the quick run's smaller sample stays under them.
#: Why they can fail: the orbit centre `(0, -eps L)` is a stagnation point of the layer
#: field on the boundary (the exact map: a fixed point), so its orbit crosses the boundary
#: at a vanishing angle; grazing orbits cross it at an angle ~sqrt(rho/(eps L) - 1), so the
#: crossing time is ill-conditioned and a coarse step can leave the orbit (caught by the
#: label and passage-time checks); the wall circle passes through both corners, where the
#: layer field is not Lipschitz.
CEILINGS = {"orbit centre": 0.03, "grazing": 0.015, "wall circle": 0.002}
KNOWN_DEGENERATE = (
    "degenerate place of the field (see CEILINGS in validation/val_never_silent.py): "
    "orbit centre = stagnation point on the boundary, grazing orbit = tangential "
    "crossing, wall circle = non-Lipschitz corners; failures there are flagged")


def _config(mode):
    if mode == "quick":
        return dict(solvers=("tsit5", "dopri8"), rtols=(1e-6, 1e-8, 1e-10, 1e-12),
                    n_hard=8, n_random=64, scipy=("scipy DOP853",), n_hard_scipy=1,
                    n_random_scipy=2)
    # full: per solver 7 hard categories x 4 eps x 2 axes x 4 rtols x n_hard rotations
    # (>= 10^4 hard-place rotations each) and 4 x 2 x 4 x n_random random rotations
    # (>= 10^5 each)
    # the scipy reference (a Python loop, ~5-50 ms per rotation) on a subsample
    return dict(solvers=("tsit5", "dopri5", "dopri8"), rtols=(1e-6, 1e-8, 1e-10, 1e-12),
                n_hard=48, n_random=3200, scipy=("scipy DOP853", "scipy RK45"),
                n_hard_scipy=4, n_random_scipy=16)


class _Result:
    def __init__(self, points, success):
        self.points, self.success = points, success


def _rotate(solver, p, axis, eps, rtol):
    """One rotation of `p` by diffrax (`solver` lower case) or the scipy reference
    (`"scipy DOP853"`, `"scipy RK45"`), atol = rtol; failures flagged, not raised."""
    if solver.startswith("scipy "):
        st = reference.rotate_with_stats(p, axis, eps, THETA, method=solver.split()[1],
                                         rtol=rtol, atol=rtol, raise_on_failure=False)
        return _Result(st.points, st.success)
    r = integrate.rotate_with_stats(p, axis, eps, THETA, solver=solver, rtol=rtol, atol=rtol,
                                    raise_on_failure=False)
    return _Result(r.points, r.success)


def sweep(cfg):
    """Rows `(solver, rtol, category, n, failures, silent, max error/bound)`."""
    rows = []
    cats = [c for c in hard_places.CATEGORIES]
    for solver in cfg["solvers"] + cfg["scipy"]:
        scipy = solver.startswith("scipy")
        for rtol in cfg["rtols"]:
            bound = SILENT_FACTOR * np.sqrt(rtol)
            for cat in cats:
                n_pts = cfg["n_random" + "_scipy" * scipy] if cat == "random" \
                    else cfg["n_hard" + "_scipy" * scipy]
                n = nf = ns = 0
                worst = 0.0
                ratios = []
                for k, eps in enumerate(EPS):
                    for axis in AXES:
                        p = hard_places.sample(cat, n_pts, eps, axis, seed=1000 * k + len(axis))
                        if n_pts == 0:
                            continue
                        r = _rotate(solver, p, axis, eps, rtol)
                        err = np.linalg.norm(
                            r.points - np.asarray(exact.rotate(p, axis, eps, THETA)), axis=-1)
                        n += len(p)
                        nf += int((~r.success).sum())
                        ns += int((r.success & ~(err <= bound)).sum())
                        if r.success.any():
                            worst = max(worst, float(np.max(err[r.success])) / bound)
                        if cat == "random":
                            ratios.append(err[r.success] / rtol)
                row = dict(solver=solver, rtol=rtol, category=cat, n=n, failures=nf,
                           silent=ns, worst_ratio=worst)
                if ratios:
                    q = np.percentile(np.concatenate(ratios), PERCENTILES)
                    row["error_over_rtol"] = {f"p{k:g}": float(v)
                                              for k, v in zip(PERCENTILES, q, strict=True)}
                rows.append(row)
    return rows


def run(mode: str, out: Path) -> dict:
    cfg = _config(mode)
    t0 = time.perf_counter()
    rows = sweep(cfg)
    checks, reg = [], {}
    for cat in hard_places.CATEGORIES:
        rs = [r for r in rows if r["category"] == cat and r["solver"].startswith("scipy")]
        if rs:
            ns, n = sum(r["silent"] for r in rs), sum(r["n"] for r in rs)
            checks.append(V.check(f"{cat}: silent results of the scipy reference ({n} "
                                  "rotations, DOP853 and RK45 on a subsample)", ns == 0, ns,
                                  f"0 with success and error > {SILENT_FACTOR:g} sqrt(rtol)"))
            if cat in hard_places.WELL_POSED:
                nf = sum(r["failures"] for r in rs if r["rtol"] <= 1e-8)
                checks.append(V.check(f"{cat}: failures of the scipy reference at rtol <= 1e-8",
                                      nf == 0, nf, "0"))
        rc = [r for r in rows if r["category"] == cat and not r["solver"].startswith("scipy")]
        n, silent = sum(r["n"] for r in rc), sum(r["silent"] for r in rc)
        checks.append(V.check(f"{cat}: silent results ({n} rotations, all solvers and rtol)",
                              silent == 0, silent,
                              f"0 with success and error > {SILENT_FACTOR:g} sqrt(rtol)"))
        worst = max(r["worst_ratio"] for r in rc)
        reg[f"{cat}|worst_ratio"] = V.regression(worst, "upper", 10.0, 1e-12)
        if cat in hard_places.WELL_POSED:
            tight = [r for r in rc if r["rtol"] <= 1e-8]
            nf = sum(r["failures"] for r in tight)
            checks.append(V.check(
                f"{cat}: failures at rtol <= 1e-8 ({sum(r['n'] for r in tight)} rotations)",
                nf == 0, nf, "0 (the forward solution is unique and the field Lipschitz "
                "along it)"))
        else:
            nf = sum(r["failures"] for r in rc)
            rate = nf / max(n, 1)
            checks.append(V.check(f"{cat}: failure rate ({nf} of {n}, all flagged)",
                                  nf == 0, rate, "0", KNOWN_DEGENERATE,
                                  ceiling=CEILINGS[cat]))
            reg[f"{cat}|failure_rate"] = V.regression(rate, "abs", 0.2)
    table = [(r["solver"], f"{r['rtol']:.0e}", r["category"], r["n"], r["failures"],
              f"{r['failures'] / max(r['n'], 1):.3f}", r["silent"], f"{r['worst_ratio']:.2g}")
             for r in rows]
    const_rows = [(r["solver"], f"{r['rtol']:.0e}", r["n"])
                  + tuple(f"{r['error_over_rtol'][f'p{k:g}']:.3g}" for k in PERCENTILES)
                  for r in rows if "error_over_rtol" in r]
    for r in rows:
        if "error_over_rtol" in r:
            reg[f"C|{r['solver']}|{r['rtol']:.0e}|p99"] = V.regression(
                r["error_over_rtol"]["p99"], "upper", 3.0, 1e-3)
    dx = [r for r in rows if not r["solver"].startswith("scipy")]
    n_hard = sum(r["n"] for r in dx if r["category"] != "random")
    n_rand = sum(r["n"] for r in dx if r["category"] == "random")
    n_scipy = sum(r["n"] for r in rows if r["solver"].startswith("scipy"))
    md = [
        f"What: {n_hard} hard-place rotations and {n_rand} random ones "
        f"({', '.join(cfg['solvers'])}), and {n_scipy} of the scipy reference "
        f"({', '.join(cfg['scipy'])}, on a subsample); rtol = atol in {list(cfg['rtols'])}; eps "
        f"{list(EPS)}; both axes; theta = {THETA:g} rad), each against the exact map. "
        f"'silent' = success with error > {SILENT_FACTOR:g} sqrt(rtol); 'worst' = the largest "
        "error of a successful result over that bound (<= 1 by construction of 'silent'). "
        "Failures are flagged results (NaN, with a result code and message).",
        "",
        V.md_table(["solver", "rtol", "category", "rotations", "failures", "rate", "silent",
                    "worst error / bound"], table),
        "",
        "Error constants on the random points: percentiles of error / rtol (one rotation, "
        "atol = rtol; the C of 'error <= C rtol'):",
        "",
        V.md_table(["solver", "rtol", "rotations"] + [f"p{k:g}" for k in PERCENTILES],
                   const_rows),
        "",
        "Failure-rate ceilings at the degenerate places (known limitations): "
        + ", ".join(f"{k} {v:g}" for k, v in CEILINGS.items()) + ". " + KNOWN_DEGENERATE + ".",
    ]
    return V.section(NAME, TITLE, mode, md, figures=[],
                     checks=checks, regression=reg,
                     numbers=dict(rows=rows, wall_s=time.perf_counter() - t0))


def main(argv=None) -> int:
    """`python validation/val_never_silent.py [--quick | --full] [--out DIR]`: this section."""
    return V.script_main(NAME, argv)


if __name__ == "__main__":
    sys.exit(main())
