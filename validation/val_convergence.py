"""Convergence order of fixed-step solvers, with and without event location.

One rotation (eps 0.15, theta 3 rad, about z and about x) of random points, integrated
with a constant step `dt` (`tumbler_ode.integrators.diffrax_ivp`,
                           `dt=...`: the step before a crossing is
shortened by the event location), error against the exact map (max over the points).
The fitted slope of log(error) against log(dt) must be within 0.5 of the solver's nominal
order with events; integrated straight through the discontinuous field (no events) the
order collapses to about 1 (the local error of a step across the jump is O(dt)).

Usage: `python validation/val_convergence.py [--quick | --full] [--out DIR]`
"""

from __future__ import annotations

import sys
import time
from pathlib import Path

import harness as V
import numpy as np

import tumbler_ode  # noqa: F401
from tumbler_ode.analysis import compare
from tumbler_ode.core import exact
from tumbler_ode.integrators import diffrax_ivp as integrate

NAME = "val_convergence"
TITLE = "Convergence order of fixed-step solvers (with and without events)"

EPS, THETA = 0.15, 3.0
#: Fitted slope must lie within this of the nominal order (with events).
ORDER_TOL = 0.5
#: Without events: the order collapses towards 1 (the O(dt) error of each step across the
#: jump). Pass: 0.5 <= slope <= min(NO_EVENTS_MAX, nominal - 0.4); at large dt the smooth
#: O(dt^p) part still shows for p = 2, so the measured slope lies between 1 and 2.
NO_EVENTS_MIN, NO_EVENTS_MAX = 0.5, 1.6

#: (solver, nominal order, events, dt values). Without events the error depends on where a
#: step straddles the jump, so it is erratic from one dt to the next: a wider dt range, and
#: the fit uses the median over points (the max is shown).
_NOEV_DT = (0.1, 0.05, 0.025, 0.0125, 0.00625, 0.003125)
RUNS_QUICK = [
    ("euler", 1, True, (0.02, 0.01, 0.005, 0.0025)),
    ("heun", 2, True, (0.04, 0.02, 0.01, 0.005)),
    ("tsit5", 5, True, (0.05, 0.025, 0.0125, 0.00625)),
    ("tsit5", 5, False, _NOEV_DT),
]
RUNS_FULL = [
    ("euler", 1, True, (0.02, 0.01, 0.005, 0.0025, 0.00125)),
    ("heun", 2, True, (0.04, 0.02, 0.01, 0.005, 0.0025)),
    ("midpoint", 2, True, (0.04, 0.02, 0.01, 0.005, 0.0025)),
    ("tsit5", 5, True, (0.05, 0.025, 0.0125, 0.00625)),
    ("dopri5", 5, True, (0.05, 0.025, 0.0125, 0.00625)),
    ("heun", 2, False, _NOEV_DT),
    ("tsit5", 5, False, _NOEV_DT),
]

#: Errors below this are round-off, left out of the fit.
FLOOR = 1e-12


def fitted_order(dts, errs) -> float:
    """Least-squares slope of log(err) against log(dt), points above `FLOOR` only."""
    dts, errs = np.asarray(dts, float), np.asarray(errs, float)
    m = np.isfinite(errs) & (errs > FLOOR)
    if m.sum() < 2:
        return float("nan")
    return float(np.polyfit(np.log(dts[m]), np.log(errs[m]), 1)[0])


def regular_points(n: int, seed: int = 11) -> np.ndarray:
    """`n` random points whose orbits of both rotations stay away from the degenerate
    places (orbit label `r <= 0.85 L`, bulk radius `rho >= 1.2 eps L`, `L >= 0.3`): the
    order of a method is a property of smooth pieces, the hard cases are checked in
    `val_hard_cases`."""
    out, k = [], 0
    while sum(len(o) for o in out) < n:
        p = compare.random_points(4 * n, seed + 1000 * k)
        ok = np.ones(len(p), bool)
        for ax in ("z", "x"):
            o = exact.orbit(p, ax, EPS)
            r, L, rho = (np.asarray(v) for v in (o.r, o.L, o.rho))
            ok &= (r <= 0.85 * L) & (rho >= 1.2 * EPS * L) & (L >= 0.3)
        out.append(p[ok])
        k += 1
    return np.concatenate(out)[:n]


def _figure(results, n_pts, out) -> str:
    """Error against step size, one panel per axis (talk style, 300 dpi PNG)."""
    import matplotlib.pyplot as plt

    with V.talk_style():
        fig, axs = plt.subplots(1, 2, figsize=(16, 8.6), sharey=True)
        for a, ax in zip(axs, ("z", "x"), strict=True):
            for i, r in enumerate(results):
                a.loglog(r["dt"], r[r["fit_on"] + "_error"][ax],
                         "-" if r["events"] else "--", marker="os^vD<>ph"[i % 9],
                         color=f"C{i % 10}",
                         label=f"{r['solver']}, {'events' if r['events'] else 'no events'}: "
                               f"order {r['order']}, fit {r['slope']['z']:.2f} (z), "
                               f"{r['slope']['x']:.2f} (x)")
            a.set_xlabel("fixed step dt (rotation angle, rad)")
            a.set_title(f"rotation about {ax}")
            a.grid(True, which="both", alpha=0.3)
        axs[0].set_ylabel("error vs exact map (units of L)\nmax with events, median without")
        h, lab = axs[0].get_legend_handles_labels()
        fig.legend(h, lab, loc="outside lower center", ncol=3,
                   title="solver: nominal order, fitted slope")
        fig.suptitle(rf"Convergence of fixed-step solvers, one rotation: $\epsilon$ = {EPS:g}, "
                     rf"$\theta$ = {THETA:g} rad, {n_pts} random points (regular orbits)")
        return V.save_png(fig, out, "convergence.png")


def run(mode: str, out: Path) -> dict:
    runs = RUNS_QUICK if mode == "quick" else RUNS_FULL
    n_pts = 32 if mode == "quick" else 100
    pts = regular_points(n_pts, seed=11)
    results = []
    checks, reg, rows = [], {}, []
    t_all = time.perf_counter()
    for solver, order, events, dts in V.sweep(runs, "val_convergence: solvers",
                                              unit="solver"):
        emax = {ax: [] for ax in ("z", "x")}
        emed = {ax: [] for ax in ("z", "x")}
        t0 = time.perf_counter()
        for ax in ("z", "x"):
            ex = np.asarray(exact.rotate(pts, ax, EPS, THETA))
            for dt in dts:
                r = integrate.rotate_with_stats(pts, ax, EPS, THETA, solver=solver, dt=dt,
                                                events=events, raise_on_failure=False)
                e = np.linalg.norm(r.points - ex, axis=1)
                e = np.where(r.success, e, np.inf)
                emax[ax].append(float(np.max(e)))
                emed[ax].append(float(np.median(e)))
        slope_max = {ax: fitted_order(dts, emax[ax]) for ax in emax}
        slope_med = {ax: fitted_order(dts, emed[ax]) for ax in emed}
        slope = slope_max if events else slope_med
        wall = time.perf_counter() - t0
        label = f"{solver} ({'events' if events else 'no events'})"
        results.append(dict(solver=solver, order=order, events=events, dt=list(dts),
                            max_error=emax, median_error=emed, slope=slope,
                            slope_max=slope_max, slope_median=slope_med,
                            fit_on="max" if events else "median", wall_s=wall))
        for ax in ("z", "x"):
            s = slope[ax]
            if events:
                ok = abs(s - order) <= ORDER_TOL
                crit = f"|slope - {order}| <= {ORDER_TOL}"
            else:
                hi = min(NO_EVENTS_MAX, order - 0.4)
                ok = NO_EVENTS_MIN <= s <= hi
                crit = f"{NO_EVENTS_MIN} <= slope <= {hi:g} (order collapses towards 1)"
            checks.append(V.check(f"{label}, axis {ax}: fitted order", ok, s, crit))
            reg[f"{solver}|{events}|{ax}|slope"] = V.regression(s, "abs", 0.3)
            for dt, e in zip(dts, emax[ax], strict=True):
                reg[f"{solver}|{events}|{ax}|dt={dt:g}|max_error"] = V.regression(
                    e, "upper", 3.0, 1e-14)
            rows.append((label, ax, order if events else "(1)", f"{slope_max[ax]:.2f}",
                         f"{slope_med[ax]:.2f}", "max" if events else "median",
                         f"{emax[ax][0]:.1e} .. {emax[ax][-1]:.1e}",
                         "PASS" if ok else "**FAIL**"))

    fname = _figure(results, n_pts, out)

    md = [
        f"What: one rotation (eps {EPS}, theta {THETA} rad) of {n_pts} random points "
        "(orbits away from the degenerate places: r <= 0.85 L, rho >= 1.2 eps L, L >= 0.3, "
        "see `regular_points`) with a "
        "constant step dt (event location shortens the step before each crossing); error = "
        "max over points of the distance to the exact map (with events; the median without "
        "events, whose max is erratic). Slope fitted by least squares on "
        f"log-log over the errors above {FLOOR:g}. Pass: with events, within {ORDER_TOL} of "
        f"the nominal order; without events, between {NO_EVENTS_MIN} and "
        f"min({NO_EVENTS_MAX}, nominal - 0.4): the order collapses towards 1 (for Heun the "
        "smooth O(dt^2) part still shows at large dt, so its slope lies between 1 and 2).",
        "",
        V.md_table(["solver", "axis", "nominal order", "fitted (max error)",
                    "fitted (median error)", "criterion on", "max error range", "result"],
                   rows),
    ]
    return V.section(NAME, TITLE, mode, md, figures=[fname],
                     checks=checks, regression=reg,
                     numbers=dict(runs=results, wall_s=time.perf_counter() - t_all))


def main(argv=None) -> int:
    """`python validation/val_convergence.py [--quick | --full] [--out DIR]`: this section."""
    return V.script_main(NAME, argv)


if __name__ == "__main__":
    sys.exit(main())
