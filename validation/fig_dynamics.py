"""Explain why: periodic points, FTLE fields and Lyapunov exponents for the paper's cases,
and the tau-bias outliers explained by their islands.

Writes (prefix `dynamics_`):

- `validation/figures/dynamics_case_<k>_...png/pdf`: for each of the eight example cases of
  the paper, the mixing pattern (100 periods), the Poincare section with the period-1 and
  period-2 points found overlaid (elliptic: circles, hyperbolic: crosses), and the FTLE field
  after 200 periods, all in the Lambert view from below (`tumbler_ode.plotting`);
- `validation/results/dynamics_periodic_points.json` / `.md`: the periodic points found
  (residuals, trace, class) for the eight cases;
- `validation/results/dynamics_checks.json`: Jacobian against finite differences,
  determinant rules, Lyapunov convergence for a chaotic case, timings;
- `validation/results/dynamics_outliers.csv` / `.md`, `validation/figures/dynamics_outliers.*`:
  the largest-bias runs of a sweep, with their elliptic points and the unmixed area they
  imply (regular FTLE fraction, island fraction around elliptic points) against the bias.

The sweep: by default a small sweep run here (the eight example cases plus a 6 x 6 angle grid
on two shells per eps, N = 14, M = 10, 200 periods); with `--store PATH` the finished runs of
the study store (issue 5) are used instead (written as `dynamics_outliers_study.*`).

Usage: `python validation/fig_dynamics.py [--quick] [--store PATH] [--top 12]`
(`--case-figures-only`: redraw the eight case figures from the committed periodic points;
the FTLE fields are recomputed, no results file is written).
"""

from __future__ import annotations

import argparse
import csv
import json
import sys
import time
from pathlib import Path

import matplotlib

matplotlib.use("Agg")
import matplotlib.pyplot as plt  # noqa: E402
import numpy as np  # noqa: E402

import tumbler_ode  # noqa: E402,F401
from tumbler_ode import (
    plotting,  # noqa: E402
    validate,
)
from tumbler_ode.analysis import (
    dynamics,  # noqa: E402
    mixing,  # noqa: E402
)
from tumbler_ode.core import (
    exact,  # noqa: E402
    model,  # noqa: E402
    shells,  # noqa: E402
)
from tumbler_ode.core.protocol import Protocol

ROOT = Path(__file__).resolve().parent
sys.path.insert(0, str(ROOT.parent / "tests"))
from helpers import random_points, region_points  # noqa: E402

FIG = ROOT / "figures"
RES = ROOT / "results"
DEG = np.pi / 180

CASES = [  # (theta_z deg, theta_x deg, Rbar, eps): the paper's Figs. 2-5
    (30, 5, 0.9, 0.15), (45, 65, 0.5, 0.15), (180, 180, 0.62, 0.15), (355, 180, 0.88, 0.15),
    (30, 180, 0.71, 0.05), (305, 55, 0.23, 0.05), (85, 85, 0.4, 0.05), (355, 205, 0.88, 0.05),
]


def _tag(c):
    return f"tz{c[0]:g}_tx{c[1]:g}_R{c[2]:g}_eps{c[3]:g}"


def find_points(tz, tx, rbar, eps, seeds):
    out = []
    for k in (1, 2):
        t = time.perf_counter()
        pp = dynamics.periodic_points(rbar, Protocol.symmetric(eps, tz * DEG, tx * DEG), k, seeds)
        dt = time.perf_counter() - t
        for i in range(len(pp.points)):
            out.append(dict(period=k, point=pp.points[i].tolist(),
                            orbit=pp.orbit[i].tolist(), phi=float(pp.phi_y[i, 0]),
                            residual=float(pp.residual[i]), trace=float(pp.trace[i]),
                            det=float(pp.det[i]), kind=str(pp.kind[i]),
                            rotation=float(pp.rotation[i]), seconds=dt))
        out.append(dict(period=k, summary=True, n_found=len(pp.points), n_seeds=pp.n_seeds,
                        n_converged=pp.n_converged, seconds=dt))
    return out


def _overlay(ax, found, rbar, eps):
    yc = float(shells.y_c(rbar, eps))
    for f in found:
        if f.get("summary"):
            continue
        orb = np.asarray(f["orbit"])
        orb = orb[orb[:, 1] <= yc]
        X, Z = plotting.lambert_projection(orb, rbar)
        ell = f["kind"] == "elliptic"
        ax.scatter(X, Z, s=38 if f["period"] == 1 else 26,
                   marker="o" if ell else "x",
                   facecolors="none" if ell else ("k" if f["period"] == 1 else "C3"),
                   edgecolors=("k" if f["period"] == 1 else "C3") if ell else None,
                   linewidths=1.3, zorder=5)


def case_figure(c, found, periods_ftle, pattern_M, poincare_periods, stats):
    tz, tx, rbar, eps = c
    pts, gray = plotting.mixing_pattern(rbar, Protocol.symmetric(eps, tz * DEG, tx * DEG), 100,
                                        14, pattern_M)
    it = plotting.poincare_section(rbar, Protocol.symmetric(eps, tz * DEG, tx * DEG),
                                   poincare_periods, 16)
    t = time.perf_counter()
    ell = [np.asarray(f["orbit"]) for f in found if not f.get("summary")
           and f["kind"] == "elliptic"]
    rf = dynamics.regular_fraction(rbar, Protocol.symmetric(eps, tz * DEG, tx * DEG), periods_ftle,
                                   elliptic=np.concatenate(ell) if ell else None,
                                   n_phi=120, n_y=60)
    stats["ftle_seconds"] = time.perf_counter() - t
    stats["regular_fraction"] = rf.regular
    stats["island_fraction"] = rf.island
    stats["ftle_threshold"] = rf.threshold
    stats["ftle_median"] = float(np.median(rf.field.ftle))

    fig, axs = plt.subplots(1, 3, figsize=(13.0, 4.6), constrained_layout=True,
                            gridspec_kw=dict(width_ratios=[1.2, 1, 1.2]))
    plotting.plot_pattern(axs[0], pts, gray, rbar, eps, title="mixing pattern, $n$ = 100")
    plotting.plot_poincare(axs[1], it, rbar, eps,
                           title=f"Poincaré section + periodic points, $n$ = 0..{poincare_periods}")
    _overlay(axs[1], found, rbar, eps)
    plotting.plot_ftle(axs[2], rf.field, vmin=0,
                       vmax=max(0.05, float(np.percentile(rf.field.ftle, 98))),
                       title=(f"FTLE, $n$ = {periods_ftle} (regular {rf.regular:.2f}, "
                              f"islands {rf.island:.2f})"))
    _overlay(axs[2], found, rbar, eps)
    kinds = [f"P{f['period']} {f['kind'][:3]}" for f in found if not f.get("summary")]
    fig.suptitle(plotting.param_title(rbar, Protocol.symmetric_deg(eps, tz, tx),
                                      f"100 (pattern), 0..{poincare_periods} "
                                      f"(Poincaré), {periods_ftle} (FTLE)")
                 + "\nperiodic points: " + (", ".join(kinds) if kinds else "no period-1/2 points")
                 + " (elliptic: circles, hyperbolic: crosses; black period 1, red period 2)",
                 fontsize=10)
    return fig


# --------------------------------------------------------------------------------------
# Checks and timings
# --------------------------------------------------------------------------------------


def checks(quick):
    out = {}
    eps, tz, tx = 0.15, 45 * DEG, 65 * DEG
    p = random_points(200, seed=11) * 0.98
    p[:, 1] = np.minimum(p[:, 1], -1e-3)
    t = time.perf_counter()
    J = np.asarray(dynamics.period_map_jacobian(p, Protocol(eps, eps, tz, tx), 1))
    out["jacobian_seconds_200pts_incl_compile"] = time.perf_counter() - t
    f = lambda q: np.asarray(exact.period_map(q, Protocol(eps, eps, tz, tx), 1))
    h = 1e-6
    Jfd = np.stack([(f(p + h * e) - f(p - h * e)) / (2 * h) for e in np.eye(3)], axis=-1)
    err = np.linalg.norm(J - Jfd, axis=(1, 2)) / np.linalg.norm(J, axis=(1, 2))
    out["jacobian_vs_fd_rel_err"] = dict(median=float(np.median(err)),
                                         p90=float(np.percentile(err, 90)),
                                         frac_below_1em6=float(np.mean(err < 1e-6)),
                                         note="max is dominated by stencils straddling a "
                                              "region boundary (the map is only piecewise "
                                              "smooth); the test filters those")
    dets = {}
    for axis in ("z", "x"):
        q0 = np.concatenate([random_points(400, seed=5), region_points(200, axis, eps, True, 6)])
        q1 = np.asarray(exact.rotate(q0, axis, eps, 0.7))
        d = np.linalg.det(np.asarray(dynamics.rotation_jacobian(q0, axis, eps, 0.7)))
        l0 = np.asarray(model.in_layer(q0, axis, eps))
        l1 = np.asarray(model.in_layer(q1, axis, eps))
        for (a, b), want, name in (((False, False), 1.0, "bulk_bulk"),
                                   ((True, False), 1 - eps**2, "layer_bulk"),
                                   ((False, True), 1 / (1 - eps**2), "bulk_layer"),
                                   ((True, True), None, "layer_layer")):
            m = (l0 == a) & (l1 == b)
            if m.any():
                dets[f"{axis}_{name}"] = dict(
                    n=int(m.sum()), min=float(d[m].min()), max=float(d[m].max()),
                    max_err=None if want is None else float(np.abs(d[m] - want).max()))
    out["det_rules_eps0.15_theta0.7"] = dets

    rbar, e5, a, b = 0.23, 0.05, 305 * DEG, 55 * DEG
    rng = np.random.default_rng(4)
    pts = np.asarray(shells.shell_point(rng.uniform(-3, 3, 16),
                                        -rbar * rng.uniform(0.5, 0.95, 16), rbar))
    conv = []
    for n in ((500, 2000, 8000) if quick else (500, 2000, 8000, 32000)):
        t = time.perf_counter()
        lam = dynamics.lyapunov(pts, Protocol.symmetric(e5, a, b), n).exponents
        conv.append(dict(periods=n, lambda1_mean=float(lam[:, 0].mean()),
                         lambda1_std=float(lam[:, 0].std()),
                         sum_median_abs=float(np.median(np.abs(lam.sum(1)))),
                         seconds_16_points=time.perf_counter() - t))
    out["lyapunov_convergence_305_55_R0.23_eps0.05"] = conv
    return out


# --------------------------------------------------------------------------------------
# Outliers
# --------------------------------------------------------------------------------------


def own_sweep(quick):
    grid = [5, 65, 125, 185, 245, 305] if not quick else [5, 125, 245]
    runs = [(c[0], c[1], c[2], c[3], "example") for c in CASES]
    for eps, shells_ in ((0.15, (0.45, 0.8)), (0.05, (0.4, 0.8))):
        for r in shells_:
            runs += [(a, b, r, eps, "grid") for a in grid for b in grid]
    tz = np.array([r[0] for r in runs]) * DEG
    tx = np.array([r[1] for r in runs]) * DEG
    rb = np.array([r[2] for r in runs])
    ep = np.array([r[3] for r in runs])
    t = time.perf_counter()
    I = []
    for s in range(0, len(runs), 16):
        i_c, _ = mixing.intensity_curve_batch(
            rb[s:s + 16], Protocol(ep[s:s + 16], ep[s:s + 16], tz[s:s + 16], tx[s:s + 16]),
            periods=200, N=14, M=10)
        I.append(np.asarray(i_c))
    I = np.concatenate(I)
    fit = mixing.fit_tau_bias(I)
    rows = [dict(theta_z=r[0], theta_x=r[1], rbar=r[2], eps=r[3], source=r[4],
                 tau=float(fit.tau[i]), bias=float(fit.bias[i]), status=str(fit.status[i]))
            for i, r in enumerate(runs)]
    return rows, time.perf_counter() - t


def store_sweep(path):
    from tumbler_ode.study import run as study

    ds = study.load_study(path)
    done = ds.done.values
    rbar, tau, bias = ds.rbar.values, ds.tau.values, ds.bias.values
    rows = []
    for ie, e in enumerate(ds.eps.values):
        for iz, a in enumerate(ds.theta_z_deg.values):
            for ix, b in enumerate(ds.theta_x_deg.values):
                if not done[ie, iz, ix]:
                    continue
                for s in range(rbar.shape[1]):
                    rows.append(dict(theta_z=float(a), theta_x=float(b),
                                     rbar=float(rbar[ie, s]), eps=float(e), source="study",
                                     tau=float(tau[ie, iz, ix, s]),
                                     bias=float(bias[ie, iz, ix, s]), status=""))
    return rows


def add_exchange(rows):
    """`exchange_1 = min(f, 1 - f)`, `f = dynamics.side_exchange(..., 1)`: the one-period
    exchange across `x = 0` modulo a swap of the halves (a map that swaps the halves
    exchanges nothing as far as segregation is concerned)."""
    for r in rows:
        f = dynamics.side_exchange(r["rbar"], Protocol.symmetric(r["eps"], r["theta_z"] * DEG,
                                                                 r["theta_x"] * DEG), 1)
        r["exchange_1"] = min(f, 1.0 - f)
    return rows


def explain(rows, top, seeds, periods_ftle):
    """The `top` runs by bias, plus the paper's example runs with bias > 0.1 (the island
    cases) when they are in `rows` but not in the top."""
    rows = sorted(rows, key=lambda r: -r["bias"])
    pick = rows[:top] + [r for r in rows[top:] if r["source"] == "example" and r["bias"] > 0.1]
    out = []
    for r in pick:
        tz, tx, rbar, eps = r["theta_z"], r["theta_x"], r["rbar"], r["eps"]
        t = time.perf_counter()
        found = find_points(tz, tx, rbar, eps, seeds)
        pts = [f for f in found if not f.get("summary")]
        ell = [np.asarray(f["orbit"]) for f in pts if f["kind"] == "elliptic"]
        rf = dynamics.regular_fraction(rbar, Protocol.symmetric(eps, tz * DEG, tx * DEG),
                                       periods_ftle,
                                       elliptic=np.concatenate(ell) if ell else None,
                                       n_phi=90, n_y=45)
        out.append(dict(r, n_elliptic_p1=sum(f["kind"] == "elliptic" and f["period"] == 1
                                             for f in pts),
                        n_elliptic_p2=sum(f["kind"] == "elliptic" and f["period"] == 2
                                          for f in pts),
                        n_hyperbolic=sum(f["kind"] == "hyperbolic" for f in pts),
                        max_residual=max([f["residual"] for f in pts], default=float("nan")),
                        regular_fraction=rf.regular, island_fraction=rf.island,
                        ftle_median=float(np.median(rf.field.ftle)),
                        seconds=time.perf_counter() - t))
    return out, rows


def outlier_figure(table, rows):
    fig, axs = plt.subplots(1, 2, figsize=(10, 4), constrained_layout=True)
    b = np.array([r["bias"] for r in rows])
    ex = np.array([r["exchange_1"] for r in rows])
    axs[0].scatter(ex, b, s=8, c="0.6", label="all runs")
    tb = np.array([t["bias"] for t in table])
    axs[0].scatter([t["exchange_1"] for t in table], tb, s=20, c="C3", label="outliers (table)")
    axs[0].set_xlabel("one-period exchange across x = 0, min(f, 1 - f)")
    axs[0].set_ylabel("bias")
    axs[0].legend(fontsize=7, frameon=False)
    axs[0].set_title("bias against the exchange between the halves", fontsize=9)
    reg = np.array([t["regular_fraction"] for t in table])
    isl = np.array([t["island_fraction"] for t in table])
    axs[1].scatter(reg, tb, s=22, c="C0", label="regular area (FTLE below threshold)")
    axs[1].scatter(isl, tb, s=22, c="C3", marker="^", label="islands of elliptic points")
    lim = max(1.0, float(np.max(tb)) if len(tb) else 1.0)
    axs[1].plot([0, 1], [0, 1], ":", c="0.5", lw=0.8)
    axs[1].set_xlim(0, 1)
    axs[1].set_ylim(0, lim)
    axs[1].set_xlabel("unmixed area fraction of the bulk zone")
    axs[1].set_ylabel("bias")
    axs[1].legend(fontsize=7, frameon=False)
    axs[1].set_title("outliers: bias against unmixed area", fontsize=9)
    return fig


def _md_table(table):
    head = ["theta_z", "theta_x", "Rbar", "eps", "source", "tau", "bias", "P1 ell", "P2 ell",
            "hyp", "max resid", "regular", "islands", "exchange"]
    rows = [[f"{t['theta_z']:g}", f"{t['theta_x']:g}", f"{t['rbar']:.3g}", f"{t['eps']:g}",
             t["source"], f"{t['tau']:.3g}", f"{t['bias']:.3f}", t["n_elliptic_p1"],
             t["n_elliptic_p2"], t["n_hyperbolic"], f"{t['max_residual']:.1e}",
             f"{t['regular_fraction']:.3f}", f"{t['island_fraction']:.3f}",
             f"{t['exchange_1']:.3f}"] for t in table]
    return validate.md_table(head, rows)


def main():
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--quick", action="store_true", help="small grids (smoke run)")
    ap.add_argument("--store", default=None, help="use the finished runs of a study store")
    ap.add_argument("--top", type=int, default=12, help="outliers to explain")
    ap.add_argument("--skip-cases", action="store_true", help="only the outlier table")
    ap.add_argument("--sweep-csv", default=None, help="reuse the runs of an earlier sweep")
    ap.add_argument("--case-figures-only", action="store_true",
                    help="redraw the eight case figures from the committed periodic points "
                         "(dynamics_periodic_points.json); no results file is written")
    args = ap.parse_args()
    FIG.mkdir(parents=True, exist_ok=True)
    RES.mkdir(parents=True, exist_ok=True)
    seeds = 12 if args.quick else 20
    periods_ftle = 200
    if args.case_figures_only:
        allc = json.loads((RES / "dynamics_periodic_points.json").read_text())
        for i, c in enumerate(CASES):
            fig = case_figure(c, allc[_tag(c)]["found"], periods_ftle, 24, 1000, {})
            plotting.save_figure(fig, FIG / f"dynamics_case_{i + 1}_{_tag(c)}")
            print("wrote", f"dynamics_case_{i + 1}_{_tag(c)}", flush=True)
        return

    t0 = time.perf_counter()
    if not args.skip_cases:
        chk = checks(args.quick)
        (RES / "dynamics_checks.json").write_text(json.dumps(chk, indent=1))
        print("checks", json.dumps(chk, indent=1))

    if not args.skip_cases:
        allc = {}
        md = ["| case | k | x | y | z | residual | trace | kind |", "|---" * 8 + "|"]
        for i, c in enumerate(CASES):
            found = find_points(*c, seeds)
            stats = {}
            fig = case_figure(c, found, periods_ftle, 12 if args.quick else 24,
                              300 if args.quick else 1000, stats)
            plotting.save_figure(fig, FIG / f"dynamics_case_{i + 1}_{_tag(c)}")
            allc[_tag(c)] = dict(found=found, **stats)
            for f in found:
                if not f.get("summary"):
                    x, y, z = f["point"]
                    md.append(f"| {_tag(c)} | {f['period']} | {x:.6f} | {y:.6f} | {z:.6f} | "
                              f"{f['residual']:.1e} | {f['trace']:.5f} | {f['kind']} |")
            print(_tag(c), [(f["period"], f["kind"]) for f in found if not f.get("summary")],
                  stats)
        (RES / "dynamics_periodic_points.json").write_text(json.dumps(allc, indent=1))
        (RES / "dynamics_periodic_points.md").write_text("\n".join(md) + "\n")

    name = "dynamics_outliers"
    if args.store:
        rows, sweep_s = store_sweep(args.store), 0.0
        n_done = len({(r["eps"], r["theta_z"], r["theta_x"]) for r in rows})
        src = f"study store {args.store} ({n_done} finished angle pairs x eps)"
        name = "dynamics_outliers_study"
    elif args.sweep_csv:
        with open(args.sweep_csv) as fh:
            rows = [{k: (v if k in ("source", "status") else float(v)) for k, v in r.items()}
                    for r in csv.DictReader(fh)]
        sweep_s = 0.0
        src = f"own sweep read from {args.sweep_csv}"
    else:
        rows, sweep_s = own_sweep(args.quick)
        src = "own sweep (eight example cases + 6x6 angle grid on two shells per eps)"
    rows = add_exchange(rows)
    with open(RES / f"{name}_runs.csv", "w", newline="") as fh:
        w = csv.DictWriter(fh, fieldnames=list(rows[0].keys()))
        w.writeheader()
        w.writerows(rows)
    table, rows = explain(rows, args.top, seeds, periods_ftle)
    with open(RES / f"{name}.csv", "w", newline="") as fh:
        w = csv.DictWriter(fh, fieldnames=list(table[0].keys()))
        w.writeheader()
        w.writerows(table)
    reg = np.array([t["regular_fraction"] for t in table])
    tb = np.array([t["bias"] for t in table])
    corr = float(np.corrcoef(reg, tb)[0, 1]) if len(tb) > 2 else float("nan")
    ab = np.array([r["bias"] for r in rows])
    aex = np.array([r["exchange_1"] for r in rows])
    rho_ex = float(np.corrcoef(np.argsort(np.argsort(aex)), np.argsort(np.argsort(ab)))[0, 1])
    low = aex < 0.05
    n_ex = len(table) - min(args.top, len(rows))
    head = (f"Source: {src}; {len(rows)} runs, sweep {sweep_s:.0f} s. Top {args.top} by bias"
            + (f" plus {n_ex} example (island) cases with bias > 0.1. " if n_ex else ". ") +
            f"FTLE after {periods_ftle} periods, regular = FTLE < 2 log(n)/n; islands = "
            f"regular regions containing an elliptic period-1/2 point; exchange = fraction of "
            f"tracers changing side of x = 0 in one period, modulo a swap of the halves "
            f"(min(f, 1 - f)). Pearson r(bias, regular fraction) "
            f"over the table = {corr:.2f}; Spearman rho(bias, exchange) over all runs = "
            f"{rho_ex:.2f}; runs with exchange < 0.05: {int(low.sum())}, mean bias "
            f"{ab[low].mean() if low.any() else float('nan'):.3f} (others "
            f"{ab[~low].mean():.3f}).\n\n")
    (RES / f"{name}.md").write_text(head + _md_table(table))
    plotting.save_figure(outlier_figure(table, rows), FIG / name)
    print(head + _md_table(table))
    print(f"total {time.perf_counter() - t0:.0f} s")


if __name__ == "__main__":
    main()
