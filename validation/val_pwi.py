"""The zero-thickness-layer limit: the cut-and-shuffle PWI against the exact map, its isometry,
and the coverage of its exceptional set.

Checks:

- **eps -> 0 limit.** Random points uniform in the half ball, protocols (45, 45), (57, 57)
  and (45, 65) degrees, 1 and 3 periods, the exact map at eps = 1e-1, 1e-2, 1e-3, 1e-4
  against `pwi.period_map`. The error is O(eps) except on a set of measure O(eps) (points
  that end in the layer, or that one map sends across a cut and the other not), where it is
  O(1). So: the measure of the set with error > sqrt(eps), divided by eps, stays bounded
  (<= 5 per period, every eps; measured 1.2 to 3 per period); p99/eps is bounded over the
  sequence (<= 200: at eps = 1e-2 the O(1) set holds ~2% of the points per period, above
  the 1% that p99 ignores) and has
  converged (<= 10, eps = 1e-3 and 1e-4 within a factor 2.5) once that set is below 1%.
- **Isometry.** Pairs of points on a shell with the same itinerary (the same piece in
  every rotation) keep their distance to 1e-13 after 5 periods; `|p|` is conserved to
  1e-15 relative and `y <= 0`.
- **Exceptional set.** Coverage `Phi` of the cutting lines `E_N` against the line
  thickness `d` and the iteration count `N` (Monte Carlo, standard error given), the
  line density `Phi/d`, and the exceptional set on the Lambert disk for (45, 45) and
  (57, 57) degrees (figure).

Usage: `python validation/val_pwi.py [--quick | --full] [--out DIR]`
"""

from __future__ import annotations

import sys
import time
from pathlib import Path

import matplotlib

matplotlib.use("Agg")
import harness as V  # noqa: E402
import matplotlib.pyplot as plt  # noqa: E402
import numpy as np  # noqa: E402

import tumbler_ode  # noqa: E402,F401  (float64)
from tumbler_ode import Protocol, exact, plotting  # noqa: E402
from tumbler_ode.core import model  # noqa: E402
from tumbler_ode.integrators import pwi  # noqa: E402

NAME = "val_pwi"
TITLE = "Zero-thickness limit: cut-and-shuffle PWI vs the exact map, isometry, exceptional set"

EPS = (1e-1, 1e-2, 1e-3, 1e-4)
LIMIT_PROTOCOLS = ((45.0, 45.0), (57.0, 57.0), (45.0, 65.0))
SET_PROTOCOLS = ((45.0, 45.0), (57.0, 57.0))
#: Bounds of the eps -> 0 checks (argument in the module docstring).
BAD_PER_PERIOD = 5.0
P99_BOUND = 200.0
P99_CONVERGED = 10.0


def _config(mode):
    if mode == "quick":
        return dict(n_limit=40000, n_iso=400, periods_set=(1, 2, 5, 10, 20),
                    thickness=(0.005, 0.01, 0.02, 0.04), samples=10000, fig_periods=12)
    return dict(n_limit=400000, n_iso=2000, periods_set=(1, 2, 5, 10, 20, 50, 100),
                thickness=(0.0025, 0.005, 0.01, 0.02, 0.04), samples=40000, fig_periods=40)


def eps_limit(cfg):
    p = model.random_points(cfg["n_limit"], 11)
    rows = []
    for tz, tx in LIMIT_PROTOCOLS:
        for periods in (1, 3):
            for eps in EPS:
                pr = Protocol.symmetric_deg(eps, tz, tx)
                e = np.linalg.norm(np.asarray(exact.period_map(p, pr, periods))
                                   - pwi.period_map(p, pr, periods), axis=1)
                rows.append(dict(theta_deg=(tz, tx), periods=periods, eps=eps,
                                 p50=float(np.percentile(e, 50) / eps),
                                 p90=float(np.percentile(e, 90) / eps),
                                 p99=float(np.percentile(e, 99) / eps),
                                 bad=float(np.mean(e > np.sqrt(eps)) / eps)))
    return rows


def isometry(cfg):
    out = []
    rng = np.random.default_rng(5)
    for tz, tx in LIMIT_PROTOCOLS:
        pr = Protocol.symmetric_deg(0.1, tz, tx)
        for R in (0.3, 0.7, 1.0):
            p = pwi.uniform_on_shell(cfg["n_iso"], R, int(rng.integers(1 << 30)))
            q = pwi.period_map(p, pr, 5)
            it = pwi.itinerary(p, pr, 5)
            same = np.all(it[:, None, :] == it[None, :, :], axis=-1)
            i, j = np.nonzero(np.triu(same, 1))
            d0 = np.linalg.norm(p[i] - p[j], axis=1)
            d1 = np.linalg.norm(q[i] - q[j], axis=1)
            out.append(dict(theta_deg=(tz, tx), R=R, pairs=int(len(i)),
                            dist_err=float(np.max(np.abs(d1 - d0))) if len(i) else 0.0,
                            radius_err=float(np.max(np.abs(np.linalg.norm(q, axis=1) - R)) / R),
                            y_max=float(q[:, 1].max())))
    return out


def exceptional_set(cfg):
    res = {}
    for tz, tx in SET_PROTOCOLS:
        pr = Protocol.symmetric_deg(0.1, tz, tx)
        n_max = max(cfg["periods_set"])
        sp = min(cfg["thickness"]) / 4.0
        lines = pwi.cutting_lines(pr, n_max, spacing=sp)
        c = pwi.coverage(pr, cfg["periods_set"], cfg["thickness"], samples=cfg["samples"],
                         lines=lines)
        res[(tz, tx)] = c
    return res


def _fig_limit(rows, out):
    fig, axes = plt.subplots(1, 2, figsize=(12, 4.8), sharey=False)
    styles = {(45.0, 45.0): "o-", (57.0, 57.0): "s--", (45.0, 65.0): "^:"}
    for ax, periods in zip(axes, (1, 3), strict=True):
        for th, st in styles.items():
            rr = [r for r in rows if r["theta_deg"] == th and r["periods"] == periods]
            e = [r["eps"] for r in rr]
            for key, col in (("p50", "C0"), ("p90", "C1"), ("p99", "C3"), ("bad", "C2")):
                lab = {"p50": "p50 error / ε", "p90": "p90 error / ε", "p99": "p99 error / ε",
                       "bad": "fraction(error > √ε) / ε"}[key]
                ax.loglog(e, [max(r[key], 1.1e-2) for r in rr], st, color=col,
                          label=f"{lab}, θ = {th[0]:g}°, {th[1]:g}°")
        ax.axhline(P99_BOUND, color="k", lw=0.8, ls="-.")
        ax.set_ylim(1e-2, 5e2)
        ax.set_xlabel("layer depth ε")
        ax.set_ylabel("error / ε")
        ax.set_title(f"exact map at ε vs PWI (ε → 0), n = {periods} period"
                     + ("s" if periods > 1 else ""), fontsize=11)
        ax.invert_xaxis()
        ax.grid(True, which="both", alpha=0.3)
    h, lab = axes[0].get_legend_handles_labels()
    fig.legend(h, lab, loc="lower center", ncol=3, fontsize=8, frameon=False)
    fig.suptitle("Zero-thickness limit: error of the PWI against the exact map, divided by ε\n"
                 f"(random points in the half ball; bound {P99_BOUND:g} dash-dotted; values "
                 "below 0.01 drawn at 0.011)",
                 fontsize=11)
    fig.tight_layout(rect=(0, 0.2, 1, 0.95))
    return plotting.save_figure(fig, out / "pwi_eps_limit.png", formats=("png",))


def _fig_coverage(cov, out):
    fig, axes = plt.subplots(1, 2, figsize=(12, 4.8))
    for (th, c), mk in zip(cov.items(), ("o", "s"), strict=True):
        for k, d in enumerate(c.thickness):
            axes[0].errorbar(c.periods, c.phi[:, k], yerr=2 * c.se[:, k], fmt=mk + "-",
                             color=f"C{k}", ms=4, capsize=2,
                             label=f"θ = {th[0]:g}°, {th[1]:g}°, d = {d:g}")
        axes[1].loglog(c.thickness, c.phi[-1], mk + "-", label=f"θ = {th[0]:g}°, {th[1]:g}°, "
                       f"N = {c.periods[-1]}")
        axes[1].loglog(c.thickness, c.phi[0], mk + ":", color="gray",
                       label=f"θ = {th[0]:g}°, {th[1]:g}°, N = {c.periods[0]}")
    axes[0].set_xscale("log")
    axes[0].set_xlabel("iterations N (periods)")
    axes[0].set_ylabel("coverage Φ (area fraction within d/2 of E_N)")
    axes[0].set_title("coverage against the iteration count (±2 SE)", fontsize=11)
    axes[0].legend(fontsize=7, ncol=2)
    from matplotlib.ticker import NullFormatter

    axes[1].xaxis.set_minor_formatter(NullFormatter())  # (minor labels overlapped)
    d_all = next(iter(cov.values())).thickness
    axes[1].set_xticks(d_all, [f"{d:g}" for d in d_all])  # the thicknesses measured
    axes[1].set_xlabel("line thickness d")
    axes[1].set_ylabel("coverage Φ")
    axes[1].set_title("coverage against the line thickness", fontsize=11)
    axes[1].legend(fontsize=8)
    for ax in axes:
        ax.grid(True, which="both", alpha=0.3)
    fig.suptitle("Exceptional set of the cut-and-shuffle PWI on the hemisphere R = 1", fontsize=12)
    fig.tight_layout()
    return plotting.save_figure(fig, out / "pwi_coverage.png", formats=("png",))


def _fig_set(cfg, out):
    fig, axes = plt.subplots(1, 2, figsize=(12, 6.2))
    n = cfg["fig_periods"]
    for ax, th in zip(axes, SET_PROTOCOLS, strict=True):
        pr = Protocol.symmetric_deg(0.1, *th)
        lines = pwi.cutting_lines(pr, n, spacing=1.5e-3)
        X, Z = plotting.lambert_projection(lines.points, 1.0)
        age = n - 1 - lines.period
        order = np.argsort(-age)
        sc = ax.scatter(X[order], Z[order], c=age[order], s=0.4, cmap="viridis",
                        rasterized=True, linewidths=0)
        t = np.linspace(0, 2 * np.pi, 400)
        ax.plot(np.sqrt(2) * np.cos(t), np.sqrt(2) * np.sin(t), "k", lw=0.8)
        ax.set_aspect("equal")
        ax.set_xlabel("Lambert X (x direction)")
        ax.set_ylabel("Lambert Z (z direction)")
        ax.set_title(f"cutting lines E_N: θz = {th[0]:g}°, θx = {th[1]:g}°, R = 1, "
                     f"N = {n} periods", fontsize=10)
        cb = fig.colorbar(sc, ax=ax, shrink=0.75)
        cb.set_label("age of the line (periods)")
    fig.suptitle("Exceptional set of the zero-thickness limit (PWI) on the Lambert disk, seen "
                 "from below, shell R = 1", fontsize=11)
    fig.tight_layout()
    return plotting.save_figure(fig, out / "pwi_exceptional_set.png", formats=("png",))


def run(mode: str, out) -> dict:
    t0 = time.perf_counter()
    cfg = _config(mode)
    out = Path(out)
    rows = eps_limit(cfg)
    iso = isometry(cfg)
    cov = exceptional_set(cfg)
    figs = _fig_limit(rows, out) + _fig_coverage(cov, out) + _fig_set(cfg, out)
    checks, reg = [], {}
    for periods in (1, 3):
        rr = [r for r in rows if r["periods"] == periods]
        bad = max(r["bad"] for r in rr)
        checks.append(V.check(
            f"eps -> 0, {periods} period(s): measure of the set with error > sqrt(eps), / eps "
            "(every eps, every protocol)", bad <= BAD_PER_PERIOD * periods, bad,
            f"<= {BAD_PER_PERIOD:g} x periods (O(eps) measure)"))
        p99max = max(r["p99"] for r in rr)
        checks.append(V.check(f"eps -> 0, {periods} period(s): max over eps 1e-1..1e-4 of "
                              "p99 error / eps", p99max <= P99_BOUND, p99max,
                              f"<= {P99_BOUND:g} (bounded)"))
        small = [r for r in rr if r["eps"] <= 1e-3]
        p99s = max(r["p99"] for r in small)
        ratio = max(max(a["p99"], b["p99"]) / min(a["p99"], b["p99"])
                    for a in small for b in small if a["theta_deg"] == b["theta_deg"])
        checks.append(V.check(f"eps -> 0, {periods} period(s): p99 error / eps at eps <= 1e-3",
                              p99s <= P99_CONVERGED and ratio <= 2.5, p99s,
                              f"<= {P99_CONVERGED:g}, eps 1e-3 and 1e-4 within a factor 2.5 "
                              f"(measured {ratio:.3g})"))
        for r in small:
            reg[f"p99_over_eps|{r['theta_deg'][0]:g},{r['theta_deg'][1]:g}|n{periods}|"
                f"{r['eps']:.0e}"] = V.regression(r["p99"], "rel", 0.2)
    de = max(r["dist_err"] for r in iso)
    re_ = max(r["radius_err"] for r in iso)
    ym = max(r["y_max"] for r in iso)
    npairs = sum(r["pairs"] for r in iso)
    checks.append(V.check(f"isometry: same-itinerary pairs keep their distance after 5 periods "
                          f"({npairs} pairs)", de <= 1e-13 and npairs > 0, de, "<= 1e-13"))
    checks.append(V.check("stays on its shell (|p| relative change) and y <= 0", re_ <= 1e-15
                          and ym <= 0.0, re_, "<= 1e-15 and y <= 0"))
    for th, c in cov.items():
        mono = bool(np.all(np.diff(c.phi, axis=0) >= -3 * c.se[1:])
                    and np.all(np.diff(c.phi, axis=1) >= 0))
        checks.append(V.check(f"coverage Phi ({th[0]:g}, {th[1]:g}) grows with N and d",
                              mono, float(c.phi[-1, -1]), "monotone within 3 SE"))
        for i, n in enumerate(c.periods):
            for k, d in enumerate(c.thickness):
                reg[f"phi|{th[0]:g},{th[1]:g}|N{n}|d{d:g}"] = V.regression(
                    float(c.phi[i, k]), "abs", float(4 * c.se[i, k] + 1e-3))
    lim_rows = [(f"{r['theta_deg'][0]:g}, {r['theta_deg'][1]:g}", r["periods"],
                 f"{r['eps']:.0e}", r["p50"], r["p90"], r["p99"], r["bad"]) for r in rows]
    cov_rows = []
    for th, c in cov.items():
        for i, n in enumerate(c.periods):
            cov_rows.append((f"{th[0]:g}, {th[1]:g}", int(n))
                            + tuple(f"{c.phi[i, k]:.4f} ± {c.se[i, k]:.4f}"
                                    for k in range(len(c.thickness)))
                            + (f"{c.phi[i, 0] / c.thickness[0]:.3g}",))
    md = [
        f"eps -> 0: {cfg['n_limit']} random points in the half ball; error = |exact(eps) - PWI|; "
        "'bad' = fraction with error > sqrt(eps), divided by eps.",
        "",
        V.md_table(["theta (deg)", "periods", "eps", "p50/eps", "p90/eps", "p99/eps",
                    "bad/eps"], lim_rows),
        "",
        "Isometry (5 periods, shells R = 0.3, 0.7, 1):",
        "",
        V.md_table(["theta (deg)", "R", "same-itinerary pairs", "max |d1 - d0|",
                    "max | |p| - R | / R", "max y"],
                   [(f"{r['theta_deg'][0]:g}, {r['theta_deg'][1]:g}", r["R"], r["pairs"],
                     f"{r['dist_err']:.2g}", f"{r['radius_err']:.2g}", r["y_max"])
                    for r in iso]),
        "",
        f"Coverage Phi of the exceptional set (shell R = 1, {cfg['samples']} Monte Carlo "
        "points, ± one standard error) and the line density Phi/d at the thinnest d "
        "(length of E_N per unit area, counted once where lines overlap):",
        "",
        V.md_table(["theta (deg)", "N"] + [f"Phi(d = {d:g})" for d in cfg["thickness"]]
                   + [f"Phi/d (d = {cfg['thickness'][0]:g})"], cov_rows),
    ]
    numbers = dict(limit=rows, isometry=iso,
                   coverage={f"{k[0]:g},{k[1]:g}": dict(periods=c.periods, thickness=c.thickness,
                                                       phi=c.phi, se=c.se)
                             for k, c in cov.items()},
                   wall_s=time.perf_counter() - t0)
    return V.section(NAME, TITLE, mode, md,
                     figures=[Path(f).name for f in figs], checks=checks, regression=reg,
                     numbers=numbers)


def main(argv=None) -> int:
    """`python validation/val_pwi.py [--quick | --full] [--out DIR]`: this section."""
    return V.script_main(NAME, argv)


if __name__ == "__main__":
    sys.exit(main())
