"""Explain why: periodic points, FTLE fields and Lyapunov exponents for the paper's cases,
and the tau-bias outliers explained by their islands.

Writes (`run(mode, out, figures=...)`: the numbers under `out`, default the committed
`validation/results/`; the figures under `figures`, default `out`; the command line's default
is `validation/figures/` in full mode, `--out` in quick mode):

- `dynamics_case_<k>_...png/pdf`: for each of the eight example cases of the paper,
  the mixing pattern (100 periods), the Poincare section with the period-1 and period-2
  points found overlaid (elliptic: circles, hyperbolic: crosses), and the FTLE field after
  200 periods, all in the Lambert view from below (`tumbler_ode.plotting`);
- `dynamics_periodic_points.json` / `.md`: the periodic orbits found (`periodic_orbits`: residuals,
  trace, class) for the eight cases;
- `dynamics_checks.json`: Jacobian against finite differences, determinant rules,
  Lyapunov convergence for a chaotic case, timings;
- `dynamics_outliers.csv` / `.md` / `_runs.csv`, `dynamics_outliers.{png,pdf}`: the
  largest-bias runs of a sweep, with their elliptic points and the unmixed area they imply
  (regular FTLE fraction, island fraction around elliptic points) against the bias, and the
  bias of every run against the one-period exchange between the halves.

The sweep: by default a small sweep run here (the eight example cases plus a 6 x 6 angle grid
on two shells per eps, N = 14, M = 10, 200 periods). With `--study CSV` (the study's
`validation/study/runs.csv`, all 4,500 runs) or `--store PATH` (a study store, its finished
runs) the study's runs are used instead, written as `dynamics_outliers_study.*`.

Quick mode (`--quick`): a 3 x 3 grid, 12 orbit-search seeds, small case figures, files named
`*_quick.*`; for trying the script. Full mode (`--full`, the default): the committed outputs.

Usage: `python validation/fig_dynamics.py [--quick | --full] [--out DIR] [--figures DIR]
[--skip-cases] [--study CSV | --store PATH | --sweep-csv CSV] [--top 12]` (`--skip-cases`:
only the outlier table and figure; `--case-figures-only`: redraw the eight case figures from
the periodic points in `out/dynamics_periodic_points.json`, the FTLE fields recomputed, no
results file written).
"""

from __future__ import annotations

import argparse
import csv
import json
import os
import sys
import time
from pathlib import Path

import harness as V
import matplotlib

matplotlib.use("Agg")
import matplotlib.pyplot as plt  # noqa: E402
import numpy as np  # noqa: E402

import tumbler_ode  # noqa: E402,F401
from tumbler_ode import plotting  # noqa: E402
from tumbler_ode.analysis import dynamics, ftle, islands, mixing, periodic_orbits  # noqa: E402
from tumbler_ode.analysis.stability import KINDS, ORBIT_KINDS  # noqa: E402
from tumbler_ode.core import exact, model, shells  # noqa: E402
from tumbler_ode.core.protocol import Protocol  # noqa: E402

NAME = "fig_dynamics"
TITLE = "Dynamics: periodic points, FTLE, Lyapunov exponents, and the tau-bias outliers"
FS = 10  # font size of titles and labels (slide size)

CASES = [  # (theta_z deg, theta_x deg, Rbar, eps): the paper's Figs. 2-5
    (30, 5, 0.9, 0.15), (45, 65, 0.5, 0.15), (180, 180, 0.62, 0.15), (355, 180, 0.88, 0.15),
    (30, 180, 0.71, 0.05), (305, 55, 0.23, 0.05), (85, 85, 0.4, 0.05), (355, 205, 0.88, 0.05),
]


def _tag(c):
    return f"tz{c[0]:g}_tx{c[1]:g}_R{c[2]:g}_eps{c[3]:g}"


def find_points(tz, tx, rbar, eps, seeds):
    """The periodic orbits of period 1 and 2 on the case's shell (`periodic_orbits`,
    `seeds` seed points x 8 SD matrices x 2 betas), as JSON rows (`PeriodicOrbit.to_dict`
    with `point`, the first point, and `phi`, its longitude), then one summary row."""
    t = time.perf_counter()
    orbs = periodic_orbits.periodic_orbits(rbar, Protocol.symmetric_deg(eps, tz, tx), 2,
                                           seeds=seeds)
    dt = time.perf_counter() - t
    out = [dict(o.to_dict(), point=o.points[0].tolist(),
                phi=float(np.arctan2(o.points[0, 0], o.points[0, 2])), seconds=dt)
           for o in orbs]
    out.append(dict(summary=True, n_found=len(orbs), n_seeds=seeds, seconds=dt))
    return out


def _kind_counts(found, k) -> dict:
    """`{kind: number}` of the period-`k` orbits of `found`, in `stability.KINDS` order."""
    kinds = [f["kind"] for f in found if not f.get("summary") and f["period"] == k]
    return {kind: kinds.count(kind) for kind in KINDS if kind in kinds}


def island_fraction(field, found, protocol):
    """The fraction of the FTLE grid in the islands of the elliptic orbits of `found`
    (`islands.orbit_islands`: regular cells winding about an orbit point)."""
    ell = [periodic_orbits.PeriodicOrbit.from_dict(f, field.rbar) for f in found
           if not f.get("summary") and f["kind"] == "elliptic"]
    mask = np.zeros(field.ftle.shape, dtype=bool)
    for _, m in islands.orbit_islands(field, ell, protocol):
        mask |= m
    return float(mask.mean())


def _overlay(ax, found, rbar, eps):
    yc = float(shells.y_c(rbar, eps))
    for f in found:
        if f.get("summary"):
            continue
        orb = np.asarray(f["points"])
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
    pts, gray = plotting.mixing_pattern(rbar, Protocol.symmetric_deg(eps, tz, tx), 100,
                                        14, pattern_M)
    it = plotting.poincare_section(rbar, Protocol.symmetric_deg(eps, tz, tx),
                                   poincare_periods, 16)
    t = time.perf_counter()
    pr = Protocol.symmetric_deg(eps, tz, tx)
    rf = ftle.regular_fraction(rbar, pr, periods_ftle, n_phi=120, n_y=60)
    island = island_fraction(rf.field, found, pr)
    stats["ftle_seconds"] = time.perf_counter() - t
    stats["regular_fraction"] = rf.regular
    stats["island_fraction"] = island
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
                              f"islands {island:.2f})"))
    _overlay(axs[2], found, rbar, eps)
    kinds = [f"P{k}: " + ", ".join(f"{n} {kind}" for kind, n in counts.items())
             for k in (1, 2) if (counts := _kind_counts(found, k))]
    fig.suptitle(plotting.param_title(rbar, Protocol.symmetric_deg(eps, tz, tx),
                                      f"100 (pattern), 0..{poincare_periods} "
                                      f"(Poincaré), {periods_ftle} (FTLE)")
                 + "\nperiodic orbits: " + ("; ".join(kinds) if kinds else "no period-1/2 orbits")
                 + " (elliptic: circles, hyperbolic: crosses; black period 1, red period 2)",
                 fontsize=10)
    return fig


# --------------------------------------------------------------------------------------
# Checks and timings
# --------------------------------------------------------------------------------------


def checks(quick):
    out = {}
    sys.path.insert(0, str(Path(__file__).resolve().parents[1] / "tests"))
    from helpers import random_points, region_points

    eps, tz, tx = 0.15, np.deg2rad(45.0), np.deg2rad(65.0)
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

    rbar, e5, a, b = 0.23, 0.05, np.deg2rad(305.0), np.deg2rad(55.0)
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
    tz = np.deg2rad(np.array([r[0] for r in runs], dtype=np.float64))
    tx = np.deg2rad(np.array([r[1] for r in runs], dtype=np.float64))
    rb = np.array([r[2] for r in runs])
    ep = np.array([r[3] for r in runs])
    t = time.perf_counter()
    I = []
    for s in V.sweep(range(0, len(runs), 16), "fig_dynamics: own sweep", unit="batch"):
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
    """The finished runs of a study store (`study.load_study`)."""
    from tumbler_ode import study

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


def study_csv_sweep(path):
    """The runs of the study's `runs.csv` (`tumbler-ode study-plot`: one row per run)."""
    with open(path) as fh:
        return [dict(theta_z=float(r["theta_z_deg"]), theta_x=float(r["theta_x_deg"]),
                     rbar=float(r["rbar"]), eps=float(r["eps"]), source="study",
                     tau=float(r["tau"]), bias=float(r["bias"]), status=r["fit_status"])
                for r in csv.DictReader(fh)]


def add_exchange(rows, batch: int = 48, n_verify: int = 3):
    """`exchange_1 = min(f, 1 - f)`, `f` = `dynamics.side_exchange(rbar, protocol, 1)`: the
    one-period exchange across `x = 0` modulo a swap of the halves (a map that swaps the
    halves exchanges nothing as far as segregation is concerned).

    Computed in batches of `batch` runs per shell (the same tracers, `shells.seed_tracers(
    rbar, eps, 14, 10)`, and the same exact map, with the protocol's angles as arrays);
    the first `n_verify` runs are checked against `dynamics.side_exchange` itself (a
    disagreement of more than 2 tracers raises)."""
    import jax

    one = jax.jit(lambda x, y, z, pr: exact.period_map_components(x, y, z, pr, 1)[0])
    groups = {}
    for i, r in enumerate(rows):
        groups.setdefault((r["eps"], r["rbar"]), []).append(i)
    for (eps, rbar), idx in groups.items():
        pts, gray = (np.asarray(v) for v in shells.seed_tracers(rbar, eps, 14, 10))
        for s in range(0, len(idx), batch):
            sel = idx[s:s + batch]
            tz = np.deg2rad([[rows[i]["theta_z"]] for i in sel] + [[0.0]] * (batch - len(sel)))
            tx = np.deg2rad([[rows[i]["theta_x"]] for i in sel] + [[0.0]] * (batch - len(sel)))
            x, y, z = (np.broadcast_to(pts[None, :, k], (batch, len(pts))) for k in range(3))
            x = np.asarray(one(x, y, z, Protocol(np.float64(eps), np.float64(eps), tz, tx)))
            f = np.mean((x >= 0.0) != gray[None, :], axis=1)
            for k, i in enumerate(sel):
                rows[i]["exchange_1"] = float(min(f[k], 1.0 - f[k]))
    for r in rows[:n_verify]:
        f = dynamics.side_exchange(r["rbar"], Protocol.symmetric_deg(r["eps"], r["theta_z"],
                                                                     r["theta_x"]), 1)
        if abs(min(f, 1.0 - f) - r["exchange_1"]) > 2.0 / len(pts):
            raise AssertionError(f"batched exchange {r['exchange_1']} != side_exchange "
                                 f"{min(f, 1.0 - f)} for {r}")
    return rows


def explain(rows, top, seeds, periods_ftle):
    """The `top` runs by bias, plus the paper's example runs with bias > 0.1 (the island
    cases) when they are in `rows` but not in the top."""
    rows = sorted(rows, key=lambda r: -r["bias"])
    pick = rows[:top] + [r for r in rows[top:] if r["source"] == "example" and r["bias"] > 0.1]
    out = []
    for r in V.sweep(pick, "fig_dynamics: outliers explained", unit="run"):
        tz, tx, rbar, eps = r["theta_z"], r["theta_x"], r["rbar"], r["eps"]
        t = time.perf_counter()
        found = find_points(tz, tx, rbar, eps, seeds)
        pts = [f for f in found if not f.get("summary")]
        pr = Protocol.symmetric_deg(eps, tz, tx)
        rf = ftle.regular_fraction(rbar, pr, periods_ftle, n_phi=90, n_y=45)
        out.append(dict(r, n_elliptic_p1=sum(f["kind"] == "elliptic" and f["period"] == 1
                                             for f in pts),
                        n_elliptic_p2=sum(f["kind"] == "elliptic" and f["period"] == 2
                                          for f in pts),
                        n_hyperbolic=sum(f["kind"] in ORBIT_KINDS["hyperbolic"] for f in pts),
                        max_residual=max([f["residual"] for f in pts], default=float("nan")),
                        regular_fraction=rf.regular,
                        island_fraction=island_fraction(rf.field, found, pr),
                        ftle_median=float(np.median(rf.field.ftle)),
                        seconds=time.perf_counter() - t))
    return out, rows


def _grid_text(values) -> str:
    v = sorted({float(x) for x in values})
    if len(v) > 4:
        step = np.diff(v)
        if np.allclose(step, step[0]):
            return f"{v[0]:g}…{v[-1]:g}° step {step[0]:g}°"
    return "{" + ", ".join(f"{x:g}" for x in v) + "}°"


def sweep_title(rows, src_kind) -> str:
    """The sweep's parameters in words (for the figure title)."""
    eps = sorted({r["eps"] for r in rows}, reverse=True)
    grid = [r for r in rows if r["source"] != "example"]
    tz = _grid_text(r["theta_z"] for r in grid)
    tx = _grid_text(r["theta_x"] for r in grid)
    shells_txt = []
    for e in eps:
        rb = sorted({r["rbar"] for r in grid if r["eps"] == e})
        shells_txt.append((rf"$\bar R$ = {', '.join(f'{x:g}' for x in rb)}" if len(rb) <= 3
                           else rf"{len(rb)} shells $\bar R$ = {rb[0]:.2g}…{rb[-1]:.2g}")
                          + rf" ($\epsilon$ = {e:g})")
    ang = (rf"$\theta_z$, $\theta_x$ = {tz}" if tz == tx
           else rf"$\theta_z$ = {tz}, $\theta_x$ = {tx}")
    extra = " + the 8 paper cases" if any(r["source"] == "example" for r in rows) else ""
    return (f"{src_kind}: {len(rows):,} runs, {ang}; " + "; ".join(shells_txt) + extra
            + r"; $N$ = 14, $M$ = 10, fit over $n$ = 0..200")


_EPS_STYLE = {0.15: ("C0", "o"), 0.05: ("C1", "s")}


def _eps_style(e):
    return _EPS_STYLE.get(round(float(e), 6), ("C2", "D"))


def outlier_figure(table, rows, title, stats, periods_ftle):
    """(a) bias against the one-period exchange for every run (coloured by eps), the
    table's outliers ringed; (b) the outliers' bias against their unmixed area."""
    fig, axs = plt.subplots(1, 2, figsize=(13.0, 5.8), constrained_layout=True,
                            gridspec_kw=dict(width_ratios=[1.25, 1]))
    ax = axs[0]
    size = float(np.clip(3.0e3 / max(len(rows), 1), 4.0, 24.0))
    for e in sorted({r["eps"] for r in rows}, reverse=True):
        sel = [r for r in rows if r["eps"] == e]
        c, m = _eps_style(e)
        ax.scatter([r["exchange_1"] for r in sel], [r["bias"] for r in sel], s=size, c=c,
                   marker=m, alpha=0.55, linewidths=0,
                   label=rf"all runs, $\epsilon$ = {e:g} ({len(sel):,})", rasterized=True)
    ax.scatter([t["exchange_1"] for t in table], [t["bias"] for t in table], s=70,
               facecolors="none", edgecolors="k", linewidths=1.2,
               label=f"outliers explained in (b) ({len(table)})")
    ax.axvline(0.05, color="0.4", ls=":", lw=1.0, label="exchange = 0.05")
    ax.set_xlabel("one-period exchange across $x$ = 0, min($f$, 1 − $f$)", fontsize=FS)
    ax.set_ylabel("bias of the fit", fontsize=FS)
    ax.set_xlim(left=0)
    ax.set_ylim(bottom=0)
    ax.grid(alpha=0.25)
    ax.tick_params(labelsize=FS - 1)
    ax.set_title(f"(a) bias against the exchange between the halves\nSpearman ρ = "
                 f"{stats['rho_exchange']:.2f}; exchange < 0.05: {stats['n_low']} runs, mean "
                 f"bias {stats['bias_low']:.3f} (others {stats['bias_high']:.3f})",
                 fontsize=FS)
    ax.legend(fontsize=FS - 1, frameon=False, loc="upper center", bbox_to_anchor=(0.5, -0.13),
              ncol=2)
    ax = axs[1]
    for e in sorted({t["eps"] for t in table}, reverse=True):
        sel = [t for t in table if t["eps"] == e]
        c, _ = _eps_style(e)
        b = [t["bias"] for t in sel]
        ax.scatter([t["regular_fraction"] for t in sel], b, s=60, c=c, marker="o",
                   edgecolors="k", linewidths=0.6,
                   label=rf"regular area, $\epsilon$ = {e:g}")
        ax.scatter([t["island_fraction"] for t in sel], b, s=70, facecolors="none",
                   edgecolors=c, marker="^", linewidths=1.5,
                   label=rf"islands, $\epsilon$ = {e:g}")
    ax.plot([0, 1], [0, 1], ":", c="0.4", lw=1.0, label="bias = unmixed area")
    ax.set_xlim(-0.03, 1.03)
    ax.set_ylim(0, max(1.0, max((t["bias"] for t in table), default=1.0)) * 1.02)
    ax.set_xlabel("unmixed area fraction of the bulk zone", fontsize=FS)
    ax.set_ylabel("bias of the fit", fontsize=FS)
    ax.grid(alpha=0.25)
    ax.tick_params(labelsize=FS - 1)
    ax.set_title(f"(b) the {len(table)} outliers: bias against unmixed area\nFTLE over "
                 f"$n$ = {periods_ftle}, threshold 2 log($n$)/$n$; Pearson r(bias, regular "
                 f"area) = {stats['r_regular']:.2f}", fontsize=FS)
    from matplotlib.lines import Line2D

    keys = [Line2D([], [], ls="none", marker="o", mfc="0.6", mec="k", ms=8,
                   label="regular area (FTLE below the threshold)"),
            Line2D([], [], ls="none", marker="^", mfc="none", mec="0.3", mew=1.5, ms=8,
                   label="islands: regular area around elliptic period-1/2 points")]
    keys += [Line2D([], [], ls="none", marker="s", mfc=_eps_style(e)[0], mec="none", ms=8,
                    label=rf"colour: $\epsilon$ = {e:g}")
             for e in sorted({t["eps"] for t in table}, reverse=True)]
    keys.append(Line2D([], [], ls=":", c="0.4", label="bias = unmixed area"))
    ax.legend(handles=keys, fontsize=FS - 1, frameon=False, loc="upper center",
              bbox_to_anchor=(0.5, -0.13), ncol=2)
    fig.suptitle(title, fontsize=FS + 1)
    return fig


def _md_table(table):
    head = ["theta_z", "theta_x", "Rbar", "eps", "source", "tau", "bias", "status", "P1 ell",
            "P2 ell", "hyp", "max resid", "regular", "islands", "exchange"]
    rows = [[f"{t['theta_z']:g}", f"{t['theta_x']:g}", f"{t['rbar']:.3g}", f"{t['eps']:g}",
             t["source"], f"{t['tau']:.3g}", f"{t['bias']:.3f}", t["status"] or "-",
             t["n_elliptic_p1"], t["n_elliptic_p2"], t["n_hyperbolic"],
             f"{t['max_residual']:.1e}", f"{t['regular_fraction']:.3f}",
             f"{t['island_fraction']:.3f}", f"{t['exchange_1']:.3f}"] for t in table]
    return V.md_table(head, rows)


# --------------------------------------------------------------------------------------
# run
# --------------------------------------------------------------------------------------


def _write_csv(path, rows):
    with open(path, "w", newline="") as fh:
        w = csv.DictWriter(fh, fieldnames=list(rows[0].keys()))
        w.writeheader()
        w.writerows(rows)


def _cases(mode, seeds, periods_ftle, fig_dir, res_dir, sfx):
    """The eight case figures, their periodic points and the checks."""
    quick = mode == "quick"
    chk = checks(quick)
    (res_dir / f"dynamics_checks{sfx}.json").write_text(json.dumps(chk, indent=1))
    allc, figures = {}, []
    md = ["| case | k | x | y | z | residual | trace | kind |", "|---" * 8 + "|"]
    for i, c in enumerate(CASES):
        found = find_points(*c, seeds)
        stats = {}
        fig = case_figure(c, found, periods_ftle, 12 if quick else 24, 300 if quick else 1000,
                          stats)
        figures += plotting.save_figure(fig, fig_dir / f"dynamics_case_{i + 1}_{_tag(c)}{sfx}")
        allc[_tag(c)] = dict(found=found, **stats)
        for f in found:
            if not f.get("summary"):
                x, y, z = f["point"]
                md.append(f"| {_tag(c)} | {f['period']} | {x:.6f} | {y:.6f} | {z:.6f} | "
                          f"{f['residual']:.1e} | {f['trace']:.5f} | {f['kind']} |")
        print(_tag(c), [(f["period"], f["kind"]) for f in found if not f.get("summary")],
              stats, flush=True)
    (res_dir / f"dynamics_periodic_points{sfx}.json").write_text(json.dumps(allc, indent=1))
    (res_dir / f"dynamics_periodic_points{sfx}.md").write_text("\n".join(md) + "\n")
    return chk, figures


def _sweep(mode, study, store, sweep_csv):
    if study:
        import hashlib

        rows = study_csv_sweep(study)
        n_pairs = len({(r["eps"], r["theta_z"], r["theta_x"]) for r in rows})
        sha = hashlib.sha256(Path(study).read_bytes()).hexdigest()[:12]
        return (rows, 0.0, f"study runs {Path(study).name} (sha256 {sha}…, {n_pairs} angle "
                "pairs x eps)", "Study", "dynamics_outliers_study")
    if store:
        rows = store_sweep(store)
        n_done = len({(r["eps"], r["theta_z"], r["theta_x"]) for r in rows})
        return (rows, 0.0, f"study store {store} ({n_done} finished angle pairs x eps)",
                "Study store", "dynamics_outliers_study")
    if sweep_csv:
        with open(sweep_csv) as fh:
            rows = [{k: (v if k in ("source", "status") else float(v)) for k, v in r.items()}
                    for r in csv.DictReader(fh)]
        return rows, 0.0, f"own sweep read from {sweep_csv}", "Own sweep", "dynamics_outliers"
    rows, sweep_s = own_sweep(mode == "quick")
    return (rows, sweep_s, "own sweep (eight example cases + an angle grid on two shells per "
            "eps)", "Own sweep", "dynamics_outliers")


def outliers(mode, fig_dir, res_dir, *, top=12, study=None, store=None, sweep_csv=None,
             seeds=20, periods_ftle=200, sfx=""):
    """The outlier table and figure of a sweep (module docstring)."""
    from scipy.stats import spearmanr

    t0 = time.perf_counter()
    rows, sweep_s, src, kind, name = _sweep(mode, study, store, sweep_csv)
    name += sfx
    t = time.perf_counter()
    rows = add_exchange([{k: v for k, v in r.items() if k != "exchange_1"} for r in rows])
    exchange_s = time.perf_counter() - t
    _write_csv(res_dir / f"{name}_runs.csv", rows)
    t = time.perf_counter()
    table, rows = explain(rows, top, seeds, periods_ftle)
    explain_s = time.perf_counter() - t
    _write_csv(res_dir / f"{name}.csv", table)
    reg = np.array([t["regular_fraction"] for t in table])
    tb = np.array([t["bias"] for t in table])
    ab = np.array([r["bias"] for r in rows])
    aex = np.array([r["exchange_1"] for r in rows])
    low = aex < 0.05
    stats = dict(
        r_regular=float(np.corrcoef(reg, tb)[0, 1]) if len(tb) > 2 else float("nan"),
        rho_exchange=float(spearmanr(aex, ab).statistic),  # ties get their mean rank
        n_low=int(low.sum()), bias_low=float(ab[low].mean()) if low.any() else float("nan"),
        bias_high=float(ab[~low].mean()) if (~low).any() else float("nan"))
    n_ex = len(table) - min(top, len(rows))
    head = (f"Source: {src}; {len(rows)} runs, sweep {sweep_s:.0f} s. Top {top} by bias"
            + (f" plus {n_ex} example (island) cases with bias > 0.1. " if n_ex else ". ") +
            f"FTLE after {periods_ftle} periods, regular = FTLE < 2 log(n)/n; islands = "
            f"regular cells winding about an elliptic period-1/2 orbit "
            f"(`islands.orbit_islands`); exchange = fraction of "
            f"tracers changing side of x = 0 in one period, modulo a swap of the halves "
            f"(min(f, 1 - f)). Pearson r(bias, regular fraction) over the table = "
            f"{stats['r_regular']:.2f}; Spearman rho(bias, exchange) over all runs = "
            f"{stats['rho_exchange']:.2f}; runs with exchange < 0.05: {stats['n_low']}, mean "
            f"bias {stats['bias_low']:.3f} (others {stats['bias_high']:.3f}).\n\n")
    md = head + _md_table(table)
    (res_dir / f"{name}.md").write_text(md)
    figures = plotting.save_figure(
        outlier_figure(table, rows, sweep_title(rows, kind), stats, periods_ftle),
        fig_dir / name)
    return dict(name=name, markdown=md, figures=figures, stats=stats, n_runs=len(rows),
                seconds=dict(sweep=sweep_s, exchange=exchange_s, explain=explain_s,
                             total=time.perf_counter() - t0))


def run(mode: str, out: Path, *, figures: Path | None = None, cases: bool = True,
        top: int = 12, study=None, store=None, sweep_csv=None) -> dict:
    """Everything of the module docstring: numbers under `out`, figures under `figures`
    (default `out`); `cases=False`: only the outlier table and figure. Quick mode names its
    files `*_quick.*`."""
    res_dir, fig_dir, sfx = V.output_dirs(mode, out, figures)
    t0 = time.perf_counter()
    load = [os.getloadavg()]
    seeds, periods_ftle = (12 if mode == "quick" else 20), 200
    numbers, figs, md = {}, [], []
    if cases:
        numbers["checks"], figs = _cases(mode, seeds, periods_ftle, fig_dir, res_dir, sfx)
    o = outliers(mode, fig_dir, res_dir, top=top, study=study, store=store,
                 sweep_csv=sweep_csv, seeds=seeds, periods_ftle=periods_ftle, sfx=sfx)
    figs += o["figures"]
    md.append(o["markdown"])
    numbers["outliers"] = dict(stats=o["stats"], n_runs=o["n_runs"], seconds=o["seconds"])
    load.append(os.getloadavg())
    numbers.update(load_before_after=load, wall_s=time.perf_counter() - t0)
    return V.section(NAME, TITLE, mode, md,
                     figures=[str(p) for p in figs], numbers=numbers)


def redraw_cases(out: Path, figures: Path, periods_ftle: int = 200) -> list:
    """The eight case figures (into `figures`) from `out/dynamics_periodic_points.json`."""
    allc = json.loads((Path(out) / "dynamics_periodic_points.json").read_text())
    figs = []
    for i, c in enumerate(V.sweep(CASES, "fig_dynamics: case figures")):
        fig = case_figure(c, allc[_tag(c)]["found"], periods_ftle, 24, 1000, {})
        figs += plotting.save_figure(fig, Path(figures) / f"dynamics_case_{i + 1}_{_tag(c)}")
    return figs


def main(argv=None) -> int:
    """`python validation/fig_dynamics.py [--quick | --full] [--out DIR] [--figures DIR] ...`"""
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0],
                                 argument_default=argparse.SUPPRESS)
    V.figures_option(ap)
    src = ap.add_mutually_exclusive_group()
    src.add_argument("--study", help="use the runs of a study's runs.csv")
    src.add_argument("--store", help="use the finished runs of a study store")
    src.add_argument("--sweep-csv", help="reuse the runs of an earlier sweep")
    ap.add_argument("--top", type=int, help="outliers to explain (default 12)")
    ap.add_argument("--skip-cases", action="store_true", help="only the outlier table")
    ap.add_argument("--case-figures-only", action="store_true",
                    help="redraw the eight case figures from the committed periodic points")
    mode, out, opts = V.script_args(ap, argv)
    # quick mode (a smoke run) keeps its figures beside its numbers unless told otherwise
    figures = opts.pop("figures", out if mode == "quick" else V.committed("figures"))
    if opts.pop("case_figures_only", False):
        for p in redraw_cases(out, figures):
            print("wrote", p)
        return 0
    res = run(mode, out, figures=figures, cases=not opts.pop("skip_cases", False), **opts)
    print(res["markdown"])
    print(json.dumps(res["numbers"], indent=1, default=str))
    return 0


if __name__ == "__main__":
    sys.exit(main())
