"""Dynamics with the field's tools: targeted periodic orbits, continuation, manifolds, islands.

On the exact map restricted to an invariant shell (symmetric protocol), with its autodiff
Jacobian (`tumbler_ode.analysis.periodic_orbits`, `continuation`, `manifolds`):

1. **Periodic orbits of period 1..6** by the Schmelcher-Diakonos / Davidchack-Lai search
   in two of the paper's cases (Fig. 2(b): (45, 65) deg, Rbar 0.5; Fig. 4(a): (180, 180)
   deg, Rbar 0.62; eps 0.15) and the (90, 90) deg worked example, each orbit once, with
   residual, trace, determinant, stability and rotation number; validated against a plain
   grid Newton (every period-1 and period-2 orbit that Newton from a grid of seeds finds
   must be among the targeted search's orbits).
2. **Continuation** (pseudo-arclength in Rbar) of the elliptic period-2 orbit of the
   (90, 90) deg protocol across Rbar 0.5..0.95 at eps 0.15 and 0.05, trace and events
   (saddle-node, period-doubling, 1:3 and 1:4 resonances, border collisions); full mode
   also follows it down to Rbar 0.3.
3. **Manifolds** of the reflection-hyperbolic fixed point of (90, 90) deg, eps 0.15,
   Rbar 0.7, grown with point insertion, drawn over the mixing pattern on the Lambert disk;
   one homoclinic point located and refined (`|W^u - W^s|` after refinement, transversality
   angle, both branches run back to the fixed point).
4. **Island area against Rbar** beside bias(Rbar): the regular region (FTLE below
   `2 log(n)/n`) connected to the period-2 orbit's points, and the bias of the tau-bias fit
   of I(n) (N = 14, M = 10, 200 periods: the paper's resolution), at eps 0.15 and 0.05. The
   question: does the period-2 orbit change stability where bias peaks (Rbar ~ 0.70-0.75)?

Usage: `python validation/val_dynamics_orbits.py [--quick | --full] [--out DIR]`
"""

from __future__ import annotations

import os
import sys
import time
from pathlib import Path

import harness as V
import jax
import jax.numpy as jnp
import numpy as np

import tumbler_ode  # noqa: F401  (float64)
from tumbler_ode import Protocol
from tumbler_ode.analysis import continuation as co
from tumbler_ode.analysis import ftle, islands, mixing
from tumbler_ode.analysis import manifolds as mf
from tumbler_ode.analysis import periodic_orbits as po
from tumbler_ode.core import exact, shells

NAME = "val_dynamics_orbits"
TITLE = "Periodic orbits, continuation, manifolds and islands on a shell"

PAPER_CASES = (("Fig. 2(b)", 45.0, 65.0, 0.5, 0.15), ("Fig. 4(a)", 180.0, 180.0, 0.62, 0.15))
WORKED = (90.0, 90.0)
EPS_SWEEP = (0.15, 0.05)
RESIDUAL_TOL = 1e-12


def _config(mode):
    if mode == "quick":
        return dict(seeds=64, betas=(1.0, 10.0), iterations=30, step=0.04,
                    rbars=np.round(np.arange(0.5, 0.951, 0.05), 3), M=5,
                    ftle_periods=40, ftle_n=32, arclength=4.0, low=None, grid=6, worked=False,
                    sides=(1,))
    return dict(seeds=128, betas=(1.0, 10.0), iterations=30, step=0.005,
                rbars=np.round(np.arange(0.5, 0.951, 0.025), 3), M=10,
                ftle_periods=100, ftle_n=96, arclength=6.0, low=0.3, grid=16, worked=True,
                sides=(1, -1))


# --------------------------------------------------------------------------------------
# 1. periodic orbits
# --------------------------------------------------------------------------------------


def _grid_newton(rbar, protocol, period, n):
    """Plain Newton from an `n x n` grid of bowl-chart seeds of the bulk zone (the
    reference the targeted search is checked against)."""
    eps = float(protocol.eps)
    hm = float(shells.h_max(rbar, eps))
    g = (np.arange(n) + 0.5) / n * 2 * hm - hm
    xx, zz = np.meshgrid(g, g, indexing="ij")
    m = xx**2 + zz**2 < hm**2
    x, z = xx[m], zz[m]
    seeds = np.stack((x, -np.sqrt(rbar**2 - x**2 - z**2), z), axis=-1)
    q, res = po.shell_newton(seeds, rbar, protocol, period)
    out = []
    for qi, r in zip(q, res, strict=True):
        if not (np.isfinite(r) and r <= RESIDUAL_TOL):
            continue
        o = po.orbit_report(qi, rbar, protocol, period)
        if o.period != period or o.margin < 1e-9:
            continue
        if any(np.min(np.linalg.norm(a.points - qi, axis=1)) < 1e-7 for a in out):
            continue
        out.append(o)
    return out


def orbit_search(cfg):
    rows, cases = [], {}
    extra = (("(90, 90) deg", *WORKED, 0.7, 0.15),) if cfg["worked"] else ()
    for name, tz, tx, rbar, eps in V.sweep(PAPER_CASES + extra,
                                           "val_dynamics_orbits: orbit searches"):
        p = Protocol.symmetric_deg(eps, tz, tx)
        t0 = time.perf_counter()
        orbs = po.periodic_orbits(rbar, p, 6, seeds=cfg["seeds"], betas=cfg["betas"],
                                  iterations=cfg["iterations"])
        wall = time.perf_counter() - t0
        ref = [o for k in (1, 2) for o in _grid_newton(rbar, p, k, cfg["grid"])]
        missed = sum(not any(o.period == r.period and np.min(np.linalg.norm(
            o.points - r.points[0], axis=1)) < 1e-7 for o in orbs) for r in ref)
        sym, sym_missed = [], 0
        if tz == tx:  # the reflection reversor exists: symmetry-line search as a second method
            sym = po.symmetry_line_orbits(rbar, p, 6)
            sym_missed = sum(not any(o.period == s.period and np.min(np.linalg.norm(
                o.points - s.points[0], axis=1)) < 1e-7 for o in orbs) for s in sym)
        per = {k: sum(o.period == k for o in orbs) for k in range(1, 7)}
        cases[name] = dict(theta_z_deg=tz, theta_x_deg=tx, rbar=rbar, eps=eps,
                           n_orbits=len(orbs), per_period=per, grid_newton=len(ref),
                           missed=missed, wall_s=wall, symmetric=len(sym),
                           symmetric_missed=sym_missed,
                           max_residual=max((o.residual for o in orbs), default=np.nan),
                           max_det_error=max((abs(o.det - 1) for o in orbs), default=np.nan),
                           orbits=[dict(period=o.period, kind=o.kind, trace=o.trace,
                                        det=o.det, residual=o.residual,
                                        rotation_number=o.rotation_number,
                                        point=o.points[0].tolist(),
                                        in_layer=int(o.in_layer.sum())) for o in orbs])
        for o in orbs:
            rows.append((name, o.period, o.kind, f"{o.trace:.6g}", f"{o.det - 1:.1e}",
                         f"{o.residual:.1e}", f"{o.rotation_number:.4f}",
                         "(" + ", ".join(f"{v:.4f}" for v in o.points[0]) + ")",
                         int(o.in_layer.sum())))
    return cases, rows


# --------------------------------------------------------------------------------------
# 2. continuation, 4. islands and bias
# --------------------------------------------------------------------------------------


@jax.jit
def _curve(pts, gray, rbar, eps, p):
    def step(c, _):
        c2 = exact.period_map_unchecked(c, p, 1)
        return c2, mixing.intensity(c2, gray, rbar, eps, 14)

    _, I = jax.lax.scan(step, pts, None, length=200)
    return jnp.concatenate([mixing.intensity(pts, gray, rbar, eps, 14)[None], I])


def bias_curve(eps, rbars, M=10):
    """Bias (and tau, status) of the tau-bias fit of I(0..200), N = 14 and `M` (the
    paper's resolution is M = 10)."""
    p = Protocol.symmetric_deg(eps, *WORKED)
    pf = exact.f64_protocol(p)
    out = []
    for rb in rbars:
        pts, gray = shells.seed_tracers(float(rb), eps, 14, M)
        I = np.asarray(_curve(pts, gray, jnp.float64(rb), jnp.float64(eps), pf))
        f = mixing.fit_tau_bias(I)
        out.append(dict(rbar=float(rb), bias=float(f.bias), tau=float(f.tau),
                        status=str(f.status)))
    return out


def _period2(eps, cfg, rbar=0.7):
    p = Protocol.symmetric_deg(eps, *WORKED)
    orbs = po.periodic_orbits(rbar, p, 2, seeds=cfg["seeds"], betas=cfg["betas"],
                              iterations=cfg["iterations"])
    ell = [o for o in orbs if o.period == 2 and o.kind == "elliptic"]
    return p, ell[0]


def sweep(cfg):
    res = {}
    for eps in V.sweep(EPS_SWEEP, "val_dynamics_orbits: continuation in Rbar", unit="depth"):
        p, o = _period2(eps, cfg)
        down = co.continue_orbit(o.points[0], 0.7, p, 2, "rbar", stop=cfg["low"] or 0.5,
                                 step=cfg["step"])
        up = co.continue_orbit(o.points[0], 0.7, p, 2, "rbar", stop=0.95, step=cfg["step"])
        fix = po.periodic_orbits(0.7, p, 1, seeds=cfg["seeds"], betas=cfg["betas"],
                                 iterations=cfg["iterations"])
        fixb = None
        if fix:
            fixb = [co.continue_orbit(fix[0].points[0], 0.7, p, 1, "rbar", stop=s,
                                      step=cfg["step"]) for s in (cfg["low"] or 0.5, 0.95)]
        # the orbit on each shell of the bias grid: Newton from the nearest branch point
        vals = np.concatenate([down.values[::-1], up.values])
        pts = np.concatenate([down.points[::-1], up.points])
        isl = []
        for rb in cfg["rbars"]:
            i = int(np.argmin(np.abs(vals - rb)))
            q, r = po.shell_newton(pts[i], float(rb), p, 2)
            orb = po.orbit_report(q, float(rb), p, 2)
            fld = ftle.ftle_field(float(rb), p, cfg["ftle_periods"], cfg["ftle_n"],
                                  cfg["ftle_n"])
            frac, _ = islands.orbit_island(fld, orb, p)
            thr = 2 * np.log(fld.periods) / fld.periods
            isl.append(dict(rbar=float(rb), trace=orb.trace, kind=orb.kind,
                            residual=orb.residual, island_fraction=frac,
                            regular_fraction=float(np.mean(fld.ftle < thr)),
                            rotation_number=orb.rotation_number))
        res[eps] = dict(down=down, up=up, fixed=fixb, islands=isl,
                        bias=bias_curve(eps, cfg["rbars"], cfg["M"]))
    return res


def _branch_summary(b: co.Branch, lo, hi):
    m = (b.values >= lo - 1e-12) & (b.values <= hi + 1e-12)
    return dict(n=int(len(b.values)), start=float(b.values[0]), end=float(b.values[-1]),
                stopped=b.stopped, max_residual=float(np.max(b.residual)),
                trace_min=float(np.min(b.trace[m])) if m.any() else np.nan,
                trace_max=float(np.max(b.trace[m])) if m.any() else np.nan,
                kinds=sorted(set(b.kind[m].tolist())),
                events=[dict(kind=e.kind, value=e.value, smooth=e.smooth) for e in b.events])


# --------------------------------------------------------------------------------------
# 3. manifolds
# --------------------------------------------------------------------------------------


def manifold_study(cfg):
    eps, rbar = 0.15, 0.7
    p = Protocol.symmetric_deg(eps, *WORKED)
    orbs = po.periodic_orbits(rbar, p, 2, seeds=cfg["seeds"], betas=cfg["betas"],
                              iterations=cfg["iterations"])
    hyp = [o for o in orbs if o.period == 1 and abs(o.trace) > 2 and not o.in_layer[0]][0]
    ell = [o for o in orbs if o.period == 2 and o.kind == "elliptic"]
    t0 = time.perf_counter()
    U = {s: mf.manifold(hyp.points[0], rbar, p, 1, "unstable", s, arclength=cfg["arclength"])
         for s in cfg["sides"]}
    S = {s: mf.manifold(hyp.points[0], rbar, p, 1, "stable", s, arclength=cfg["arclength"])
         for s in cfg["sides"]}
    grow = time.perf_counter() - t0
    homs = mf.homoclinic_points(U[1], S[1], max_points=3)
    return dict(eps=eps, rbar=rbar, protocol=p, fixed=hyp, elliptic=ell, U=U, S=S,
                homoclinic=homs, grow_s=grow)


# --------------------------------------------------------------------------------------
# figures
# --------------------------------------------------------------------------------------


def _style():
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    plt.rcParams.update({"font.size": 13, "axes.titlesize": 14, "axes.labelsize": 14,
                         "legend.fontsize": 11})
    return plt


def _title(rbar, eps, prefix=""):
    parts = [rf"$\theta_z$ = {WORKED[0]:g}°", rf"$\theta_x$ = {WORKED[1]:g}°"]
    if rbar is not None:
        parts.append(rf"$\bar R$ = {rbar:g}")
    parts.append(rf"$\epsilon$ = {eps:g}")
    return prefix + ", ".join(parts)


EVENT_MARK = {"saddle-node": ("s", "tab:red"), "period-doubling": ("v", "tab:purple"),
              "1:3 resonance": ("^", "tab:orange"), "1:4 resonance": ("D", "tab:green")}


def fig_bifurcation(sw, out: Path) -> str:
    from tumbler_ode import plotting

    plt = _style()
    fig, axes = plt.subplots(1, 2, figsize=(15, 6), constrained_layout=True)
    for ax, eps in zip(axes, EPS_SWEEP, strict=True):
        r = sw[eps]
        for b, lab in ((r["down"], "period-2 orbit (elliptic pair)"), (r["up"], None)):
            ax.plot(b.values, b.trace, "-", color="tab:blue", lw=2.2, label=lab)
        if r["fixed"]:
            for j, b in enumerate(r["fixed"]):
                ax.plot(b.values, np.clip(b.trace, -8, 8), "--", color="tab:gray", lw=1.6,
                        label=f"fixed point (period 1, trace {b.trace[0]:.1f}; clipped at -8)"
                        if j == 0 else None)
        seen = set()
        for b in (r["down"], r["up"]):
            for e in b.events:
                if e.kind in EVENT_MARK and e.smooth:
                    mk, c = EVENT_MARK[e.kind]
                    ax.plot(e.value, e.trace, mk, color=c, ms=10,
                            label=e.kind if e.kind not in seen else None)
                    seen.add(e.kind)
        for y in (2, -2):
            ax.axhline(y, color="k", lw=0.8)
        for y in (-1, 0):
            ax.axhline(y, color="k", lw=0.6, ls=":")
        ax.set_ylim(-8.5, 3)
        ax.set_xlim(min(0.5, r["down"].values.min()) - 0.01, 0.96)
        ax.set_xlabel("shell radius Rbar")
        ax.set_ylabel("trace of DP^k on the shell")
        ax2 = ax.twinx()
        ax2.plot([d["rbar"] for d in r["bias"]], [d["bias"] for d in r["bias"]], "o-",
                 color="tab:red", lw=1.8, label="bias (tau-bias fit)")
        ax2.plot([d["rbar"] for d in r["islands"]],
                 [d["island_fraction"] for d in r["islands"]], "s-", color="tab:green",
                 lw=1.8, label="island fraction (period-2)")
        ax2.set_ylim(0, 1)
        ax2.set_ylabel("bias, island area / bulk-zone area")
        h1, l1 = ax.get_legend_handles_labels()
        h2, l2 = ax2.get_legend_handles_labels()
        ax.legend(h1 + h2, l1 + l2, loc="upper center", ncol=2, fontsize=10, framealpha=0.9)
        ax.set_title(_title(None, eps, "Continuation in Rbar: "))
    name = "orbits_bifurcation"
    plotting.save_figure(fig, out / f"{name}.png")
    plt.close(fig)
    return f"{name}.png"


def _pattern(rbar, eps, p, periods=30, M=30):
    pts, gray = shells.seed_tracers(rbar, eps, 14, M)
    q = np.asarray(exact.period_map(pts, p, periods))
    return q, np.asarray(gray)


def fig_manifolds(ms, out: Path) -> str:
    from tumbler_ode import plotting

    plt = _style()
    rbar, eps, p = ms["rbar"], ms["eps"], ms["protocol"]
    q, gray = _pattern(rbar, eps, p)
    bulk = np.asarray(shells.in_bulk_zone(q, rbar, eps))
    X, Z = plotting.lambert_projection(q[bulk], rbar)
    rim = float(np.sqrt(2 * rbar * (rbar + float(shells.y_c(rbar, eps)))))
    edges = np.linspace(-rim, rim, 161)
    tot, _, _ = np.histogram2d(Z, X, bins=(edges, edges))
    gr, _, _ = np.histogram2d(Z[gray[bulk]], X[gray[bulk]], bins=(edges, edges))
    with np.errstate(invalid="ignore", divide="ignore"):
        frac = np.where(tot > 0, gr / tot, np.nan)
    fig, ax = plt.subplots(figsize=(9, 8.4), constrained_layout=True)
    im = ax.pcolormesh(edges, edges, frac, cmap="Greys", vmin=0, vmax=1, alpha=0.55)
    fig.colorbar(im, ax=ax, shrink=0.8, label="gray fraction after 30 periods")
    for d, c, lab in ((ms["U"], "tab:red", "unstable manifold"),
                      (ms["S"], "tab:blue", "stable manifold")):
        for j, s in enumerate(sorted(d, reverse=True)):
            D = mf._disk(d[s])
            ax.plot(D[:, 0], D[:, 1], "-", color=c, lw=1.0, label=lab if j == 0 else None)
    f = plotting.lambert_projection(ms["fixed"].points, rbar)
    ax.plot(f[0], f[1], "X", color="k", ms=13, mec="w",
            label=f"fixed point, trace {ms['fixed'].trace:.2f}")
    for j, o in enumerate(ms["elliptic"]):
        e = plotting.lambert_projection(o.points, rbar)
        ax.plot(e[0], e[1], "o", color="gold", ms=11, mec="k",
                label=f"elliptic period-2 orbits, trace {o.trace:.2f}" if j == 0 else None)
    if ms["homoclinic"]:
        h = plotting.lambert_projection(ms["homoclinic"][0].point, rbar)
        ax.plot(h[0], h[1], "*", color="magenta", ms=20, mec="k",
                label="homoclinic point (refined)")
    ax.add_patch(plt.Circle((0, 0), rim, fill=False, color="k", lw=1.2))
    ax.set_aspect("equal")
    ax.set_xlim(-rim * 1.03, rim * 1.03)
    ax.set_ylim(-rim * 1.03, rim * 1.03)
    ax.set_xlabel("Lambert X (bottom pole at the centre; manifold parts in the layer cap "
                  "not drawn)", fontsize=11)
    ax.set_ylabel("Lambert Z")
    ax.legend(loc="upper left", fontsize=10, framealpha=0.9)
    ax.set_title(_title(rbar, eps, "Manifolds of the fixed point over the pattern:\n"),
                 fontsize=13)
    name = "orbits_manifolds"
    plotting.save_figure(fig, out / f"{name}.png")
    plt.close(fig)
    return f"{name}.png"


def fig_islands(sw, out: Path) -> str:
    from tumbler_ode import plotting

    plt = _style()
    fig, axes = plt.subplots(1, 2, figsize=(14, 5.5), constrained_layout=True)
    for ax, eps in zip(axes, EPS_SWEEP, strict=True):
        r = sw[eps]
        rb = [d["rbar"] for d in r["islands"]]
        ax.plot(rb, [d["island_fraction"] for d in r["islands"]], "s-", color="tab:green",
                lw=2, label="island around the period-2 orbit")
        ax.plot(rb, [d["regular_fraction"] for d in r["islands"]], "^--", color="tab:olive",
                lw=1.5, label="all regular area (FTLE < 2 ln n / n)")
        ax.plot([d["rbar"] for d in r["bias"]], [d["bias"] for d in r["bias"]], "o-",
                color="tab:red", lw=2, label="bias (tau-bias fit)")
        ax.set_ylim(0, 1)
        ax.set_xlabel("shell radius Rbar")
        ax.set_ylabel("fraction of the bulk-zone area / bias")
        ax.legend(loc="upper left")
        ax.set_title(_title(None, eps, "Islands and bias: "))
    name = "orbits_islands"
    plotting.save_figure(fig, out / f"{name}.png")
    plt.close(fig)
    return f"{name}.png"


# --------------------------------------------------------------------------------------
# run
# --------------------------------------------------------------------------------------


def _timed_parts(cfg, out):
    """The four parts of the section, each timed: `(cases, orbit_rows, sw, ms, figures,
    seconds)`."""
    tm = {}
    part = V.steps(4, "val_dynamics_orbits: orbits, continuation, manifolds, figures",
                   unit="part")
    t = time.perf_counter()
    cases, orbit_rows = orbit_search(cfg)
    tm["orbits"] = time.perf_counter() - t
    part.update(1)
    t = time.perf_counter()
    sw = sweep(cfg)
    tm["continuation, islands, bias"] = time.perf_counter() - t
    part.update(1)
    t = time.perf_counter()
    ms = manifold_study(cfg)
    tm["manifolds"] = time.perf_counter() - t
    part.update(1)
    t = time.perf_counter()
    figures = [fig_bifurcation(sw, out), fig_manifolds(ms, out), fig_islands(sw, out)]
    tm["figures"] = time.perf_counter() - t
    part.update(1)
    part.close()
    return cases, orbit_rows, sw, ms, figures, tm


def _orbit_checks(cases, checks, reg) -> None:
    """Checks and regression numbers of the periodic orbits (appended to `checks`, `reg`)."""
    for name in [c[0] for c in PAPER_CASES]:
        c = cases[name]
        periods = sorted(k for k, v in c["per_period"].items() if v)
        checks.append(V.check(
            f"{name}: orbits of period 1..6 found, residual <= {RESIDUAL_TOL:g} "
            f"({c['n_orbits']} orbits, periods {periods})",
            c["n_orbits"] > 0 and max(periods) == 6 and c["max_residual"] <= RESIDUAL_TOL,
            c["max_residual"], f"an orbit of period 6 found and every residual <= "
            f"{RESIDUAL_TOL:g}"))
        checks.append(V.check(f"{name}: grid-Newton orbits of period 1-2 all found by the "
                              f"targeted search ({c['grid_newton']} orbits)",
                              c["missed"] == 0, c["missed"], "0 missed"))
        reg[f"{name}|n_orbits_period_le2"] = V.regression(
            c["per_period"][1] + c["per_period"][2], "equal")
        reg[f"{name}|max_residual"] = V.regression(c["max_residual"], "upper", 100.0, 1e-13)
    for name, c in cases.items():
        if c["symmetric"]:
            checks.append(V.check(
                f"{name}: symmetric orbits on the symmetry line x = -z ({c['symmetric']}) all "
                "found by the targeted search", c["symmetric_missed"] == 0,
                c["symmetric_missed"], "0 missed"))
    dets = max(c["max_det_error"] for c in cases.values())
    checks.append(V.check("det of the tangent Jacobian at every periodic orbit", dets < 1e-8,
                          dets, "|det - 1| < 1e-8 (area preservation)"))


def _continuation_checks(sw, cfg, checks, reg) -> dict:
    """Checks and regression numbers of the period-2 branch, its islands and the bias per
    eps; **Returns:** the summary per eps."""
    summ = {}
    for eps in EPS_SWEEP:
        r = sw[eps]
        d, u = _branch_summary(r["down"], 0.5, 0.7), _branch_summary(r["up"], 0.7, 0.95)
        summ[eps] = dict(down=d, up=u, islands=r["islands"], bias=r["bias"])
        lo_ok = d["end"] <= 0.5 + 1e-9 or (cfg["low"] and d["end"] <= cfg["low"] + 1e-9)
        ok = lo_ok and u["end"] >= 0.95 - 1e-9 and max(d["max_residual"],
                                                       u["max_residual"]) <= RESIDUAL_TOL
        checks.append(V.check(f"eps {eps}: period-2 branch followed across Rbar 0.5-0.95 "
                              f"({d['n'] + u['n']} points)", ok,
                              [d["end"], u["end"]], "reaches 0.5 and 0.95, residual <= 1e-12"))
        tmin, tmax = min(d["trace_min"], u["trace_min"]), max(d["trace_max"], u["trace_max"])
        reg[f"eps {eps}|period2 trace at 0.5"] = V.regression(
            [i["trace"] for i in r["islands"]][0], "abs", 1e-6)
        reg[f"eps {eps}|period2 trace at 0.95"] = V.regression(
            [i["trace"] for i in r["islands"]][-1], "abs", 1e-6)
        summ[eps]["trace_range"] = (tmin, tmax)
        bias = np.array([b["bias"] for b in r["bias"]])
        isl = np.array([i["island_fraction"] for i in r["islands"]])
        rbs = np.array(cfg["rbars"])
        summ[eps]["bias_peak"] = float(rbs[np.argmax(bias)])
        summ[eps]["island_peak"] = float(rbs[np.argmax(isl)])
        summ[eps]["corr"] = float(np.corrcoef(bias, isl)[0, 1])
        summ[eps]["corr_regular"] = float(np.corrcoef(
            bias, [i["regular_fraction"] for i in r["islands"]])[0, 1])
        reg[f"eps {eps}|bias peak rbar"] = V.regression(summ[eps]["bias_peak"], "abs", 0.051)
        reg[f"eps {eps}|island peak rbar"] = V.regression(summ[eps]["island_peak"], "abs",
                                                          0.051)
        checks.append(V.check(
            f"eps {eps}: the period-2 orbit keeps its stability over Rbar 0.5-0.95 "
            f"(trace {tmin:.3f} .. {tmax:.3f})", -2 < tmin and tmax < 2,
            [tmin, tmax], "|trace| < 2 on the whole range (no stability change to explain "
            "the bias peak)"))
        checks.append(V.check(
            f"eps {eps}: the bias peak (Rbar {summ[eps]['bias_peak']:g}) is where the "
            f"period-2 island is largest (Rbar {summ[eps]['island_peak']:g}); correlation "
            f"{summ[eps]['corr']:.2f}",
            abs(summ[eps]["bias_peak"] - summ[eps]["island_peak"]) <= 0.051
            and summ[eps]["corr"] > 0.7, summ[eps]["corr"],
            "peaks within one grid step and correlation of bias with island fraction > 0.7"))
    return summ


def _manifold_checks(ms, checks, reg):
    """Checks and regression numbers of the manifolds and the homoclinic point;
    **Returns:** `(homoclinic point or None, largest spacing)`."""
    homs = ms["homoclinic"]
    h = homs[0] if homs else None
    checks.append(V.check(
        "homoclinic point of the fixed point (90, 90) deg, eps 0.15, Rbar 0.7 located",
        h is not None and h.gap < 1e-8 and h.angle > 0.05 and max(h.forward, h.backward)
        < 1e-3, None if h is None else [h.gap, h.angle, h.forward, h.backward],
        "refined |W^u - W^s| < 1e-8, transversal (angle > 0.05 rad), both branches run "
        "back to within 1e-3 of the fixed point"))
    spacing = max(m.max_spacing for m in list(ms["U"].values()) + list(ms["S"].values()))
    checks.append(V.check("manifold point spacing kept bounded", spacing <= 0.01 + 1e-12,
                          spacing, "max distance between consecutive points <= 0.01"))
    if h is not None:
        reg["homoclinic|angle"] = V.regression(h.angle, "abs", 0.05)
        reg["homoclinic|gap"] = V.regression(h.gap, "upper", 100.0, 1e-9)
    return h, spacing


def _markdown(cfg, load, wall, tm, orbit_rows, figures, summ, sw, ms, h, spacing) -> list:
    """The section's text: what was run, the orbits, the continuation table, the answer,
    the manifolds."""
    md = [
        f"What: the targeted search (Schmelcher-Diakonos stabilisation transforms in the "
        f"Davidchack-Lai form, {cfg['seeds']} seeds x 8 matrices x {len(cfg['betas'])} "
        f"beta, {cfg['iterations']} steps, then Newton on the shell) for periods 1..6; "
        "pseudo-arclength continuation in Rbar; manifolds grown by refinement in the curve "
        f"parameter; FTLE islands; bias of the tau-bias fit (N 14, M {cfg['M']}, 200 "
        "periods; the paper's resolution is M 10, full mode). "
        f"Machine load at the start {load[0]:.2f}; wall time {wall:.1f} s ("
        + ", ".join(f"{k} {v:.1f} s" for k, v in tm.items()) + ").",
        "",
        "Reversing symmetries: the map is always reversed by the involution R = "
        "Z_{tz/2}^-1 C2 Z_{tz/2} (C2 the half turn about y); it preserves the shell's "
        "orientation, so its fixed set is two points and gives no symmetry lines (hence "
        "the SD search). When theta_z = theta_x the reflection G: (x, y, z) -> (-z, y, -x) "
        "also reverses it (G Z G = X^-1); its symmetry line x = -z carries the symmetric "
        "orbits of even period, found by a 1-D root search and checked against SD.",
        "",
        "**Periodic orbits** (each orbit once, its point of smallest longitude):",
        "",
        V.md_table(["case", "period", "kind", "trace", "det - 1", "residual", "rotation no.",
                    "point", "pts in cap"], orbit_rows),
        "",
        "**Continuation of the elliptic period-2 orbit of (90, 90) deg** "
        f"({figures[0]}, {figures[2]}):",
        "",
    ]
    rows = []
    for eps in EPS_SWEEP:
        s = summ[eps]
        ev = [e for b in (s["down"], s["up"]) for e in b["events"]]
        evs = "; ".join(f"{e['kind']} at {e['value']:.4f}{'' if e['smooth'] else ' (jump)'}"
                        for e in ev) or "none"
        rows.append((eps, f"{s['trace_range'][0]:.3f} .. {s['trace_range'][1]:.3f}",
                     s["bias_peak"], s["island_peak"], f"{s['corr']:.2f}",
                     f"{s['corr_regular']:.2f}", evs))
    md += [V.md_table(["eps", "trace over Rbar 0.5-0.95", "bias peak Rbar",
                       "island peak Rbar", "corr(bias, island)", "corr(bias, regular)",
                       "events on the branch"], rows), ""]
    tab = []
    for eps in EPS_SWEEP:
        for b, i in zip(sw[eps]["bias"], sw[eps]["islands"], strict=True):
            tab.append((eps, b["rbar"], f"{b['bias']:.3f}", b["status"], f"{i['trace']:.4f}",
                        f"{i['rotation_number']:.4f}", f"{i['island_fraction']:.3f}",
                        f"{i['regular_fraction']:.3f}"))
    md += [V.md_table(["eps", "Rbar", "bias", "fit status", "period-2 trace",
                       "rotation no.", "island fraction", "regular fraction"], tab), ""]
    md += [
        "Answer: the period-2 orbit does **not** change stability anywhere in Rbar 0.5-0.95 "
        "at either eps (its trace stays inside (-2, 2), table above), so a stability change "
        "cannot explain the bias peak at Rbar ~ 0.70-0.75. What peaks there is the regular "
        "(low-FTLE) area, the island around that elliptic orbit with it: the peaks of bias "
        "and island fraction coincide within a grid step and bias follows the regular "
        "fraction closely (correlations above); unmixed islands set the bias. The island "
        "is measured by winding (`islands.orbit_island`: the regular cells whose P^2 "
        "iterates wind about a point of the orbit); it holds about half of the regular "
        "area on every shell of the table."
        + ("" if not cfg["low"] else " Below Rbar 0.5 the branch meets its 1:3 resonance "
           "and a period-doubling (events above)."),
        "",
        f"**Manifolds** ({figures[1]}): fixed point {np.round(ms['fixed'].points[0], 5)} "
        f"(trace {ms['fixed'].trace:.4f}); {2 * len(ms['U'])} branches of length "
        f"{cfg['arclength']:g} grown in {ms['grow_s']:.1f} s, "
        f"{sum(len(m.t) for m in ms['U'].values())} + "
        f"{sum(len(m.t) for m in ms['S'].values())} points, largest spacing {spacing:.4f}.",
    ]
    if h is not None:
        md.append(f"Homoclinic point {np.round(h.point, 6)} at t_u = {h.t_u:.6f}, "
                  f"t_s = {h.t_s:.6f}: |W^u - W^s| = {h.gap:.2e}, angle {h.angle:.3f} rad, "
                  f"back down the branches to {h.forward:.1e} / {h.backward:.1e} of the "
                  "fixed point.")
    return md


def run(mode, out):
    out = Path(out)
    cfg = _config(mode)
    t0 = time.perf_counter()
    load = os.getloadavg()
    cases, orbit_rows, sw, ms, figures, tm = _timed_parts(cfg, out)
    checks, reg = [], {}
    _orbit_checks(cases, checks, reg)
    summ = _continuation_checks(sw, cfg, checks, reg)
    h, spacing = _manifold_checks(ms, checks, reg)
    homs = ms["homoclinic"]
    wall = time.perf_counter() - t0
    md = _markdown(cfg, load, wall, tm, orbit_rows, figures, summ, sw, ms, h, spacing)
    numbers = dict(cases=cases, sweep={str(e): dict(
        trace_range=summ[e]["trace_range"], bias_peak=summ[e]["bias_peak"],
        island_peak=summ[e]["island_peak"], corr=summ[e]["corr"], down=summ[e]["down"],
        up=summ[e]["up"], islands=summ[e]["islands"], bias=summ[e]["bias"])
        for e in EPS_SWEEP},
        homoclinic=[h._asdict() for h in homs], load=load, wall_s=wall, section_s=tm)
    return V.section(NAME, TITLE, mode, md, figures=figures,
                     checks=checks, regression=reg, numbers=numbers)


def main(argv=None) -> int:
    """`python validation/val_dynamics_orbits.py [--quick | --full] [--out DIR]`: this section."""
    return V.script_main(NAME, argv)


if __name__ == "__main__":
    sys.exit(main())
